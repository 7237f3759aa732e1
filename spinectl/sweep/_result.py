"""A finished sweep: :class:`SweepResult` (the plan, one result per run, how each was
obtained) and the tables it hands over (:class:`SweepFrames`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pandas as pd

from ..params import SpineParams
from ._plan import Plan, Task
from ._spec import SweepSpec
from ._worker import TaskResult

#: Run states of :meth:`SweepResult.to_frames` besides "ok".
NOT_RUN, FAILED = "not run", "failed"


def _failed(r: TaskResult) -> bool:
    """Whether a run's outcome is a failure (a run left out as too slow is not one)."""
    return bool(r.error) and r.error_kind != "too-slow"


class SweepFrames(NamedTuple):
    """The tables of a finished sweep (see :meth:`SweepResult.to_frames`).

    Parameters
    ----------
    runs : DataFrame
        One row per run.
    metrics : DataFrame
        One row per run and joint.
    scenarios : DataFrame
        One row per scenario.
    """

    runs: pd.DataFrame
    metrics: pd.DataFrame
    scenarios: pd.DataFrame


#: Columns of :attr:`SweepFrames.metrics` that describe the run, not a metric (in this
#: order, first).
RUN_COLS = ("run_id", "controller", "scenario", "group", "kind", "perturbation", "pert_kind",
            "pert_value", "seed", "joint", "active_joint", "sensitivity")


