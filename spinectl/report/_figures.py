"""The report's figures (matplotlib ``Figure`` objects: no pyplot, no backend switch).

Every function takes plain data (picklable, so worker processes can draw them) and
returns PNG bytes at :data:`DPI`."""

from __future__ import annotations

import hashlib
import io as _io
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import FormatStrFormatter

from ..plots import controller_styles
from ._format import display, label

#: Resolution of the PNGs [dots per inch].
DPI = 150
def styles(controllers) -> dict:
    """One style per controller, fixed by its name (:func:`spinectl.plots.controller_styles`).

    Parameters
    ----------
    controllers : iterable of str
        Controller names.

    Returns
    -------
    dict
        Controller -> ``{"color", "ls", "marker"}``.
    """
    return controller_styles(controllers)


def _figure(w: float, h: float):
    return Figure(figsize=(w, h))


def _png(fig) -> bytes:
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def _line(ax, t, y, st, **kw):
    return ax.plot(t, y, color=st["color"], ls=st["ls"], **{"lw": 1.2, **kw})


def plot_scenario(scenario: str, series: dict, joint: int, n: int, sty: dict,
                  worst: dict, band_rad: float, limit_rad: float) -> bytes:
    """One scenario, one colour and line style per controller.

    Panels: the shown joint's angle with its reference, the settling band and the
    stops (contact events marked), each controller's worst held joint (error to its
    reference), the net coil current and duty of the shown joint (left coil positive,
    right coil negative) and the input power.

    Parameters
    ----------
    scenario : str
        Its name (the title).
    series : dict
        Controller -> time series (a min/max envelope of the full-rate data).
    joint : int
        The shown joint, 1-based (0: every joint moves; the top one is shown).
    n : int
        Joints of the spine.
    sty : dict
        Controller -> line style (:func:`styles`).
    worst : dict
        Controller -> its worst held joint.
    band_rad : float
        Half-width of the settling band [rad].
    limit_rad : float
        The end stops [rad].

    Returns
    -------
    bytes
        The PNG.
    """
    j = joint if joint > 0 else n
    fig = _figure(8.5, 9.6)
    ax = fig.subplots(5, 1, sharex=True, gridspec_kw={"height_ratios": [1.4, 1, 1, 0.8, 0.8]})
    ref_done = False
    for c, df in series.items():
        st = sty[c]
        t = df["t_s"].to_numpy()
        _line(ax[0], t, np.rad2deg(df[f"theta{j}_rad"]), st, label=c)
        if not ref_done and f"ref{j}_rad" in df:
            r = df[f"ref{j}_rad"].to_numpy()
            ax[0].plot(t, np.rad2deg(r), color="k", lw=0.9, ls=(0, (2, 2)), label="reference")
            r1 = np.rad2deg(r[-1])
            b = np.rad2deg(band_rad) if np.ptp(r) > 0 else 0.0
            if b > 0:
                ax[0].axhspan(r1 - b, r1 + b, color="0.85", zorder=0, label="settling band")
            ref_done = True
        cc = df.get(f"contact{j}")
        if cc is not None:
            hit = np.nonzero(np.diff(np.abs(cc.to_numpy())) > 0)[0]
            if hit.size:
                ax[0].plot(t[hit + 1], np.sign(cc.to_numpy()[hit + 1]) * np.rad2deg(limit_rad),
                           "|", color=st["color"], ms=10, mew=1.5)
        wj = worst.get(c)
        if wj and f"theta{wj}_rad" in df:
            e = np.rad2deg(df[f"theta{wj}_rad"] - df[f"ref{wj}_rad"])
            _line(ax[1], t, e, st, lw=1.0, label=f"{c}: joint {wj}")
        il, ir = df[f"i_left{j}_A"].to_numpy(), df[f"i_right{j}_A"].to_numpy()
        _line(ax[2], t, il - ir, st, lw=1.0)
        _line(ax[3], t, df[f"duty_left{j}"].to_numpy() - df[f"duty_right{j}"].to_numpy(), st,
              lw=0.9)
        if "power_W" in df:
            _line(ax[4], t, df["power_W"], st, lw=1.0)
    if limit_rad:
        for s in (-1, 1):
            ax[0].axhline(s * np.rad2deg(limit_rad), color="0.35", lw=0.8, ls=":")
        ax[0].text(0.005, 0.03, f"stops ±{np.rad2deg(limit_rad):.3g}° dotted; | contact",
                   transform=ax[0].transAxes, fontsize=7, ha="left", va="bottom", color="0.3")
    what = f"joint {j}" + (" (every joint has the same reference)" if joint <= 0 else "")
    ax[0].set_ylabel(f"θ{j} [deg]")
    ax[0].set_title(f"{scenario}: {what}", fontsize=10)
    ax[0].legend(fontsize=7, ncol=4, loc="lower right")
    ax[1].set_ylabel("worst held\nθ − ref [deg]")
    if ax[1].lines:
        ax[1].legend(fontsize=7, ncol=3, loc="upper right")
    ax[2].set_ylabel(f"i{j} left − right\n[A]")
    ax[3].set_ylabel(f"duty{j}\nleft − right")
    ax[4].set_ylabel("input power [W]")
    ax[4].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
    fig.subplots_adjust(left=0.11, right=0.98, top=0.96, bottom=0.05, hspace=0.1)
    return _png(fig)


