"""The comparison report of a sweep: one self-contained HTML page and its data.

:func:`write` turns a :class:`spinectl.sweep.SweepResult` into a folder::

    index.html        one page, no external assets (plots embedded as PNG data URIs)
    metrics.csv       one row per run and joint: every metric of spinectl.metrics
    runs.csv          one row per run: controller, scenario, perturbation, seed, status
    summary.csv       the summary table (rank metric per controller x scenario, best marked)
    table3_power.csv  Table III-style steady input power per controller and angle
    solve_times.csv   per-call solve times of the Python-side (NMPC) controllers
    timeseries/*.csv  every run's time series, decimated (sweep.max_points rows at most)
    png/*.png         the plots of the page
    spec.toml         the sweep spec as run

The page is rendered from the Jinja2 template ``spinectl/templates/report.html.j2``.
The numbers on the page are the ones in ``metrics.csv`` (the same per-run dicts).

Ranking: in every scenario column the best controller is the one with the lowest
rank metric (the entry's ``rank_by``, default :data:`DEFAULT_RANK`; lower is
better) among the runs that completed, without the chattering/limit-cycle flag and
on target (steady-state error within ``[report] tolerance_deg``, default
:data:`TOLERANCE_DEG`); controllers that tie are all marked. With several seeds the
metric is averaged and a flag of any seed counts.
"""

from __future__ import annotations

import base64
import io as _io
import math
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import io as sio

#: Rank metric of a scenario entry without ``rank_by`` (lower is better), by kind:
#: the steady input power for the Table III holds, the settling time otherwise.
DEFAULT_RANK = {"table3": "run_steady_power_W", "": "settling_time_s"}
#: A run whose steady-state error exceeds this [deg] (on the shown joint, or on any
#: joint for all-joint scenarios) is "off target" and cannot be the best.
TOLERANCE_DEG = 0.1
#: Metrics of the sensitivity plots when the spec names none (those present are used).
DEFAULT_SENSITIVITY = ("settling_time_s", "steady_state_error_rad", "overshoot_pct",
                       "steady_power_W")
#: Columns of the per-scenario detail tables (those present, in this order).
DETAIL = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_rad",
          "peak_current_A", "rms_current_A", "copper_energy_J", "steady_power_W",
          "duty_saturation_frac", "stop_contacts", "chattering")
#: Run-level columns of metrics.csv (everything else is a metric).
RUN_COLS = ("run_id", "controller", "scenario", "group", "kind", "perturbation", "pert_kind",
            "pert_value", "seed", "joint", "active_joint", "sensitivity")
#: Sourced: Table III measured steady input power at 0, 1, 2, 3, 4 deg [W].
PAPER_TABLE3_W = (3.905, 5.278, 6.400, 5.637, 4.189)


# ================================================================ formatting

def _unit(name: str) -> tuple[str, float, str]:
    """(display label, scale, unit) for a metric named with its SI unit suffix."""
    table = [("_rad_s", 180 / math.pi, "deg s"), ("_radps", 180 / math.pi, "deg/s"),
             ("_rad", 180 / math.pi, "deg"), ("_pct", 1.0, "%"), ("_s", 1.0, "s"),
             ("_A", 1.0, "A"), ("_W", 1.0, "W"), ("_J", 1.0, "J"), ("_Nm", 1.0, "N m"),
             ("_frac", 100.0, "%")]
    for suf, sc, u in table:
        if name.endswith(suf):
            return name[: -len(suf)].replace("_", " "), sc, u
    return name.replace("_", " "), 1.0, ""


def label(name: str) -> str:
    """Column heading with its display unit (radians shown in degrees)."""
    lab, _, u = _unit(name)
    return f"{lab} [{u}]" if u else lab


def display(name: str, v) -> float | None:
    """A metric value in its display unit (degrees for radians)."""
    if v is None or isinstance(v, bool | np.bool_):
        return v
    try:
        x = float(v)
    except (TypeError, ValueError):
        return v
    return x * _unit(name)[1]


