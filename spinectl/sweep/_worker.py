"""The worker side of a sweep: building a controller once (and compiling what its
runs need), running one task and measuring it. Everything here runs in a worker
process, on a Dask worker or in this process, and never raises for a failing
controller or simulation: the outcome carries a one-line error."""

from __future__ import annotations

import importlib
import inspect
import math
import os
import pickle
import platform
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .. import controllers, metrics
from .. import scenarios as scn
from .. import simulate as sim
from ..errors import SimulationError, SpinectlError
from ..io import csv_bytes
from ..model import Spine
from ..params import SpineParams
from ._describe import describe
from ._plan import ControllerRequest, Task, _is_import_path, request_key


@dataclass
class ControllerInfo:
    """The outcome of building one controller (in a worker).

    Parameters
    ----------
    name : str
    kind : str
        ``rolled`` (CasADi, rolled with the plant), ``python`` (stepped from Python) or
        ``cached`` (every run came from the cache).
    cls : str
        Its class name.
    description : str
        First paragraph of its docstring.
    error : str, optional
        One line when it could not be built.
    wall_s : float
        Build time [s].
    prototype : bytes, optional
        The pickled controller.
    warnings : list of str
        Warnings raised while building it.
    started : float
        Epoch time the build started [s].
    dt_s : float
        Python-side controllers: sample time [s].
    step_s : float
        And their steady CPU time per sample [s], the call and the plant after it,
        from a short closed loop at build time with its first ``warmup_calls`` calls
        left out (:func:`steady_call_cost`): the run-time estimate of every run.
    timed_calls : int
        The calls ``step_s`` is the mean of.
    warmup_calls : int
        The first calls of the timing run left out (loading compiled code, first solves).
    details : dict
        What the controller is, in words (:func:`spinectl.sweep._describe.describe`),
        for the report; kept in the cache with the rest (the prototype is not).
    """

    name: str
    kind: str = ""  # "rolled" (CasADi, simulate.run) or "python" (simulate.run_python)
    cls: str = ""
    description: str = ""
    error: str | None = None
    wall_s: float = 0.0
    prototype: bytes | None = field(default=None, repr=False)  # the pickled controller
    warnings: list = field(default_factory=list)  # warnings raised while building it
    started: float = 0.0  # epoch time the build started [s]
    dt_s: float = 0.0  # Python-side controllers: sample time [s]
    step_s: float = 0.0  # and the steady CPU time per sample [s] (to schedule the runs)
    timed_calls: int = 0  # the calls step_s is the mean of
    warmup_calls: int = 0  # the first calls of the timing run left out
    details: dict = field(default_factory=dict)  # what it is, in words (for the report)

    def __repr__(self):
        what = f"error: {self.error}" if self.error else f"{self.kind} {self.cls}"
        return f"ControllerInfo({self.name}: {what}, built in {self.wall_s:.2f} s)"


@dataclass
class TaskResult:
    """What a task returns (and what the cache stores).

    Parameters
    ----------
    key, run_id : str
        The task's key and readable file stem.
    controller, scenario : str
        Their names.
    metrics : list of dict
        One per joint (:func:`compute_metrics`).
    timeseries : DataFrame, optional
        The decimated time series (None on failure).
    timeseries_csv : bytes
        The same as CSV text (formatted in the worker).
    envelope : DataFrame, optional
        Per bin of the full-rate series, its min and max rows (for plots).
    stats : DataFrame, optional
        Per-call statistics of a Python-side controller.
    events : list of str
        Events of the run (contacts, fallbacks, ...).
    wall_s, sim_wall_s : float
        Wall time of the task and of its simulation [s].
    samples : int
        Plant samples simulated.
    dt_s : float
        Plant sample time [s].
    estimated_s : float, optional
        A Python-side controller's run: its run-time estimate before it started (steady
        CPU time per sample x samples, :attr:`ControllerInfo.step_s`) [s], the figure
        the sweep's limits were checked against; None for rolled controllers.
    error : str, optional
        One line when it failed.
    error_kind : str
        ``simulation`` (deterministic, cached), ``build``, ``internal``, ``time-limit``
        or ``too-slow``.
    worker : str
        ``host:pid`` of the worker.
    warnings : list of str
        Distinct warning messages of the run.
    started : float
        Epoch time the run started [s].
    """

    key: str
    run_id: str
    controller: str
    scenario: str
    metrics: list  # list of dicts (one per joint)
    timeseries: pd.DataFrame | None  # decimated time series (None on failure)
    timeseries_csv: bytes = b""  # the same as CSV text (formatted in the worker)
    envelope: pd.DataFrame | None = None  # per bin of the full-rate series: min and max
    # rows (for plots)
    stats: pd.DataFrame | None = None  # per-call statistics of Python-side controllers
    events: list = field(default_factory=list)
    wall_s: float = 0.0
    sim_wall_s: float = 0.0
    samples: int = 0
    dt_s: float = 0.0
    estimated_s: float | None = None  # Python-side runs: the estimate before the run [s]
    error: str | None = None
    error_kind: str = ""  # "simulation" (deterministic, cached) or "build"/"internal"
    worker: str = ""
    warnings: list = field(default_factory=list)  # distinct warning messages of the run
    started: float = 0.0  # epoch time the run started [s]

    def __repr__(self):
        what = f"error: {self.error}" if self.error else f"{len(self.metrics)} joints"
        return f"TaskResult({self.controller} on {self.scenario}: {what}, {self.wall_s:.2f} s)"


