"""Words from the numbers: each group's findings, the real-time verdict of the
Python-side controllers, and what each controller is."""

from __future__ import annotations

import pickle
import re

import numpy as np
import pandas as pd
from markupsafe import escape

from ..mpc import qp_time_per_iteration
from ..sweep._describe import DASH
from ..sweep._describe import describe as describe_controller
from ._format import display, fmt, unit_of


def _val(rank: str, v) -> str:
    u = unit_of(rank)
    return f"{fmt(display(rank, v), 3)} {u}".strip()


def short_name(name: str) -> str:
    """A scenario's short name: its second dash-separated part (fig16-2deg-j5 -> 2deg).

    Parameters
    ----------
    name : str

    Returns
    -------
    str
    """
    parts = name.split("-")
    return parts[1] if len(parts) > 2 else name


def _short(names: list[str]) -> str:
    """Scenario names without their common prefix and suffix (fig16-1deg-j5, fig16-2deg-j5
    -> 1deg, 2deg)."""
    if len(names) < 2:
        return ", ".join(names)
    parts = [n.split("-") for n in names]
    k = 0
    while all(len(p) > k + 1 for p in parts) and len({p[k] for p in parts}) == 1:
        k += 1
    m = 0
    while all(len(p) > k + m + 1 for p in parts) and len({p[-1 - m] for p in parts}) == 1:
        m += 1
    return ", ".join("-".join(p[k:len(p) - m]) for p in parts)


def group_findings(group: str, summ, per_run: pd.DataFrame, runs: pd.DataFrame) -> str:
    """The findings of a group of the summary, as HTML.

    Who wins which scenarios and by how much over the runner-up, at what cost (peak
    current, copper energy over the group, against the other qualifying
    controllers), and which controllers cannot be ranked where and why.

    Parameters
    ----------
    group : str
    summ : Summary
    per_run : DataFrame
        One row per run (:func:`run_values`).
    runs : DataFrame
        One row per run (``runs`` of :func:`frames`).

    Returns
    -------
    str
    """
    scen = summ.in_group(group)
    if not scen:
        return ""
    ctrls = [c for c in summ.controllers if any((c, s) in summ.values for s, _, _ in scen)]
    wins: dict[str, list] = {}
    margins = []
    for s, rank, _ in scen:
        best = summ.best.get(s, [])
        if not best:
            margins.append(f"{esc(s)}: no controller qualifies")
            continue
        for b in best:
            wins.setdefault(b, []).append(s)
        v = summ.values[(best[0], s)]
        rest = sorted((summ.values[(c, s)], c) for c in ctrls
                      if c not in best and (c, s) in summ.values and not summ.flags.get((c, s))
                      and np.isfinite(summ.values[(c, s)]))
        who = " and ".join(esc(b) for b in best)
        if rest:
            v2, c2 = rest[0]
            ratio = f" ({v2 / v:.2g}× lower)" if v > 0 else ""
            margins.append(f"{esc(s)}: {who} {_val(rank, v)} vs {esc(c2)} {_val(rank, v2)}"
                           f"{ratio}")
        else:
            margins.append(f"{esc(s)}: {who} {_val(rank, v)}, the only one that qualifies")
    out = []
    if wins:
        order = sorted(wins, key=lambda c: -len(wins[c]))
        top = order[0]
        head = (f"<b>{esc(top)}</b> is best in {len(wins[top])} of {len(scen)} scenarios"
                + ("" if len(order) == 1 else
                   "; " + ", ".join(f"{esc(c)} in {len(wins[c])}" for c in order[1:])) + ".")
        cost = _cost_sentence(top, group, summ, per_run, runs, ctrls)
        out.append(f"<p>{head} {cost}</p>")
    else:
        out.append("<p><b>No controller qualifies</b> for best in any scenario of this "
                   "group.</p>")
    items = [f"<li>{m}</li>" for m in margins]
    items += [f"<li>{b}</li>" for b in _failures(group, summ, ctrls)]
    out.append("<ul>" + "".join(items) + "</ul>")
    return "".join(out)


