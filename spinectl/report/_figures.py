"""The report's figures (matplotlib ``Figure`` objects: no pyplot, no backend switch).

Every ``draw_*`` function takes plain data (picklable, so worker processes can draw
them) and returns the figure; its ``plot_*`` twin returns the PNG or SVG bytes
(:func:`save`). The figures are drawn for the width the page shows them at:
:data:`WIDTH_IN` inches with text of 7-9 pt, so that a phone (about 380 px for the
figure) shows them at more than half their width: a PNG at :data:`DPI` is at most
:data:`WIDTH_IN` * :data:`DPI` = 640 px wide, and the text of an SVG stays about 7 px
or more.

Markers: filled for a run that qualifies (column ``qualifies``, true when absent) and
is not flagged (column ``flagged``, false when absent), hollow otherwise; a run that
was asked but has no value (did not settle) is an open triangle on a dotted line at
the top edge of its panel."""

from __future__ import annotations

import functools

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FormatStrFormatter

from ..plots import controller_styles
from ._figfile import DPI, FORMATS, RASTER_DPI, data_uri, mime_type, save  # noqa: F401
from ._format import display, label

#: Width of every figure [in] (the page shows it at most at its own width).
WIDTH_IN = 6.4
#: Text sizes of the figures [pt].
RC = {"font.size": 9, "axes.titlesize": 9, "axes.labelsize": 8.5, "xtick.labelsize": 8,
      "ytick.labelsize": 8, "legend.fontsize": 7.5, "figure.titlesize": 9.5}
_HOLLOW = "hollow: does not qualify"
_EDGE = "△ on the dotted line: did not settle"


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


def _styled(draw):
    """Draw with the figures' text sizes (:data:`RC`)."""
    @functools.wraps(draw)
    def inner(*args, **kw):
        with matplotlib.rc_context(RC):
            return draw(*args, **kw)
    return inner


def _figure(w: float, h: float):
    return Figure(figsize=(w, h))


def _line(ax, t, y, st, **kw):
    return ax.plot(t, y, color=st["color"], ls=st["ls"], **{"lw": 1.1, "rasterized": True,
                                                            **kw})


def _good(g: pd.DataFrame) -> np.ndarray:
    """Rows drawn filled: the run qualifies (``qualifies``, true when absent) and is not
    flagged (``flagged`` true, or a non-empty ``flags`` text)."""
    n = len(g)
    q = (pd.Series(g["qualifies"]).astype(object).fillna(True).astype(bool).to_numpy()
         if "qualifies" in g else np.ones(n, bool))
    if "flagged" in g:
        f = pd.Series(g["flagged"]).astype(object).fillna(False).astype(bool).to_numpy()
    elif "flags" in g:
        f = (g["flags"].fillna("").astype(str) != "").to_numpy()
    else:
        f = np.zeros(n, bool)
    return q & ~f


def _proxies(edge: bool, hollow: bool = True) -> tuple[list, list]:
    """Legend entries of the marker conventions."""
    h, lab = [], []
    if hollow:
        h.append(Line2D([], [], ls="", marker="o", mfc="none", mec="0.3"))
        lab.append(_HOLLOW)
    if edge:
        h.append(Line2D([], [], ls=":", marker="^", mfc="none", mec="0.3", color="0.6"))
        lab.append(_EDGE)
    return h, lab


def _edge_limits(lo: float, hi: float, log: bool) -> tuple[float, float, float]:
    """(bottom, edge row, top) of a panel that keeps a row above its data for the
    runs without a value."""
    if log:
        f = max((hi / lo) ** 0.08, 1.25)
        return lo / f, hi * f * f, hi * f ** 3
    pad = 0.08 * (hi - lo) if hi > lo else 0.1 * abs(hi) or 1.0
    return lo - pad, hi + 2 * pad, hi + 3 * pad


