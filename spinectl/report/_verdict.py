"""The page's first screen: the verdict per job (tracking steps, holding under load,
robustness, real time: which controller, at what cost, with which caveat) and the
caveats the model and the schedules' certificates carry, each linking to its evidence.

Every pick follows the report's one qualification rule (:mod:`spinectl.report._qualify`):
a controller is named for a job only where its runs qualify, and the caveat says where
they do not.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..sweep._describe import DASH
from ._format import display, fmt, label, unit_of

#: Sourced (the model page's known limits; the P1 geometry's FEA map):
#: eq 16's held-out flux error against the FEA map (max, rms) and its torque error at
#: 1 A (share of the peak), and the share of the driven coil's flux the undriven coil
#: links.
EQ16_FEA = {"flux_max_pct": 32, "flux_rms_pct": 6.6, "torque_peak_pct": 28}
COUPLING_PCT = (33, 74)


def _pick(summ, scen: list) -> tuple[str | None, int, int]:
    """(controller, scenarios where it qualifies, where it is best) of the controller
    that qualifies in the most of ``scen`` (then is best in the most, then has the lowest
    mean rank value); None when none qualifies anywhere."""
    score = []
    for k, c in enumerate(summ.controllers):
        asked = [s for s, _, _ in scen if (c, s) in summ.values]
        q = [s for s in asked if not summ.flags.get((c, s))]
        if not q:
            continue
        b = sum(c in summ.best.get(s, []) for s in q)
        v = np.array([summ.values[(c, s)] for s in q], dtype=float)
        v = float(v[np.isfinite(v)].mean()) if np.isfinite(v).any() else np.inf
        score.append((-len(q), -b, v, k, c))
    if not score:
        return None, 0, 0
    nq, nb, _, _, c = min(score)
    return c, -nq, -nb


def _range(name: str, vals) -> str:
    vals = [float(display(name, v)) for v in vals if v is not None and np.isfinite(v)]
    if not vals:
        return ""
    lo, hi = min(vals), max(vals)
    r = fmt(lo, 3) if np.isclose(lo, hi) else f"{fmt(lo, 3)}–{fmt(hi, 3)}"
    return f"{r} {unit_of(name)}".strip()


def _misses(summ, c: str, scen: list, short) -> str:
    """Where ``c`` does not qualify among ``scen`` and why (the first reason each)."""
    out = []
    for s, _, _ in scen:
        rs = summ.reasons.get((c, s), [])
        if (c, s) in summ.values and rs:
            out.append(f"{short(s)}: {rs[0][1]}")
    return "; ".join(out)


def _tracking(summ, group: str, per_run: pd.DataFrame, runs: pd.DataFrame, short) -> dict:
    scen = summ.in_group(group)
    c, q, b = _pick(summ, scen)
    row = {"job": "Tracking steps", "where": group, "controller": c or "none"}
    if c is None:
        row.update(cost="", caveat=f"no controller qualifies in any of the {len(scen)} "
                   "scenarios")
        return row
    cost = _costs(summ, scen, c, runs, per_run, energy=True)
    miss = _misses(summ, c, scen, short)
    row.update(cost="; ".join(cost),
               caveat=(f"qualifies in {q} of {len(scen)} (best in {b})"
                       + (f"; not in {miss}" if miss else "")))
    return row


def _costs(summ, scen, c: str, runs, per_run, energy: bool = False) -> list[str]:
    """What controller ``c`` costs over the scenarios ``scen`` of a job: its rank metric's
    range over the runs without a flag, the copper energy (``energy``) and the peak
    current of its runs there."""
    rank = scen[0][1]
    vals = [summ.values[(c, s)] for s, _, _ in scen if (c, s) in summ.values
            and not summ.flags.get((c, s))]
    sel = _runs_of(runs, per_run, c, {s for s, _, _ in scen})
    cost = [f"{label(rank).split(' [')[0]} {_range(rank, vals)}"]
    if energy and len(sel) and "copper_energy_J" in sel:
        cost.append(f"copper energy {_range('copper_energy_J', sel['copper_energy_J'])}")
    if len(sel) and "peak_current_A" in sel:
        cost.append(f"peak current ≤ {fmt(float(sel['peak_current_A'].max()), 3)} A")
    return cost


def _holding(summ, group: str, per_run, runs, short) -> dict:
    scen = summ.in_group(group)
    c, q, _ = _pick(summ, scen)
    row = {"job": "Holding under load", "where": group, "controller": c or "none"}
    circ = "springs assumed to reproduce Table III: the paper comparison is partly circular"
    if c is None:
        row.update(cost="", caveat=f"no controller qualifies in any hold; {circ}")
        return row
    cost = _costs(summ, scen, c, runs, per_run)
    miss = _misses(summ, c, scen, short)
    row.update(cost="; ".join(cost),
               caveat=(f"qualifies in {q} of {len(scen)} holds"
                       + (f"; not in {miss}" if miss else "") + f"; {circ}"))
    return row


def _runs_of(runs, per_run, c, scenarios) -> pd.DataFrame:
    """The nominal per-run values of ``c`` in ``scenarios``."""
    ids = runs.loc[(runs["controller"] == c) & (runs["perturbation"] == "nominal")
                   & runs["scenario"].isin(scenarios) & (runs["status"] == "ok"), "run_id"]
    return per_run[per_run["run_id"].isin(set(ids))] if len(per_run) else per_run


def _robustness(runs: pd.DataFrame, per_run: pd.DataFrame) -> dict | None:
    """The controller that qualifies in the most perturbed and non-ideal-sensor runs."""
    off = runs[(runs["perturbation"] != "nominal")
               | (runs["encoder_rad"] > 0) | (runs["current_noise_A"] > 0)]
    if not len(off):
        return None
    q = per_run.set_index("run_id")["qualifies"] if len(per_run) and "qualifies" in per_run \
        else pd.Series(dtype=bool)
    score = []
    for k, (c, g) in enumerate(off.groupby("controller", sort=False)):
        ok = [bool(q.get(r, False)) for r in g["run_id"]]
        score.append((-sum(ok), k, c, g, ok))
    _, _, c, g, ok = min(score)
    bad = g[~np.asarray(ok, bool)]
    fails = []
    for _, r in bad.iterrows():
        what = r["perturbation"] if r["perturbation"] != "nominal" else "non-ideal sensors"
        val = "" if r["perturbation"] == "nominal" else f" {fmt(r['pert_value'], 3)}"
        why = (r["status"] if r["status"] != "ok"
               else str(per_run.set_index("run_id").loc[r["run_id"], "why_not"]).split(" (")[0])
        fails.append(f"{what}{val}: {why}")
    n_not = int((g["status"] != "ok").sum())
    return {"job": "Robustness", "where": "sensitivity and non-ideal sensors",
            "controller": c if sum(ok) else "none",
            "cost": f"qualifies in {sum(ok)} of {len(g)} perturbed or non-ideal-sensor runs",
            "caveat": ("; ".join(dict.fromkeys(fails)) or "qualifies in every one")
            + f"; one step, two values per parameter{f'; {n_not} not run' if n_not else ''}"}


def _p99(r: dict) -> str:
    """The p99 [ms] the verdict reads: the CPU time's where reported, else the total."""
    cpu = r.get("cpu", [None] * 3)[2]
    return cpu if cpu and cpu != DASH else r["total"][2]


