"""Writing the report folder: data files, figures and the page."""

from __future__ import annotations

import base64
import platform
import re
import sys
import time
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import jinja2
import numpy as np
import pandas as pd

from .. import codegen
from .. import io as sio
from .. import metrics as mx
from ..sweep import SweepResult, TaskResult
from . import _findings as fnd
from ._figures import Figures, styles
from ._format import display, fmt, label
from ._tables import PAPER_TABLE3_W, TOLERANCE_DEG, frames, power_col, run_values, summary, table3

#: Metrics of the sensitivity plots when the spec names none (those present are used).
DEFAULT_SENSITIVITY = ("settling_time_s", "steady_state_error_rad", "overshoot_pct",
                       "steady_power_W")
#: Columns of the per-scenario detail tables (those present, in this order).
DETAIL = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_rad",
          "held_error_max_rad", "peak_current_A", "rms_current_A", "copper_energy_J",
          "steady_power_W", "duty_saturation_frac", "stop_contacts")


@dataclass
class Report:
    """A written report folder.

    Parameters
    ----------
    path : Path
        The folder.
    runs, failed, not_run : int
        Runs in it, failed and not run.
    figures : int
        Figures drawn.
    wall_s : float
        Time to write it [s].
    """

    path: Path
    runs: int
    failed: int
    figures: int
    wall_s: float
    not_run: int = 0

    def __repr__(self):
        return (f"Report({self.path}: {self.runs} runs, {self.failed} failed, {self.not_run} "
                f"not run, {self.figures} figures, written in {self.wall_s:.1f} s)")


def _own_version() -> str:
    try:
        from .. import __version__
        return __version__
    except ImportError:  # the package imported as a namespace (some editable installs)
        try:
            return version("spinectl")
        except PackageNotFoundError:
            return "unknown"


def versions() -> dict:
    """Versions of Python, spinectl and the numerical libraries (and the C compiler).

    Returns
    -------
    dict
        Name -> version text (``not installed`` for an optional library that is not).
    """
    out = {"python": sys.version.split()[0], "platform": platform.platform(),
           "spinectl": _own_version()}
    for dist in ("casadi", "numpy", "scipy", "pandas", "matplotlib", "control", "jinja2",
                 "tqdm", "distributed"):
        try:
            out[dist] = version(dist)  # the installed distribution, without importing it
        except PackageNotFoundError:
            out[dist] = "not installed"
    out["C compiler"] = codegen.compiler() or "none (CasADi VM)"
    out["native code"] = "on" if codegen.compile_enabled() else "off (CasADi VM)"
    return out


def _uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode()


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", s).strip("-")


