"""The CasADi controller Function run over the same inputs as the exported C (the
reference of the self-check and the tests), and seeded closed-loop-like test inputs."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..codegen import compiled
from ..model import Spine
from ._contract import ExportableController
from ._generate import controller_function

_REF_FNS: dict = {}


def casadi_reference(controller: ExportableController, model: Spine, theta, i_left, i_right, ref,
                     xc=None, native: bool = False, chunk: int = 1000):
    """The controller Function itself over the same inputs as :meth:`HostController.run`.

    Free running from ``xc0`` (the state at rest, upright), or with the state set from
    ``xc`` before each step.

    Parameters
    ----------
    controller : ExportableController
        The controller.
    model : Spine
        The spine.
    theta : array_like
        Measured joint angles [rad], steps x N.
    i_left, i_right : array_like
        Measured coil currents [A], steps x N each.
    ref : array_like
        Joint angle references [rad], steps x N.
    xc : array_like, optional
        Controller state (steps x NXC) set before each step.
    native : bool
        Compile the roll like the simulator's loop (:func:`spinectl.codegen.compiled`)
        instead of running it in the CasADi VM.
    chunk : int
        Steps rolled per Function call.

    Returns
    -------
    duty : numpy.ndarray
        Duty cycles [1], steps x 2N (left coils, then right coils).
    xc_next : numpy.ndarray
        The state after each step, steps x NXC.
    aux : numpy.ndarray
        The logged signals, steps x NAUX.
    """
    f = controller_function(controller, model)
    meas = np.hstack([np.atleast_2d(a) for a in (theta, i_left, i_right)])
    cmd = np.atleast_2d(ref)
    pc = np.asarray(controller.pvec(), dtype=float)
    steps = meas.shape[0]
    nx = controller.nxc
    xin = None if xc is None else np.asarray(xc, dtype=float).reshape(steps, nx)

    def roller(m):
        key = (model, controller.cache_key(), m, xin is None, native)
        if key not in _REF_FNS:
            acc = f.mapaccum("roll", m, [0], [0]) if xin is None else f.map(m)
            # pc enters once and is broadcast inside (it can hold long schedule tables)
            ins = [ca.MX.sym("xc", nx, 1 if xin is None else m),
                   ca.MX.sym("meas", f.size1_in(1), m), ca.MX.sym("cmd", f.size1_in(2), m),
                   ca.MX.sym("pc", f.size1_in(3))]
            g = ca.Function(f"ref_{m}", ins, acc(*ins[:3], ca.repmat(ins[3], 1, m)))
            _REF_FNS[key] = compiled(g) if native else g
        return _REF_FNS[key]

    outs = [[], [], []]
    x = np.asarray(controller.xc0(model, model.x0()), dtype=float)
    for k0 in range(0, steps, chunk):
        m = min(chunk, steps - k0)
        sl = slice(k0, k0 + m)
        x_arg = x if xin is None else xin[sl].T
        xn, u, aux = roller(m)(x_arg, meas[sl].T, cmd[sl].T, pc)
        for lst, v in zip(outs, (u, xn, aux), strict=True):
            lst.append(np.asarray(v).T.reshape(m, -1))
        if xin is None:
            x = outs[1][-1][-1]
    return tuple(np.vstack(o) for o in outs)


def synthetic_inputs(model: Spine, steps: int, seed: int = 0):
    """Seeded closed-loop-like test inputs.

    Parameters
    ----------
    model : Spine
        The spine (N, joint limit, plant sample time).
    steps : int
        Rows (plant samples).
    seed : int
        Seed of the random generator.

    Returns
    -------
    theta, i_left, i_right, ref : numpy.ndarray
        Each steps x N: angles [rad] drifting over the joint range, coil currents
        0..2 A, references [rad] stepping over +-3 deg every 0.1 s.
    """
    rng = np.random.default_rng(seed)
    n = model.n
    lim = model.params.mechanics.joint_limit_rad
    dt = model.params.timing.plant_dt_s
    hold = max(1, int(round(0.1 / dt)))
    ref = np.repeat(rng.uniform(-np.deg2rad(3), np.deg2rad(3), (steps // hold + 1, n)),
                    hold, axis=0)[:steps]
    theta = np.clip(np.cumsum(rng.normal(0, 2e-4, (steps, n)), axis=0), -lim, lim)
    i_l = np.abs(np.cumsum(rng.normal(0, 0.01, (steps, n)), axis=0)).clip(0, 2)
    i_r = np.abs(np.cumsum(rng.normal(0, 0.01, (steps, n)), axis=0)).clip(0, 2)
    return theta, i_l, i_r, ref