def fmt(v, digits: int = 4) -> str:
    """Compact number formatting for the page."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        if v == 0:
            return "0"
        return f"{v:.{digits}g}"
    return str(v)


# ================================================================ tables

def _chatter_col(cols) -> str | None:
    for c in cols:
        if "chatter" in c or "limit_cycle" in c:
            return c
    return None


def frames(res) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(runs, metrics) DataFrames of a sweep: one row per run, one row per run and joint."""
    runs, rows = [], []
    cached = set(res.cached)
    for t in res.plan.tasks:
        r = res.results.get(t.key)
        if r is None:
            continue
        joint = int(t.scenario.meta.get("joint", 0) or 0)
        base = {"run_id": t.run_id, "controller": t.controller.name, "scenario": t.scenario.name,
                "group": t.labels.get("group", ""), "kind": t.labels.get("kind", ""),
                "perturbation": t.perturbation, "pert_kind": t.pert_kind,
                "pert_value": np.nan if t.pert_value is None else t.pert_value,
                "seed": t.seed, "active_joint": joint,
                "sensitivity": bool(t.labels.get("sensitivity", False))}
        runs.append({**base, "key": t.key, "status": "failed" if r.error else "ok",
                     "error": r.error or "", "error_kind": r.error_kind,
                     "source": "cache" if t.key in cached else "computed",
                     "wall_s": r.wall_s, "sim_wall_s": r.sim_wall_s, "samples": r.samples,
                     "dt_s": r.dt_s, "load_kg": t.scenario.load_kg,
                     "duration_s": t.scenario.duration_s, "rank_by": _rank_metric(t),
                     "angle_deg": t.scenario.meta.get("amplitude_deg", np.nan),
                     "timeseries": f"timeseries/{t.run_id}.csv" if r.timeseries is not None
                     else "", "worker": r.worker})
        for m in r.metrics:
            rows.append({**m, **base})
    runs_df = pd.DataFrame(runs)
    met = pd.DataFrame(rows)
    if len(met):
        if "joint" not in met.columns:
            met["joint"] = met.groupby("run_id").cumcount() + 1
        lead = [c for c in RUN_COLS if c in met.columns]
        met = met[lead + [c for c in met.columns if c not in lead]]
    return runs_df, met


def _rank_metric(task) -> str:
    return task.labels.get("rank_by") or DEFAULT_RANK.get(task.labels.get("kind", ""),
                                                           DEFAULT_RANK[""])


def _aggregate(name: str, s: pd.Series):
    """Joint-aggregate of one metric over the joints of a run (all-joint scenarios):
    any for flags, the sum for per-joint energies, powers and counts, the run-level
    values as they are, the largest magnitude for errors, the worst joint otherwise."""
    if s.dtype == bool or name == _chatter_col([name]):
        return bool(s.astype(bool).any())
    if name.startswith("run_") or name.startswith("step"):
        return s.iloc[0]
    if any(k in name for k in ("power", "energy", "contacts")):
        return float(s.sum())
    if "error" in name:
        v = s.to_numpy(dtype=float)
        return float(v[np.nanargmax(np.abs(v))]) if np.isfinite(v).any() else np.nan
    return float(s.max()) if len(s) else np.nan


def run_values(met: pd.DataFrame) -> pd.DataFrame:
    """One row per run: the active joint's metrics, or their joint-aggregate
    (:func:`_aggregate`) when the scenario moves every joint (active joint 0)."""
    if not len(met):
        return met
    metric_cols = [c for c in met.columns if c not in RUN_COLS]
    out = []
    for _rid, g in met.groupby("run_id", sort=False):
        aj = int(g["active_joint"].iloc[0])
        row = {c: g[c].iloc[0] for c in RUN_COLS if c in g.columns and c != "joint"}
        if aj > 0 and (g["joint"] == aj).any():
            sel = g[g["joint"] == aj].iloc[0]
            row.update({c: sel[c] for c in metric_cols})
            row["shown_joint"] = str(aj)
        else:
            for c in metric_cols:
                num = pd.api.types.is_numeric_dtype(g[c]) or g[c].dtype == bool
                row[c] = _aggregate(c, g[c]) if num else g[c].iloc[0]
            row["shown_joint"] = "all"
        out.append(row)
    return pd.DataFrame(out)


@dataclass
class Summary:
    """The summary table: rank metric per controller (rows) and scenario (columns)."""

    controllers: list
    scenarios: list  # (scenario name, rank metric, group)
    values: dict  # (controller, scenario) -> value of the rank metric (mean over seeds)
    flags: dict  # (controller, scenario) -> "chattering" | "failed" | ""
    best: dict  # scenario -> list of the best controllers (empty: none qualifies)
    frame: pd.DataFrame = field(default=None, repr=False)