def esc(s) -> str:
    """HTML-escaped text of ``s``.

    Parameters
    ----------
    s : object
        Anything; its ``str``.

    Returns
    -------
    str
    """
    return str(escape(str(s)))


def _cost_sentence(top, group, summ, per_run, runs, ctrls) -> str:
    nom = runs[(runs["perturbation"] == "nominal") & (runs["group"] == group)
               & (runs["status"] == "ok")]
    if not len(nom) or not len(per_run):
        return ""
    pr = per_run.set_index("run_id")
    have = [c for c in ("peak_current_A", "copper_energy_J") if c in pr.columns]
    if not have:
        return ""
    qual = {c for c in ctrls if any(not summ.flags.get((c, s)) for s, _, _ in summ.in_group(group))}
    stats = {}
    for c, g in nom.groupby("controller", sort=False):
        sel = pr.loc[pr.index.intersection(g["run_id"])]
        stats[c] = {m: float(pd.to_numeric(sel[m]).mean()) for m in have}
    if top not in stats:
        return ""
    parts = []
    for m, what in (("peak_current_A", "peak current"), ("copper_energy_J", "copper energy")):
        if m not in have:
            continue
        others = [stats[c][m] for c in stats if c != top and c in qual]
        rng = (f" (other qualifying controllers {fmt(min(others), 3)}–{fmt(max(others), 3)})"
               if others else "")
        parts.append(f"{what} {fmt(stats[top][m], 3)} {unit_of(m)}{rng}")
    return ("Its cost, mean over the group's runs: " + "; ".join(parts) + "."
            if parts else "")


_JOINTS = re.compile(r" \((joints? [0-9, ]+)(?::\s*([^)]*))?\)$")


def _split(words: str) -> tuple[str, list, str]:
    """(what, joints, detail) of a reason's words: ``"did not settle (joints 1, 2: up to
    0.1° off)"`` -> ``("did not settle", ["1", "2"], "up to 0.1° off")``."""
    m = _JOINTS.search(words)
    if not m:
        return words, [], ""
    return words[:m.start()], re.findall(r"\d+", m.group(1)), m.group(2) or ""


def _largest(details: list[str]) -> str:
    """The detail with the largest number in it (the worst case of several)."""
    def top(d):
        xs = [float(x) for x in re.findall(r"\d+(?:\.\d+)?", d)]
        return max(xs) if xs else 0.0
    return max(details, key=top) if details else ""


def _failures(group, summ, ctrls) -> list[str]:
    """One item per controller that cannot be ranked somewhere: each reason with its
    joints and the scenarios where it holds (a limited reference among them, with its
    joints, also where another criterion holds), the worst case's numbers."""
    why: dict[str, dict[str, dict]] = {}
    for s, _, _ in summ.in_group(group):
        for c in ctrls:
            reasons = list(summ.reasons.get((c, s), []))
            if (c, s) in summ.limited and not any(k == "limited" for k, _ in reasons):
                reasons.append(("limited", summ.limited[(c, s)]))
            for crit, words in reasons:
                if crit == "failed":
                    words = f"failed ({words})"
                what, js, detail = _split(words)
                key = re.sub(r"estimated [0-9.]+ s", "estimated @ s", what)
                d = why.setdefault(c, {}).setdefault(key, {"scen": [], "joints": set(),
                                                           "est": [], "detail": []})
                d["scen"].append(s)
                d["est"] += [float(x) for x in re.findall(r"estimated ([0-9.]+) s", words)]
                d["joints"].update(js)
                if detail:
                    d["detail"].append(detail)
    if not why:
        return ["Every controller qualifies in every scenario of the group."]
    out = []
    for c, rs in why.items():
        parts = []
        for r, d in rs.items():
            js = sorted(d["joints"], key=int)
            jt = f" on joint{'s' if len(js) > 1 else ''} {', '.join(js)}" if js else ""
            if d["est"]:
                lo, hi = min(d["est"]), max(d["est"])
                r = r.replace("@", f"{lo:.0f}" if lo == hi else f"{lo:.0f}–{hi:.0f}")
            worst = _largest(d["detail"])
            det = f" ({'worst: ' if len(d['detail']) > 1 else ''}{worst})" if worst else ""
            parts.append(f"{esc(r)}{jt} in {esc(_short(d['scen']))}{esc(det)}")
        out.append(f"not ranked: <b>{esc(c)}</b> — " + "; ".join(parts))
    return out


