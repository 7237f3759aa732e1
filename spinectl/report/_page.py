"""Writing the report folder: data files, figures and the page."""

from __future__ import annotations

import base64
import platform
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
from ..sweep import FAILED, NOT_RUN, SweepResult, TaskResult
from . import _findings as fnd
from . import _sections as sec
from . import _verdict as vd
from ._figqueue import Figures
from ._figures import styles
from ._format import fmt, label
from ._tables import PAPER_TABLE3_W, TOLERANCE_DEG, frames, power_col, run_values, summary, table3


@dataclass
class Report:
    """A written report folder.

    Parameters
    ----------
    path : Path
        The folder.
    runs, failed, not_run : int
        Runs in it; failed (stopped with an error) and not run (left out before they
        started, e.g. estimated too slow).
    figures : int
        Figures drawn.
    wall_s : float
        Time to write it [s].
    flagged : int
        Runs that ran to their end with a flag on a joint (chattering, limit cycle,
        growing envelope).
    qualify : int
        Runs that qualify (:mod:`spinectl.report._qualify`).
    """

    path: Path
    runs: int
    failed: int
    figures: int
    wall_s: float
    not_run: int = 0
    flagged: int = 0
    qualify: int = 0

    def counts(self) -> str:
        """The runs in the report's words: ``N runs: X ok (Q qualify, F flagged), Y failed,
        Z not run``.

        Returns
        -------
        str
        """
        ok = self.runs - self.failed - self.not_run
        return (f"{self.runs} runs: {ok} ok ({self.qualify} qualify, {self.flagged} flagged), "
                f"{self.failed} failed, {self.not_run} not run")

    def __repr__(self):
        return (f"Report({self.path}: {self.counts()}; {self.figures} figures, written in "
                f"{self.wall_s:.1f} s)")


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


def _uri(data: bytes) -> str:
    """A figure (PNG or SVG bytes) as a data URI."""
    mime = "image/svg+xml" if data.lstrip()[:1] == b"<" else "image/png"
    return f"data:{mime};base64," + base64.b64encode(data).decode()


def write(res: SweepResult, out: str | Path, force: bool = False, executor=None,
          figure_files: bool = False) -> Report:
    """Write the report folder of a sweep (see :mod:`spinectl.report`).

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
    figure_files : bool
        Also write every figure to ``png/`` (each figure of the page then links to its
        file); by default the figures are only embedded in the page, never stored twice.

    Returns
    -------
    Report
    """
    t0 = time.perf_counter()
    out = Path(out)
    sio.check_writable(out, force)
    d = _tables_of(res)
    figures = Figures()
    ctx = _context(res, d, figures)
    with sio.output_dir(out, force=True) as tmp:
        _write_data(tmp, res, d)
        ctx["figure_files"] = figure_files
        ctx["files"] = [f for f in ("metrics.csv", "per_run.csv", "runs.csv", "summary.csv",
                                    "table3_power.csv", "solve_times.csv", "spec.toml")
                        if (tmp / f).exists()]
        if not figure_files:
            _unlink_figures(ctx)
        html = _render(ctx)
        drawn = figures.render(executor, _figure_cache())
        if figure_files:
            (tmp / "png").mkdir()
        for f, data in drawn.items():
            if figure_files:
                (tmp / "png" / f).write_bytes(data)
            html = html.replace(Figures.token(f), _uri(data))
        (tmp / "index.html").write_text(html, encoding="utf-8")
    runs, per_run = d["runs"], d["per_run"]
    n = {k: int((runs["status"] == k).sum()) if len(runs) else 0 for k in (FAILED, NOT_RUN)}
    flagged = int(per_run["flags"].astype(bool).sum()) if "flags" in per_run else 0
    qualify = int(per_run["qualifies"].astype(bool).sum()) if "qualifies" in per_run else 0
    return Report(out, len(runs), n[FAILED], len(figures), time.perf_counter() - t0,
                  n[NOT_RUN], flagged, qualify)


def _tables_of(res: SweepResult) -> dict:
    """The sweep's tables with every run judged: ``runs`` (with ``flagged``,
    ``qualifies`` and ``why_not``), ``met``, ``scen``, ``per_run``, ``results`` (run_id ->
    TaskResult), ``summ`` and ``tol`` [deg]."""
    runs, met, scen_df = frames(res)
    results: dict[str, TaskResult] = (
        {rid: res.results[k] for rid, k in zip(runs["run_id"], runs["key"], strict=True)}
        if len(runs) else {})
    tol = float(res.spec.report.get("tolerance_deg", TOLERANCE_DEG))
    series = {rid: r.envelope if r.envelope is not None else r.timeseries
              for rid, r in results.items()}
    durations = dict(zip(runs["run_id"], runs["duration_s"], strict=True)) if len(runs) else {}
    per_run = run_values(met, series, durations,
                         float(res.params.mechanics.joint_limit_rad), tol)
    runs = _judged_runs(runs, per_run)
    summ = summary(runs, per_run, tol) if len(runs) else None
    return {"runs": runs, "met": met, "scen": scen_df, "per_run": per_run,
            "results": results, "summ": summ, "tol": tol}