def best_of(values: dict, flags: dict, controllers, scenario, rtol: float = 1e-9) -> list:
    """The best controllers of one scenario: the lowest finite value among the runs not
    flagged (failed, chattering, off target); several when they tie (within ``rtol``)."""
    ok = [(c, values.get((c, scenario))) for c in controllers
          if not flags.get((c, scenario)) and values.get((c, scenario)) is not None
          and np.isfinite(values[(c, scenario)])]
    if not ok:
        return []
    low = min(v for _, v in ok)
    return [c for c, v in ok if v <= low + rtol * max(abs(low), 1e-300)]


def summary(runs: pd.DataFrame, per_run: pd.DataFrame,
            tolerance_deg: float = TOLERANCE_DEG) -> Summary:
    """Build the summary of the nominal runs (mean over seeds); flags: failed,
    chattering, off-target (steady-state error above ``tolerance_deg``)."""
    nom = runs[runs["perturbation"] == "nominal"]
    controllers = list(dict.fromkeys(nom["controller"]))
    scen = list(dict.fromkeys(zip(nom["scenario"], nom["rank_by"], nom["group"], strict=True)))
    values, flags, rows = {}, {}, []
    pr = per_run.set_index("run_id") if len(per_run) else None
    ch = _chatter_col(per_run.columns) if len(per_run) else None
    for (c, s), g in nom.groupby(["controller", "scenario"], sort=False):
        rank = g["rank_by"].iloc[0]
        if (g["status"] != "ok").any() or pr is None:
            flags[(c, s)] = "failed"
            values[(c, s)] = np.nan
            continue
        sel = pr.loc[g["run_id"]]
        v = float(pd.to_numeric(sel[rank], errors="coerce").mean()) if rank in sel else np.nan
        values[(c, s)] = v
        err = (np.abs(pd.to_numeric(sel["steady_state_error_rad"], errors="coerce")).max()
               if "steady_state_error_rad" in sel else 0.0)
        if ch and sel[ch].astype(bool).any():
            flags[(c, s)] = "chattering"
        elif err > np.deg2rad(tolerance_deg):
            flags[(c, s)] = "off-target"
        else:
            flags[(c, s)] = ""
    best = {s: best_of(values, flags, controllers, s) for s, _, _ in scen}
    for c in controllers:
        for s, rank, grp in scen:
            if (c, s) in values:
                rows.append({"controller": c, "scenario": s, "group": grp, "rank_by": rank,
                             "value": values[(c, s)], "flag": flags[(c, s)],
                             "best": c in best[s]})
    return Summary(controllers, scen, values, flags, best, pd.DataFrame(rows))


def table3(runs: pd.DataFrame, per_run: pd.DataFrame, measured=PAPER_TABLE3_W):
    """Table III-style steady input power [W] per controller (rows) and angle (columns)
    of the nominal ``table3`` runs, or None when the sweep has none."""
    nom = runs[(runs["perturbation"] == "nominal") & (runs["kind"] == "table3")
               & (runs["status"] == "ok")]
    if not len(nom) or not len(per_run):
        return None
    col = _power_col(per_run.columns)
    if col is None:
        return None
    pr = per_run.set_index("run_id")
    df = nom.assign(angle_deg=nom["angle_deg"],
                    power_W=[float(pr.loc[r, col]) for r in nom["run_id"]])
    tab = df.pivot_table(index="controller", columns="angle_deg", values="power_W",
                         aggfunc="mean", sort=False)
    tab = tab.reindex(columns=sorted(tab.columns))
    return tab, col


def _power_col(cols) -> str | None:
    for c in ("run_steady_power_W", "steady_power_W", "steady_input_power_W", "power_W"):
        if c in cols:
            return c
    cands = [c for c in cols if "power" in c and c.endswith("_W")]
    return cands[0] if cands else None


# ================================================================ plots

def _plt():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _png(fig) -> bytes:
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=96)
    _plt().close(fig)
    return buf.getvalue()


def _colors(controllers):
    plt = _plt()
    cyc = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return {c: cyc[i % len(cyc)] for i, c in enumerate(controllers)}