def _realtime(rows: list[dict]) -> dict | None:
    if not rows:
        return None
    meets = [r for r in rows if r.get("meets")]
    row = {"job": "Real time", "where": "Python-side controllers"}
    if meets:
        rest = [f"{r['controller']} {r['verdict']}" for r in rows if not r.get("meets")]
        return {**row, "controller": ", ".join(r["controller"] for r in meets),
                "cost": "; ".join(f"{r['controller']}: p99 {_p99(r)} ms of a {r['budget']} ms "
                                  "sample" for r in meets),
                "caveat": "; ".join(["timed on this machine"] + rest)}
    return {**row, "controller": "none", "cost": "",
            "caveat": "; ".join(f"{r['controller']} {r['verdict']}" for r in rows)}


def verdict_rows(summ, runs, per_run, group_anchors: dict, solve: list, short) -> list[dict]:
    """The verdict table: one row per job, each with the anchor of its evidence.

    Parameters
    ----------
    summ : Summary
    runs, per_run : DataFrame
        The runs and per-run values (with the qualification).
    group_anchors : dict
        Group name -> its anchor on the page.
    solve : list of dict
        The real-time verdict rows (:func:`spinectl.report._findings.realtime_rows`).
    short : callable
        Scenario name -> a short name.

    Returns
    -------
    list of dict
        ``job``, ``where``, ``href``, ``controller``, ``cost`` and ``caveat``.
    """
    out = []
    if summ is not None and len(runs):
        nom = runs[runs["perturbation"] == "nominal"]
        kinds = nom.groupby("group")["kind"].agg(set)
        ideal = nom.groupby("group").apply(
            lambda g: bool(((g["encoder_rad"] == 0) & (g["current_noise_A"] == 0)).all()),
            include_groups=False)
        steps = [g for g in summ.groups() if "table3" not in kinds.get(g, set()) and ideal.get(g)]
        if steps:
            g = max(steps, key=lambda x: len(summ.in_group(x)))
            out.append({**_tracking(summ, g, per_run, runs, short),
                        "href": "#" + group_anchors.get(g, "summary")})
        holds = [g for g in summ.groups() if "table3" in kinds.get(g, set())]
        if holds:
            out.append({**_holding(summ, holds[0], per_run, runs, short), "href": "#table3"})
        rob = _robustness(runs, per_run)
        if rob:
            out.append({**rob, "href": "#sensitivity"})
    slow = {r["controller"]: r for r in solve if not r.get("meets")}
    for row in out:  # a pick that cannot run in real time says so
        r = slow.get(row["controller"])
        if r is not None:
            row["caveat"] += (f"; not real time here (p99 {_p99(r)} ms of a {r['budget']} ms "
                              "sample)")
    rt = _realtime(solve)
    if rt:
        out.append({**rt, "href": "#solve"})
    return out