# ------------------------------------------------------------------ real-time verdict

def converged_col(st: pd.DataFrame) -> str | None:
    """The column of the per-call statistics that says whether a call converged.

    Parameters
    ----------
    st : DataFrame

    Returns
    -------
    str or None
    """
    return next((c for c in ("success", "ok", "converged") if c in st), None)


def _percentiles(g: pd.DataFrame) -> dict:
    """p50/p95/p99 [ms] of each time column of the calls ("—" where not reported)."""
    row = {}
    for col, key in (("time_s", "total"), ("feedback_time_s", "fb"), ("prep_time_s", "prep"),
                     ("cpu_time_s", "cpu")):
        if col in g:
            ms = g[col].to_numpy(dtype=float) * 1e3
            row[key] = [fmt(np.percentile(ms, q), 3) for q in (50, 95, 99)]
        else:
            row[key] = [DASH] * 3
    return row


def realtime_verdict(g: pd.DataFrame, b: float) -> tuple[bool, str]:
    """Whether a controller's calls meet its budget, and the words.

    It meets the budget only when the p99 of a call is within the sample period ``b``,
    no call takes over 2 ``b``, no call fell back (``fallback``) and every call
    converged; otherwise the words say which of these fails, with the numbers. The
    CPU time of a call is read where the controller reports it, else the wall time.

    Parameters
    ----------
    g : DataFrame
        The controller's calls (``time_s`` and optionally ``cpu_time_s``,
        ``feedback_time_s``, ``fallback`` and a converged column).
    b : float
        The sample period [s].

    Returns
    -------
    tuple
        ``(meets, words)``.
    """
    basis = "cpu_time_s" if "cpu_time_s" in g else "time_s"
    what = "CPU time" if basis == "cpu_time_s" else "wall time"
    tot = g[basis].to_numpy(dtype=float)
    p99, top = float(np.percentile(tot, 99)), float(tot.max())
    fails = []
    if p99 > b:
        fails.append(f"p99 {p99 * 1e3:.3g} ms ({p99 / b:.2g}× the sample period)")
    n2 = int(np.sum(tot > 2 * b))
    if n2:
        fails.append(f"{n2} call{'s' if n2 > 1 else ''} over 2× the sample period (max "
                     f"{top * 1e3:.3g} ms)")
    nfb = int((g["fallback"].to_numpy(dtype=float) > 0).sum()) if "fallback" in g else 0
    if nfb:
        fails.append(f"{nfb} fallback call{'s' if nfb > 1 else ''}")
    ok = converged_col(g)
    bad = int((~g[ok].astype(bool)).sum()) if ok else 0
    if bad:
        fails.append(f"{bad} call{'s' if bad > 1 else ''} not converged "
                     f"({100 * bad / len(g):.2g} %)")
    over = 100 * float(np.mean(tot > b))
    if not fails:
        return True, (f"meets the {b * 1e3:g} ms budget ({what}): p99 {p99 * 1e3:.3g} ms, max "
                      f"{top * 1e3:.3g} ms, {over:.3g} % of the calls over, no fallback"
                      + ("" if ok else "; convergence not reported"))
    v = f"does NOT meet the {b * 1e3:g} ms budget ({what}): " + "; ".join(fails)
    if "feedback_time_s" in g and p99 > b:
        fb99 = np.percentile(g["feedback_time_s"].to_numpy(dtype=float), 99)
        if fb99 <= b:
            v += (f"; its feedback phase alone (p99 {fb99 * 1e3:.3g} ms) fits, with the "
                  "preparation run after the duty cycles are applied")
    return False, v