def plot_scenario(scenario: str, series: dict, joint: int, n: int, colors: dict) -> bytes:
    """Fig 16-style plot of one scenario: the shown joint's angle and reference, its
    coil currents and current references, and the DC-bus input power, one colour per
    controller. ``series``: controller -> decimated time series."""
    plt = _plt()
    j = joint if joint > 0 else n
    fig, ax = plt.subplots(3, 1, figsize=(8.5, 7.2), sharex=True,
                           gridspec_kw={"height_ratios": [1.3, 1.0, 0.8]})
    ref_done = False
    for c, df in series.items():
        t = df["t_s"].to_numpy()
        col = colors[c]
        ax[0].plot(t, np.rad2deg(df[f"theta{j}_rad"]), color=col, lw=1.4, label=c)
        if not ref_done and f"ref{j}_rad" in df:
            ax[0].plot(t, np.rad2deg(df[f"ref{j}_rad"]), color="k", ls="--", lw=1.0,
                       label="reference")
            ref_done = True
        ax[1].plot(t, df[f"i_left{j}_A"], color=col, lw=1.2)
        ax[1].plot(t, df[f"i_right{j}_A"], color=col, lw=1.0, ls="--")
        for side, ls in (("left", ":"), ("right", (0, (1, 3)))):
            rc = f"i_ref_{side}{j}_A"
            if rc in df:
                ax[1].plot(t, df[rc], color=col, lw=0.8, ls=ls, alpha=0.8)
        if "power_W" in df:
            ax[2].plot(t, df["power_W"], color=col, lw=1.0)
    what = f"joint {j}" + (" (every joint has the same reference)" if joint <= 0 else "")
    ax[0].set_ylabel(f"θ{j} [deg]")
    ax[0].set_title(f"{scenario}: {what}", fontsize=10)
    ax[0].legend(fontsize=8, ncol=3, loc="best")
    ax[1].set_ylabel(f"coil current {j} [A]")
    ax[1].text(0.01, 0.97, "solid: left coil (coil 1), dashed: right coil; dotted: reference",
               transform=ax[1].transAxes, fontsize=7, va="top", color="0.3")
    ax[2].set_ylabel("input power [W]")
    ax[2].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
    fig.subplots_adjust(left=0.09, right=0.98, top=0.95, bottom=0.07, hspace=0.08)
    return _png(fig)


def plot_sensitivity(scenario: str, data: pd.DataFrame, metrics: list, perts: list,
                     colors: dict) -> bytes:
    """Metric vs perturbation value (nominal included), one panel per metric and
    perturbation, one line per controller; hollow markers: chattering runs."""
    plt = _plt()
    nr, nc = len(metrics), len(perts)
    fig, ax = plt.subplots(nr, nc, figsize=(2.9 * nc + 0.8, 2.2 * nr + 0.9), squeeze=False,
                           sharex="col")
    ch = _chatter_col(data.columns)
    for jc, (pname, nominal, unit) in enumerate(perts):
        sub = data[(data["perturbation"] == pname) | (data["perturbation"] == "nominal")]
        for ir, m in enumerate(metrics):
            a = ax[ir, jc]
            for c, g in sub.groupby("controller", sort=False):
                x = np.where(g["perturbation"] == "nominal", nominal, g["pert_value"])
                order = np.argsort(x)
                y = np.array([display(m, v) for v in g[m]], dtype=float)
                a.plot(x[order], y[order], "-", color=colors[c], lw=1.2, label=c)
                flag = g[ch].astype(bool).to_numpy() if ch else np.zeros(len(g), bool)
                a.scatter(x[~flag], y[~flag], color=colors[c], s=14, zorder=3)
                a.scatter(x[flag], y[flag], facecolors="none", edgecolors=colors[c], s=30,
                          zorder=3)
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
    ax[0, 0].legend(fontsize=7)
    h = fig.get_figheight()
    fig.suptitle(f"parameter sensitivity: {scenario} (plant perturbed, controller designed on "
                 "the nominal parameters)", fontsize=10, y=1 - 0.12 / h, va="top")
    fig.subplots_adjust(left=0.07, right=0.99, top=1 - 0.7 / h,
                        bottom=0.5 / h, wspace=0.28, hspace=0.12)
    return _png(fig)