def plot_tradeoff(group: str, pts: pd.DataFrame, sty: dict, xcol: str, ycol: str) -> bytes:
    """Rank metric against copper energy, one marker per controller and scenario.

    Marker shape and colour per controller, the scenario annotated; hollow markers:
    flagged runs; runs without a value (did not settle) at the top edge as open
    triangles.

    Parameters
    ----------
    group : str
        The summary group (the title).
    pts : DataFrame
        One row per controller and scenario: ``controller``, ``tag``, ``flagged``,
        ``xcol`` and ``ycol``.
    sty : dict
        Controller -> line style (:func:`styles`).
    xcol, ycol : str
        The columns on the axes (``ycol`` in its display unit).

    Returns
    -------
    bytes
        The PNG.
    """
    fig = _figure(7.5, 4.6)
    ax = fig.subplots()
    ys = pts[ycol].to_numpy(dtype=float)
    top = np.nanmax(ys) * 1.15 if np.isfinite(ys).any() else 1.0
    for c, g in pts.groupby("controller", sort=False):
        st = sty[c]
        x = g[xcol].to_numpy(dtype=float)
        y = g[ycol].to_numpy(dtype=float)
        bad = g["flagged"].to_numpy(dtype=bool)
        fin = np.isfinite(y)
        ax.scatter([], [], color=st["color"], marker=st["marker"], s=36, label=c)  # legend
        for sel, kw in ((fin & ~bad, {"color": st["color"], "marker": st["marker"], "s": 36}),
                        (fin & bad, {"facecolors": "none", "edgecolors": st["color"],
                                     "marker": st["marker"], "s": 44}),
                        (~fin, {"facecolors": "none", "edgecolors": st["color"],
                                "marker": "^", "s": 44})):
            if sel.any():
                ax.scatter(x[sel], np.where(fin, y, top)[sel], zorder=3, **kw)
        for xi, yi, tag in zip(x, np.where(fin, y, top), g["tag"], strict=True):
            ax.annotate(tag, (xi, yi), textcoords="offset points", xytext=(4, 3), fontsize=6,
                        color=st["color"])
    note = ""
    if (~np.isfinite(ys)).any():
        ax.axhline(top, color="0.6", lw=0.6, ls=":")
        ax.set_ylim(top=top * 1.06)
        note = "; △ on the dotted line: did not settle"
    pos = ys[np.isfinite(ys) & (ys > 0)]
    if pos.size >= 2 and pos.max() / pos.min() > 30:  # values decades apart: log scale
        ax.set_yscale("log")
    ax.set_xlabel(label(xcol))
    ax.set_ylabel(label(ycol))
    ax.set_title(f"{group}: {label(ycol)} vs {label(xcol)}\n(hollow: flagged{note})",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.subplots_adjust(left=0.1, right=0.76, top=0.88, bottom=0.12)
    return _png(fig)


def plot_sensitivity(scenario: str, data: pd.DataFrame, metrics: list, perts: list,
                     sty: dict) -> bytes:
    """Metric against perturbation value (nominal included).

    One panel per metric and perturbation, one line per controller; hollow markers:
    flagged runs.

    Parameters
    ----------
    scenario : str
        Its name (the title).
    data : DataFrame
        The per-run values of the scenario's runs (nominal and perturbed).
    metrics : list of str
        The metrics (rows of panels).
    perts : list of tuple
        ``(name, nominal value, unit)`` per perturbation (columns of panels).
    sty : dict
        Controller -> line style (:func:`styles`).

    Returns
    -------
    bytes
        The PNG.
    """
    nr, nc = len(metrics), len(perts)
    fig = _figure(2.9 * nc + 0.8, 2.2 * nr + 1.3)
    ax = fig.subplots(nr, nc, squeeze=False, sharex="col")
    for jc, (pname, nominal, unit) in enumerate(perts):
        sub = data[(data["perturbation"] == pname) | (data["perturbation"] == "nominal")]
        for ir, m in enumerate(metrics):
            a = ax[ir, jc]
            for c, g in sub.groupby("controller", sort=False):
                st = sty[c]
                x = np.where(g["perturbation"] == "nominal", nominal, g["pert_value"])
                order = np.argsort(x)
                y = np.array([display(m, v) for v in g[m]], dtype=float)
                a.plot(x[order], y[order], color=st["color"], ls=st["ls"], lw=1.2, label=c)
                flag = (g["flags"].astype(str) != "").to_numpy() if "flags" in g \
                    else np.zeros(len(g), bool)
                a.scatter(x[~flag], y[~flag], color=st["color"], marker=st["marker"], s=14,
                          zorder=3)
                a.scatter(x[flag], y[flag], facecolors="none", edgecolors=st["color"], s=30,
                          marker=st["marker"], zorder=3)
            a.axvline(nominal, color="0.6", lw=0.8, ls=":")
            _min_span(a)
            a.grid(alpha=0.3)
            if jc == 0:
                a.set_ylabel(label(m), fontsize=8)
            if ir == 0:
                a.set_title(pname, fontsize=9)
            if ir == nr - 1:
                a.set_xlabel(unit, fontsize=8)
            a.tick_params(labelsize=7)
    h = fig.get_figheight()
    handles, labels = ax[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, ncol=min(len(labels), 6), loc="upper center",
               bbox_to_anchor=(0.5, 1 - 0.45 / h))
    fig.suptitle(f"parameter sensitivity: {scenario} (plant perturbed, controller designed on "
                 "the nominal parameters)", fontsize=10, y=1 - 0.1 / h, va="top")
    fig.subplots_adjust(left=0.07, right=0.99, top=1 - 1.05 / h, bottom=0.5 / h, wspace=0.28,
                        hspace=0.12)
    return _png(fig)


def _min_span(ax, rel: float = 0.05):
    """Keep a panel's y span at least ``rel`` of its level, so that differences of a
    fraction of a percent do not fill the whole panel."""
    lo, hi = ax.get_ylim()
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    want = 0.5 * rel * abs(mid)
    if half < want:
        ax.set_ylim(mid - want, mid + want)


def plot_solve_times(st: pd.DataFrame, budgets: dict, sty: dict) -> bytes:
    """Normalised ECDF (share of calls at most x) of the per-call time of each
    Python-side controller.

    Total (solid) and feedback phase (dashed, where reported), with each
    controller's sample period (its real-time budget) as a vertical line.

    Parameters
    ----------
    st : DataFrame
        One row per call: ``controller``, ``time_s`` [s] (and ``feedback_time_s``).
    budgets : dict
        Controller -> sample period [s] (or None).
    sty : dict
        Controller -> line style (:func:`styles`).

    Returns
    -------
    bytes
        The PNG.
    """
    fig = _figure(7.5, 3.8)
    ax = fig.subplots()
    for c, g in st.groupby("controller", sort=False):
        s = sty[c]
        for col, ls, what in (("time_s", "-", "total"), ("feedback_time_s", "--", "feedback")):
            if col not in g:
                continue
            ms = np.sort(g[col].to_numpy(dtype=float) * 1e3)
            ms = ms[np.isfinite(ms)]
            if not ms.size:
                continue
            y = np.arange(1, ms.size + 1) / ms.size
            ax.step(ms, y, where="post", color=s["color"], ls=ls, lw=1.3,
                    label=f"{c} {what} ({ms.size} calls)")
        b = budgets.get(c)
        if b:
            ax.axvline(b * 1e3, color=s["color"], lw=1.0, ls=":")
    for b in sorted(set(v for v in budgets.values() if v)):
        ax.text(b * 1e3, 0.02, f" sample period {b * 1e3:g} ms", fontsize=7, rotation=90,
                va="bottom", ha="right", color="0.25")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.xaxis.set_minor_formatter(FormatStrFormatter(""))
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("time per controller call [ms] (log)")
    ax.set_ylabel("share of calls ≤ x")
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3, which="both")
    fig.subplots_adjust(left=0.09, right=0.98, top=0.96, bottom=0.14)
    return _png(fig)