@dataclass
class SweepResult:
    """A finished sweep: the plan, one result per task and how it was obtained.

    Parameters
    ----------
    plan : Plan
        What the spec expanded to.
    results : dict
        Task key -> :class:`TaskResult`, in plan order.
    controllers : dict
        Controller name -> :class:`ControllerInfo`.
    computed, cached : list of str
        Keys of the tasks computed by this call and of those loaded from the cache.
    executor : str
        Where the runs ran.
    wall_s : float
        Wall time of the sweep [s].
    prepare_wall_s : float
        Wall time until every controller was built [s].
    started : str
        Local time the sweep started.
    """

    plan: Plan
    results: dict  # key -> TaskResult
    controllers: dict  # name -> ControllerInfo
    computed: list  # keys computed by this call
    cached: list  # keys loaded from the cache
    executor: str
    wall_s: float
    prepare_wall_s: float = 0.0
    started: str = ""

    @property
    def spec(self) -> SweepSpec:
        """The spec that was run."""
        return self.plan.spec

    @property
    def params(self) -> SpineParams:
        """The nominal parameters (the plant of the nominal runs; every controller is
        designed on them)."""
        return self.plan.params

    @property
    def notes(self) -> list[str]:
        """Notes of the plan for the report (e.g. controllers not available here)."""
        return list(self.plan.notes)

    def tasks(self) -> list[Task]:
        """Tasks of controllers that could be built, in plan order.

        Returns
        -------
        list of Task
        """
        return [t for t in self.plan.tasks if t.key in self.results]

    def failures(self) -> list[str]:
        """What went wrong, one line each: controllers that could not be built first,
        then failed runs (in plan order); runs left out as too slow are not failures.

        Returns
        -------
        list of str
            ``controller NAME: ERROR`` and ``run RUN_ID: ERROR`` lines.
        """
        out = [f"controller {name}: {info.error}" for name, info in self.controllers.items()
               if info.error]
        out += [f"run {r.run_id}: {r.error}" for r in self.results.values() if _failed(r)]
        return out

    def failure_summary(self) -> str | None:
        """One line saying how many runs failed and how many controllers could not be
        built, with the first failure's message (None when nothing failed).

        Returns
        -------
        str or None
        """
        bad_ctrl = sum(1 for i in self.controllers.values() if i.error)
        bad_runs = sum(1 for r in self.results.values() if _failed(r))
        if not bad_ctrl and not bad_runs:
            return None
        parts = [f"{bad_runs} of {len(self.results)} runs failed"]
        if bad_ctrl:
            parts.append(f"{bad_ctrl} controller{'s' if bad_ctrl > 1 else ''} could not be "
                         "built")
        return f"{', '.join(parts)}; first: {self.failures()[0]}"

    def to_frames(self) -> SweepFrames:
        """The sweep's tables, one row per run (in plan order).

        Returns
        -------
        SweepFrames
            ``runs``: one row per run: its labels (controller, scenario, group, kind,
            perturbation, seed, active joint, ...), ``status`` (``ok``, ``failed``: it
            stopped with an error, ``not run``: left out before it started, e.g.
            estimated too slow), the error, where it came from (``source``: cache or
            computed), times [s] (``wall_s`` the run's wall time, ``estimated_s`` a
            Python-side run's estimate before it started, the figure the spec's limits
            were checked against: empty for rolled controllers), the scenario's tip
            load [kg], length [s] and angle
            [deg], the sensors (``encoder_rad``, ``current_noise_A`` [A]), the
            entry's ``rank_by`` ("" when it sets none) and the time-series file;
            ``metrics``: one row per run and joint, :data:`RUN_COLS` then every metric
            of :func:`spinectl.metrics.compute`; ``scenarios``: one row per scenario
            (name, description, tip load [kg], length [s], amplitude [deg]).
        """
        runs, rows, scen = [], [], {}
        cached = set(self.cached)
        for t in self.plan.tasks:
            r = self.results.get(t.key)
            if r is None:
                continue
            sc = t.scenario
            scen.setdefault(sc.name, {"scenario": sc.name, "description": sc.description,
                                      "load_kg": sc.load_kg, "duration_s": sc.duration_s,
                                      "amplitude_deg": sc.meta.get("amplitude_deg", np.nan)})
            joint = int(sc.meta.get("joint", 0) or 0)
            base = {"run_id": t.run_id, "controller": t.controller.name, "scenario": sc.name,
                    "group": t.labels.get("group", ""), "kind": t.labels.get("kind", ""),
                    "perturbation": t.perturbation, "pert_kind": t.pert_kind,
                    "pert_value": np.nan if t.pert_value is None else t.pert_value,
                    "seed": t.seed, "active_joint": joint,
                    "sensitivity": bool(t.labels.get("sensitivity", False))}
            status = ("ok" if not r.error else NOT_RUN if r.error_kind == "too-slow"
                      else FAILED)
            runs.append({**base, "key": t.key, "status": status,
                         "error": r.error or "", "error_kind": r.error_kind,
                         "source": "cache" if t.key in cached else "computed",
                         "wall_s": r.wall_s, "estimated_s": np.nan if r.estimated_s is None
                         else r.estimated_s, "sim_wall_s": r.sim_wall_s, "samples": r.samples,
                         "dt_s": r.dt_s, "load_kg": sc.load_kg,
                         "duration_s": sc.duration_s, "rank_by": t.labels.get("rank_by", ""),
                         "angle_deg": sc.meta.get("amplitude_deg", np.nan),
                         "encoder_rad": t.sensors[0], "current_noise_A": t.sensors[1],
                         "timeseries": f"timeseries/{t.run_id}.csv" if r.timeseries is not None
                         else "", "worker": r.worker})
            for m in r.metrics:
                rows.append({**m, **base})
        met = pd.DataFrame(rows)
        if len(met):
            if "joint" not in met.columns:
                met["joint"] = met.groupby("run_id").cumcount() + 1
            lead = [c for c in RUN_COLS if c in met.columns]
            met = met[lead + [c for c in met.columns if c not in lead]]
        return SweepFrames(pd.DataFrame(runs), met, pd.DataFrame(list(scen.values())))

    def __repr__(self):
        fails = sum(1 for r in self.results.values() if _failed(r))
        skipped = sum(1 for r in self.results.values() if r.error and not _failed(r))
        return (f"SweepResult({self.spec.name}: {len(self.results)} runs ({len(self.computed)} "
                f"computed, {len(self.cached)} cached, {fails} {FAILED}, {skipped} {NOT_RUN}), "
                f"{len(self.controllers)} controllers, {self.wall_s:.1f} s on {self.executor})")