def _min_span(ax, rel: float = 0.05):
    """Keep a panel's y span at least ``rel`` of its level, so that differences of a
    fraction of a percent do not fill the whole panel."""
    lo, hi = ax.get_ylim()
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    want = 0.5 * rel * abs(mid)
    if half < want:
        ax.set_ylim(mid - want, mid + want)


def plot_solve_times(st: pd.DataFrame, colors: dict) -> bytes:
    """Distribution of the per-call solve time of the Python-side controllers."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 3.2))
    ms = st["time_s"].to_numpy() * 1e3
    lo, hi = max(ms[ms > 0].min() if (ms > 0).any() else 1e-3, 1e-3), max(ms.max(), 1e-2)
    bins = np.geomspace(lo, hi * 1.01, 60)
    for c, g in st.groupby("controller", sort=False):
        ax.hist(g["time_s"] * 1e3, bins=bins, histtype="step", lw=1.4, color=colors[c],
                label=f"{c} (median {np.median(g['time_s']) * 1e3:.3g} ms)")
    ax.set_xscale("log")
    ax.set_xlabel("solve time per controller call [ms]")
    ax.set_ylabel("calls")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.09, right=0.98, top=0.96, bottom=0.16)
    return _png(fig)


def plot_power(tab: pd.DataFrame, measured, colors: dict) -> bytes:
    """Table III: steady input power vs angle per controller, with the paper's measured
    increments over 0 deg (its 3.9 W baseline at 0 deg is electronics and imbalance)."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.3))
    ang = np.asarray(tab.columns, dtype=float)
    for c, row in tab.iterrows():
        ax[0].plot(ang, row.to_numpy(), "o-", color=colors.get(c), label=c)
        ax[1].plot(ang, row.to_numpy() - row.to_numpy()[0], "o-", color=colors.get(c))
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
    fig.subplots_adjust(left=0.08, right=0.98, top=0.95, bottom=0.16, wspace=0.25)
    return _png(fig)


# ================================================================ environment

def _own_version() -> str:
    try:
        from . import __version__
        return __version__
    except ImportError:  # the package imported as a namespace (some editable installs)
        from importlib.metadata import PackageNotFoundError, version
        try:
            return version("spinectl")
        except PackageNotFoundError:
            return "unknown"


def versions() -> dict:
    """Versions of Python, spinectl and the numerical libraries (and the C compiler)."""
    from . import codegen
    out = {"python": sys.version.split()[0], "platform": platform.platform(),
           "spinectl": _own_version()}
    from importlib.metadata import PackageNotFoundError, version
    for dist in ("casadi", "numpy", "scipy", "pandas", "matplotlib", "control", "jinja2",
                 "tqdm", "distributed"):
        try:
            out[dist] = version(dist)  # the installed distribution, without importing it
        except PackageNotFoundError:
            out[dist] = "not installed"
    out["C compiler"] = codegen.compiler() or "none (CasADi VM)"
    out["native code"] = "on" if codegen.compile_enabled() else "off (CasADi VM)"
    return out


# ================================================================ report


@dataclass
class Report:
    """A written report folder."""

    path: Path
    runs: int
    failed: int
    figures: int
    wall_s: float

    def __repr__(self):
        return (f"Report({self.path}: {self.runs} runs, {self.failed} failed, {self.figures} "
                f"figures, written in {self.wall_s:.1f} s)")


def _uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode()