def plot_power(tab: pd.DataFrame, measured, sty: dict) -> bytes:
    """Table III: steady input power against angle per controller.

    With the paper's measured increments over 0 deg (its 3.9 W baseline at 0 deg is
    electronics and imbalance).

    Parameters
    ----------
    tab : DataFrame
        Steady input power [W], controllers (rows) by angle [deg] (columns).
    measured : sequence of float
        The paper's measured power at the same angles [W].
    sty : dict
        Controller -> line style (:func:`styles`).

    Returns
    -------
    bytes
        The PNG.
    """
    fig = _figure(9, 3.6)
    ax = fig.subplots(1, 2)
    ang = np.asarray(tab.columns, dtype=float)
    for c, row in tab.iterrows():
        st = sty.get(c, {"color": None, "ls": "-", "marker": "o"})
        kw = {"color": st["color"], "ls": st["ls"], "marker": st["marker"]}
        ax[0].plot(ang, row.to_numpy(), label=c, **kw)
        ax[1].plot(ang, row.to_numpy() - row.to_numpy()[0], **kw)
    if measured is not None and len(measured) == len(ang):
        m = np.asarray(measured, dtype=float)
        ax[0].plot(ang, m, "ks--", label="paper (measured)")
        ax[1].plot(ang, m - m[0], "ks--")
    ax[0].set_ylabel("steady input power [W]")
    ax[1].set_ylabel("increment over 0 deg [W]")
    for a in ax:
        a.set_xlabel("joint angles [deg]")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.95, bottom=0.15, wspace=0.25)
    return _png(fig)