@_styled
def draw_scenario(scenario: str, series: dict, joint: int, n: int, sty: dict,
                  worst: dict, band_rad: float, limit_rad: float) -> Figure:
    """One scenario, one colour and line style per controller.

    Panels: the shown joint's angle with its reference, the settling band and the
    stops (contact events marked; when every joint moves, the other joints are the
    thin lines of the same colour), each controller's worst held joint (error to its
    reference), the net coil current and duty of the shown joint (left coil positive,
    right coil negative) and the input power.

    Parameters
    ----------
    scenario : str
        Its name (the title).
    series : dict
        Controller -> time series (a min/max envelope of the full-rate data).
    joint : int
        The shown joint, 1-based (0: every joint moves; the top one is shown bold).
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
    Figure
    """
    j = joint if joint > 0 else n
    fig = _figure(WIDTH_IN, 8.8)
    ax = fig.subplots(5, 1, sharex=True, gridspec_kw={"height_ratios": [1.5, 1, 1, 0.8, 0.8]})
    ref_done = False
    for c, df in series.items():
        st = sty[c]
        t = df["t_s"].to_numpy()
        ref_done = _angle_lines(ax[0], df, c, st, j, n, joint, ref_done, band_rad, limit_rad)
        wj = worst.get(c)
        if wj and f"theta{wj}_rad" in df:
            e = np.rad2deg(df[f"theta{wj}_rad"] - df[f"ref{wj}_rad"])
            _line(ax[1], t, e, st, lw=1.0, label=f"joint {wj}" if len(worst) < 4 else f"j{wj}")
        il, ir = df[f"i_left{j}_A"].to_numpy(), df[f"i_right{j}_A"].to_numpy()
        _line(ax[2], t, il - ir, st, lw=1.0)
        _line(ax[3], t, df[f"duty_left{j}"].to_numpy() - df[f"duty_right{j}"].to_numpy(), st,
              lw=0.9)
        if "power_W" in df:
            _line(ax[4], t, df["power_W"], st, lw=1.0)
    _label_scenario(fig, ax, scenario, series, j, n, joint, limit_rad)
    return fig


def _angle_lines(a, df, c: str, st: dict, j: int, n: int, joint: int, ref_done: bool,
                 band_rad: float, limit_rad: float) -> bool:
    """A controller's lines in the angle panel: the shown joint (and thin, the others when
    every joint moves), the reference and settling band once, its stop contacts. Returns
    whether the reference is drawn."""
    t = df["t_s"].to_numpy()
    others = [k for k in range(1, n + 1) if joint <= 0 and k != j and f"theta{k}_rad" in df]
    for k in others:
        _line(a, t, np.rad2deg(df[f"theta{k}_rad"]), st, lw=0.5, alpha=0.5)
    _line(a, t, np.rad2deg(df[f"theta{j}_rad"]), st, label=c)
    if not ref_done and f"ref{j}_rad" in df:
        r = df[f"ref{j}_rad"].to_numpy()
        a.plot(t, np.rad2deg(r), color="k", lw=0.9, ls=(0, (2, 2)), label="reference")
        r1 = np.rad2deg(r[-1])
        b = np.rad2deg(band_rad) if np.ptp(r) > 0 else 0.0
        if b > 0:
            a.axhspan(r1 - b, r1 + b, color="0.85", zorder=0, label="settling band")
        ref_done = True
    cc = df.get(f"contact{j}")
    if cc is not None:
        hit = np.nonzero(np.diff(np.abs(cc.to_numpy())) > 0)[0]
        if hit.size:
            a.plot(t[hit + 1], np.sign(cc.to_numpy()[hit + 1]) * np.rad2deg(limit_rad),
                   "|", color=st["color"], ms=9, mew=1.4)
    return ref_done