def write(res, out: str | Path, force: bool = False, executor=None) -> Report:
    """Write the report folder of a sweep (atomically; refuses to overwrite ``out``
    without ``force``). ``executor``: a local :mod:`spinectl.sweep` executor whose
    workers render the figures in parallel (default: in this process)."""
    t0 = time.perf_counter()
    out = Path(out)
    sio.check_writable(out, force)
    runs, met = frames(res)
    spec = res.spec
    tasks = {t.run_id: t for t in res.plan.tasks if t.key in res.results}
    per_run = run_values(met)
    tol = float(spec.report.get("tolerance_deg", TOLERANCE_DEG))
    summ = summary(runs, per_run, tol) if len(runs) else None
    ctrl_names = list(dict.fromkeys(runs["controller"])) if len(runs) else []
    colors = _colors(ctrl_names)
    figures = _Figures()
    ctx: dict = {"title": spec.report.get("title", f"Controller comparison: {spec.name}"),
                 "spec": spec, "res": res, "fmt": fmt, "label": label,
                 "tolerance": float(spec.report.get("tolerance_deg", TOLERANCE_DEG))}

    with sio.output_dir(out, force=True) as tmp:
        (tmp / "timeseries").mkdir()
        (tmp / "png").mkdir()
        # ---- data files
        for rid, t in tasks.items():
            r = res.results[t.key]
            if r.timeseries is not None:
                (tmp / "timeseries" / f"{rid}.csv").write_bytes(r.timeseries_csv
                                                                or _csv_bytes(r.timeseries))
        runs.to_csv(tmp / "runs.csv", index=False)
        met.to_csv(tmp / "metrics.csv", index=False)
        if summ is not None:
            summ.frame.to_csv(tmp / "summary.csv", index=False)
        (tmp / "spec.toml").write_text(spec.text or "")

        # ---- summary
        ctx["summary"] = summ
        ctx["summary_rows"] = _summary_rows(summ) if summ is not None else []
        # ---- per-scenario detail tables and Fig 16-style plots
        ctx["scenarios"] = _scenario_sections(res, runs, per_run, tasks, colors, figures)
        # ---- Table III
        ctx["table3"] = None
        t3 = table3(runs, per_run) if len(runs) else None
        measured = spec.report.get("table3_measured_W", PAPER_TABLE3_W)
        if t3 is not None:
            tab, col = t3
            img = figures.add("table3_power.png", "plot_power", tab, measured, colors)
            tab.to_csv(tmp / "table3_power.csv", float_format="%.6g")
            ctx["table3"] = {"tab": tab, "metric": col, "img": img,
                             "measured": list(measured) if len(measured) == tab.shape[1]
                             else None,
                             "source": spec.report.get("table3_measured_source",
                                                       "paper Table III (measured, 0.458 kg "
                                                       "load)")}
        # ---- solve times
        st = _solve_times(res, tasks)
        ctx["solve"] = None
        if st is not None:
            st.to_csv(tmp / "solve_times.csv", index=False, float_format="%.6g")
            img = figures.add("solve_times.png", "plot_solve_times", st, colors)
            ctx["solve"] = {"rows": _solve_rows(st, res, tasks), "img": img}
        # ---- sensitivity
        ctx["sensitivity"] = _sensitivity(res, runs, per_run, colors, figures)
        # ---- notes, failures, config
        ctx["controllers"] = _controller_rows(res, runs)
        ctx["failures"] = (runs[runs["status"] != "ok"][["run_id", "controller", "scenario",
                                                         "perturbation", "error"]]
                           .to_dict("records") if len(runs) else [])
        ctx["notes"] = list(res.plan.notes)
        ctx["warnings"] = _warnings(res, tasks)
        ctx["versions"] = versions()
        ctx["params"] = res.plan.params
        ctx["params_text"] = _params_text(res.plan.params)
        ctx["seeds"] = list(spec.seeds)
        ctx["sensors"] = res.plan.tasks[0].sensors if res.plan.tasks else (0.0, 0.0)
        ctx["n_runs"], ctx["n_failed"] = len(runs), int((runs["status"] != "ok").sum()
                                                        if len(runs) else 0)
        ctx["perturbations"] = spec.perturbations
        ctx["generated"] = time.strftime("%Y-%m-%d %H:%M:%S %Z")
        ctx["figures"] = list(figures.jobs)
        html = _render(ctx)
        pngs = figures.render(executor)
        for f, png in pngs.items():
            (tmp / "png" / f).write_bytes(png)
            html = html.replace(_Figures.token(f), _uri(png))
        (tmp / "index.html").write_text(html, encoding="utf-8")
    return Report(out, len(runs), ctx["n_failed"], len(figures), time.perf_counter() - t0)


def _csv_bytes(df) -> bytes:
    from .sweep import csv_bytes
    return csv_bytes(df)