#: Plot functions by name (the figure jobs name them: picklable).
PLOTS = {f.__name__: f for f in (plot_scenario, plot_tradeoff, plot_sensitivity,
                                 plot_solve_times, plot_power)}


def render_figure(job) -> bytes:
    """Draw one queued figure (picklable, for worker processes).

    Parameters
    ----------
    job : tuple
        ``(plot function name, args)``.

    Returns
    -------
    bytes
        The PNG.
    """
    fn, args = job
    return PLOTS[fn](*args)


def _canonical(obj):
    """What a figure's argument holds, independent of how it sits in memory: a table as
    its columns, dtypes and values (a table read back from the sweep's cache and the
    same table just computed pickle differently, their blocks laid out apart)."""
    if isinstance(obj, pd.DataFrame):
        return ("frame", tuple(map(str, obj.columns)), tuple(map(str, obj.dtypes)),
                tuple(_canonical(obj[c].to_numpy()) for c in obj.columns),
                _canonical(obj.index.to_numpy()))
    if isinstance(obj, pd.Series):
        return ("series", str(obj.name), _canonical(obj.to_numpy()),
                _canonical(obj.index.to_numpy()))
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            return ("objects", obj.shape, tuple(map(repr, obj.ravel().tolist())))
        return ("array", str(obj.dtype), obj.shape, np.ascontiguousarray(obj).tobytes())
    if isinstance(obj, dict):
        return ("dict", tuple((repr(k), _canonical(v)) for k, v in obj.items()))
    if isinstance(obj, list | tuple):
        return (type(obj).__name__, tuple(_canonical(v) for v in obj))
    return obj