def _judged_runs(runs: pd.DataFrame, per_run: pd.DataFrame) -> pd.DataFrame:
    """``runs`` with ``flagged``, ``qualifies`` and ``why_not`` (a run that failed or was
    not run does not qualify: its status and error say why)."""
    if not len(runs):
        return runs
    pr = per_run.set_index("run_id") if len(per_run) else pd.DataFrame()
    flagged, qual, why = [], [], []
    for rid, st, err in zip(runs["run_id"], runs["status"], runs["error"], strict=True):
        if st != "ok" or rid not in pr.index:
            flagged.append(False)
            qual.append(False)
            why.append(err if str(err).startswith(st) else f"{st}: {err}")
            continue
        v = pr.loc[rid]
        flagged.append(bool(v.get("flags", "")))
        qual.append(bool(v.get("qualifies", True)))
        why.append(v.get("why_not", "") or "")
    return runs.assign(flagged=flagged, qualifies=qual, why_not=why)


def _write_data(tmp: Path, res: SweepResult, d: dict) -> None:
    """The data files of the folder (time series, CSVs, the spec)."""
    (tmp / "timeseries").mkdir()
    for rid, r in d["results"].items():
        if r.timeseries is not None:
            (tmp / "timeseries" / f"{rid}.csv").write_bytes(r.timeseries_csv
                                                            or sio.csv_bytes(r.timeseries))
    d["runs"].to_csv(tmp / "runs.csv", index=False)
    d["met"].to_csv(tmp / "metrics.csv", index=False)
    sec.plain(d["per_run"]).to_csv(tmp / "per_run.csv", index=False)
    if d["summ"] is not None:
        d["summ"].frame.to_csv(tmp / "summary.csv", index=False)
    (tmp / "spec.toml").write_text(res.spec.text or "")
    if d.get("t3") is not None:
        d["t3"][0].to_csv(tmp / "table3_power.csv", float_format="%.6g")
    if d.get("st") is not None:
        d["st"].to_csv(tmp / "solve_times.csv", index=False, float_format="%.6g")


def _unlink_figures(ctx: dict) -> None:
    """No figure files: no figure links to one."""
    def unlink(img):
        if isinstance(img, dict) and "href" in img:
            img["href"] = ""
    for sect in ("groups", "scenarios", "sensitivity"):
        for s in ctx.get(sect) or []:
            unlink(s.get("img"))
    for sect in ("table3", "solve"):
        if ctx.get(sect):
            unlink(ctx[sect].get("img"))


def _context(res: SweepResult, d: dict, figures: Figures) -> dict:
    """The template's context (queues the figures)."""
    runs, per_run, summ, spec = d["runs"], d["per_run"], d["summ"], res.spec
    ctrl_names = list(dict.fromkeys(runs["controller"])) if len(runs) else []
    sty = styles(ctrl_names)
    desc = {name: fnd.describe(name, info) for name, info in res.controllers.items()}
    labels = {c: fnd.controller_label(c, desc.get(c, {})) for c in ctrl_names}
    ctx: dict = {"title": spec.report.get("title", f"Controller comparison: {spec.name}"),
                 "spec": spec, "res": res, "fmt": fmt, "label": label, "tolerance": d["tol"],
                 "labels": labels, "n_runs": len(runs),
                 "n_failed": int((runs["status"] == FAILED).sum()) if len(runs) else 0,
                 "n_not_run": int((runs["status"] == NOT_RUN).sum()) if len(runs) else 0,
                 "n_flagged": int(runs["flagged"].sum()) if len(runs) else 0,
                 "n_qualify": int(runs["qualifies"].sum()) if len(runs) else 0,
                 "summary": summ}
    scen = sec.scenario_sections(res, runs, per_run, d["results"], d["scen"], sty, figures)
    ctx["groups"] = sec.groups(summ, runs, per_run, scen, sty, figures) if summ else []
    ctx["scenarios"] = scen
    ctx["table3"] = _table3_context(res, d, sty, labels, figures)
    ctx["solve"] = _solve_context(res, d, sty, figures, desc)
    ctx["sensitivity"] = sec.sensitivity(res, runs, per_run, sty, figures)
    ctx["controllers"] = _controller_rows(res, runs, desc)
    ctx["failures"] = (runs[runs["status"] != "ok"][["run_id", "controller", "scenario",
                                                     "perturbation", "status", "error"]]
                       .to_dict("records") if len(runs) else [])
    anchors = {g["name"]: g["anchor"] for g in ctx["groups"]}
    ctx["verdict"] = vd.verdict_rows(summ, runs, per_run, anchors,
                                     ctx["solve"]["verdict"] if ctx["solve"] else [],
                                     fnd.short_name)
    present = {k for k in ("table3", "sensitivity", "failures") if ctx[k]}
    ctx["caveats"] = (vd.caveats(res.params, desc, runs, per_run, spec, present)
                      if len(runs) else [])
    ctx.update(notes=res.notes, warnings=_warnings(res, runs, d["results"]),
               versions=versions(), params=res.params, params_text=_params_text(res.params),
               coil_model=coil_model(res.params), seeds=list(spec.seeds),
               sensors=_sensor_rows(runs), perturbations=spec.perturbations,
               generated=time.strftime("%Y-%m-%d %H:%M:%S %Z"), figures=list(figures.jobs),
               plant_dt=res.params.timing.plant_dt_s)
    return ctx