def write(res: SweepResult, out: str | Path, force: bool = False, executor=None) -> Report:
    """Write the report folder of a sweep (atomically; refuses to overwrite ``out``
    without ``force``).

    Parameters
    ----------
    res : SweepResult
        The finished sweep.
    out : str or Path
        The folder to write.
    force : bool
        Replace an existing ``out``.
    executor : optional
        A local :mod:`spinectl.sweep` executor whose workers render the figures in
        parallel (default: in this process).

    Returns
    -------
    Report
    """
    t0 = time.perf_counter()
    out = Path(out)
    sio.check_writable(out, force)
    runs, met, scen_df = frames(res)
    spec = res.spec
    results: dict[str, TaskResult] = (
        {rid: res.results[k] for rid, k in zip(runs["run_id"], runs["key"], strict=True)}
        if len(runs) else {})
    per_run = run_values(met)
    tol = float(spec.report.get("tolerance_deg", TOLERANCE_DEG))
    summ = summary(runs, per_run, tol) if len(runs) else None
    ctrl_names = list(dict.fromkeys(runs["controller"])) if len(runs) else []
    sty = styles(ctrl_names)
    desc = {name: fnd.describe(name, info) for name, info in res.controllers.items()}
    labels = {c: fnd.controller_label(c, desc.get(c, {})) for c in ctrl_names}
    figures = Figures()
    n_fail = int((runs["status"] == "failed").sum()) if len(runs) else 0
    n_not = int((runs["status"] == "not run").sum()) if len(runs) else 0
    ctx: dict = {"title": spec.report.get("title", f"Controller comparison: {spec.name}"),
                 "spec": spec, "res": res, "fmt": fmt, "label": label, "tolerance": tol,
                 "labels": labels, "n_runs": len(runs), "n_failed": n_fail,
                 "n_not_run": n_not}
    with sio.output_dir(out, force=True) as tmp:
        (tmp / "timeseries").mkdir()
        (tmp / "png").mkdir()
        for rid, r in results.items():
            if r.timeseries is not None:
                (tmp / "timeseries" / f"{rid}.csv").write_bytes(r.timeseries_csv
                                                                or sio.csv_bytes(r.timeseries))
        runs.to_csv(tmp / "runs.csv", index=False)
        met.to_csv(tmp / "metrics.csv", index=False)
        per_run.to_csv(tmp / "per_run.csv", index=False)
        if summ is not None:
            summ.frame.to_csv(tmp / "summary.csv", index=False)
        (tmp / "spec.toml").write_text(spec.text or "")

        scen = _scenario_sections(res, runs, per_run, results, scen_df, sty, figures)
        ctx["groups"] = _groups(summ, runs, per_run, scen, sty, figures) if summ else []
        ctx["summary"] = summ
        ctx["scenarios"] = scen
        # ---- Table III
        ctx["table3"] = None
        t3 = table3(runs, per_run) if len(runs) else None
        measured = spec.report.get("table3_measured_W", PAPER_TABLE3_W)
        if t3 is not None:
            tab, col, t3flags, length = t3
            img = figures.add("table3_power.png", "plot_power", tab, measured, sty)
            tab.to_csv(tmp / "table3_power.csv", float_format="%.6g")
            rows = []
            for c, row in tab.iterrows():
                rows.append({"controller": c, "label": labels.get(c, c),
                             "cells": [{"v": fmt(v), "flag": t3flags.get((c, a), ""),
                                        "len": length.get((c, a))}
                                       for a, v in zip(tab.columns, row, strict=True)],
                             "delta": [fmt(v - row.iloc[0]) for v in row[1:]]})
            ctx["table3"] = {"tab": tab, "rows": rows, "metric": col, "img": img,
                             "lengths": sorted({v for v in length.values()}),
                             "measured": list(measured) if len(measured) == tab.shape[1]
                             else None,
                             "source": spec.report.get("table3_measured_source",
                                                       "paper Table III (measured, 0.458 kg "
                                                       "load)")}
        # ---- solve times
        st = _solve_times(runs, results)
        ctx["solve"] = None
        if st is not None:
            st.to_csv(tmp / "solve_times.csv", index=False, float_format="%.6g")
            budgets = _budgets(res, st)
            img = figures.add("solve_times.png", "plot_solve_times", st, budgets, sty)
            ctx["solve"] = {"rows": _solve_rows(st, runs, results), "img": img,
                            "verdict": fnd.realtime_rows(st, budgets)}
        ctx["sensitivity"] = _sensitivity(res, runs, per_run, sty, figures)
        ctx["controllers"] = _controller_rows(res, runs, desc)
        ctx["failures"] = (runs[runs["status"] != "ok"][["run_id", "controller", "scenario",
                                                         "perturbation", "status", "error"]]
                           .to_dict("records") if len(runs) else [])
        ctx["notes"] = res.notes
        ctx["warnings"] = _warnings(res, runs, results)
        ctx["versions"] = versions()
        ctx["params"] = res.params
        ctx["params_text"] = _params_text(res.params)
        ctx["coil_model"] = coil_model(res.params)
        ctx["seeds"] = list(spec.seeds)
        ctx["sensors"] = _sensor_rows(runs)
        ctx["perturbations"] = spec.perturbations
        ctx["generated"] = time.strftime("%Y-%m-%d %H:%M:%S %Z")
        ctx["figures"] = list(figures.jobs)
        ctx["plant_dt"] = res.params.timing.plant_dt_s
        ctx["files"] = [f for f in ("metrics.csv", "per_run.csv", "runs.csv", "summary.csv",
                                    "table3_power.csv", "solve_times.csv", "spec.toml")
                        if (tmp / f).exists()]
        html = _render(ctx)
        pngs = figures.render(executor, _figure_cache())
        for f, png in pngs.items():
            (tmp / "png" / f).write_bytes(png)
            html = html.replace(Figures.token(f), _uri(png))
        (tmp / "index.html").write_text(html, encoding="utf-8")
    return Report(out, len(runs), n_fail, len(figures), time.perf_counter() - t0, n_not)


