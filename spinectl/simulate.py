"""Simulation: the plant step, sensors and a controller rolled over time.

Everything that happens in one plant sample — sensors, controller, coil and joint
dynamics, contacts — is one CasADi Function (:func:`loop_step`). A run rolls it
over time with ``mapaccum`` in compiled chunks (:data:`CHUNK` samples per call),
so there is no per-sample Python work. A controller that cannot be written in
CasADi (NMPC) implements :class:`PyController` and steps the same plant chunk
Function from Python at its own sample time (:func:`run_python`). Both kinds satisfy
the :class:`ControllerProtocol`, and :func:`run` takes either.

Open-loop runs use :class:`OpenLoop`, a controller that passes the scenario's duty
cycles through.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import casadi as ca
import numpy as np
import pandas as pd

from .codegen import compiled
from .errors import SimulationError
from .model import Spine
from .params import SpineParams
from .scenarios import Scenario

#: Plant samples per compiled call.
CHUNK = 1000


class ControllerProtocol(Protocol):
    """What every controller provides, whichever way it is stepped.

    Two kinds implement it, and :func:`run` takes either:

    * :class:`RolledController` (the cascaded PIs, fixed or gain-scheduled, and
      :class:`OpenLoop`): one CasADi Function ``(xc, meas, cmd, pc) -> (xc_next, u,
      aux)`` (:meth:`RolledController.build`) evaluated every plant sample and rolled
      together with the plant in compiled chunks; its state ``xc`` lives in the run.
    * :class:`PyController` (the NMPC): stepped from Python every :attr:`dt_s` seconds
      (:meth:`PyController.step`), keeping its own state between calls.

    Attributes
    ----------
    name : str
        Label in results (:attr:`SimResult.controller`).
    dt_s : float or None
        Sample time [s]: how often the controller computes a new command (a rolled
        controller's fastest loop; ``None``: every plant sample).
    stats : dict
        Summary of the calls since :meth:`reset` (empty where the controller keeps none).
    """

    name: str

    @property
    def dt_s(self) -> float | None:
        """Sample time [s] (``None``: every plant sample)."""
        ...  # pragma: no cover - interface

    @property
    def stats(self) -> dict:
        """Summary of the calls since :meth:`reset`."""
        ...  # pragma: no cover - interface

    def reset(self, model: Spine, x0: np.ndarray, p: np.ndarray) -> None:
        """Start a run.

        Parameters
        ----------
        model : Spine
            The plant model of the run.
        x0 : numpy.ndarray
            Initial plant state.
        p : numpy.ndarray
            The plant's parameter vector (:meth:`Spine.pvec`, tip load included).
        """
        ...  # pragma: no cover - interface


class RolledController:
    """A controller written in CasADi, rolled together with the plant.

    Subclasses set :attr:`name`, :attr:`nxc` (controller state size) and
    :attr:`aux_names` (logged signals), and implement :meth:`build` returning
    ``(xc, meas, cmd, pc) -> (xc_next, u, aux)`` evaluated once per plant sample,
    where ``meas = [theta (N), i_left (N), i_right (N)]`` after the sensor model,
    ``cmd`` is the scenario's command (references, or duties for open loop), and
    ``pc`` is :meth:`pvec` (numeric controller parameters, symbolic in the Function
    so that gains change without recompiling). Satisfies :class:`ControllerProtocol`.
    """

    name = "controller"
    nxc = 0
    aux_names: tuple[str, ...] = ()
    command = "reference"  # which scenario signal feeds ``cmd``: "reference" or "duty"
    dt_s: float | None = None  # sample time [s]; None: every plant sample

    def build(self, model: Spine) -> ca.Function:  # pragma: no cover - interface
        """The controller step ``(xc, meas, cmd, pc) -> (xc_next, u, aux)``.

        Parameters
        ----------
        model : Spine

        Returns
        -------
        casadi.Function
        """
        raise NotImplementedError

    def pvec(self) -> np.ndarray:
        """The numeric parameters ``pc`` of the step (none by default).

        Returns
        -------
        numpy.ndarray
        """
        return np.zeros(0)

    def xc0(self, model: Spine, x0: np.ndarray) -> np.ndarray:
        """The initial controller state (zeros by default).

        Parameters
        ----------
        model : Spine
        x0 : numpy.ndarray
            Initial plant state.

        Returns
        -------
        numpy.ndarray
            Length :attr:`nxc`.
        """
        return np.zeros(self.nxc)

    def cache_key(self) -> str:
        """Identifies the structure of :meth:`build` (not its numeric parameters).

        Returns
        -------
        str
        """
        return type(self).__name__

    def reset(self, model: Spine, x0: np.ndarray, p: np.ndarray) -> None:
        """Nothing to do: a rolled controller's state lives in the run (:meth:`xc0`).

        Parameters
        ----------
        model : Spine
        x0 : numpy.ndarray
            Initial plant state.
        p : numpy.ndarray
            The plant's parameter vector.
        """

    @property
    def stats(self) -> dict:
        """Empty: a rolled controller's calls are not timed one by one."""
        return {}


#: The CasADi base class under its former name: code that subclasses it, or asks whether a
#: controller is rolled with the plant (``isinstance``), keeps working.
Controller = RolledController


class OpenLoop(RolledController):
    """Passes the scenario's duty cycles (2N channels) straight to the converters."""

    name = "open-loop"
    command = "duty"

    def build(self, model: Spine) -> ca.Function:
        """The pass-through step: ``u = clip(cmd, 0, 1)``.

        Parameters
        ----------
        model : Spine

        Returns
        -------
        casadi.Function
        """
        n = model.n
        xc, meas, cmd, pc = (ca.SX.sym(k, m) for k, m in
                             (("xc", 0), ("meas", 3 * n), ("cmd", 2 * n), ("pc", 0)))
        u = ca.fmin(ca.fmax(cmd, 0), 1)
        return ca.Function("open_loop", [xc, meas, cmd, pc], [xc, u, ca.SX(0, 1)])


class PyController:
    """A controller stepped from Python every :attr:`dt_s` seconds (e.g. NMPC).

    :meth:`step` gets the time [s], the measurement ``[theta, i_left, i_right]``
    and the reference trajectory over the controller's preview (rows: samples of
    ``dt_s`` from now on, columns: joints) and returns the duty cycles (2N) to
    hold until the next call, plus a dict of statistics to log (numbers only).
    Satisfies :class:`ControllerProtocol`.
    """

    name = "python"
    dt_s = 1e-3
    preview = 1  # reference samples handed to step()

    def reset(self, model: Spine, x0: np.ndarray, p: np.ndarray) -> None:
        """Start a run (nothing by default).

        Parameters
        ----------
        model : Spine
        x0 : numpy.ndarray
            Initial plant state.
        p : numpy.ndarray
            The plant's parameter vector (tip load included).
        """

    def step(self, t: float, meas: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, dict]:
        """One controller sample.

        Parameters
        ----------
        t : float
            Time [s].
        meas : numpy.ndarray
            ``[theta (N) [rad], i_left (N) [A], i_right (N) [A]]`` after the sensors.
        ref : numpy.ndarray
            Reference preview [rad], shape (:attr:`preview`, N).

        Returns
        -------
        u : numpy.ndarray
            Duty cycles ``[left (N), right (N)]`` held until the next call.
        info : dict
            Numbers to log for this call (``SimResult.stats``).
        """
        raise NotImplementedError

    @property
    def stats(self) -> dict:
        """Summary of the calls since :meth:`reset` (none by default)."""
        return {}


@dataclass(frozen=True)
class Sensors:
    """Sensor models.

    Parameters
    ----------
    encoder_rad : float
        Encoder resolution [rad] (0: ideal).
    current_noise_A : float
        Standard deviation of the current measurement noise [A].
    seed : int
        Seed of the noise.
    """

    encoder_rad: float = 0.0
    current_noise_A: float = 0.0
    seed: int = 0


@dataclass
class SimResult:
    """One run: time series and metadata.

    Parameters
    ----------
    data : pandas.DataFrame
        Time series, units in the column names.
    scenario, controller : str
        Names.
    dt_s : float
        Plant sample time [s].
    wall_s : float
        Wall time of the run [s].
    meta : dict
        Tip load, native flag and the scenario's labels.
    stats : pandas.DataFrame, optional
        One row per call of a Python-side controller.
    events : list
        The controller's recorded failures.
    """

    data: pd.DataFrame
    scenario: str
    controller: str
    dt_s: float
    wall_s: float
    meta: dict = field(default_factory=dict)
    stats: pd.DataFrame | None = None  # per controller call (Python-side controllers)
    events: list = field(default_factory=list)

    def __repr__(self):
        last = self.data.iloc[-1]
        n = sum(c.startswith("theta") for c in self.data.columns)
        th = ", ".join(f"{np.rad2deg(last[f'theta{j + 1}_rad']):.2f}" for j in range(n))
        return (f"SimResult({self.controller} on {self.scenario}: {len(self.data)} samples of "
                f"{self.dt_s:g} s, final angles [{th}] deg, wall {self.wall_s:.2f} s)")


def _log_names(model: Spine, ctrl: RolledController) -> list[str]:
    n = model.n
    j = range(1, n + 1)
    return ([f"i_left{k}_A" for k in j] + [f"i_right{k}_A" for k in j] + [f"tau{k}_Nm" for k in j]
            + ["copper_W", "power_W"] + [f"tau_contact{k}_Nm" for k in j]
            + model.layout.u_names() + list(ctrl.aux_names))


_STEPS: dict = {}
_CHUNKS: dict = {}


def _build_loop_step(model: Spine, ctrl: RolledController) -> ca.Function:
    n = model.n
    lay = model.layout
    c_fun = ctrl.build(model)
    nr = c_fun.size1_in(2)
    npc = c_fun.size1_in(3)
    nz = lay.nx + n + ctrl.nxc
    z = ca.SX.sym("z", nz)
    r = ca.SX.sym("cmd", nr)
    w = ca.SX.sym("w", n)
    noise = ca.SX.sym("noise", 2 * n)
    p = ca.SX.sym("p", lay.np)
    pc = ca.SX.sym("pc", npc)
    sens = ca.SX.sym("sens", 1)
    dt = ca.SX.sym("dt")
    x, s, xc = z[:lay.nx], z[lay.nx:lay.nx + n], z[lay.nx + n:]
    i_l, i_r, _, _, _ = model.outputs(x, ca.DM.zeros(lay.nu), p)
    q = sens[0]
    th = x[:n]
    th_meas = ca.if_else(q > 0, q * ca.floor(th / ca.fmax(q, 1e-300) + 0.5), th)
    meas = ca.vertcat(th_meas, i_l + noise[:n], i_r + noise[n:])
    xc_next, u, aux = c_fun(xc, meas, r, pc)
    x_next, s_next, tau_c = model.step(x, s, u, w, p, dt)
    _, _, tau, copper, power = model.outputs(x, u, p)
    log = ca.vertcat(i_l, i_r, tau, copper, power, tau_c, u, aux)
    outs = ca.cse([ca.vertcat(x_next, s_next, xc_next), log])  # merge repeated subexpressions
    return ca.Function("loop_step", [z, r, w, noise, p, pc, sens, dt], outs,
                       ["z", "cmd", "w", "noise", "p", "pc", "sens", "dt"], ["z_next", "log"])


def loop_step(model: Spine, ctrl: RolledController) -> ca.Function:
    """One plant sample with sensors and controller.

    Parameters
    ----------
    model : Spine
    ctrl : RolledController

    Returns
    -------
    casadi.Function
        ``(z, cmd, w, noise, p, pc, sens, dt) -> (z_next, log)`` where
        ``z = [x, s, xc]`` and ``log`` follows the result columns (cached per model and
        controller structure).
    """
    key = (model, ctrl.cache_key())
    if key not in _STEPS:
        _STEPS[key] = _build_loop_step(model, ctrl)
    return _STEPS[key]


def chunk_function(model: Spine, ctrl: RolledController, length: int = CHUNK,
                   native: bool = True):
    """:func:`loop_step` rolled over ``length`` samples.

    Parameters
    ----------
    model : Spine
    ctrl : RolledController
    length : int
        Plant samples per call.
    native : bool
        Compile to C (else the CasADi VM).

    Returns
    -------
    callable
        ``(z, cmd, w, noise, p, pc, sens, dt, out=None) -> (z_after_each_sample, log)``
        on numpy arrays (cached).
    """
    key = (model, ctrl.cache_key(), length, native)
    if key not in _CHUNKS:
        step = loop_step(model, ctrl)
        acc = step.mapaccum(f"loop_{length}", length, [0], [0])
        # constant inputs (p, pc, sens, dt) enter once and are broadcast inside
        ins = [ca.MX.sym(step.name_in(k), step.size1_in(k), length if k in (1, 2, 3) else 1)
               for k in range(step.n_in())]
        outs = acc(*[a if k in (0, 1, 2, 3) else ca.repmat(a, 1, length)
                     for k, a in enumerate(ins)])
        f = ca.Function(f"chunk_{length}", ins, outs, step.name_in(), step.name_out())
        _CHUNKS[key] = _Caller(compiled(f) if native else f)
    return _CHUNKS[key]


class _Caller:
    """Calls a chunk Function through preallocated numpy buffers (no DM conversions).

    CasADi is column-major, so a C-ordered numpy array of shape (length, rows) is
    exactly a (rows x length) CasADi matrix.
    """

    def __init__(self, f: ca.Function):
        self.f = f
        self.length = f.size2_in(1)

    def __call__(self, z, cmd, w, noise, p, pc, sens, dt, out=None):
        """Inputs as arrays of shape (length, width) for cmd, w, noise; returns
        ``(z_after_each_sample, log)`` as arrays of shape (length, width), written into
        ``out`` (two C-contiguous arrays of those shapes) when given."""
        buf, run = self.f.buffer()
        args = [np.ascontiguousarray(a, dtype=float) for a in
                (z, cmd, w, noise, p, pc, sens, np.atleast_1d(dt))]
        for k, a in enumerate(args):
            buf.set_arg(k, memoryview(a))
        if out is None:
            out = (np.empty((self.length, self.f.size1_out(0))),
                   np.empty((self.length, self.f.size1_out(1))))
        for k, a in enumerate(out):
            if not a.flags.c_contiguous or a.shape != (self.length, self.f.size1_out(k)):
                raise ValueError("chunk output buffer of the wrong shape or layout")
            buf.set_res(k, memoryview(a))
        run()
        return out


def _signals(model: Spine, sc: Scenario, t: np.ndarray, command: str):
    n = model.n
    zeros = np.zeros((t.size, n))
    w = sc.torque.sample(t) if sc.torque is not None else zeros
    if command == "duty":
        cmd = sc.duty.sample(t) if sc.duty is not None else np.zeros((t.size, 2 * n))
    else:
        cmd = sc.reference.sample(t) if sc.reference is not None else zeros
    for name, arr, width in (("torque", w, n), (command, cmd, 2 * n if command == "duty" else n)):
        if arr.shape[1] != width:
            raise SimulationError(f"scenario {sc.name}: signal '{name}' has {arr.shape[1]} "
                                  f"channels, expected {width}")
    return cmd, w


def _initial(model: Spine, sc: Scenario):
    x0 = model.x0(sc.theta0)
    return x0, np.zeros(model.n)


def _check_finite(z, log, t, names):
    bad = ~np.isfinite(z)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise SimulationError(f"simulation diverged at t = {t[k]:.6g} s: state '{names[j]}' = "
                              f"{z[k, j]}")
    badl = ~np.isfinite(log)
    if badl.any():
        k, j = np.argwhere(badl)[0]
        raise SimulationError(f"simulation diverged at t = {t[k]:.6g} s: signal "
                              f"'{names[len(z[0]) + j] if len(names) > len(z[0]) + j else j}' "
                              "is not finite")


def _frame(model: Spine, ctrl: RolledController, t, z, log, cmd, sc: Scenario) -> pd.DataFrame:
    n = model.n
    lay = model.layout
    cols = {"t_s": t}
    xn = lay.x_names()
    for k in range(lay.nx):
        cols[xn[k]] = z[:, k]
    for k in range(n):
        cols[f"contact{k + 1}"] = z[:, lay.nx + k].round().astype(int)
    for name, col in zip(_log_names(model, ctrl), log.T, strict=True):
        cols[name] = col
    if ctrl.command == "reference" and sc.reference is not None:
        for k in range(n):
            cols[f"ref{k + 1}_rad"] = cmd[:, k]
    return pd.DataFrame(cols)


def run(model: Spine, scenario: Scenario, controller: ControllerProtocol | None = None,
        params: SpineParams | None = None, sensors: Sensors = Sensors(),
        native: bool = True, dt_s: float | None = None, progress: bool = False
        ) -> SimResult:
    """Run a scenario with any controller (default: open loop).

    A :class:`RolledController` runs with the plant in compiled chunks
    (:func:`run_rolled`), a :class:`PyController` steps the plant from Python
    (:func:`run_python`).

    Parameters
    ----------
    model : Spine
        The plant model.
    scenario : Scenario
        References or duties, disturbance torques, initial angles, tip load.
    controller : ControllerProtocol, optional
        Default :class:`OpenLoop` (the scenario's duty cycles).
    params : SpineParams, optional
        Numeric parameters (default the model's); same N and flux degree.
    sensors : Sensors
        Encoder resolution and current noise (seeded).
    native : bool
        Compile to C when a compiler is present (else the CasADi VM).
    dt_s : float, optional
        Plant sample time [s] (default ``params.timing.plant_dt_s``).
    progress : bool
        Show a progress bar over the calls of a Python-side controller.

    Returns
    -------
    SimResult

    Raises
    ------
    SimulationError
        If ``controller`` is neither kind.
    """
    if controller is None:
        controller = OpenLoop()
    if isinstance(controller, PyController):
        return run_python(model, scenario, controller, params, sensors, native, dt_s,
                          progress=progress)
    if not isinstance(controller, RolledController):
        raise SimulationError(f"controller {getattr(controller, 'name', controller)!r}: a "
                              f"{type(controller).__name__} is neither a RolledController nor "
                              "a PyController")
    return run_rolled(model, scenario, controller, params, sensors, native, dt_s)


def run_rolled(model: Spine, scenario: Scenario, controller: RolledController,
               params: SpineParams | None = None, sensors: Sensors = Sensors(),
               native: bool = True, dt_s: float | None = None) -> SimResult:
    """Run a scenario with a CasADi controller in compiled chunks.

    Parameters
    ----------
    model : Spine
        The plant model.
    scenario : Scenario
        References or duties, disturbance torques, initial angles, tip load.
    controller : RolledController
        The controller rolled with the plant.
    params : SpineParams, optional
        Numeric parameters (default the model's); same N and flux degree.
    sensors : Sensors
        Encoder resolution and current noise (seeded).
    native : bool
        Compile to C when a compiler is present (else the CasADi VM).
    dt_s : float, optional
        Plant sample time [s] (default ``params.timing.plant_dt_s``).

    Returns
    -------
    SimResult
    """
    ctrl = controller
    par = params or model.params
    dt = dt_s or par.timing.plant_dt_s
    steps = int(round(scenario.duration_s / dt))
    t = np.arange(steps) * dt
    cmd, w = _signals(model, scenario, t, ctrl.command)
    noise = _noise(model.n, steps, sensors)
    p = model.pvec(par, scenario.load_kg)
    x0, s0 = _initial(model, scenario)
    z = np.concatenate([x0, s0, ctrl.xc0(model, x0)])
    pc = ctrl.pvec()
    sens = [sensors.encoder_rad]
    f = chunk_function(model, ctrl, CHUNK, native)
    # inputs padded to whole chunks; outputs preallocated, written in place by each call
    blocks = -(-steps // CHUNK)
    pad = blocks * CHUNK - steps
    cmd_p, w_p, noise_p = (np.ascontiguousarray(np.pad(a, ((0, pad), (0, 0)), mode="edge"))
                           for a in (cmd, w, noise))
    zs = np.empty((blocks * CHUNK + 1, z.size))  # zs[k]: state at the start of sample k
    zs[0] = z
    logs = np.empty((blocks * CHUNK, f.f.size1_out(1)))
    t0 = time.perf_counter()
    done = 0
    for b in range(blocks):
        sl = slice(b * CHUNK, (b + 1) * CHUNK)
        f(zs[b * CHUNK], cmd_p[sl], w_p[sl], noise_p[sl], p, pc, sens, dt,
          out=(zs[b * CHUNK + 1:(b + 1) * CHUNK + 1], logs[sl]))
        done = min((b + 1) * CHUNK, steps)
        if not np.isfinite(zs[(b + 1) * CHUNK]).all():
            break
    wall = time.perf_counter() - t0
    names = model.layout.x_names() + [f"contact{k + 1}" for k in range(model.n)]
    _check_finite(zs[:done + 1], logs[:done], np.arange(done + 1) * dt, names)
    zs = zs[:done]
    logs = logs[:done]
    df = _frame(model, ctrl, t[: len(zs)], zs, logs, cmd, scenario)
    return SimResult(df, scenario.name, ctrl.name, dt, wall,
                     meta={"load_kg": scenario.load_kg, "native": native, **scenario.meta})


def _noise(n: int, steps: int, sensors: Sensors) -> np.ndarray:
    if sensors.current_noise_A <= 0:
        return np.zeros((steps, 2 * n))
    rng = np.random.default_rng(sensors.seed)
    return rng.normal(0.0, sensors.current_noise_A, (steps, 2 * n))


def run_python(model: Spine, scenario: Scenario, controller: PyController,
               params: SpineParams | None = None, sensors: Sensors = Sensors(),
               native: bool = True, dt_s: float | None = None, progress: bool = False
               ) -> SimResult:
    """Run a scenario with a Python-side controller stepping the same plant.

    Every ``controller.dt_s`` the controller gets the sensed measurement and the
    reference preview and returns duties, held over the next ``dt_s / dt``
    plant samples, which run as one compiled call.

    Parameters
    ----------
    model : Spine
        The plant model.
    scenario : Scenario
        References, disturbance torques, initial angles, tip load.
    controller : PyController
        Reset at the start of the run.
    params : SpineParams, optional
        Numeric parameters (default the model's).
    sensors : Sensors
        Encoder resolution and current noise (seeded).
    native : bool
        Compile the plant chunk to C when a compiler is present.
    dt_s : float, optional
        Plant sample time [s] (default ``params.timing.plant_dt_s``).
    progress : bool
        Show a progress bar over the controller calls.

    Returns
    -------
    SimResult
        With ``stats`` (one row per controller call) and the controller's ``events``.
    """
    par = params or model.params
    dt = dt_s or par.timing.plant_dt_s
    ratio = int(round(controller.dt_s / dt))
    if ratio < 1 or abs(ratio * dt - controller.dt_s) > 1e-12:
        raise SimulationError(f"controller {controller.name}: dt_s = {controller.dt_s} s is not a "
                              f"whole multiple of the plant sample time {dt} s")
    steps = int(round(scenario.duration_s / dt))
    steps -= steps % ratio
    t = np.arange(steps) * dt
    ref, w = _signals(model, scenario, t, "reference")
    t_prev = np.arange(steps // ratio + controller.preview) * controller.dt_s
    ref_ctrl = (scenario.reference.sample(t_prev) if scenario.reference is not None
                else np.zeros((t_prev.size, model.n)))
    noise = _noise(model.n, steps, sensors)
    p = model.pvec(par, scenario.load_kg)
    x0, s0 = _initial(model, scenario)
    z = np.concatenate([x0, s0])
    ol = OpenLoop()
    f = chunk_function(model, ol, ratio, native)
    meas_fn = model.outputs
    controller.reset(model, x0, p)
    zs, logs, stats = [], [], []
    sens = [sensors.encoder_rad]
    n = model.n
    t0 = time.perf_counter()
    it = range(0, steps, ratio)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=controller.name, unit="call")
    for c, k0 in enumerate(it):
        x = z[:model.layout.nx]
        i_l, i_r, *_ = meas_fn(x, np.zeros(model.layout.nu), p)
        th = x[:n]
        q = sensors.encoder_rad
        th_m = q * np.floor(th / q + 0.5) if q > 0 else th
        meas = np.concatenate([th_m, np.asarray(i_l).ravel() + noise[k0, :n],
                               np.asarray(i_r).ravel() + noise[k0, n:]])
        tc = time.perf_counter()
        u, info = controller.step(t[k0], meas, ref_ctrl[c:c + controller.preview])
        info = {"t_s": t[k0], "wall_s": time.perf_counter() - tc, **(info or {})}
        stats.append(info)
        u = np.clip(np.asarray(u, dtype=float).ravel(), 0.0, 1.0)
        sl = slice(k0, k0 + ratio)
        zk, lk = f(z, np.broadcast_to(u, (ratio, u.size)), w[sl], noise[sl], p, [], sens, dt)
        zs.append(np.vstack([z[None, :], zk[:-1]]))
        logs.append(lk)
        z = zk[-1]
        if not np.isfinite(z).all():
            break
    wall = time.perf_counter() - t0
    zs = np.vstack(zs)
    logs = np.vstack(logs)
    _check_finite(zs, logs, t, model.layout.x_names() + [f"contact{k + 1}" for k in range(n)])

    class _Named(OpenLoop):
        name = controller.name

    df = _frame(model, _Named(), t[: len(zs)], zs, logs, ref, scenario)
    for k in range(n):
        df[f"ref{k + 1}_rad"] = ref[: len(zs), k]
    return SimResult(df, scenario.name, controller.name, dt, wall,
                     meta={"load_kg": scenario.load_kg, "native": native, **scenario.meta},
                     stats=pd.DataFrame(stats), events=list(getattr(controller, "events", [])))
