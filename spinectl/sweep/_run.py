"""Running a sweep: the cache first, then every controller built once, then its runs
list-scheduled over the executor's workers (most expensive ready run first); and the
:class:`SweepResult` that hands over its tables."""

from __future__ import annotations

import heapq
import itertools
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
from tqdm import tqdm

from ..errors import ConfigError, SpinectlError, option
from ..params import SpineParams
from ._cache import ResultCache
from ._executors import DaskExecutor, SerialExecutor, make_executor
from ._plan import Plan, Task, _is_import_path, expand
from ._spec import SweepSpec, load_spec
from ._worker import ControllerInfo, TaskResult, _one_line, _run_item, prepare_controller

#: Run states of :meth:`SweepResult.to_frames` besides "ok".
NOT_RUN, FAILED = "not run", "failed"


class SweepFailed(SpinectlError):
    """A run failed or a controller could not be built, and the sweep was asked to stop
    at the first failure (``keep_going=False``).

    Parameters
    ----------
    message : str
        One line: what failed and its error.
    """


def _failed(r: TaskResult) -> bool:
    """Whether a run's outcome is a failure (a run left out as too slow is not one)."""
    return bool(r.error) and r.error_kind != "too-slow"


def _cost(task: Task, info: ControllerInfo) -> float:
    """Estimated seconds of a run: Python-side controllers pay their measured time per
    call for every sample; rolled ones about 0.1 s per simulated second."""
    d = task.scenario.duration_s
    if info.kind == "python" and info.step_s and info.dt_s:
        return d / info.dt_s * info.step_s
    return 0.1 * d + 0.1


def _too_slow(spec: SweepSpec, tasks: list[Task], info: ControllerInfo | None) -> dict:
    """The runs of one Python-side controller (``tasks``: all of its runs, in plan order)
    left out as too slow: key -> reason. A run estimated (measured CPU time per call x
    samples) over ``max_estimated_run_s``; and whole groups of runs (the entries'
    ``group`` labels, in plan order): once the estimated total of the groups kept so far
    and the next group would pass ``max_estimated_controller_s``, that group and every
    later one (a group runs whole or not at all)."""
    if info is None or info.kind != "python" or info.error:
        return {}
    out, groups = {}, {}
    for t in tasks:
        est = _cost(t, info)
        if spec.max_estimated_run_s and est > spec.max_estimated_run_s:
            out[t.key] = f"not run (too slow: estimated {est:.0f} s)"
        else:
            groups.setdefault(t.labels.get("group", ""), []).append((t, est))
    total, full, cap = 0.0, False, spec.max_estimated_controller_s
    for runs in groups.values():
        g_est = sum(e for _, e in runs)
        full = full or bool(cap and total + g_est > cap)
        if full:
            for t, est in runs:
                out[t.key] = (f"not run (too slow: estimated {est:.0f} s; this group of runs "
                              f"would pass the sweep's {cap:g} s for this controller)")
        else:
            total += g_est
    return out


def _not_run(task: Task, why: str) -> TaskResult:
    """The result of a run left out as too slow (never cached: it depends on the machine)."""
    return TaskResult(task.key, task.run_id, task.controller.name, task.scenario.name, [],
                      None, error=why, error_kind="too-slow")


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
            computed), times [s], the scenario's tip load [kg], length [s] and angle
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
                         "wall_s": r.wall_s, "sim_wall_s": r.sim_wall_s, "samples": r.samples,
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
        fails = sum(1 for r in self.results.values() if r.error)
        return (f"SweepResult({self.spec.name}: {len(self.results)} runs ({len(self.computed)} "
                f"computed, {len(self.cached)} cached, {fails} failed), "
                f"{len(self.controllers)} controllers, {self.wall_s:.1f} s on {self.executor})")


class Estimate(NamedTuple):
    """The estimated length of a sweep before it starts (see :func:`estimate`).

    Parameters
    ----------
    seconds : float
        Estimated wall time of the runs to compute [s].
    runs : int
        Runs to compute.
    cached : int
        Runs whose result is in the cache already.
    untimed : int
        Runs of controllers not built before (no measured time per call): estimated as
        rolled controllers, so a Python-side one (NMPC) can take much longer.
    workers : int
        The workers the runs are spread over.
    """

    seconds: float
    runs: int
    cached: int
    untimed: int
    workers: int

    def __str__(self):
        m = self.seconds / 60
        when = f"{m:.0f} min" if m >= 1 else f"{self.seconds:.0f} s"
        s = (f"estimated run time: {when} for {self.runs} run{'s' if self.runs != 1 else ''} "
             f"on {self.workers} "
             f"worker{'s' if self.workers > 1 else ''} ({self.cached} cached)")
        if self.untimed:
            s += (f"; {self.untimed} runs of controllers not built before are counted as "
                  "rolled ones (Python-side ones take longer)")
        return s