def _figure_cache() -> Path | None:
    """``$SPINECTL_CACHE/figures``: PNGs of figures drawn before (keyed by their inputs)."""
    try:
        return codegen.cache_dir() / "figures"
    except OSError:
        return None


def _render(ctx: dict) -> str:
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(Path(__file__).parents[1] / "templates")),
        autoescape=jinja2.select_autoescape(["html", "j2"]), undefined=jinja2.StrictUndefined,
        trim_blocks=True, lstrip_blocks=True)
    return env.get_template("report.html.j2").render(**ctx)


def _cell(summ, c, s, rank) -> dict:
    present = (c, s) in summ.values
    v = summ.values.get((c, s))
    flag = summ.flags.get((c, s), "")
    held = summ.held.get((c, s))
    if not present:
        text = "—"
    elif flag in ("not run", "failed"):
        text = flag
    elif v is None or not np.isfinite(v):
        text = "did not settle" if (c, s) in summ.unsettled else "undefined"
    else:
        text = fmt(display(rank, v))
    return {"scenario": s, "present": present, "text": text, "flag": flag,
            "note": summ.notes.get((c, s), ""), "best": c in summ.best.get(s, []),
            "limited": summ.limited.get((c, s), ""),
            "held": fmt(np.rad2deg(held), 2) if held is not None and np.isfinite(held) else "",
            "raw": "" if v is None or not np.isfinite(v) else repr(float(v))}


def _groups(summ, runs, per_run, scen_sections, sty, figures) -> list[dict]:
    anchors = {s["name"]: s["anchor"] for s in scen_sections}
    out = []
    pr = per_run.set_index("run_id") if len(per_run) else None
    for k, g in enumerate(summ.groups()):
        scen = summ.in_group(g)
        ctrls = [c for c in summ.controllers if any((c, s) in summ.values for s, _, _ in scen)]
        rows = [{"controller": c, "cells": [_cell(summ, c, s, r) for s, r, _ in scen]}
                for c in ctrls]
        img = None
        nom = runs[(runs["perturbation"] == "nominal") & (runs["group"] == g)
                   & (runs["status"] == "ok")]
        rank = scen[0][1]
        if pr is not None and len(nom) and "copper_energy_J" in pr and rank in pr:
            pts = []
            for (c, s), gg in nom.groupby(["controller", "scenario"], sort=False):
                sel = pr.loc[gg["run_id"]]
                tag = s.split("-")[1] if s.count("-") else s
                pts.append({"controller": c, "tag": tag,
                            "x": float(pd.to_numeric(sel["copper_energy_J"]).mean()),
                            "y": float(display(rank, pd.to_numeric(sel[rank],
                                                                   errors="coerce").mean())),
                            "flagged": bool(summ.flags.get((c, s)))})
            df = pd.DataFrame(pts).rename(columns={"x": "copper_energy_J", "y": rank})
            if len(df) >= 2 and np.isfinite(df[rank]).sum() >= 2:
                    img = figures.add(f"group_{k:02d}_{_slug(g)}.png", "plot_tradeoff", g, df,
                                  sty, "copper_energy_J", rank)
        out.append({"name": g, "anchor": f"g{k}", "rank": label(rank),
                    "scenarios": [{"name": s, "anchor": anchors.get(s, "")} for s, _, _ in scen],
                    "rows": rows, "img": img,
                    "findings": fnd.group_findings(g, summ, per_run, runs)})
    return out