def _label_scenario(fig, ax, scenario: str, series: dict, j: int, n: int, joint: int,
                    limit_rad: float) -> None:
    """The scenario figure's stops, notes, title, legends, axis labels and layout."""
    note = f"thin: joints {', '.join(map(str, range(1, n)))}; " if joint <= 0 and n > 1 else ""
    if limit_rad:
        for s in (-1, 1):
            ax[0].axhline(s * np.rad2deg(limit_rad), color="0.35", lw=0.8, ls=":")
        note += f"stops ±{np.rad2deg(limit_rad):.3g}° dotted; | contact"
    if note:
        ax[0].text(0.005, 0.03, note, transform=ax[0].transAxes, fontsize=7, ha="left",
                   va="bottom", color="0.3")
    what = f"joint {j}" + (" bold (every joint has the same reference)" if joint <= 0 else "")
    fig.suptitle(f"{scenario}: {what}", y=0.995, va="top")
    ax[0].set_ylabel(f"θ{j} [deg]")
    ax[0].legend(ncol=4, loc="lower left", bbox_to_anchor=(0, 1.02, 1, 0), mode="expand",
                 borderaxespad=0, fontsize=7, handlelength=2.2)
    ax[1].set_ylabel("worst held\nθ − ref [deg]")
    if ax[1].lines:
        ax[1].legend(ncol=len(ax[1].lines), loc="lower right", bbox_to_anchor=(1, 1),
                     fontsize=7, handlelength=1.6, columnspacing=0.8, frameon=False,
                     borderaxespad=0.1, borderpad=0.1)
    ax[2].set_ylabel(f"i{j} left − right\n[A]")
    ax[3].set_ylabel(f"duty{j}\nleft − right")
    ax[4].set_ylabel("input\npower [W]")
    ax[4].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
    rows = -(-(len(series) + 2) // 4)
    fig.subplots_adjust(left=0.15, right=0.98, top=1 - (0.4 + 0.17 * rows) / 8.8,
                        bottom=0.055, hspace=0.25)


@_styled
def draw_tradeoff(group: str, pts: pd.DataFrame, sty: dict, xcol: str, ycol: str) -> Figure:
    """Rank metric against copper energy, one marker per controller and scenario.

    Marker shape and colour per controller, the scenario annotated; filled: the run
    qualifies, hollow: it does not (or is flagged); runs without a value (did not
    settle) as open triangles on a dotted line above the others. A log scale when
    the values are decades apart.

    Parameters
    ----------
    group : str
        The summary group (the title).
    pts : DataFrame
        One row per controller and scenario: ``controller``, ``tag``, ``xcol``,
        ``ycol`` and optionally ``qualifies`` (bool, true when absent), ``why_not``
        (str) and ``flagged`` (bool, false when absent).
    sty : dict
        Controller -> line style (:func:`styles`).
    xcol, ycol : str
        The columns on the axes (``ycol`` in its display unit).

    Returns
    -------
    Figure
    """
    fig = _figure(WIDTH_IN, 5.0)
    ax = fig.subplots()
    pts = pts[np.isfinite(pts[xcol].to_numpy(dtype=float))]
    ys = pts[ycol].to_numpy(dtype=float)
    fin = ys[np.isfinite(ys)]
    log = bool(fin.size >= 2 and fin.min() > 0 and fin.max() / fin.min() > 30)
    lo, hi = (fin.min(), fin.max()) if fin.size else (0.0, 1.0)
    missing = bool((~np.isfinite(ys)).any())
    if log:
        ax.set_yscale("log")  # before the limits: a linear margin would go below zero
    bottom, edge, top = _edge_limits(lo, hi, log)
    for c, g in pts.groupby("controller", sort=False):
        st = sty[c]
        x = g[xcol].to_numpy(dtype=float)
        y = g[ycol].to_numpy(dtype=float)
        good, has = _good(g), np.isfinite(y)
        ax.scatter([], [], color=st["color"], marker=st["marker"], s=36, label=c)  # legend
        for sel, kw in ((has & good, {"color": st["color"], "marker": st["marker"], "s": 36}),
                        (has & ~good, {"facecolors": "none", "edgecolors": st["color"],
                                       "marker": st["marker"], "s": 44}),
                        (~has, {"facecolors": "none", "edgecolors": st["color"],
                                "marker": "^", "s": 44})):
            if sel.any():
                ax.scatter(x[sel], np.where(has, y, edge)[sel], zorder=3, **kw)
        for xi, yi, tag in zip(x, np.where(has, y, edge), g["tag"], strict=True):
            ax.annotate(tag, (xi, yi), textcoords="offset points", xytext=(4, 3), fontsize=6.5,
                        color=st["color"])
    if missing:
        ax.axhline(edge, color="0.6", lw=0.6, ls=":")
    else:
        top = edge
    ax.set_ylim(bottom, top)
    ax.set_xlabel(label(xcol))
    ax.set_ylabel(label(ycol) + (" (log)" if log else ""))
    ax.set_title(f"{group}: {label(ycol)} vs {label(xcol)}")
    ax.grid(alpha=0.3, which="both" if log else "major")
    h, lab = ax.get_legend_handles_labels()
    ph, pl = _proxies(missing)
    fig.legend(h + ph, lab + pl, ncol=3, loc="lower center", bbox_to_anchor=(0.5, 0.005),
               handletextpad=0.4, columnspacing=1.2)
    rows = -(-(len(h) + len(ph)) // 3)
    fig.subplots_adjust(left=0.11, right=0.97, top=0.93, bottom=(0.55 + 0.19 * rows) / 5.0)
    return fig


def _sensitivity_axes(fig, nr: int, nc: int) -> list[list]:
    """Per perturbation, its column of panels (one per metric): the perturbations in
    blocks two abreast, so that the figure keeps its width."""
    bc = min(nc, 2)
    br = -(-nc // bc)
    ratios: list[float] = []
    for b in range(br):
        ratios += [1.0] * nr + ([0.62] if b < br - 1 else [])
    gs = fig.add_gridspec(len(ratios), bc, height_ratios=ratios, hspace=0.14, wspace=0.3)
    out = []
    for k in range(nc):
        r0, col = divmod(k, bc)
        axs: list = []
        for i in range(nr):
            a = fig.add_subplot(gs[r0 * (nr + 1) + i, col], sharex=axs[0] if axs else None)
            a.tick_params(labelbottom=i == nr - 1, labelsize=7.5)
            axs.append(a)
        out.append(axs)
    return out


def _sensitivity_panel(a, sub: pd.DataFrame, m: str, nominal: float, sty: dict) -> bool:
    """One metric against one perturbation; True when some run has no value (drawn at
    the top edge)."""
    edge, seen = [], False
    for c, g in sub.groupby("controller", sort=False):
        st = sty[c]
        x = np.where(g["perturbation"] == "nominal", nominal, g["pert_value"]).astype(float)
        order = np.argsort(x)
        y = np.array([display(m, v) for v in g[m]], dtype=float)
        a.plot(x[order], y[order], color=st["color"], ls=st["ls"], lw=1.1, label=c)
        good, has = _good(g), np.isfinite(y)
        a.scatter(x[good & has], y[good & has], color=st["color"], marker=st["marker"], s=14,
                  zorder=3)
        a.scatter(x[~good & has], y[~good & has], facecolors="none", edgecolors=st["color"],
                  s=28, marker=st["marker"], zorder=3)
        edge += [(xi, st["color"]) for xi in x[~has]]
        seen |= bool(has.any())
    a.axvline(nominal, color="0.6", lw=0.8, ls=":")
    _min_span(a)
    if edge:
        lo, hi = a.get_ylim() if seen else (0.0, 1.0)
        bottom, at, top = _edge_limits(lo, hi, False)
        a.axhline(at, color="0.6", lw=0.6, ls=":")
        x0, x1 = a.get_xlim()
        xs = np.array([e[0] for e in edge], dtype=float)
        for xv in np.unique(xs):  # runs at the same value side by side, inside the panel
            k = np.flatnonzero(xs == xv)
            d = xv + 0.025 * (x1 - x0) * (np.arange(k.size) - (k.size - 1) / 2)
            xlo, xhi = x0 + 0.02 * (x1 - x0), x1 - 0.02 * (x1 - x0)
            xs[k] = d + max(xlo - d.min(), 0.0) - max(d.max() - xhi, 0.0)
        a.scatter(xs, [at] * len(xs), marker="^", facecolors="none",
                  edgecolors=[e[1] for e in edge], s=30, zorder=3)
        a.set_xlim(x0, x1)
        a.set_ylim(bottom, top)
    return bool(edge)


@_styled
def draw_sensitivity(scenario: str, data: pd.DataFrame, metrics: list, perts: list,
                     sty: dict) -> Figure:
    """Metric against perturbation value (nominal included).

    One column of panels per perturbation (two abreast), one panel per metric, one
    line per controller; hollow markers: runs that do not qualify (or are flagged);
    a run that has no value (did not settle) is an open triangle on the dotted line
    at the top of its panel.

    Parameters
    ----------
    scenario : str
        Its name (the title).
    data : DataFrame
        The per-run values of the scenario's runs (nominal and perturbed):
        ``controller``, ``perturbation``, ``pert_value``, the metrics and optionally
        ``qualifies``, ``why_not`` and ``flags``.
    metrics : list of str
        The metrics (rows of panels).
    perts : list of tuple
        ``(name, nominal value, unit)`` per perturbation.
    sty : dict
        Controller -> line style (:func:`styles`).

    Returns
    -------
    Figure
    """
    nr, nc = len(metrics), len(perts)
    br = -(-nc // min(nc, 2))
    h = 1.15 * nr * br + 0.7 * (br - 1) + 2.0
    fig = _figure(WIDTH_IN, h)
    missing = False
    for k, ((pname, nominal, unit), axs) in enumerate(zip(perts, _sensitivity_axes(fig, nr, nc),
                                                          strict=True)):
        sub = data[(data["perturbation"] == pname) | (data["perturbation"] == "nominal")]
        for m, a in zip(metrics, axs, strict=True):
            missing |= _sensitivity_panel(a, sub, m, nominal, sty)
            a.grid(alpha=0.3)
            if k % 2 == 0:
                a.set_ylabel(label(m).replace(" [", "\n["), fontsize=7.5)
        axs[0].set_title(pname, fontsize=8.5)
        axs[-1].set_xlabel(unit, fontsize=7.5)
    ax0 = fig.axes[0]
    handles, labels = ax0.get_legend_handles_labels()
    ph, pl = _proxies(missing)
    fig.legend(handles + ph, labels + pl, ncol=3, loc="upper center",
               bbox_to_anchor=(0.5, 1 - 0.42 / h), fontsize=7, handlelength=2.2)
    fig.suptitle(f"parameter sensitivity: {scenario}\n(plant perturbed, controller designed on "
                 "the nominal parameters)", y=1 - 0.05 / h, va="top")
    rows = -(-(len(labels) + len(ph)) // 3)
    fig.subplots_adjust(left=0.12, right=0.98, top=1 - (0.85 + 0.2 * rows) / h,
                        bottom=0.45 / h)
    return fig


def _min_span(ax, rel: float = 0.05):
    """Keep a panel's y span at least ``rel`` of its level, so that differences of a
    fraction of a percent do not fill the whole panel."""
    lo, hi = ax.get_ylim()
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    want = 0.5 * rel * abs(mid)
    if half < want:
        ax.set_ylim(mid - want, mid + want)


#: Points of an ECDF drawn at most (quantiles; the extremes kept).
ECDF_POINTS = 1500


@_styled
def draw_solve_times(st: pd.DataFrame, budgets: dict, sty: dict) -> Figure:
    """Normalised ECDF (share of calls at most x) of the per-call time of each
    Python-side controller.

    Total (solid) and feedback phase (dashed, where reported), with each
    controller's sample period (its real-time budget) as a vertical line; at most
    :data:`ECDF_POINTS` quantiles per curve (the fastest and slowest call kept).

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
    Figure
    """
    fig = _figure(WIDTH_IN, 4.0)
    ax = fig.subplots()
    for c, g in st.groupby("controller", sort=False):
        s = sty[c]
        for col, ls, what in (("time_s", "-", "total"), ("feedback_time_s", "--", "feedback")):
            if col not in g:
                continue
            ms = np.sort(g[col].to_numpy(dtype=float) * 1e3)
            ms = ms[np.isfinite(ms) & (ms > 0)]
            if not ms.size:
                continue
            n = ms.size
            y = np.arange(1, n + 1) / n
            if n > ECDF_POINTS:
                k = np.unique(np.linspace(0, ms.size - 1, ECDF_POINTS).round().astype(int))
                ms, y = ms[k], y[k]
            ax.step(ms, y, where="post", color=s["color"], ls=ls, lw=1.2,
                    label=f"{c} {what} ({n} calls)")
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
    fig.subplots_adjust(left=0.1, right=0.98, top=0.97, bottom=0.13)
    return fig


@_styled
def draw_power(tab: pd.DataFrame, measured, sty: dict) -> Figure:
    """Table III: steady input power against angle per controller.

    With the paper's measured increments over 0 deg (its 3.9 W baseline at 0 deg is
    electronics and imbalance). A controller without a steady value at an angle
    (did not settle) has a gap there.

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
    Figure
    """
    fig = _figure(WIDTH_IN, 3.9)
    ax = fig.subplots(1, 2)
    ang = np.asarray(tab.columns, dtype=float)
    for c, row in tab.iterrows():
        st = sty.get(c, {"color": None, "ls": "-", "marker": "o"})
        kw = {"color": st["color"], "ls": st["ls"], "marker": st["marker"], "ms": 5}
        v = row.to_numpy(dtype=float)
        ax[0].plot(ang, v, label=c, **kw)
        ax[1].plot(ang, v - v[0], **kw)
    if measured is not None and len(measured) == len(ang):
        m = np.asarray(measured, dtype=float)
        ax[0].plot(ang, m, "ks--", ms=4, label="paper (measured)")
        ax[1].plot(ang, m - m[0], "ks--", ms=4)
    ax[0].set_ylabel("steady input power [W]")
    ax[1].set_ylabel("increment over 0° [W]")
    for a in ax:
        a.set_xlabel("joint angles [deg]")
        a.grid(alpha=0.3)
    h, lab = ax[0].get_legend_handles_labels()
    fig.legend(h, lab, ncol=3, loc="lower center", bbox_to_anchor=(0.5, 0.005), fontsize=7)
    rows = -(-len(h) // 3)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.97, bottom=(0.5 + 0.17 * rows) / 3.9,
                        wspace=0.32)
    return fig


#: Figure functions by name (the figure jobs name them: picklable).
DRAW = {"plot_scenario": draw_scenario, "plot_tradeoff": draw_tradeoff,
        "plot_sensitivity": draw_sensitivity, "plot_solve_times": draw_solve_times,
        "plot_power": draw_power}


def _bytes_of(name: str):
    def plot(*args, fmt: str = "png") -> bytes:
        return save(DRAW[name](*args), fmt)
    plot.__name__ = plot.__qualname__ = name
    plot.__doc__ = (f"PNG or SVG bytes (``fmt``) of :func:`{DRAW[name].__name__}` (same "
                    "arguments).")
    return plot


plot_scenario, plot_tradeoff, plot_sensitivity, plot_solve_times, plot_power = (
    _bytes_of(k) for k in DRAW)
#: The ``plot_*`` functions by name.
PLOTS = {k: globals()[k] for k in DRAW}


def render_figure(job) -> bytes:
    """Draw one queued figure (picklable, for worker processes).

    Parameters
    ----------
    job : tuple
        ``(plot function name, args)`` or ``(name, args, format)`` (PNG when absent).

    Returns
    -------
    bytes
        The PNG or SVG.
    """
    fn, args, *fmt = job
    return save(DRAW[fn](*args), *fmt)
