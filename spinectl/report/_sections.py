"""The page's sections built from the tables: the summary groups, the per-scenario
tables, the sensitivity tables and the solve-time statistics (each a list of dicts for
the template, with the figures it queues)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from .. import metrics as mx
from ..io import file_stem
from . import _findings as fnd
from ._format import display, fmt, label
from ._qualify import steady_hidden

#: Columns of the per-scenario detail tables (those present, in this order).
DETAIL = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_rad",
          "held_error_max_rad", "peak_current_A", "rms_current_A", "copper_energy_J",
          "steady_power_W", "duty_saturation_frac", "stop_contacts")
#: Metrics of the sensitivity plots when the spec names none (those present are used).
DEFAULT_SENSITIVITY = ("settling_time_s", "steady_state_error_rad", "overshoot_pct",
                       "steady_power_W")
#: Columns of the per-run table that hold lists (not for CSV files nor figures).
LIST_COLS = ("reasons",)


def slug(s: str) -> str:
    """A file-name-safe form of ``s``, at most :data:`spinectl.io.STEM_MAX` characters
    (:func:`spinectl.io.file_stem`).

    Parameters
    ----------
    s : str

    Returns
    -------
    str
    """
    return file_stem(s)


def plain(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` without its list columns (:data:`LIST_COLS`).

    Parameters
    ----------
    df : DataFrame

    Returns
    -------
    DataFrame
    """
    return df.drop(columns=[c for c in LIST_COLS if c in df.columns])


def value_text(name: str, vals) -> str:
    """One metric of one run for a table: its number, or why it has none.

    "did not settle" for the settling time of a joint that did not settle, "not
    settled" for a steady quantity of a run that did not settle (held back),
    "undefined" for a value the run has not (e.g. no step).

    Parameters
    ----------
    name : str
        The metric.
    vals : Series or dict
        The run's values (:func:`spinectl.report.run_values`).

    Returns
    -------
    str
    """
    v = vals.get(name)
    if name == "settling_time_s" and bool(vals.get("did_not_settle", False)):
        return "did not settle"
    if steady_hidden(name, bool(vals.get("settled", True))):
        return "not settled"
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "undefined"
    return fmt(display(name, v))


def summary_cell(summ, c, s, rank) -> dict:
    """One cell of a summary table (the template's fields).

    Parameters
    ----------
    summ : Summary
    c, s : str
        Controller and scenario.
    rank : str
        The rank metric.

    Returns
    -------
    dict
    """
    key = (c, s)
    present = key in summ.values
    v = summ.values.get(key)
    flag = summ.flags.get(key, "")
    held = summ.held.get(key)
    hidden = key in summ.hidden
    if not present:
        text = "—"
    elif flag in ("not run", "failed"):
        text = flag
    elif hidden:
        text = "did not settle"
    elif v is None or not np.isfinite(v):
        text = "did not settle" if key in summ.unsettled else "undefined"
    else:
        text = fmt(display(rank, v))
    return {"scenario": s, "present": present, "text": text, "flag": flag,
            "note": summ.notes.get(key, ""), "best": c in summ.best.get(s, []),
            "limited": summ.limited.get(key, ""),
            "held": fmt(np.rad2deg(held), 2) if held is not None and np.isfinite(held) else "",
            "raw": "" if v is None or not np.isfinite(v) or hidden else repr(float(v))}


def _tradeoff_points(summ, nom: pd.DataFrame, pr: pd.DataFrame, rank: str) -> pd.DataFrame:
    """The group's figure points: one per controller and scenario, with ``qualifies`` and
    ``why_not`` (the summary's); a held-back steady value is NaN (did not settle)."""
    pts = []
    for (c, s), gg in nom.groupby(["controller", "scenario"], sort=False):
        sel = pr.loc[gg["run_id"]]
        key = (c, s)
        y = float(display(rank, pd.to_numeric(sel[rank], errors="coerce").mean()))
        pts.append({"controller": c, "tag": s.split("-")[1] if s.count("-") else s,
                    "copper_energy_J": float(pd.to_numeric(sel["copper_energy_J"]).mean()),
                    rank: np.nan if key in summ.hidden else y,
                    "qualifies": not summ.flags.get(key), "why_not": summ.notes.get(key, "")
                    if summ.flags.get(key) else "", "flagged": summ.flags.get(key) == "flagged"})
    return pd.DataFrame(pts)