def _assumed(params, key: str) -> str:
    """The comment of ``key`` in the parameter file when it says "assumed" ("" else)."""
    try:
        text = Path(params.source).read_text()
    except (OSError, TypeError):
        return ""
    m = re.search(rf"^\s*{re.escape(key)}\s*=.*?#\s*(assumed[^\n]*)", text, re.M)
    return m.group(1).strip() if m else ""


def caveats(params, desc: dict, runs: pd.DataFrame, per_run: pd.DataFrame, spec,
            sections: set | None = None) -> list[dict]:
    """The caveats of the model and of the schedules' certificates, each with the anchor
    of its evidence on the page.

    Parameters
    ----------
    params : SpineParams
        The nominal plant.
    desc : dict
        Controller -> its description (``certificate`` among them).
    runs, per_run : DataFrame
        The runs and per-run values (with the qualification).
    spec : SweepSpec
    sections : set, optional
        The anchors of the optional sections the page has (``table3``, ``sensitivity``,
        ``failures``): a caveat links to its evidence there, else to the configuration.

    Returns
    -------
    list of dict
        ``id``, ``text`` and ``href``.
    """
    have = {"table3", "sensitivity", "failures"} if sections is None else set(sections)

    def to(anchor):
        return f"#{anchor}" if anchor in have else "#config"

    out = []
    springs = _assumed(params, "springs_Nm_per_rad")
    if springs:
        out.append({"id": "cav-springs", "href": to("table3"), "text":
                    f"Springs {springs} (the parameter file): the Table III comparison with "
                    "the paper is partly circular; compare the increments, not the match."})
    if params.flux_map is None:
        e = EQ16_FEA
        out.append({"id": "cav-eq16", "href": to("sensitivity"), "text":
                    f"Coils are eq 16 (the Fröhlich fit). Against the P1 FEA map its held-out "
                    f"flux error reaches {e['flux_max_pct']} % near the stop (rms "
                    f"{e['flux_rms_pct']} %) and its torque at 1 A {e['torque_peak_pct']} % of "
                    "the peak (the model page, docs/model.md); the sensitivity set moves the "
                    "coefficients only within their fit's 95 % bounds."})
    lo, hi = COUPLING_PCT
    out.append({"id": "cav-coupling", "href": "#config", "text":
                f"No mutual coupling of the coils: each coil has its own flux; in the FEA of "
                f"the P1 E-core the undriven coil links {lo}–{hi} % of the driven coil's "
                "flux (the model page, docs/model.md)."})
    cert = _certificates(desc, runs, per_run)
    if cert:
        out.append({"id": "cav-cert", "href": "#controllers", "text": cert})
    out.append({"id": "cav-runs", "href": to("failures"), "text": _limits(runs, spec)})
    return out