_MODELS: dict = {}
_CONTROLLERS: dict = {}


def _model(params: SpineParams) -> Spine:
    """One Spine per process and structure (N joints, flux degree): its numeric values
    enter through pvec, and simulate caches the compiled chunks per model object; a flux
    map is built into the model."""
    k = (params.n, params.flux.degree, params.flux_map)
    if k not in _MODELS:
        _MODELS[k] = Spine(params)
    return _MODELS[k]


def _make_controller(req: ControllerRequest):
    if _is_import_path(req.name):
        mod, _, cls = req.name.partition(":")
        try:
            factory = getattr(importlib.import_module(mod), cls)
        except (ImportError, AttributeError) as e:
            raise SpinectlError(f"controller {req.name!r}: cannot import ({e})") from None
        return factory(req.design, **req.kwargs())
    return controllers.make(req.name, req.design, **req.kwargs())


def _controller(req: ControllerRequest, prototype: bytes | None = None):
    """The controller of a request in this process.

    Rolled controllers are stateless objects (their state lives in the run), so one
    per process serves every task. A Python-side controller (NMPC) carries state, so
    every task gets a fresh copy, unpickled from a prototype (built once; designing a
    controller, e.g. a gain schedule, can take seconds). ``prototype`` is the pickled
    controller the sweep built before fanning out, so that workers skip the design.
    """
    k = request_key(req)
    if k in _CONTROLLERS:
        c = _CONTROLLERS[k]
        if isinstance(c, sim.Controller):
            return c
        prototype = c
    c = None
    if prototype is not None:
        try:
            c = pickle.loads(prototype)
        except Exception:  # noqa: BLE001 - e.g. a compiled library missing on this host
            c = None
    if c is None:
        c = _make_controller(req)
    if isinstance(c, sim.Controller):
        _CONTROLLERS[k] = c
    elif k not in _CONTROLLERS:
        _CONTROLLERS[k] = _pickled(c)
        if _CONTROLLERS[k] is None:
            del _CONTROLLERS[k]
    return c


def _pickled(obj) -> bytes | None:
    try:
        return pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # noqa: BLE001 - not every controller pickles; then it is rebuilt
        return None


def _one_line(e: BaseException) -> str:
    msg = str(e).strip().splitlines()
    return f"{type(e).__name__}: {msg[0] if msg else ''}"