class _Figures:
    """Figures of the page: collected first (a placeholder goes into the page), then
    rendered, in parallel when an executor is given, and put in as data URIs."""

    def __init__(self):
        self.jobs: dict[str, tuple] = {}

    @staticmethod
    def token(fname: str) -> str:
        return f"@@figure:{fname}@@"

    def add(self, fname: str, fn: str, *args) -> str:
        self.jobs[fname] = (fn, args)
        return self.token(fname)

    def render(self, executor=None) -> dict[str, bytes]:
        items = list(self.jobs.items())
        if executor is None or getattr(executor, "workers", 1) < 2 or len(items) < 2:
            return {f: render_figure(job) for f, job in items}
        out = {}
        for (f, job), png, exc in executor.map(_render_item, items):
            out[f] = png if exc is None else render_figure(job)
        return out

    def __len__(self):
        return len(self.jobs)


def render_figure(job) -> bytes:
    """``job = (plot function name, args)`` -> PNG bytes (picklable, for worker processes)."""
    fn, args = job
    return globals()[fn](*args)


def _render_item(item) -> bytes:
    return render_figure(item[1])


def _render(ctx: dict) -> str:
    import jinja2
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(Path(__file__).parent / "templates")),
        autoescape=jinja2.select_autoescape(["html", "j2"]), undefined=jinja2.StrictUndefined,
        trim_blocks=True, lstrip_blocks=True)
    return env.get_template("report.html.j2").render(**ctx)


def _summary_rows(s: Summary) -> list[dict]:
    rows = []
    for c in s.controllers:
        cells = []
        for sc, rank, _ in s.scenarios:
            v = s.values.get((c, sc))
            cells.append({"scenario": sc, "present": (c, sc) in s.values,
                          "text": fmt(display(rank, v)) if v is not None else "–",
                          "flag": s.flags.get((c, sc), ""), "best": c in s.best.get(sc, []),
                          "raw": "" if v is None or not np.isfinite(v) else repr(float(v))})
        rows.append({"controller": c, "cells": cells})
    return rows


def _scenario_sections(res, runs, per_run, tasks, colors, figures) -> list[dict]:
    out = []
    if not len(runs):
        return out
    nom = runs[(runs["perturbation"] == "nominal")]
    seed0 = res.spec.seeds[0]
    pr = per_run.set_index("run_id") if len(per_run) else None
    n = res.plan.params.n
    for k, (sc, g) in enumerate(nom.groupby("scenario", sort=False)):
        series = {}
        rows = []
        cols = [c for c in DETAIL if pr is not None and c in pr.columns]
        for _, r in g.iterrows():
            t = tasks[r["run_id"]]
            tr = res.results[t.key]
            if r["seed"] == seed0 and tr.timeseries is not None:
                series[r["controller"]] = tr.timeseries
            vals = pr.loc[r["run_id"]] if pr is not None and r["run_id"] in pr.index else None
            rows.append({"controller": r["controller"], "seed": r["seed"],
                         "status": r["status"], "error": r["error"],
                         "joint": vals["shown_joint"] if vals is not None else "",
                         "cells": [fmt(display(c, vals[c])) if vals is not None else "–"
                                   for c in cols],
                         "csv": r["timeseries"], "wall": fmt(r["wall_s"], 3)})
        t0 = tasks[g["run_id"].iloc[0]]
        img = None
        if series:
            img = figures.add(f"scenario_{k:02d}_{_slug(sc)}.png", "plot_scenario", sc, series,
                              int(g["active_joint"].iloc[0]), n, colors)
        out.append({"name": sc, "anchor": f"sc{k}", "description": t0.scenario.description,
                    "group": g["group"].iloc[0], "load": t0.scenario.load_kg,
                    "duration": t0.scenario.duration_s, "cols": [label(c) for c in cols],
                    "rows": rows, "img": img, "rank_by": label(g["rank_by"].iloc[0])})
    return out


def _slug(s: str) -> str:
    import re
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", s).strip("-")


def _solve_times(res, tasks) -> pd.DataFrame | None:
    """Per-call statistics of the nominal runs of Python-side controllers; ``time_s`` is
    the controller's own ``solve_time_s`` where it reports one, else the wall time of
    the call measured by the simulator."""
    parts = []
    for rid, t in tasks.items():
        r = res.results[t.key]
        if r.stats is not None and "wall_s" in r.stats and t.perturbation == "nominal":
            st = r.stats.assign(controller=t.controller.name, scenario=t.scenario.name,
                                run_id=rid)
            st["time_s"] = st["solve_time_s"] if "solve_time_s" in st else st["wall_s"]
            parts.append(st)
    return pd.concat(parts, ignore_index=True) if parts else None


