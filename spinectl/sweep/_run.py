"""Running a sweep: the cache first, then every controller built once, then its runs
list-scheduled over the executor's workers (most expensive ready run first).

The tables of a finished sweep are in ``_result`` (:class:`SweepResult`), the run-time
estimates in ``_estimate``."""

from __future__ import annotations

import heapq
import itertools
import sys
import time
from pathlib import Path

from tqdm import tqdm

from ..errors import ConfigError, SpinectlError, option
from ._cache import ResultCache
from ._estimate import Estimate, _cost, _too_slow, estimate, run_estimate
from ._executors import DaskExecutor, SerialExecutor, make_executor
from ._plan import Plan, Task, _is_import_path, expand
from ._result import FAILED, NOT_RUN, RUN_COLS, SweepFrames, SweepResult, _failed
from ._spec import SweepSpec, load_spec
from ._worker import ControllerInfo, TaskResult, _one_line, _run_item, prepare_controller

__all__ = ["FAILED", "NOT_RUN", "RUN_COLS", "Estimate", "SweepFailed", "SweepFrames",
           "SweepResult", "_cost", "_too_slow", "estimate", "run_sweep"]


class SweepFailed(SpinectlError):
    """A run failed or a controller could not be built, and the sweep was asked to stop
    at the first failure (``keep_going=False``).

    Parameters
    ----------
    message : str
        One line: what failed and its error.
    """


def _not_run(task: Task, why: str, info: ControllerInfo | None = None) -> TaskResult:
    """The result of a run left out as too slow (never cached: it depends on the
    machine), with the estimate that left it out."""
    return TaskResult(task.key, task.run_id, task.controller.name, task.scenario.name, [],
                      None, estimated_s=run_estimate(task, info), error=why,
                      error_kind="too-slow")


def _bar(total, desc, progress, initial=0, position=0, unit="run"):
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=not progress,
                dynamic_ncols=True, leave=True, file=sys.stderr, position=position)


def _load_cached(plan: Plan, cache: ResultCache, keep_going: bool) -> dict:
    """The runs of the plan whose results are in the cache: key -> TaskResult (raises
    :class:`SweepFailed` on a cached failure when ``keep_going`` is False)."""
    results = {}
    for t in plan.tasks:
        r = cache.get(t.key)
        if r is not None:
            if not keep_going and _failed(r):
                raise SweepFailed(f"run {t.run_id} failed (cached result; "
                                  f"{option('recompute')} runs it again): {r.error}")
            results[t.key] = r
    return results


def _skip_known_slow(spec: SweepSpec, plan: Plan, cache: ResultCache, todo: list[Task],
                     results: dict) -> list[Task]:
    """Runs known too slow from a cached build of their controller get their "not run"
    result (no executor is needed for them); returns the runs left to do."""
    if not (spec.max_estimated_run_s or spec.max_estimated_controller_s):
        return todo
    left = {t.controller.name for t in todo}
    for r in plan.requests:
        if r.name not in left:
            continue
        info = cache.get_info(r)
        slow = _too_slow(spec, [t for t in plan.tasks if t.controller.name == r.name], info)
        for t in todo:
            if t.key in slow:
                results[t.key] = _not_run(t, slow[t.key], info)
    return [t for t in todo if t.key not in results]


def _builds(plan: Plan, cache: ResultCache, todo: list[Task], recompute: bool
            ) -> tuple[dict, list]:
    """The controllers the runs to do need: those usable from the cache (name ->
    ControllerInfo with its prototype) and the requests to build."""
    need = {t.controller.name for t in todo}
    infos, reqs = {}, []
    for r in plan.requests:  # controllers built before (same request) come from the cache
        if r.name not in need:
            continue
        info = None if recompute else cache.get_info(r)
        if info is not None and info.prototype is not None and not info.error:
            infos[r.name] = info
        else:
            reqs.append(r)
    return infos, reqs