def estimate(spec: SweepSpec | str | Path | None = None, *, workers: int = 1,
             cache: ResultCache | str | Path | None = None,
             recompute: bool = False) -> Estimate:
    """Estimate a sweep's run time before running it, with the cost estimator the
    scheduler uses (a Python-side controller's measured CPU time per call, from the
    cache, x its samples; a rolled run about 0.1 s per simulated second).

    Parameters
    ----------
    spec : SweepSpec, path or None
        The spec (``None``: the shipped default).
    workers : int
        Workers the runs will be spread over.
    cache : ResultCache or path, optional
        The result cache the sweep will use.
    recompute : bool
        Count cached runs too.

    Returns
    -------
    Estimate
    """
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    plan = expand(spec)
    cache = cache if isinstance(cache, ResultCache) else ResultCache(cache)
    todo = [t for t in plan.tasks if recompute or t.key not in cache]
    infos = {r.name: cache.get_info(r) for r in plan.requests
             if any(t.controller.name == r.name for t in todo)}
    total, untimed = 0.0, 0
    for t in todo:
        info = infos.get(t.controller.name)
        if info is None or info.error:
            untimed += 1
            info = ControllerInfo(t.controller.name, kind="rolled")
        total += _cost(t, info)
    return Estimate(total / max(workers, 1), len(todo), len(plan.tasks) - len(todo),
                    untimed, max(workers, 1))


def _bar(total, desc, progress, initial=0, position=0, unit="run"):
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=not progress,
                dynamic_ncols=True, leave=True, file=sys.stderr, position=position)