@contextmanager
def _collect_warnings(into: list):
    """Record warnings (distinct messages) instead of printing them over the progress bar."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        finally:
            for w in caught:
                msg = f"{w.category.__name__}: {str(w.message).splitlines()[0]}"
                if msg not in into and len(into) < 20:
                    into.append(msg)


def prepare_controller(req: ControllerRequest) -> ControllerInfo:
    """Build a controller and compile what its runs need.

    The rolled closed-loop chunk; for a Python-side controller the plant chunk it
    steps and, through its ``reset``, its own Functions, so that later tasks only
    load the compiled libraries from the shared cache. A Python-side controller is
    also timed over a few calls (to schedule its runs).

    Parameters
    ----------
    req : ControllerRequest

    Returns
    -------
    ControllerInfo
        Never raises: a controller that cannot be built comes back with ``error`` set.
    """
    info = ControllerInfo(req.name, started=time.time())
    with _collect_warnings(info.warnings):
        return _prepare(req, info)


def _prepare(req: ControllerRequest, info: ControllerInfo) -> ControllerInfo:
    t0 = time.perf_counter()
    try:
        model = _model(req.design)
        c = _controller(req)
        info.cls = type(c).__name__
        info.description = (inspect.getdoc(c) or "").split("\n\n")[0].replace("\n", " ")
        info.details = describe(c)
        if isinstance(c, sim.Controller):
            info.kind = "rolled"
            sim.chunk_function(model, c, sim.CHUNK, req.native)
            info.prototype = _pickled(c)
        elif isinstance(c, sim.PyController):
            info.kind = "python"
            ratio = int(round(c.dt_s / req.design.timing.plant_dt_s))
            sim.chunk_function(model, sim.OpenLoop(), max(ratio, 1), req.native)
            info.prototype = _pickled(c)  # before reset: a fresh controller for every task
            # reset builds (and compiles, cached on disk) what the controller's steps call
            x0 = model.x0()
            c.reset(model, x0, model.pvec(req.design))
            info.dt_s = c.dt_s
            info.step_s, info.timed_calls, info.warmup_calls = _time_steps(
                model, c, req.design, req.native)
        else:
            raise SpinectlError(f"controllers.make returned a {type(c).__name__}, not a "
                                "Controller or PyController")
    except Exception as e:  # noqa: BLE001 - one line in the report
        info.error = _one_line(e)
    info.wall_s = time.perf_counter() - t0
    return info


#: Calls of a Python-side controller's timing run at build time, and the first of them
#: left out as warm-up (first loads of its compiled code, the first solves of the step).
TIMING_CALLS, WARMUP_CALLS = 40, 10


def steady_call_cost(starts, warmup: int = WARMUP_CALLS) -> float:
    """Steady cost of one controller sample from the CPU clock read at the start of
    every call.

    The interval from one call's start to the next is one whole sample as a run pays
    it (the call, then the plant stepped over its hold). The first ``warmup`` intervals
    are left out (loading compiled code, the first solves); the rest are averaged.

    Parameters
    ----------
    starts : sequence of float
        Process CPU time at the start of every call [s], in call order.
    warmup : int
        Intervals left out at the start (all are kept when there are no more than
        ``warmup`` of them).

    Returns
    -------
    float
        Mean CPU time per sample after the warm-up [s].

    Raises
    ------
    ValueError
        Fewer than two calls (no whole sample), or ``warmup`` negative.
    """
    if warmup < 0:
        raise ValueError(f"warmup: expected an integer >= 0, got {warmup}")
    steps = np.diff(np.asarray(starts, dtype=float))
    if steps.size == 0:
        raise ValueError(f"timing a controller needs at least 2 calls, got {len(starts)}")
    kept = steps[warmup:] if steps.size > warmup else steps
    return float(kept.mean())


class _CallClock(sim.PyController):
    """Wraps a Python-side controller and reads the process CPU clock at the start of
    every call (``starts``)."""

    def __init__(self, inner: sim.PyController):
        self.inner, self.starts = inner, []
        self.name, self.dt_s, self.preview = inner.name, inner.dt_s, inner.preview

    @property
    def events(self):
        return getattr(self.inner, "events", [])

    def reset(self, model, x0, p):
        self.inner.reset(model, x0, p)
        self.starts = []

    def step(self, t, meas, ref):
        self.starts.append(time.process_time())
        return self.inner.step(t, meas, ref)


def _time_steps(model, c, params, native: bool, calls: int = TIMING_CALLS,
                warmup: int = WARMUP_CALLS) -> tuple[float, int, int]:
    """Steady CPU time per controller sample [s] of a Python-side controller in closed
    loop, the calls it averages and those left out first.

    A short run (``calls`` + 1 controller samples of a 2 deg step of the top joint from
    rest), plant included, timed call by call with the first ``warmup`` left out
    (:func:`steady_call_cost`). CPU time, not wall time: the estimate does not depend on
    what else the machine is doing."""
    sc = scn.fig16(model.n, step_deg=2.0, t_step_s=2 * c.dt_s,
                   duration_s=(calls + 1) * c.dt_s)
    clock = _CallClock(c)
    sim.run_python(model, sc, clock, params, sim.Sensors(), native)
    n = len(clock.starts) - 1
    left = warmup if n > warmup else 0
    return steady_call_cost(clock.starts, warmup), n - left, left


def _decimate(df, max_points: int):
    step = max(1, math.ceil(len(df) / max_points))
    out = df.iloc[::step]
    if (len(df) - 1) % step:
        out = df.iloc[list(range(0, len(df), step)) + [len(df) - 1]]
    return out.reset_index(drop=True)


def envelope(df, bins: int):
    """Peak-preserving view of a full-rate time series for plots.

    Parameters
    ----------
    df : DataFrame
        Numeric columns, ``t_s`` [s] among them.
    bins : int
        Bins of consecutive samples.

    Returns
    -------
    DataFrame
        Per bin, one row of each column's minimum (at the bin's first time) and one of
        its maximum (at its last time); a series shorter than 2 ``bins`` as it is.
    """
    if len(df) <= 2 * bins:
        return df.reset_index(drop=True)
    a = df.to_numpy(dtype=float)
    k = math.ceil(len(a) / bins)
    pad = (-len(a)) % k
    if pad:
        a = np.vstack([a, np.repeat(a[-1:], pad, axis=0)])
    b = a.reshape(-1, k, a.shape[1])
    lo, hi = b.min(axis=1), b.max(axis=1)
    ti = df.columns.get_loc("t_s")
    lo[:, ti], hi[:, ti] = b[:, 0, ti], b[:, -1, ti]
    out = np.empty((2 * len(b), a.shape[1]))
    out[0::2], out[1::2] = lo, hi
    return pd.DataFrame(out, columns=df.columns)


def compute_metrics(result, params) -> list[dict]:
    """Per-joint metrics of a run as plain dicts (:func:`spinectl.metrics.compute`).

    Parameters
    ----------
    result : SimResult
        A closed-loop run.
    params : SpineParams
        The plant parameters of the run.

    Returns
    -------
    list of dict
        One dict per joint: the :class:`~spinectl.metrics.JointMetrics` fields (SI
        units, names with units) but the scenario and controller names, plus the
        run-level ``run_steady_power_W`` [W].
    """
    run_p = float(metrics.steady_power(result))
    rows = []
    for m in metrics.compute(result, params):
        row = {k: (v.item() if hasattr(v, "item") else v) for k, v in m.as_dict().items()
               if k not in ("scenario", "controller")}
        row["run_steady_power_W"] = run_p
        rows.append(row)
    return rows


def run_task(task: Task, prototype: bytes | None = None) -> TaskResult:
    """Run one task (in a worker process, a Dask worker or in-process).

    Parameters
    ----------
    task : Task
    prototype : bytes, optional
        The pickled controller built before the fan-out (the worker then skips its
        design).

    Returns
    -------
    TaskResult
        Never raises for a failing controller or simulation: the result carries the
        one-line error.
    """
    caught: list = []
    started = time.time()
    with _collect_warnings(caught):
        res = _run_one(task, prototype)
    res.warnings, res.started = caught, started
    return res


def _run_one(task: Task, prototype: bytes | None) -> TaskResult:
    t0 = time.perf_counter()
    res = TaskResult(task.key, task.run_id, task.controller.name, task.scenario.name, [], None,
                     worker=f"{platform.node()}:{os.getpid()}")
    try:
        model = _model(task.controller.design)
        ctrl = _controller(task.controller, prototype)
    except Exception as e:  # noqa: BLE001
        res.error, res.error_kind = _one_line(e), "build"
        res.wall_s = time.perf_counter() - t0
        return res
    sensors = sim.Sensors(encoder_rad=task.sensors[0], current_noise_A=task.sensors[1],
                          seed=task.seed)
    try:
        if isinstance(ctrl, sim.PyController) and task.time_limit_s:
            ctrl = _TimeLimited(ctrl, task.time_limit_s)
        r = controllers.run(model, task.scenario, ctrl, params=task.plant, sensors=sensors,
                            native=task.controller.native)
        res.metrics = compute_metrics(r, task.plant)
        res.timeseries = _decimate(r.data, task.max_points)
        res.timeseries_csv = csv_bytes(res.timeseries)
        res.envelope = envelope(r.data, task.max_points)
        if r.stats is not None and len(r.stats):
            res.stats = r.stats.copy()
        res.events = [str(e) for e in r.events][:100]
        res.sim_wall_s, res.samples, res.dt_s = r.wall_s, len(r.data), r.dt_s
    except SimulationError as e:
        res.error, res.error_kind = _one_line(e), "simulation"
    except TimeLimitExceeded as e:
        res.error, res.error_kind = str(e), "time-limit"
    except Exception as e:  # noqa: BLE001
        res.error, res.error_kind = _one_line(e), "internal"
    res.wall_s = time.perf_counter() - t0
    return res


class TimeLimitExceeded(SpinectlError):
    """A run of a Python-side controller went over the sweep's ``run_time_limit_s``."""


class _TimeLimited(sim.PyController):
    """Wraps a Python-side controller: a call after ``limit_s`` of wall time since
    ``reset`` raises :class:`TimeLimitExceeded` (the run is reported, not cached: its
    outcome depends on the machine)."""

    def __init__(self, inner: sim.PyController, limit_s: float):
        self.inner, self.limit_s = inner, limit_s
        self.name, self.dt_s, self.preview = inner.name, inner.dt_s, inner.preview
        self._t0 = time.perf_counter()

    @property
    def events(self):
        return getattr(self.inner, "events", [])

    def reset(self, model, x0, p):
        self.inner.reset(model, x0, p)
        self._t0 = time.perf_counter()

    def step(self, t, meas, ref):
        if time.perf_counter() - self._t0 > self.limit_s:
            raise TimeLimitExceeded(f"stopped at t = {t:.4g} s of the scenario: over the "
                                    f"sweep's run_time_limit_s = {self.limit_s:g} s of wall "
                                    "time")
        return self.inner.step(t, meas, ref)


def _run_item(item: tuple[Task, bytes | None]) -> TaskResult:
    """Executor entry point: ``item = (task, prototype)``."""
    return run_task(*item)