class _Scheduler:
    """List scheduling of one sweep over an executor: every build first; a controller's
    runs become ready when it is built; whenever a worker frees up it gets the most
    expensive ready run (so that no long run starts last). Locally no more runs than
    workers are handed out at a time (a queued run could not be overtaken); Dask orders
    its queue by priority.

    Parameters
    ----------
    spec : SweepSpec
    plan : Plan
    cache : ResultCache
        Builds and deterministic outcomes are written to it.
    executor : executor
    results : dict
        Key -> TaskResult, filled in (cached and "not run" results are in it already).
    keep_going : bool
        False: raise :class:`SweepFailed` at the first failure.
    progress : bool
        Show progress bars.
    """

    def __init__(self, spec, plan, cache, executor, results, keep_going, progress):
        self.spec, self.cache, self.executor = spec, cache, executor
        self.results, self.keep_going, self.progress = results, keep_going, progress
        self.mine = {r.name: [t for t in plan.tasks if t.controller.name == r.name]
                     for r in plan.requests}
        self.built = {r.name: r for r in plan.requests}
        self.infos: dict[str, ControllerInfo] = {}
        self.ready: list[tuple[float, int, Task]] = []
        self.waiting: dict[str, list[Task]] = {}  # controller name -> its tasks not yet ready
        self.order = itertools.count()
        self.limit = executor.workers * (2 if isinstance(executor, DaskExecutor) else 1)
        self.computed: list[str] = []
        self.prep_s = 0.0

    def release(self, name: str) -> int:
        """Make a built controller's runs ready; returns how many were dropped (its build
        failed, or estimated too slow for the spec's limits: those get a "not run"
        result, never cached)."""
        info = self.infos[name]
        tasks = self.waiting.pop(name, [])
        if info.error:
            return len(tasks)
        slow = _too_slow(self.spec, self.mine.get(name, tasks), info)
        for t in tasks:
            if t.key in slow:
                self.results[t.key] = _not_run(t, slow[t.key], info)
            else:
                heapq.heappush(self.ready, (-_cost(t, info), next(self.order), t))
        return sum(1 for t in tasks if t.key in slow)

    def fill(self) -> None:
        """Hand ready runs to the executor, most expensive first, up to its limit."""
        while self.ready and self.executor.pending() < self.limit:
            cost, _, t = heapq.heappop(self.ready)
            # the prototype is the controller of the request as the spec names it; a task
            # that asks for other options (a load-scheduled controller at its scenario's
            # tip load) builds its own
            proto = (self.infos[t.controller.name].prototype
                     if t.controller == self.built.get(t.controller.name) else None)
            self.executor.submit(_run_item, (t, proto), priority=-cost)

    def _built(self, req, info: ControllerInfo, exc) -> int:
        """A build came back: record it; returns how many of its runs were dropped."""
        if exc is not None:
            info = ControllerInfo(req.name, error=f"worker failed: {_one_line(exc)}")
        self.infos[req.name] = info
        if info.error and not self.keep_going:
            raise SweepFailed(f"controller {req.name} could not be built: {info.error}")
        if not info.error:
            self.cache.put_info(req, info)
        return self.release(req.name)

    def _ran(self, task: Task, r: TaskResult, exc) -> None:
        """A run came back: record it with its estimate, cache a deterministic outcome."""
        if exc is not None:
            r = TaskResult(task.key, task.run_id, task.controller.name, task.scenario.name,
                           [], None, error=_one_line(exc), error_kind="internal")
        r.estimated_s = run_estimate(task, self.infos.get(task.controller.name))
        self.results[task.key] = r
        if r.error_kind in ("", "simulation") and exc is None:
            self.cache.put(r)  # deterministic outcomes only
        self.computed.append(task.key)
        if not self.keep_going and _failed(r):
            raise SweepFailed(f"run {task.run_id} failed: {r.error}")

    def run(self, todo: list[Task], reqs: list, n_cached: int) -> None:
        """Build ``reqs`` and run ``todo`` (the controllers in ``infos`` are built)."""
        for t in todo:
            self.waiting.setdefault(t.controller.name, []).append(t)
        t1 = time.perf_counter()
        built_bar = _bar(len(reqs), "build controllers", self.progress and bool(reqs),
                         unit="controller")
        for r in reqs:
            self.executor.submit(prepare_controller, r, priority=1e9)
        for name in list(self.waiting):
            if name in self.infos:
                self.release(name)
        n_runs = (sum(len(v) for k, v in self.waiting.items() if k not in self.infos)
                  + len(self.ready))
        run_bar = _bar(n_runs + n_cached, "compare", self.progress, initial=n_cached,
                       position=1 if reqs else 0)
        self.fill()
        n_built = 0
        for fn, item, r, exc in self.executor.completed():
            if fn is prepare_controller:
                n_runs -= self._built(item, r, exc)
                built_bar.update(1)
                n_built += 1
                if n_built == len(reqs):
                    self.prep_s = time.perf_counter() - t1
                run_bar.total = n_runs + n_cached
                run_bar.refresh()
            else:
                self._ran(item[0], r, exc)
                run_bar.update(1)
            self.fill()
        built_bar.close()
        run_bar.close()


def _check_plugins(spec: SweepSpec, allow_plugins: bool) -> None:
    """Refuse a ``module:Class`` controller of the spec unless ``allow_plugins``."""
    plugins = [c for c in spec.controllers or () if _is_import_path(c)]
    if plugins and not allow_plugins:
        raise ConfigError(f"{spec.source}: key 'controllers.include': {plugins[0]!r} names "
                          "a Python class (module:Class), whose module would be imported "
                          f"and run; pass {option('allow_plugins')} to allow it")


def _cached_infos(plan, cache: ResultCache, infos: dict) -> None:
    """Add to ``infos`` the build outcomes of the controllers whose runs all came from the
    cache (read from the cache, else marked cached)."""
    for req in plan.requests:
        if req.name not in infos:
            infos[req.name] = cache.get_info(req) or ControllerInfo(req.name, kind="cached")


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
    _check_plugins(spec, allow_plugins)
    cache = cache if isinstance(cache, ResultCache) else ResultCache(cache)
    results = {} if recompute else _load_cached(plan, cache, keep_going)
    cached = list(results)
    todo = [t for t in plan.tasks if t.key not in results]
    if not recompute:
        todo = _skip_known_slow(spec, plan, cache, todo, results)
    infos, reqs = _builds(plan, cache, todo, recompute)
    own = executor is None
    if own:
        executor = make_executor(workers, scheduler) if todo else SerialExecutor()
    sched = _Scheduler(spec, plan, cache, executor, results, keep_going, progress)
    sched.infos.update(infos)
    try:
        sched.run(todo, reqs, len(cached))
    except BaseException:
        if own:  # interrupted: do not wait for the runs in progress (their results are lost,
            executor.close(wait=False)  # every finished one is in the cache)
            own = False
        raise
    finally:
        if own:
            executor.close()
    _cached_infos(plan, cache, sched.infos)
    ordered = {t.key: results[t.key] for t in plan.tasks if t.key in results}
    return SweepResult(plan, ordered, sched.infos, sched.computed, cached,
                       executor.description, time.perf_counter() - t0, sched.prep_s, started)
