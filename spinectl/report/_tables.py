"""The report's tables: runs and metrics frames, per-run values over every joint, the
summary with its ranking rules, and the Table III power table."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..metrics import aggregate_joints
from ..sweep import FAILED, NOT_RUN, RUN_COLS, SweepFrames, SweepResult

#: Rank metric of a scenario entry without ``rank_by`` (lower is better), by kind:
#: the steady input power for the Table III holds, the settling time otherwise.
DEFAULT_RANK = {"table3": "run_steady_power_W", "": "settling_time_s"}
#: A run whose steady-state error exceeds this [deg] on any joint is "off target" and
#: cannot be the best.
TOLERANCE_DEG = 0.1
#: Per-joint flags: any of them on any joint removes "best" (column -> words).
FLAG_COLS = {"chattering": "chattering", "limit_cycle": "limit cycle",
             "growing_envelope": "growing envelope"}
#: Words of the mark of a run whose reference a governor limited (``reference_limited``).
LIMITED_WORDS = "reference limited to the certified envelope"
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


def run_values(met: pd.DataFrame) -> pd.DataFrame:
    """One row per run: the active joint's metrics, or their joint-aggregate when the
    scenario moves every joint (active joint 0; :func:`spinectl.metrics.aggregate_joints`),
    plus what every joint says.

    * ``held_error_max_rad``: max |theta - ref| over the final part on the held joints
      (the joints other than the stepped one; every joint of an all-joint scenario),
      and ``worst_joint``, the joint where it is largest;
    * ``flags``: the flags raised on any joint, with the joints (e.g.
      ``"growing envelope (joint 2)"``); the flag columns are true when any joint
      raises them; ``off_target_rad``: the largest |steady-state error| of any joint;
    * ``reference_limited``: a governor limited the reference of some joint to its
      certified envelope (False when the runs do not say), and ``limited``: those
      words with the joints (e.g. ``"reference limited to the certified envelope
      (joint 5)"``, "" when not limited); a mark beside the flags, not one of them.

    Parameters
    ----------
    met : DataFrame
        One row per run and joint (``metrics`` of :func:`frames`).

    Returns
    -------
    DataFrame
    """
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
            row["worst_joint"] = int(held["joint"].to_numpy()[np.nanargmax(np.where(ok, he,
                                                                                    -1))])
        flags = []
        for c, words in FLAG_COLS.items():
            if c in g:
                js = [int(j) for j in g.loc[g[c].astype(bool), "joint"]]
                row[c] = bool(js)
                if js:
                    flags.append(f"{words} (joint{'s' if len(js) > 1 else ''} "
                                 f"{', '.join(map(str, js))})")
        row["flags"] = "; ".join(flags)
        row["reference_limited"], row["limited"] = _limited_mark(g)
        if "steady_state_error_rad" in g:
            e = np.abs(g["steady_state_error_rad"].to_numpy(dtype=float))
            row["off_target_rad"] = float(np.nanmax(e)) if np.isfinite(e).any() else np.nan
        out.append(row)
    return pd.DataFrame(out)


def _truthy(values: pd.Series) -> np.ndarray:
    """Booleans of a column that may hold NaN (a run from before the column): NaN is
    false."""
    return pd.to_numeric(values, errors="coerce").fillna(0).to_numpy(dtype=float) > 0.5


def _limited_mark(g: pd.DataFrame) -> tuple[bool, str]:
    """(limited, words with the joints) of one run's rows (one per joint)."""
    if "reference_limited_frac" in g:
        frac = pd.to_numeric(g["reference_limited_frac"], errors="coerce").fillna(0.0)
        js = [int(j) for j in g.loc[frac.to_numpy() > 0, "joint"]]
    else:
        js = []
    limited = bool(js) or ("reference_limited" in g and bool(_truthy(g["reference_limited"])
                                                               .any()))
    if not limited:
        return False, ""
    where = f" (joint{'s' if len(js) > 1 else ''} {', '.join(map(str, js))})" if js else ""
    return True, LIMITED_WORDS + where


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
        ``(controller, scenario)`` -> "" or one of: "not run" (with ``notes`` saying
        why), "failed", "flagged" (a joint chatters, has a limit cycle or a growing
        envelope), "did not settle", "off target", "limited" (none of those, but a
        governor limited the reference to its certified envelope).
    best : dict
        Scenario -> the best controllers (empty: none qualifies).
    notes : dict
        ``(controller, scenario)`` -> detail text.
    held : dict
        ``(controller, scenario)`` -> largest held-joint error [rad].
    unsettled : set
        ``(controller, scenario)`` pairs that did not settle.
    limited : dict
        ``(controller, scenario)`` -> the words of the limited mark (e.g. "reference
        limited to the certified envelope (joint 5)"), for every cell with a limited
        run, whatever its flag.
    frame : DataFrame
        The summary as a table (``summary.csv``).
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
    """The summary of the nominal runs (mean over seeds, a flag of any seed counts).

    A cell is flagged (and cannot be "best") when the run did not run or failed, when
    any joint chatters, has a limit cycle or a growing envelope, when the rank metric
    is a settling time and the stepped joint did not settle, or when the steady-state
    error of any joint exceeds ``tolerance_deg``; a run with none of those whose
    reference a governor limited to the certified envelope (``reference_limited``) is
    flagged "limited": it did not make the requested move (its errors are against the
    reference it could reach), so it is never the best. Every cell with a limited run
    is in :attr:`Summary.limited` whatever its flag.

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
    values, flags, notes, held, rows = {}, {}, {}, {}, []
    unsettled_set: set = set()
    limited: dict = {}
    pr = per_run.set_index("run_id") if len(per_run) else None
    tol = np.deg2rad(tolerance_deg)
    for (c, s), g in nom.groupby(["controller", "scenario"], sort=False):
        rank = g["rank_by"].iloc[0]
        if (g["status"] == NOT_RUN).any():
            flags[(c, s)], values[(c, s)] = NOT_RUN, np.nan
            notes[(c, s)] = g.loc[g["status"] == NOT_RUN, "error"].iloc[0]
            continue
        if (g["status"] != "ok").any() or pr is None:
            flags[(c, s)], values[(c, s)] = FAILED, np.nan
            notes[(c, s)] = g.loc[g["status"] != "ok", "error"].iloc[0] if len(g) else ""
            continue
        sel = pr.loc[g["run_id"]]
        v = float(pd.to_numeric(sel[rank], errors="coerce").mean()) if rank in sel else np.nan
        values[(c, s)] = v
        if "held_error_max_rad" in sel:
            held[(c, s)] = float(pd.to_numeric(sel["held_error_max_rad"]).max())
        joint_flags = [f for f in sel.get("flags", pd.Series(dtype=str)) if f]
        err = float(pd.to_numeric(sel["off_target_rad"]).max()) if "off_target_rad" in sel \
            else 0.0
        unsettled = ("did_not_settle" in sel and rank == "settling_time_s"
                     and sel["did_not_settle"].astype(bool).any())
        if unsettled:
            unsettled_set.add((c, s))
        marks = [m for m in sel.get("limited", pd.Series(dtype=str)) if isinstance(m, str) and m]
        if marks:
            limited[(c, s)] = "; ".join(dict.fromkeys(marks))
        if joint_flags:
            flags[(c, s)] = "flagged"
            notes[(c, s)] = "; ".join(dict.fromkeys(joint_flags))
        elif unsettled:
            flags[(c, s)] = "did not settle"
        elif np.isfinite(err) and err > tol:
            flags[(c, s)] = "off target"
            notes[(c, s)] = f"steady-state error {np.rad2deg(err):.3g} deg"
        elif marks:
            flags[(c, s)] = "limited"
        else:
            flags[(c, s)] = ""
    best = {s: best_of(values, flags, controllers, s) for s, _, _ in scen}
    for c in controllers:
        for s, rank, grp in scen:
            if (c, s) in values:
                rows.append({"controller": c, "scenario": s, "group": grp, "rank_by": rank,
                             "value": values[(c, s)], "flag": flags[(c, s)],
                             "detail": notes.get((c, s), ""),
                             "held_error_max_rad": held.get((c, s), np.nan),
                             "limited": limited.get((c, s), ""), "best": c in best[s]})
    return Summary(controllers, scen, values, flags, best, notes, held, unsettled_set,
                   limited, pd.DataFrame(rows))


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
        ``(table, power column, flags, lengths)``: the power [W] per controller (rows)
        and angle [deg] (columns), the column it was read from, ``(controller, angle)``
        -> flags and -> run length [s]; None without such runs.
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
                    flags=[_with_limited(pr.loc[r]) for r in nom["run_id"]])
    tab = df.pivot_table(index="controller", columns="angle_deg", values="power_W",
                         aggfunc="mean", sort=False)
    tab = tab.reindex(columns=sorted(tab.columns))
    flags = {(r.controller, r.angle_deg): r.flags for r in df.itertuples() if r.flags}
    length = {(r.controller, r.angle_deg): r.duration_s for r in df.itertuples()}
    return tab, col, flags, length


def _with_limited(row: pd.Series) -> str:
    """A run's flags and its limited mark, in one text ("" when neither)."""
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