def _solve_rows(st: pd.DataFrame, res, tasks) -> list[dict]:
    rows = []
    it_col = next((c for c in ("iterations", "iter", "iters", "sqp_iter") if c in st), None)
    ok_col = next((c for c in ("success", "ok", "converged") if c in st), None)
    ev = {}
    for t in tasks.values():
        r = res.results[t.key]
        if t.perturbation == "nominal":
            ev[t.controller.name] = ev.get(t.controller.name, 0) + len(r.events)
    for c, g in st.groupby("controller", sort=False):
        ms = g["time_s"].to_numpy() * 1e3
        rows.append({"controller": c, "runs": g["run_id"].nunique(), "calls": len(g),
                     "median": fmt(np.median(ms), 3), "p95": fmt(np.percentile(ms, 95), 3),
                     "p99": fmt(np.percentile(ms, 99), 3), "max": fmt(ms.max(), 3),
                     "mean_iter": fmt(g[it_col].mean(), 3) if it_col else "–",
                     "fail": fmt(float((~g[ok_col].astype(bool)).mean() * 100), 3)
                     if ok_col else "–",
                     "fallbacks": int((g["fallback"] > 0).sum()) if "fallback" in g else "–",
                     "cpu_median": fmt(np.median(g["cpu_time_s"]) * 1e3, 3)
                     if "cpu_time_s" in g else "–",
                     "cpu_p95": fmt(np.percentile(g["cpu_time_s"], 95) * 1e3, 3)
                     if "cpu_time_s" in g else "–",
                     "events": ev.get(c, 0)})
    return rows


def _sensitivity(res, runs, per_run, colors, figures) -> list[dict]:
    spec = res.spec
    if not spec.perturbations or not len(per_run):
        return []
    sens = per_run[per_run["sensitivity"].astype(bool)]
    ok = set(runs[runs["status"] == "ok"]["run_id"])
    sens = sens[sens["run_id"].isin(ok)]
    if not len(sens):
        return []
    wanted = spec.report.get("sensitivity_metrics", DEFAULT_SENSITIVITY)
    metrics = [m for m in wanted if m in sens.columns][:5]
    perts = [(p.name, p.nominal, p.unit) for p in spec.perturbations]
    out = []
    for k, (sc, g) in enumerate(sens.groupby("scenario", sort=False)):
        g = g[g["seed"] == spec.seeds[0]]
        if not metrics or not len(g):
            continue
        img = figures.add(f"sensitivity_{k:02d}_{_slug(sc)}.png", "plot_sensitivity", sc, g,
                          metrics, perts, colors)
        rows = []
        for _, r in g.iterrows():
            rows.append({"controller": r["controller"], "perturbation": r["perturbation"],
                         "value": fmt(r["pert_value"]) if r["perturbation"] != "nominal"
                         else "nominal",
                         "cells": [fmt(display(m, r[m])) for m in metrics]})
        out.append({"name": sc, "img": img, "cols": [label(m) for m in metrics],
                    "rows": rows})
    return out


def _warnings(res, tasks) -> list[dict]:
    """Distinct warnings raised while building controllers and running, with counts."""
    seen: dict = {}
    for name, info in res.controllers.items():
        for w in getattr(info, "warnings", []):
            seen.setdefault(w, {"message": w, "runs": 0, "where": set()})["where"].add(name)
    for t in tasks.values():
        for w in getattr(res.results[t.key], "warnings", []):
            d = seen.setdefault(w, {"message": w, "runs": 0, "where": set()})
            d["runs"] += 1
            d["where"].add(t.controller.name)
    return [{**d, "where": ", ".join(sorted(d["where"]))} for d in seen.values()]


def _controller_rows(res, runs) -> list[dict]:
    rows = []
    for name, info in res.controllers.items():
        n = int((runs["controller"] == name).sum()) if len(runs) else 0
        rows.append({"name": name, "kind": info.kind, "cls": info.cls,
                     "description": info.description, "error": info.error or "",
                     "runs": n, "build": fmt(info.wall_s, 3)})
    return rows


def _params_text(p) -> str:
    try:
        return Path(p.source).read_text()
    except (OSError, TypeError):
        return repr(p)
