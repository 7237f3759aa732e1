"""The report's tables: runs and metrics frames, per-run values over every joint, the
summary with its ranking rules, and the Table III power table."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..metrics import aggregate_joints
from ..sweep import FAILED, NOT_RUN, RUN_COLS, SweepFrames, SweepResult
from ._qualify import CRITERIA, FLAG_COLS, STEADY, joints_text, judge_run, limited_mark, outcome

#: Rank metric of a scenario entry without ``rank_by`` (lower is better), by kind:
#: the steady input power for the Table III holds, the settling time otherwise.
DEFAULT_RANK = {"table3": "run_steady_power_W", "": "settling_time_s"}
#: A run whose steady-state error exceeds this [deg] on any joint is "off target" and
#: cannot be the best.
TOLERANCE_DEG = 0.1
#: Sourced: Table III measured steady input power at 0, 1, 2, 3, 4 deg [W].
PAPER_TABLE3_W = (3.905, 5.278, 6.400, 5.637, 4.189)


def frames(res: SweepResult) -> SweepFrames:
    """The tables of a sweep (:meth:`~spinectl.sweep.SweepResult.to_frames`) with every
    run's rank metric resolved.

    Parameters
    ----------
    res : SweepResult

    Returns
    -------
    SweepFrames
        ``runs`` (one row per run; ``status`` is ``ok``, ``failed`` or ``not run``;
        ``rank_by`` is the entry's or :data:`DEFAULT_RANK` of its kind), ``metrics``
        (one row per run and joint) and ``scenarios`` (one row per scenario).
    """
    fr = res.to_frames()
    if len(fr.runs):
        fr.runs["rank_by"] = [r or DEFAULT_RANK.get(k, DEFAULT_RANK[""])
                              for r, k in zip(fr.runs["rank_by"], fr.runs["kind"], strict=True)]
    return fr


def run_values(met: pd.DataFrame, series: dict | None = None, durations: dict | None = None,
               stop_rad: float | None = None, tolerance_deg: float = TOLERANCE_DEG
               ) -> pd.DataFrame:
    """One row per run: the active joint's metrics, or their joint-aggregate when the
    scenario moves every joint (active joint 0; :func:`spinectl.metrics.aggregate_joints`),
    plus what every joint says and whether the run qualifies.

    * ``held_error_max_rad``: max |theta - ref| over the final part on the held joints
      (the joints other than the stepped one; every joint of an all-joint scenario),
      and ``worst_joint``, the joint where it is largest;
    * ``flags``: the flags raised on any joint, with the joints (e.g.
      ``"growing envelope (joint 2)"``); the flag columns are true when any joint
      raises them; ``off_target_rad``: the largest |steady-state error| of any joint;
    * ``reference_limited``: a governor limited the reference of some joint to its
      certified envelope (False when the runs do not say), and ``limited``: those
      words with the joints (e.g. ``"reference limited to the certified envelope
      (joint 5)"``, "" when not limited); a mark beside the flags, not one of them;
    * the qualification (:func:`spinectl.report._qualify.judge_run`): ``qualifies``,
      ``why_not``, ``criterion`` (the most severe criterion it fails), ``settled``
      (every joint), ``hold_p2p_max_rad`` and ``hold_dev_max_rad``, and ``reasons``
      (a list; not a CSV column).

    Parameters
    ----------
    met : DataFrame
        One row per run and joint (``metrics`` of :func:`frames`).
    series : dict, optional
        run_id -> the run's time series (its min/max envelope): the settling of every
        joint is judged from it; without it, from the per-joint metrics.
    durations : dict, optional
        run_id -> the run's length [s].
    stop_rad : float, optional
        The end stops' angle [rad].
    tolerance_deg : float
        The largest steady-state error on target [deg].

    Returns
    -------
    DataFrame
    """
    if not len(met):
        return met
    metric_cols = [c for c in met.columns if c not in RUN_COLS]
    series, durations = series or {}, durations or {}
    out = []
    for rid, g in met.groupby("run_id", sort=False):
        row = _shown_values(g, metric_cols)
        row.update(_joint_marks(g))
        row.update(judge_run(g, series.get(rid), durations.get(rid), stop_rad, tolerance_deg))
        out.append(row)
    return pd.DataFrame(out)


def _shown_values(g: pd.DataFrame, metric_cols: list) -> dict:
    """A run's labels and the shown joint's metrics (or every joint's aggregate)."""
    aj = int(g["active_joint"].iloc[0])
    row = {c: g[c].iloc[0] for c in RUN_COLS if c in g.columns and c != "joint"}
    if aj > 0 and (g["joint"] == aj).any():
        sel = g[g["joint"] == aj].iloc[0]
        row.update({c: sel[c] for c in metric_cols})
        row["shown_joint"] = str(aj)
        held = g[g["joint"] != aj]
    else:
        for c in metric_cols:
            num = pd.api.types.is_numeric_dtype(g[c]) or g[c].dtype == bool
            row[c] = aggregate_joints(c, g[c]) if num else g[c].iloc[0]
        row["shown_joint"] = "all"
        held = g
    if "held_error_max_rad" in g and len(held):
        he = held["held_error_max_rad"].to_numpy(dtype=float)
        ok = np.isfinite(he)
        row["held_error_max_rad"] = float(he[ok].max()) if ok.any() else np.nan
        row["worst_joint"] = int(held["joint"].to_numpy()[np.nanargmax(np.where(ok, he, -1))])
    return row


def _joint_marks(g: pd.DataFrame) -> dict:
    """The flags of every joint (with the joints), the limited mark and the largest
    steady-state error of a run's rows."""
    row, flags = {}, []
    for c, words in FLAG_COLS.items():
        if c in g:
            js = [int(j) for j in g.loc[g[c].astype(bool), "joint"]]
            row[c] = bool(js)
            if js:
                flags.append(f"{words} ({joints_text(js)})")
    row["flags"] = "; ".join(flags)
    row["reference_limited"], row["limited"] = limited_mark(g)
    if "steady_state_error_rad" in g:
        e = np.abs(g["steady_state_error_rad"].to_numpy(dtype=float))
        row["off_target_rad"] = float(np.nanmax(e)) if np.isfinite(e).any() else np.nan
    return row


@dataclass
class Summary:
    """The summary: rank metric per controller (rows) and scenario (columns).

    Parameters
    ----------
    controllers : list of str
    scenarios : list of tuple
        ``(scenario name, rank metric, group)``.
    values : dict
        ``(controller, scenario)`` -> the rank metric (mean over seeds; NaN when
        undefined).
    flags : dict
        ``(controller, scenario)`` -> "" (it qualifies) or the most severe criterion it
        fails (:data:`~spinectl.report._qualify.CRITERIA`): "not run" (with ``notes``
        saying why), "failed", "flagged" (a joint chatters, has a limit cycle or a
        growing envelope), "stop contact", "did not settle", "off target", "limited"
        (a governor limited the reference to its certified envelope).
    best : dict
        Scenario -> the best controllers (empty: none qualifies).
    notes : dict
        ``(controller, scenario)`` -> detail text: every reason it does not qualify
        (the error of a run that failed or was not run).
    held : dict
        ``(controller, scenario)`` -> largest held-joint error [rad].
    unsettled : set
        ``(controller, scenario)`` pairs that did not settle.
    limited : dict
        ``(controller, scenario)`` -> the words of the limited mark (e.g. "reference
        limited to the certified envelope (joint 5)"), for every cell with a limited
        run, whatever its flag.
    hidden : set
        ``(controller, scenario)`` pairs whose rank metric is a steady quantity of a run
        that did not settle: shown as "did not settle", NaN in ``summary.csv``.
    reasons : dict
        ``(controller, scenario)`` -> every reason it does not qualify, ``(criterion,
        words)`` (empty when it qualifies).
    frame : DataFrame
        The summary as a table (``summary.csv``: the rank metric, flag, detail, best,
        ``qualifies`` and ``why_not``).
    """

    controllers: list
    scenarios: list  # (scenario name, rank metric, group)
    values: dict  # (controller, scenario) -> value of the rank metric (mean over seeds)
    flags: dict  # (controller, scenario) -> "" or the reason it cannot be best
    best: dict  # scenario -> list of the best controllers (empty: none qualifies)
    notes: dict = field(default_factory=dict)  # (controller, scenario) -> detail text
    held: dict = field(default_factory=dict)  # (controller, scenario) -> held error [rad]
    unsettled: set = field(default_factory=set)  # (controller, scenario): did not settle
    limited: dict = field(default_factory=dict)  # (controller, scenario) -> limited mark
    hidden: set = field(default_factory=set)  # (controller, scenario): steady value held back
    reasons: dict = field(default_factory=dict)  # (controller, scenario) -> [(criterion, words)]
    frame: pd.DataFrame = field(default=None, repr=False)

    def groups(self) -> list[str]:
        """The summary's groups, in spec order.

        Returns
        -------
        list of str
        """
        return list(dict.fromkeys(g for _, _, g in self.scenarios))

    def in_group(self, group: str) -> list:
        """The scenarios of one group.

        Parameters
        ----------
        group : str

        Returns
        -------
        list of tuple
            ``(scenario name, rank metric, group)``.
        """
        return [s for s in self.scenarios if s[2] == group]


def best_of(values: dict, flags: dict, controllers, scenario, rtol: float = 1e-9) -> list:
    """The best controllers of one scenario.

    The lowest finite value among the runs without a flag (not run, failed, any
    joint flagged, did not settle, off target, reference limited); several when they
    tie. A controller without a value for the scenario (it did not run it) is never
    the best.

    Parameters
    ----------
    values : dict
        ``(controller, scenario)`` -> value of the rank metric.
    flags : dict
        ``(controller, scenario)`` -> "" or the reason it cannot be best.
    controllers : iterable of str
    scenario : str
    rtol : float
        Relative tolerance of a tie.

    Returns
    -------
    list of str
        Empty when none qualifies.
    """
    ok = [(c, values.get((c, scenario))) for c in controllers
          if (c, scenario) in values and not flags.get((c, scenario))
          and values.get((c, scenario)) is not None and np.isfinite(values[(c, scenario)])]
    if not ok:
        return []
    low = min(v for _, v in ok)
    return [c for c, v in ok if v <= low + rtol * max(abs(low), 1e-300)]


def summary(runs: pd.DataFrame, per_run: pd.DataFrame,
            tolerance_deg: float = TOLERANCE_DEG) -> Summary:
    """The summary of the nominal runs (mean over seeds; a reason of any seed counts).

    One rule for every group and rank metric (:mod:`spinectl.report._qualify`): a cell
    qualifies (and may be "best") only when every seed's run ran to its end, no joint
    raised a flag, it touched no end stop (unless meant to), every joint settled (from
    the run's series: in the band over the final dwell, at most 0.1 deg peak-to-peak
    over the last second, not growing), every joint's steady-state error is within
    ``tolerance_deg`` and no governor limited its reference. The cell's flag is the most
    severe criterion that fails (:data:`~spinectl.report._qualify.CRITERIA`), its note
    every reason. A steady rank metric (steady power, steady error) of a cell that did
    not settle is held back (:attr:`Summary.hidden`; NaN in ``summary.csv``). Every
    cell with a limited run is in :attr:`Summary.limited` whatever its flag.

    Parameters
    ----------
    runs : DataFrame
        One row per run (``runs`` of :func:`frames`).
    per_run : DataFrame
        One row per run (:func:`run_values`).
    tolerance_deg : float
        The largest steady-state error on target [deg].

    Returns
    -------
    Summary
    """
    nom = runs[runs["perturbation"] == "nominal"]
    controllers = list(dict.fromkeys(nom["controller"]))
    scen = list(dict.fromkeys(zip(nom["scenario"], nom["rank_by"], nom["group"], strict=True)))
    summ = Summary(controllers, scen, {}, {}, {})
    pr = per_run.set_index("run_id") if len(per_run) else None
    for (c, s), g in nom.groupby(["controller", "scenario"], sort=False):
        _fill_cell(summ, (c, s), g, pr, tolerance_deg)
    summ.best = {s: best_of(summ.values, summ.flags, controllers, s) for s, _, _ in scen}
    rows = []
    for c in controllers:
        for s, rank, grp in scen:
            k = (c, s)
            if k in summ.values:
                rows.append({"controller": c, "scenario": s, "group": grp, "rank_by": rank,
                             "value": np.nan if k in summ.hidden else summ.values[k],
                             "flag": summ.flags[k], "detail": summ.notes.get(k, ""),
                             "held_error_max_rad": summ.held.get(k, np.nan),
                             "limited": summ.limited.get(k, ""), "best": c in summ.best[s],
                             "qualifies": not summ.flags[k],
                             "why_not": summ.notes.get(k, "") if summ.flags[k] else ""})
    summ.frame = pd.DataFrame(rows)
    return summ


def _fill_cell(summ: Summary, key: tuple, g: pd.DataFrame, pr, tolerance_deg: float) -> None:
    """One cell of the summary from its runs (one per seed)."""
    rank = g["rank_by"].iloc[0]
    bad = g[g["status"] != "ok"]
    if len(bad) or pr is None:
        status = NOT_RUN if (g["status"] == NOT_RUN).any() else FAILED
        err = bad.loc[bad["status"] == status, "error"]
        note = str(err.iloc[0]) if len(err) else ""
        summ.flags[key], summ.values[key], summ.notes[key] = status, np.nan, note
        summ.reasons[key] = [(status, note or status)]
        return
    sel = pr.loc[g["run_id"]]
    summ.values[key] = (float(pd.to_numeric(sel[rank], errors="coerce").mean())
                        if rank in sel else np.nan)
    if "held_error_max_rad" in sel:
        summ.held[key] = float(pd.to_numeric(sel["held_error_max_rad"]).max())
    reasons = _over_seeds([_reasons_of(row, tolerance_deg) for _, row in sel.iterrows()])
    out = outcome(reasons)
    summ.flags[key], summ.notes[key] = out["criterion"], out["why_not"]
    summ.reasons[key] = out["reasons"]
    if any(c == "did not settle" for c, _ in out["reasons"]):
        summ.unsettled.add(key)
        if rank in STEADY:
            summ.hidden.add(key)
    marks = [m for m in sel.get("limited", pd.Series(dtype=str)) if isinstance(m, str) and m]
    if marks:
        summ.limited[key] = "; ".join(dict.fromkeys(marks))


def _reasons_of(row: pd.Series, tolerance_deg: float) -> list:
    """A run's reasons (:func:`run_values`' ``reasons``, off target judged at
    ``tolerance_deg``); from its flags and settling alone for a row without them."""
    have = row.get("reasons")
    if isinstance(have, list | tuple):
        out = list(have)
    else:
        out = [("flagged", f) for f in str(row.get("flags") or "").split("; ") if f]
        if bool(row.get("did_not_settle", False)):
            out.append(("did not settle", "did not settle"))
        if isinstance(row.get("limited"), str) and row["limited"]:
            out.append(("limited", row["limited"]))
    err = row.get("off_target_rad", np.nan)
    off = err is not None and np.isfinite(err) and err > np.deg2rad(tolerance_deg)
    if not off:
        out = [r for r in out if r[0] != "off target"]
    elif not any(r[0] == "off target" for r in out):
        out.append(("off target", f"off target ({np.rad2deg(err):.2g}° steady-state error)"))
    return sorted(out, key=lambda r: CRITERIA.index(r[0]))


def _over_seeds(per_seed: list[list]) -> list:
    """The reasons of a cell from those of its seeds: one per criterion and kind (the
    words before their numbers), the first seed's words, with how many seeds it holds
    in when that is not every one (or more than one)."""
    seen: dict = {}
    for rs in per_seed:
        for crit, words in rs:
            key = (crit, words.split(" (")[0])
            if key not in seen:
                seen[key] = [crit, words, 0]
            seen[key][2] += 1
    n = len(per_seed)
    return [(c, w if n == 1 else f"{w} [{k} of {n} seeds]") for c, w, k in seen.values()]


def table3(runs: pd.DataFrame, per_run: pd.DataFrame):
    """Table III-style steady input power of the nominal ``table3`` runs.

    Parameters
    ----------
    runs : DataFrame
        One row per run (``runs`` of :func:`frames`).
    per_run : DataFrame
        One row per run (:func:`run_values`).

    Returns
    -------
    tuple or None
        ``(table, power column, reasons, lengths, settled)``: the power [W] per
        controller (rows) and angle [deg] (columns), the column it was read from,
        ``(controller, angle)`` -> why the run does not qualify ("" or absent when it
        does), -> run length [s] and -> whether every joint settled (a power that is
        not steady is not a Table III figure); None without such runs.
    """
    nom = runs[(runs["perturbation"] == "nominal") & (runs["kind"] == "table3")
               & (runs["status"] == "ok")]
    if not len(nom) or not len(per_run):
        return None
    col = power_col(per_run.columns)
    if col is None:
        return None
    pr = per_run.set_index("run_id")
    df = nom.assign(power_W=[float(pr.loc[r, col]) for r in nom["run_id"]],
                    why=[_why_not(pr.loc[r]) for r in nom["run_id"]],
                    settled=[bool(pr.loc[r].get("settled", True)) for r in nom["run_id"]])
    tab = df.pivot_table(index="controller", columns="angle_deg", values="power_W",
                         aggfunc="mean", sort=False)
    tab = tab.reindex(columns=sorted(tab.columns))
    why = {(r.controller, r.angle_deg): r.why for r in df.itertuples() if r.why}
    length = {(r.controller, r.angle_deg): r.duration_s for r in df.itertuples()}
    settled: dict = {}
    for r in df.itertuples():
        key = (r.controller, r.angle_deg)
        settled[key] = settled.get(key, True) and r.settled
    return tab, col, why, length, settled


def _why_not(row: pd.Series) -> str:
    """Why a run does not qualify ("" when it does): its ``why_not``, else its flags and
    limited mark."""
    w = row.get("why_not")
    if isinstance(w, str):
        return w
    parts = [row.get("flags", ""), row.get("limited", "")]
    return "; ".join(p for p in parts if isinstance(p, str) and p)


def power_col(cols) -> str | None:
    """The steady input power column of a per-run table.

    Parameters
    ----------
    cols : iterable of str
        Its columns.

    Returns
    -------
    str or None
    """
    for c in ("run_steady_power_W", "steady_power_W", "steady_input_power_W", "power_W"):
        if c in cols:
            return c
    cands = [c for c in cols if "power" in c and c.endswith("_W")]
    return cands[0] if cands else None