def groups(summ, runs, per_run, scen_sections, sty, figures) -> list[dict]:
    """The summary's groups: their tables, figures and findings.

    Parameters
    ----------
    summ : Summary
    runs, per_run : DataFrame
        The runs and per-run values.
    scen_sections : list of dict
        :func:`scenario_sections` (their anchors are linked).
    sty : dict
        Controller styles.
    figures : Figures
        Where the figures are queued.

    Returns
    -------
    list of dict
    """
    anchors = {s["name"]: s["anchor"] for s in scen_sections}
    out = []
    pr = per_run.set_index("run_id") if len(per_run) else None
    for k, g in enumerate(summ.groups()):
        scen = summ.in_group(g)
        ctrls = [c for c in summ.controllers if any((c, s) in summ.values for s, _, _ in scen)]
        rows = [{"controller": c, "cells": [summary_cell(summ, c, s, r) for s, r, _ in scen]}
                for c in ctrls]
        img = None
        nom = runs[(runs["perturbation"] == "nominal") & (runs["group"] == g)
                   & (runs["status"] == "ok")]
        rank = scen[0][1]
        if pr is not None and len(nom) and "copper_energy_J" in pr and rank in pr:
            df = _tradeoff_points(summ, nom, pr, rank)
            if len(df) >= 2:
                img = figures.add(f"group_{k:02d}_{slug(g)}.png", "plot_tradeoff", g, df,
                                  sty, "copper_energy_J", rank)
        out.append({"name": g, "anchor": f"g{k}", "rank": label(rank),
                    "scenarios": [{"name": s, "anchor": anchors.get(s, "")} for s, _, _ in scen],
                    "rows": rows, "img": img,
                    "findings": fnd.group_findings(g, summ, per_run, runs)})
    return out


def wall_text(r) -> str:
    """A run's wall time [s], with the estimate made before it where there is one.

    Parameters
    ----------
    r : Series or dict
        Its row of the runs table (``wall_s``, optionally ``estimated_s``).

    Returns
    -------
    str
    """
    text = fmt(r.get("wall_s"), 3)
    est = r.get("estimated_s")
    if est is not None and isinstance(est, int | float) and np.isfinite(est):
        text += f" (est. {fmt(float(est), 2)})"
    return text


def _detail_row(r, vals, cols) -> dict:
    """One row of a scenario table."""
    ok = vals is not None
    return {"controller": r["controller"], "seed": r["seed"], "status": r["status"],
            "error": r["error"], "joint": vals["shown_joint"] if ok else "",
            "why": (vals.get("why_not", "") or "") if ok else "",
            "qualifies": bool(vals.get("qualifies", True)) if ok else False,
            "limited": _limited_of(vals),
            "cells": [value_text(c, vals) for c in cols] if ok else [],
            "csv": r["timeseries"], "wall": wall_text(r)}


def scenario_sections(res, runs, per_run, results, scen_df, sty, figures) -> list[dict]:
    """One section per scenario: its figure and the table of its nominal runs.

    Parameters
    ----------
    res : SweepResult
    runs, per_run : DataFrame
        The runs and per-run values.
    results : dict
        run_id -> TaskResult.
    scen_df : DataFrame
        One row per scenario.
    sty : dict
        Controller styles.
    figures : Figures
        Where the figures are queued.

    Returns
    -------
    list of dict
    """
    out = []
    if not len(runs):
        return out
    nom = runs[(runs["perturbation"] == "nominal")]
    pr = per_run.set_index("run_id") if len(per_run) else None
    n, lim = res.params.n, float(res.params.mechanics.joint_limit_rad)
    scen_of = scen_df.set_index("scenario")
    cols = [c for c in DETAIL if pr is not None and c in pr.columns]
    for k, (sc, g) in enumerate(nom.groupby("scenario", sort=False)):
        series, worst, rows = {}, {}, []
        seed0 = g["seed"].min()
        for _, r in g.iterrows():
            tr = results[r["run_id"]]
            vals = pr.loc[r["run_id"]] if pr is not None and r["run_id"] in pr.index else None
            if r["seed"] == seed0 and tr.timeseries is not None:
                series[r["controller"]] = (tr.envelope if tr.envelope is not None
                                           else tr.timeseries)
                if vals is not None and "worst_joint" in vals and np.isfinite(vals["worst_joint"]):
                    worst[r["controller"]] = int(vals["worst_joint"])
            rows.append(_detail_row(r, vals, cols))
        sd = scen_of.loc[sc]
        amp = float(sd["amplitude_deg"])
        band = max(0.02 * abs(np.deg2rad(amp if np.isfinite(amp) else 0.0)), mx.SETTLE_ABS_RAD)
        img = None
        if series:
            img = figures.add(f"scenario_{k:02d}_{slug(sc)}.png", "plot_scenario", sc, series,
                              int(g["active_joint"].iloc[0]), n, sty, worst, band, lim)
        dur = float(sd["duration_s"])
        out.append({"name": sc, "anchor": f"sc{k}", "description": sd["description"],
                    "group": g["group"].iloc[0], "load": float(sd["load_kg"]), "duration": dur,
                    "cols": [label(c) for c in cols], "rows": rows, "img": img,
                    "rank_by": label(g["rank_by"].iloc[0]),
                    "dwell": max(mx.SETTLE_DWELL_S, mx.SETTLE_DWELL_FRACTION * dur),
                    "seeds": sorted(set(g["seed"])),
                    "sensors": (float(g["encoder_rad"].iloc[0]),
                                float(g["current_noise_A"].iloc[0]))})
    return out