def run_sweep(spec: SweepSpec | str | Path | None = None, *, workers: int | None = None,
              scheduler=None, cache: ResultCache | str | Path | None = None,
              progress: bool = True, recompute: bool = False, executor=None,
              keep_going: bool = True, allow_plugins: bool = False) -> SweepResult:
    """Run a sweep, reusing cached task results.

    Parameters
    ----------
    spec : SweepSpec, path or None
        The spec (``None``: the shipped default).
    workers : int, optional
        Local worker processes (default: all cores; 1 runs in this process).
    scheduler : str or distributed.Client, optional
        Run on a Dask cluster instead (``tcp://HOST:PORT``).
    cache : ResultCache or path, optional
        Where results are cached (default ``$SPINECTL_CACHE/sweeps``).
    progress : bool
        Show tqdm progress bars (done/total, ETA) on stderr.
    recompute : bool
        Ignore cached results (they are still written).
    executor : optional
        An executor object (:class:`SerialExecutor`, :class:`ProcessExecutor`,
        :class:`DaskExecutor`) to use instead of ``workers`` / ``scheduler``; the
        caller closes it.
    keep_going : bool
        Run everything whatever fails (the failures are in the result, see
        :meth:`SweepResult.failures`); False: stop at the first failed run or
        controller that cannot be built (the work in progress is abandoned; every
        finished run is in the cache).
    allow_plugins : bool
        Allow controllers named ``module:Class`` in ``controllers.include``: the module
        is imported (its code runs here and in the workers).

    Returns
    -------
    SweepResult

    Raises
    ------
    ConfigError
        The spec names a ``module:Class`` controller and ``allow_plugins`` is False.
    SweepFailed
        ``keep_going`` is False and a run failed or a controller could not be built.
    """
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    t0 = time.perf_counter()
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    plan = expand(spec)  # every key checked first
    plugins = [c for c in spec.controllers or () if _is_import_path(c)]
    if plugins and not allow_plugins:
        raise ConfigError(f"{spec.source}: key 'controllers.include': {plugins[0]!r} names "
                          "a Python class (module:Class), whose module would be imported "
                          f"and run; pass {option('allow_plugins')} to allow it")
    cache = cache if isinstance(cache, ResultCache) else ResultCache(cache)
    results: dict[str, TaskResult] = {}
    cached = []
    if not recompute:
        for t in plan.tasks:
            r = cache.get(t.key)
            if r is not None:
                if not keep_going and _failed(r):
                    again = option("recompute")
                    raise SweepFailed(f"run {t.run_id} failed (cached result; {again} runs "
                                      f"it again): {r.error}")
                results[t.key] = r
                cached.append(t.key)
    todo = [t for t in plan.tasks if t.key not in results]
    mine = {r.name: [t for t in plan.tasks if t.controller.name == r.name]
            for r in plan.requests}
    if (spec.max_estimated_run_s or spec.max_estimated_controller_s) and not recompute:
        slow = {}  # known too slow from a cached build: no executor needed for them
        for r in plan.requests:
            if any(t.controller.name == r.name for t in todo):
                slow.update(_too_slow(spec, mine[r.name], cache.get_info(r)))
        for t in [t for t in todo if t.key in slow]:
            results[t.key] = _not_run(t, slow[t.key])
            todo.remove(t)
    need = {t.controller.name for t in todo}
    infos: dict[str, ControllerInfo] = {}
    own = executor is None
    if own:
        executor = make_executor(workers, scheduler) if todo else SerialExecutor()
    computed = []
    prep = 0.0
    try:
        reqs = []
        for r in plan.requests:  # controllers built before (same request) come from the cache
            info = cache.get_info(r) if (r.name in need and not recompute) else None
            if info is not None and info.prototype is not None and not info.error:
                infos[r.name] = info
            elif r.name in need:
                reqs.append(r)
        t1 = time.perf_counter()
        # List scheduling: every build first; a controller's runs become ready when it is
        # built; whenever a worker frees up it gets the most expensive ready run (so that
        # no long run starts last). Locally no more runs than workers are handed out at a
        # time (a queued run could not be overtaken); Dask orders its queue by priority.
        ready: list[tuple[float, int, Task]] = []
        waiting = {}  # controller name -> its tasks not yet ready
        for t in todo:
            waiting.setdefault(t.controller.name, []).append(t)
        limit = executor.workers * (2 if isinstance(executor, DaskExecutor) else 1)
        order = itertools.count()
        built_bar = _bar(len(reqs), "build controllers", progress and bool(reqs),
                         unit="controller")

        def release(name) -> int:
            """Make a built controller's runs ready; returns how many were dropped
            (including those estimated too slow for the spec's max_estimated_run_s:
            those get a result marked "not run", never cached)."""
            info = infos[name]
            tasks = waiting.pop(name, [])
            if info.error:
                return len(tasks)
            dropped = 0
            slow = _too_slow(spec, mine.get(name, tasks), info)
            for t in tasks:
                if t.key in slow:
                    results[t.key] = _not_run(t, slow[t.key])
                    dropped += 1
                else:
                    heapq.heappush(ready, (-_cost(t, info), next(order), t))
            return dropped

        built = {r.name: r for r in plan.requests}

        def fill():
            while ready and executor.pending() < limit:
                cost, _, t = heapq.heappop(ready)
                # the prototype is the controller of the request as the spec names it; a
                # task that asks for other options (a load-scheduled controller at its
                # scenario's tip load) builds its own
                proto = (infos[t.controller.name].prototype
                         if t.controller == built.get(t.controller.name) else None)
                executor.submit(_run_item, (t, proto), priority=-cost)

        n_built = 0
        for r in reqs:
            executor.submit(prepare_controller, r, priority=1e9)
        for name in list(waiting):
            if name in infos:
                release(name)
        n_runs = sum(len(v) for k, v in waiting.items() if k not in infos) + len(ready)
        run_bar = _bar(n_runs + len(cached), "compare", progress, initial=len(cached),
                       position=1 if reqs else 0)
        fill()
        for fn, item, r, exc in executor.completed():
            if fn is prepare_controller:
                req, info = item, r
                if exc is not None:
                    info = ControllerInfo(req.name, error=f"worker failed: {_one_line(exc)}")
                infos[req.name] = info
                if info.error and not keep_going:
                    raise SweepFailed(f"controller {req.name} could not be built: "
                                      f"{info.error}")
                if not info.error:
                    cache.put_info(req, info)
                built_bar.update(1)
                n_built += 1
                if n_built == len(reqs):
                    prep = time.perf_counter() - t1
                n_runs -= release(req.name)
                run_bar.total = n_runs + len(cached)
                run_bar.refresh()
            else:
                task = item[0]
                if exc is not None:
                    r = TaskResult(task.key, task.run_id, task.controller.name,
                                   task.scenario.name, [], None, error=_one_line(exc),
                                   error_kind="internal")
                results[task.key] = r
                if r.error_kind in ("", "simulation") and exc is None:
                    cache.put(r)  # deterministic outcomes only
                computed.append(task.key)
                run_bar.update(1)
                if not keep_going and _failed(r):
                    raise SweepFailed(f"run {task.run_id} failed: {r.error}")
            fill()
        built_bar.close()
        run_bar.close()
        for req in plan.requests:  # controllers whose runs all came from the cache
            if req.name not in infos:
                infos[req.name] = cache.get_info(req) or ControllerInfo(req.name, kind="cached")
    except BaseException:
        if own:  # interrupted: do not wait for the runs in progress (their results are lost,
            executor.close(wait=False)  # every finished one is in the cache)
            own = False
        raise
    finally:
        if own:
            executor.close()
    # results in plan order
    ordered = {t.key: results[t.key] for t in plan.tasks if t.key in results}
    return SweepResult(plan, ordered, infos, computed, cached, executor.description,
                       time.perf_counter() - t0, prep, started)