def _job_key(job) -> str:
    """Hash of a figure job (function, arguments by value) and of this module's source."""
    h = hashlib.sha256(Path(__file__).read_bytes())
    h.update(pickle.dumps(_canonical(job), protocol=pickle.HIGHEST_PROTOCOL))
    return h.hexdigest()[:32]


def _store(path: Path, data: bytes) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".fig.", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except OSError:  # a read-only cache: the figure is simply drawn again next time
        pass


def _render_item(item) -> bytes:
    return render_figure(item[1])


class Figures:
    """Figures of the page: collected first (a placeholder goes into the page), then
    rendered, in parallel when an executor is given, and put in as data URIs."""

    def __init__(self):
        self.jobs: dict[str, tuple] = {}

    @staticmethod
    def token(fname: str) -> str:
        """The placeholder of a figure in the page until its PNG is drawn.

        Parameters
        ----------
        fname : str
            The figure's file name.

        Returns
        -------
        str
        """
        return f"@@figure:{fname}@@"

    def add(self, fname: str, fn: str, *args) -> dict:
        """Queue a figure.

        Parameters
        ----------
        fname : str
            Its file name in ``png/``.
        fn : str
            The plot function (a key of ``PLOTS``).
        *args
            Its arguments (picklable).

        Returns
        -------
        dict
            ``{"src": placeholder, "href": "png/<fname>"}``.
        """
        self.jobs[fname] = (fn, args)
        return {"src": self.token(fname), "href": f"png/{fname}"}

    def render(self, executor=None, cache: Path | None = None) -> dict[str, bytes]:
        """Draw every queued figure.

        Parameters
        ----------
        executor : optional
            A local :mod:`spinectl.sweep` executor whose workers draw them (default: in
            this process).
        cache : Path, optional
            A folder of PNGs keyed by a hash of the figure's inputs and of this module's
            source (a figure drawn before is read back, not drawn again).

        Returns
        -------
        dict
            File name -> PNG bytes.
        """
        out, keys = {}, {}
        items = list(self.jobs.items())
        if cache is not None:
            for f, job in items:
                keys[f] = _job_key(job)
                p = cache / f"{keys[f]}.png"
                if p.is_file():
                    out[f] = p.read_bytes()
            items = [(f, job) for f, job in items if f not in out]
        if executor is None or getattr(executor, "workers", 1) < 2 or len(items) < 2:
            drawn = {f: render_figure(job) for f, job in items}
        else:
            drawn = {}
            for (f, job), png, exc in executor.map(_render_item, items):
                drawn[f] = png if exc is None else render_figure(job)
        for f, png in drawn.items():
            if f in keys:
                _store(cache / f"{keys[f]}.png", png)
        return {**out, **drawn}

    def __len__(self):
        return len(self.jobs)