def _limited_of(vals) -> str:
    """The limited mark of a run's values (:func:`run_values`), "" when not limited."""
    m = vals.get("limited", "") if vals is not None else ""
    return m if isinstance(m, str) else ""


def _sensitivity_missing(g: pd.DataFrame, skipped: pd.DataFrame, metrics: list) -> list[dict]:
    """The runs of a sensitivity scenario without a point in some panel: not run or
    failed (no value at all), or asked and run but without a value of a metric."""
    out = [{"controller": k["controller"], "perturbation": k["perturbation"],
            "value": fmt(k["pert_value"]) if k["perturbation"] != "nominal" else "nominal",
            "what": "every metric", "why": k["error"] if str(k["error"]).startswith(k["status"])
            else f"{k['status']}: {k['error']}"}
           for _, k in skipped.iterrows()]
    for _, r in g.iterrows():
        gone = [m for m in metrics if not np.isfinite(pd.to_numeric(r[m], errors="coerce"))]
        if gone:
            out.append({"controller": r["controller"], "perturbation": r["perturbation"],
                        "value": fmt(r["pert_value"]) if r["perturbation"] != "nominal"
                        else "nominal", "what": ", ".join(label(m) for m in gone),
                        "why": "; ".join(dict.fromkeys(value_text(m, r) for m in gone))
                        + (f" ({r['why_not']})" if r.get("why_not") else "")})
    return out


def sensitivity(res, runs, per_run, sty, figures) -> list[dict]:
    """The sensitivity sections: one figure and one table per perturbed scenario.

    Parameters
    ----------
    res : SweepResult
    runs, per_run : DataFrame
        The runs and per-run values.
    sty : dict
        Controller styles.
    figures : Figures
        Where the figures are queued.

    Returns
    -------
    list of dict
        ``name``, ``img``, ``cols``, ``rows`` (every cell a number or why it has none;
        ``why``: why the run does not qualify) and ``missing`` (the runs without a
        point in some panel, and why).
    """
    spec = res.spec
    if not spec.perturbations or not len(per_run):
        return []
    sens = per_run[per_run["sensitivity"].astype(bool)]
    sens = sens[sens["run_id"].isin(set(runs.loc[runs["status"] == "ok", "run_id"]))]
    if not len(sens):
        return []
    wanted = spec.report.get("sensitivity_metrics", DEFAULT_SENSITIVITY)
    metrics = [m for m in wanted if m in sens.columns][:5]
    perts = [(p.name, p.nominal, p.unit) for p in spec.perturbations]
    out = []
    for k, (sc, g) in enumerate(sens.groupby("scenario", sort=False)):
        g = g[g["seed"] == g["seed"].min()]
        if not metrics or not len(g):
            continue
        shown = plain(g).copy()
        for m in metrics:  # a steady value of a run that did not settle: no point
            hide = [steady_hidden(m, bool(s)) for s in shown.get("settled", [True] * len(g))]
            shown.loc[np.asarray(hide, bool), m] = np.nan
        img = figures.add(f"sensitivity_{k:02d}_{slug(sc)}.png", "plot_sensitivity", sc, shown,
                          metrics, perts, sty)
        rows = [{"controller": r["controller"], "perturbation": r["perturbation"],
                 "value": fmt(r["pert_value"]) if r["perturbation"] != "nominal" else "nominal",
                 "why": r.get("why_not", "") or "", "qualifies": bool(r.get("qualifies", True)),
                 "cells": [value_text(m, r) for m in metrics]} for _, r in g.iterrows()]
        skipped = runs[runs["sensitivity"].astype(bool) & (runs["scenario"] == sc)
                       & (runs["status"] != "ok")]
        out.append({"name": sc, "img": img, "cols": [label(m) for m in metrics], "rows": rows,
                    "missing": _sensitivity_missing(g, skipped, metrics)})
    return out