def _table3_context(res, d, sty, labels, figures) -> dict | None:
    """The Table III section: the power per controller and angle, a steady figure only
    where the run settled (else why not)."""
    runs, per_run, spec = d["runs"], d["per_run"], res.spec
    t3 = table3(runs, per_run) if len(runs) else None
    d["t3"] = t3
    if t3 is None:
        return None
    tab, col, why, length, settled = t3
    measured = spec.report.get("table3_measured_W", PAPER_TABLE3_W)
    shown = tab.copy()
    shown.attrs["qualifies"] = {f"{c}@{a:g}": not why.get((c, a)) for c in tab.index
                                for a in tab.columns}
    shown.attrs["why_not"] = {f"{c}@{a:g}": why.get((c, a), "") for c in tab.index
                              for a in tab.columns}
    img = figures.add("table3_power.png", "plot_power", shown, measured, sty)
    rows = []
    for c, row in tab.iterrows():
        cells, delta = [], []
        base_ok = settled.get((c, tab.columns[0]), True)
        for a, v in zip(tab.columns, row, strict=True):
            ok = settled.get((c, a), True)
            cells.append({"v": fmt(v) if ok else "not settled", "flag": why.get((c, a), ""),
                          "len": length.get((c, a))})
            if a != tab.columns[0]:
                delta.append(fmt(v - row.iloc[0]) if ok and base_ok else "not settled")
        rows.append({"controller": c, "label": labels.get(c, c), "cells": cells,
                     "delta": delta})
    return {"tab": tab, "rows": rows, "metric": col, "img": img,
            "lengths": sorted({v for v in length.values()}),
            "measured": list(measured) if len(measured) == tab.shape[1] else None,
            "source": spec.report.get("table3_measured_source",
                                      "paper Table III (measured, 0.458 kg load)")}


def _solve_context(res, d, sty, figures, desc) -> dict | None:
    """The real-time section of the Python-side controllers (None without any); ``desc``
    their descriptions (:func:`spinectl.report._findings.describe`: the QP builds)."""
    st = sec.solve_times(d["runs"], d["results"])
    d["st"] = st
    if st is None:
        return None
    budgets = sec.budgets(res, st)
    img = figures.add("solve_times.png", "plot_solve_times", st, budgets, sty)
    return {"rows": sec.solve_rows(st, d["runs"], d["results"]), "img": img,
            "verdict": fnd.realtime_rows(st, budgets, {
                c: v["mpc"].get("qp_build") for c, v in desc.items() if v.get("mpc")})}


def _figure_cache() -> Path | None:
    """``$SPINECTL_CACHE/figures``: figures drawn before (keyed by their inputs)."""
    try:
        return codegen.cache_dir() / "figures"
    except OSError:
        return None


def _render(ctx: dict) -> str:
    """The page from the template."""
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(Path(__file__).parents[1] / "templates")),
        autoescape=jinja2.select_autoescape(["html", "j2"]), undefined=jinja2.StrictUndefined,
        trim_blocks=True, lstrip_blocks=True)
    return env.get_template("report.html.j2").render(**ctx)


def _sensor_rows(runs) -> list[dict]:
    """The sensor cases of the sweep: what, in which scenarios, which seeds."""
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
    for rid, ctrl, _, _ in sec.run_labels(runs):
        for w in results[rid].warnings:
            d = seen.setdefault(w, {"message": w, "runs": 0, "where": set()})
            d["runs"] += 1
            d["where"].add(ctrl)
    return [{**d, "where": ", ".join(sorted(d["where"]))} for d in seen.values()]


def _controller_rows(res, runs, desc) -> list[dict]:
    """One row per controller: what it is, its runs (ok, failed, not run) and build time."""
    rows = []
    for name, info in res.controllers.items():
        mine = runs[runs["controller"] == name] if len(runs) else runs
        rows.append({"name": name, "kind": info.kind, "cls": info.cls,
                     "description": info.description, "error": info.error or "",
                     "runs": int((mine["status"] == "ok").sum()) if len(mine) else 0,
                     "failed": int((mine["status"] == FAILED).sum()) if len(mine) else 0,
                     "not_run": int((mine["status"] == NOT_RUN).sum()) if len(mine) else 0,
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
    """The parameter file's text (the parameters' repr when it cannot be read)."""
    try:
        return Path(p.source).read_text()
    except (OSError, TypeError):
        return repr(p)


__all__ = ["Report", "write", "versions", "power_col"]