def _certificates(desc: dict, runs, per_run) -> str:
    """The schedules certified only inside their envelopes (or not at all), the envelopes
    and what their runs did."""
    nc = {c: d.get("certificate", "") for c, d in desc.items()
          if str(d.get("certificate", "")).startswith(("NOT certified",
                                                       "certified inside its envelope"))}
    if not nc:
        return ""
    pts = [re.search(r"(\d+)/(\d+) check points", t) for t in nc.values()]
    pts = [(int(m.group(1)), int(m.group(2))) for m in pts if m]
    env = re.search(r"certified envelope ([^,;]+)", next(iter(nc.values())))
    inside = all(t.startswith("certified inside") for t in nc.values())
    text = ((f"Gain schedules certified only inside their envelopes: {', '.join(nc)}"
             if inside else f"Gain schedules NOT certified: {', '.join(nc)}")
            + (f" ({min(p for p, _ in pts)}–{max(p for p, _ in pts)} of {pts[0][1]} check "
               "points pass" + ("; the others lie outside the envelope" if inside else "")
               + ")" if pts else "")
            + (f"; certified envelope {env.group(1)}, references beyond it are limited"
               if env else "") + ".")
    if len(per_run) and "why_not" in per_run:
        mine = per_run[per_run["controller"].isin(nc) & (per_run["perturbation"] == "nominal")]
        stop = int(mine["why_not"].str.contains("stop contact").sum())
        unset = int(mine["why_not"].str.contains("did not settle").sum())
        text += (f" Their nominal runs: {stop} of {len(mine)} touch a stop, {unset} do not "
                 "settle.")
    return text


def _limits(runs: pd.DataFrame, spec) -> str:
    """What the sweep did not cover."""
    seeds = sorted(set(runs["seed"])) if len(runs) else []
    n_not = int((runs["status"] == "not run").sum()) if len(runs) else 0
    n_fail = int((runs["status"] == "failed").sum()) if len(runs) else 0
    perts = len(spec.perturbations)
    parts = [f"{len(runs)} runs, seeds {', '.join(map(str, seeds))}"]
    if perts:
        sens = runs.loc[runs["sensitivity"].astype(bool), "scenario"].unique()
        parts.append(f"{perts} perturbations on {', '.join(sens)} only")
    if n_not or n_fail:
        who = ", ".join(dict.fromkeys(runs.loc[runs["status"] != "ok", "controller"]))
        parts.append(f"{n_fail} failed, {n_not} not run ({who})")
    return "Limited runs: " + "; ".join(parts) + "."
