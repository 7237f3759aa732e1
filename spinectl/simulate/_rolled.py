"""A CasADi controller rolled with the plant: one Function per plant sample, rolled over time
with ``mapaccum`` in compiled chunks."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..codegen import compiled
from ..model import Spine
from ..params import SpineParams
from ..scenarios import Scenario
from ._controllers import RolledController
from ._guards import check_currents, check_sample_time
from ._signals import (
    _IDEAL,
    Sensors,
    SimResult,
    _check_finite,
    _frame,
    _initial,
    _noise,
    _signals,
)

#: Plant samples per compiled call.
CHUNK = 1000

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


def run_rolled(model: Spine, scenario: Scenario, controller: RolledController,
               params: SpineParams | None = None, sensors: Sensors = _IDEAL,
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
    check_sample_time(par, dt)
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
        check_currents(par, logs[b * CHUNK:done, :2 * model.n], b * CHUNK * dt, dt)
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