def run_labels(runs: pd.DataFrame):
    """(run_id, controller, scenario, perturbation) of every run, in plan order.

    Parameters
    ----------
    runs : DataFrame

    Returns
    -------
    iterable of tuple
    """
    if not len(runs):
        return []
    return zip(runs["run_id"], runs["controller"], runs["scenario"], runs["perturbation"],
               strict=True)


def solve_times(runs, results) -> pd.DataFrame | None:
    """Per-call statistics of the nominal runs of Python-side controllers.

    ``time_s`` is the controller's own ``solve_time_s`` where it reports one, else the
    wall time of the call measured by the simulator.

    Parameters
    ----------
    runs : DataFrame
    results : dict
        run_id -> TaskResult.

    Returns
    -------
    DataFrame or None
        None when no run has statistics.
    """
    parts = []
    for rid, ctrl, scen, pert in run_labels(runs):
        r = results[rid]
        if r.stats is not None and "wall_s" in r.stats and pert == "nominal":
            st = r.stats.assign(controller=ctrl, scenario=scen, run_id=rid)
            st["time_s"] = st["solve_time_s"] if "solve_time_s" in st else st["wall_s"]
            parts.append(st)
    return pd.concat(parts, ignore_index=True) if parts else None


def budgets(res, st) -> dict:
    """controller -> sample period [s] (its real-time budget per call).

    Parameters
    ----------
    res : SweepResult
    st : DataFrame
        :func:`solve_times`.

    Returns
    -------
    dict
    """
    out = {}
    for c, g in st.groupby("controller", sort=False):
        info = res.controllers.get(c)
        dt = (info.dt_s if info is not None else 0.0) or 0.0
        if not dt and "t_s" in g:
            d = np.diff(g.sort_values("t_s")["t_s"].to_numpy())
            d = d[d > 0]
            dt = float(np.median(d)) if d.size else 0.0
        out[c] = dt or None
    return out


def solve_rows(st: pd.DataFrame, runs, results) -> list[dict]:
    """The solver statistics table: one row per Python-side controller.

    Parameters
    ----------
    st : DataFrame
        :func:`solve_times`.
    runs : DataFrame
    results : dict
        run_id -> TaskResult.

    Returns
    -------
    list of dict
    """
    rows = []
    it_col = next((c for c in ("iterations", "iter", "iters", "sqp_iter") if c in st), None)
    ok_col = fnd.converged_col(st)
    ev = {}
    for rid, ctrl, _, pert in run_labels(runs):
        if pert == "nominal":
            ev[ctrl] = ev.get(ctrl, 0) + len(results[rid].events)
    for c, g in st.groupby("controller", sort=False):
        ms = g["time_s"].to_numpy() * 1e3
        cpu = g["cpu_time_s"].to_numpy() * 1e3 if "cpu_time_s" in g else None
        rows.append({"controller": c, "runs": g["run_id"].nunique(), "calls": len(g),
                     "median": fmt(np.median(ms), 3), "p95": fmt(np.percentile(ms, 95), 3),
                     "p99": fmt(np.percentile(ms, 99), 3), "max": fmt(ms.max(), 3),
                     "mean_iter": fmt(g[it_col].mean(), 3) if it_col else "–",
                     "fail": fmt(float((~g[ok_col].astype(bool)).mean() * 100), 3)
                     if ok_col else "–",
                     "fallbacks": int((g["fallback"] > 0).sum()) if "fallback" in g else "–",
                     "cpu_median": fmt(np.median(cpu), 3) if cpu is not None else "–",
                     "cpu_p95": fmt(np.percentile(cpu, 95), 3) if cpu is not None else "–",
                     "events": ev.get(c, 0)})
    return rows