def qp_speed(g: pd.DataFrame, build: str | None) -> str | None:
    """The QP solver's build and its time per iteration over a controller's calls, in
    words (None without a build or without QP statistics).

    Parameters
    ----------
    g : DataFrame
        The controller's calls (``qp_time_s`` [s] and ``iterations``; the calls that
        IPOPT solved left out: :func:`spinectl.mpc.qp_time_per_iteration`).
    build : str or None
        The build (:func:`spinectl.sweep._describe.qp_build`).

    Returns
    -------
    str or None
    """
    if not build or "qp_time_s" not in g or "iterations" not in g:
        return None
    per = qp_time_per_iteration(g)
    return f"{build}, {per * 1e3:.2g} ms an iteration" if np.isfinite(per) else None


def realtime_rows(st: pd.DataFrame, budgets: dict, qp_builds: dict | None = None
                  ) -> list[dict]:
    """The real-time verdict of every Python-side controller.

    Per controller: percentiles (p50/p95/p99) of the wall time of a call (total,
    feedback, preparation) [ms], of its CPU time where reported, the share of calls
    over the sample period and the verdict (:func:`realtime_verdict`); a verdict that
    fails names the controller's QP build and its time per iteration
    (:func:`qp_speed`), which the solve times scale with.

    Parameters
    ----------
    st : DataFrame
        One row per call (``controller``, ``run_id``, ``time_s`` [s], ...).
    budgets : dict
        Controller -> sample period [s] (or None).
    qp_builds : dict, optional
        Controller -> the build its QPs ran on, in words.

    Returns
    -------
    list of dict
        One row per controller for the page (``meets``: bool, or None without a sample
        period).
    """
    rows = []
    for c, g in st.groupby("controller", sort=False):
        b = budgets.get(c)
        row = {"controller": c, "calls": len(g), "runs": g["run_id"].nunique(),
               "budget": fmt(b * 1e3, 3) if b else DASH, **_percentiles(g)}
        basis = "cpu_time_s" if "cpu_time_s" in g else "time_s"
        row["over_wall"] = fmt(100 * float(np.mean(g["time_s"] > b)), 3) if b else DASH
        row["over"] = fmt(100 * float(np.mean(g[basis] > b)), 3) if b else DASH
        if b:
            row["meets"], row["verdict"] = realtime_verdict(g, b)
            qp = qp_speed(g, (qp_builds or {}).get(c))
            if qp and not row["meets"]:
                row["verdict"] += f"; its QPs: {qp}"
        else:
            row["meets"], row["verdict"] = None, "no sample period known"
        rows.append(row)
    return rows


# ------------------------------------------------------------------ controllers

def _unpickle(info):
    proto = getattr(info, "prototype", None)
    if proto is None:
        return None
    try:
        return pickle.loads(proto)
    except Exception:  # noqa: BLE001 - e.g. a compiled library missing here: no details
        return None


def describe(name: str, info) -> dict:
    """What a controller is, for the controllers table: what its build recorded
    (``details``, kept in the cache), else read from the pickled controller.

    Parameters
    ----------
    name : str
        The controller's name.
    info : ControllerInfo
        Its build outcome.

    Returns
    -------
    dict
        architecture, schedule, design_load, gains, certificate, mpc, preview ("—"
        where the controller does not say).
    """
    details = getattr(info, "details", None)
    return dict(details) if details else describe_controller(_unpickle(info))


def controller_label(name: str, desc: dict) -> str:
    """A controller's name with its preview status where it has one.

    Parameters
    ----------
    name : str
    desc : dict
        Its :func:`describe`.

    Returns
    -------
    str
    """
    p = desc.get("preview")
    if p is None:
        return name
    return f"{name} ({'no preview' if p == 'no' else 'with preview'})"