def _scenario_sections(res, runs, per_run, results, scen_df, sty, figures) -> list[dict]:
    out = []
    if not len(runs):
        return out
    nom = runs[(runs["perturbation"] == "nominal")]
    pr = per_run.set_index("run_id") if len(per_run) else None
    p = res.params
    scen_of = scen_df.set_index("scenario")
    n, lim = p.n, float(p.mechanics.joint_limit_rad)
    for k, (sc, g) in enumerate(nom.groupby("scenario", sort=False)):
        series, worst, rows = {}, {}, []
        cols = [c for c in DETAIL if pr is not None and c in pr.columns]
        seed0 = g["seed"].min()
        for _, r in g.iterrows():
            tr = results[r["run_id"]]
            vals = pr.loc[r["run_id"]] if pr is not None and r["run_id"] in pr.index else None
            if r["seed"] == seed0 and tr.timeseries is not None:
                series[r["controller"]] = (tr.envelope if tr.envelope is not None
                                           else tr.timeseries)
                if vals is not None and "worst_joint" in vals and np.isfinite(vals["worst_joint"]):
                    worst[r["controller"]] = int(vals["worst_joint"])
            cells = []
            for c in cols:
                v = vals[c] if vals is not None else None
                text = fmt(display(c, v))
                if c == "settling_time_s" and vals is not None and bool(vals.get("did_not_settle",
                                                                                 False)):
                    text = "did not settle"
                cells.append(text)
            rows.append({"controller": r["controller"], "seed": r["seed"],
                         "status": r["status"], "error": r["error"],
                         "joint": vals["shown_joint"] if vals is not None else "",
                         "flags": vals["flags"] if vals is not None and "flags" in vals else "",
                         "limited": _limited_of(vals),
                         "cells": cells, "csv": r["timeseries"], "wall": fmt(r["wall_s"], 3)})
        sd = scen_of.loc[sc]
        amp = float(sd["amplitude_deg"])
        step = np.deg2rad(amp if np.isfinite(amp) else 0.0)
        band = max(0.02 * abs(step), mx.SETTLE_ABS_RAD)
        img = None
        if series:
            img = figures.add(f"scenario_{k:02d}_{_slug(sc)}.png", "plot_scenario", sc, series,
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


def _solve_times(runs, results) -> pd.DataFrame | None:
    """Per-call statistics of the nominal runs of Python-side controllers; ``time_s`` is
    the controller's own ``solve_time_s`` where it reports one, else the wall time of
    the call measured by the simulator."""
    parts = []
    for rid, ctrl, scen, pert in _run_labels(runs):
        r = results[rid]
        if r.stats is not None and "wall_s" in r.stats and pert == "nominal":
            st = r.stats.assign(controller=ctrl, scenario=scen, run_id=rid)
            st["time_s"] = st["solve_time_s"] if "solve_time_s" in st else st["wall_s"]
            parts.append(st)
    return pd.concat(parts, ignore_index=True) if parts else None


def _budgets(res, st) -> dict:
    """controller -> sample period [s] (its real-time budget per call)."""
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


def _solve_rows(st: pd.DataFrame, runs, results) -> list[dict]:
    rows = []
    it_col = next((c for c in ("iterations", "iter", "iters", "sqp_iter") if c in st), None)
    ok_col = next((c for c in ("success", "ok", "converged") if c in st), None)
    ev = {}
    for rid, ctrl, _, pert in _run_labels(runs):
        if pert == "nominal":
            ev[ctrl] = ev.get(ctrl, 0) + len(results[rid].events)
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


def _sensitivity(res, runs, per_run, sty, figures) -> list[dict]:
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
        g = g[g["seed"] == g["seed"].min()]
        if not metrics or not len(g):
            continue
        img = figures.add(f"sensitivity_{k:02d}_{_slug(sc)}.png", "plot_sensitivity", sc, g,
                          metrics, perts, sty)
        rows = []
        for _, r in g.iterrows():
            rows.append({"controller": r["controller"], "perturbation": r["perturbation"],
                         "value": fmt(r["pert_value"]) if r["perturbation"] != "nominal"
                         else "nominal", "flags": "; ".join(
                             x for x in (r.get("flags", ""), _limited_of(r))
                             if isinstance(x, str) and x),
                         "cells": [fmt(display(m, r[m])) for m in metrics]})
        skipped = runs[runs["sensitivity"].astype(bool) & (runs["scenario"] == sc)
                       & (runs["status"] != "ok")]
        out.append({"name": sc, "img": img, "cols": [label(m) for m in metrics],
                    "rows": rows, "skipped": skipped[["controller", "perturbation", "status",
                                                      "error"]].to_dict("records")})
    return out


def _run_labels(runs: pd.DataFrame):
    """(run_id, controller, scenario, perturbation) of every run, in plan order."""
    if not len(runs):
        return []
    return zip(runs["run_id"], runs["controller"], runs["scenario"], runs["perturbation"],
               strict=True)


def _sensor_rows(runs) -> list[dict]:
    if not len(runs):
        return []
    out = []
    for (enc, noise), g in runs.groupby(["encoder_rad", "current_noise_A"], sort=False):
        ideal = enc == 0 and noise == 0
        out.append({"what": "ideal (exact angles and currents)" if ideal else
                    f"encoder resolution {fmt(enc)} rad ({fmt(np.rad2deg(enc) * 3600, 3)} "
                    f"arcsec), current noise {fmt(noise * 1e3, 3)} mA (std per sample)",
                    "scenarios": ", ".join(dict.fromkeys(g["scenario"])),
                    "seeds": ", ".join(str(s) for s in sorted(set(g["seed"])))})
    return out


def _warnings(res, runs, results) -> list[dict]:
    """Distinct warnings raised while building controllers and running, with counts."""
    seen: dict = {}
    for name, info in res.controllers.items():
        for w in info.warnings:
            seen.setdefault(w, {"message": w, "runs": 0, "where": set()})["where"].add(name)
    for rid, ctrl, _, _ in _run_labels(runs):
        for w in results[rid].warnings:
            d = seen.setdefault(w, {"message": w, "runs": 0, "where": set()})
            d["runs"] += 1
            d["where"].add(ctrl)
    return [{**d, "where": ", ".join(sorted(d["where"]))} for d in seen.values()]


def _controller_rows(res, runs, desc) -> list[dict]:
    rows = []
    for name, info in res.controllers.items():
        mine = runs[runs["controller"] == name] if len(runs) else runs
        rows.append({"name": name, "kind": info.kind, "cls": info.cls,
                     "description": info.description, "error": info.error or "",
                     "runs": int((mine["status"] == "ok").sum()) if len(mine) else 0,
                     "not_run": int((mine["status"] == "not run").sum()) if len(mine) else 0,
                     "build": fmt(info.wall_s, 3), **desc.get(name, {})})
    return rows


def coil_model(p) -> str:
    """One phrase: the plant's coil model (eq 16 or a flux map) and where it comes from.

    Parameters
    ----------
    p : SpineParams

    Returns
    -------
    str
    """
    if p.flux_map is not None:
        return f"flux map ({p.flux_map.source or 'source not given'})"
    own = p.flux.source and p.flux.source != p.source  # from a file of their own
    src = f"; coefficients from {p.flux.source}" if own else ""
    return f"eq 16 (Fröhlich, degree {p.flux.degree}){src}"


def _params_text(p) -> str:
    try:
        return Path(p.source).read_text()
    except (OSError, TypeError):
        return repr(p)


__all__ = ["Report", "write", "versions", "power_col"]
