"""Run-time estimates: what a run will cost before it starts (to order the runs and to
leave out those of a Python-side controller too slow for the spec's limits), and the
estimate of a whole sweep that ``spinectl compare`` prints before it starts."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from ._cache import ResultCache
from ._plan import Task, expand
from ._spec import SweepSpec, load_spec
from ._worker import ControllerInfo

#: A rolled run's estimate: seconds per simulated second, and per run.
ROLLED_S_PER_S, ROLLED_S_PER_RUN = 0.1, 0.1


def _cost(task: Task, info: ControllerInfo) -> float:
    """Estimated seconds of a run: a Python-side controller pays its steady CPU time per
    sample (:attr:`ControllerInfo.step_s`, warm-up left out) for every controller sample
    of the run; a rolled one about 0.1 s per simulated second."""
    d = task.scenario.duration_s
    if info.kind == "python" and info.step_s and info.dt_s:
        return d / info.dt_s * info.step_s
    return ROLLED_S_PER_S * d + ROLLED_S_PER_RUN


def run_estimate(task: Task, info: ControllerInfo | None) -> float | None:
    """The estimate recorded with a run (``estimated_s``): a Python-side controller's
    (:func:`_cost`), None for any other.

    Parameters
    ----------
    task : Task
    info : ControllerInfo or None
        Its controller's build.

    Returns
    -------
    float or None
        Seconds.
    """
    if info is None or info.kind != "python" or info.error or not info.step_s:
        return None
    return _cost(task, info)


def _too_slow(spec: SweepSpec, tasks: list[Task], info: ControllerInfo | None) -> dict:
    """The runs of one Python-side controller (``tasks``: all of its runs, in plan order)
    left out as too slow: key -> reason. A run estimated (steady CPU time per sample x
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
    too_slow : int
        Runs that will be left out ("not run") on the estimate of a cached build of
        their controller (not counted in ``runs`` nor ``seconds``).
    """

    seconds: float
    runs: int
    cached: int
    untimed: int
    workers: int
    too_slow: int = 0

    def __str__(self):
        m = self.seconds / 60
        when = f"{m:.0f} min" if m >= 1 else f"{self.seconds:.0f} s"
        s = (f"estimated run time: {when} for {self.runs} run{'s' if self.runs != 1 else ''} "
             f"on {self.workers} "
             f"worker{'s' if self.workers > 1 else ''} ({self.cached} cached"
             + (f", {self.too_slow} not run: estimated too slow)" if self.too_slow else ")"))
        if self.untimed:
            s += (f"; {self.untimed} runs of controllers not built before are counted as "
                  "rolled ones (Python-side ones take longer)")
        return s


def estimate(spec: SweepSpec | str | Path | None = None, *, workers: int = 1,
             cache: ResultCache | str | Path | None = None,
             recompute: bool = False) -> Estimate:
    """Estimate a sweep's run time before running it, with the cost estimator the
    scheduler uses (a Python-side controller's steady CPU time per sample, from the
    cache, x its samples; a rolled run about 0.1 s per simulated second). Runs that a
    cached build's estimate leaves out ("not run", too slow) are counted apart.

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
    slow: dict = {}
    for name, info in infos.items():
        slow.update(_too_slow(spec, [t for t in plan.tasks if t.controller.name == name], info))
    total, untimed, left = 0.0, 0, 0
    for t in todo:
        info = infos.get(t.controller.name)
        if t.key in slow:
            left += 1
            continue
        if info is None or info.error:
            untimed += 1
            info = ControllerInfo(t.controller.name, kind="rolled")
        total += _cost(t, info)
    return Estimate(total / max(workers, 1), len(todo) - left, len(plan.tasks) - len(todo),
                    untimed, max(workers, 1), left)
