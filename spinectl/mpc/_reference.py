"""The NMPC's internal reference: the reference the prediction can reach.

A reference step handed to the NMPC without preview is a jump of the whole held
reference: the plan cannot reach it, its QPs are far from the last plan and the joint
overshoots. The controller therefore tracks its own reference, moved towards the
given one at no more than a rate ``reference_rate_radps`` and an acceleration
``reference_accel_radps2`` (a time-optimal double integrator, per joint, that brakes
so as to arrive at the target at rest), and predicts it over the horizon with the
same law: row k of the plan's reference is the internal reference k samples ahead,
the target held (without preview) or the previewed target row by row (with it). The
modes (RTI and converged) share it.

One step of the law, with ``e = target - r`` and the discrete braking velocity
(exact arrival of ``r + v dt`` at rest)::

    v_brake = sign(e) a dt (sqrt(1/4 + 2 |e| / (a dt^2)) - 1/2)
    v+      = v + clip(clip(v_brake, -v_max, v_max) - v, -a dt, a dt)
    r+      = r + v+ dt

and at the target (or past it) ``r+ = target, v+ = 0``. The acceleration limit holds
except at the last samples of a braking phase, where the braking velocity is below one
sample's worth of acceleration (up to 15 % more there).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..codegen import CCall, compile_enabled


def _law(n: int) -> ca.Function:
    """One sample of the rate- and acceleration-limited reference, ``n`` joints."""
    r = ca.SX.sym("r", n)
    v = ca.SX.sym("v", n)
    tgt = ca.SX.sym("target", n)
    lim = ca.SX.sym("lim", 3)  # rate, acceleration, sample time
    vmax, amax, dt = lim[0], lim[1], lim[2]
    e = tgt - r
    adt = amax * dt
    brake = ca.sign(e) * adt * (ca.sqrt(0.25 + 2 * ca.fabs(e) / (adt * dt)) - 0.5)
    v_des = ca.fmin(ca.fmax(brake, -vmax), vmax)
    v1 = v + ca.fmin(ca.fmax(v_des - v, -adt), adt)
    r1 = r + v1 * dt
    # arrived (or past it by rounding): at the target, at rest
    done = ca.fabs(tgt - r1) <= 1e-12
    past = (tgt - r1) * e < 0
    stop = ca.logic_or(done, past)
    r1 = ca.if_else(stop, tgt, r1)
    v1 = ca.if_else(stop, 0, v1)
    return ca.Function("mpc_ref_law", [r, v, tgt, lim], [r1, v1],
                       ["r", "v", "target", "lim"], ["r_next", "v_next"])


def shaper_function(n: int, rows: int) -> ca.Function:
    """``(r, v, targets, lim) -> (rows, r_now, v_now)``: the internal reference now and
    ``rows - 1`` samples ahead, from the last sample's state ``(r, v)`` and the target
    rows (n x rows, column k: the target k samples ahead), and the state now.

    Parameters
    ----------
    n : int
        Joints.
    rows : int
        Reference rows wanted (now and ahead).

    Returns
    -------
    casadi.Function
    """
    law = _law(n)
    r = ca.SX.sym("r", n)
    v = ca.SX.sym("v", n)
    tgt = ca.SX.sym("targets", n, rows)
    lim = ca.SX.sym("lim", 3)
    cols = []
    rk, vk = r, v
    state = None
    for k in range(rows):
        rk, vk = law(rk, vk, tgt[:, k], lim)
        if k == 0:
            state = (rk, vk)
        cols.append(rk)
    return ca.Function("mpc_ref_shape", [r, v, tgt, lim],
                       [ca.horzcat(*cols), state[0], state[1]],
                       ["r", "v", "targets", "lim"], ["rows", "r_now", "v_now"])


class ReferenceShaper:
    """The internal reference of one controller (see the module docstring).

    Parameters
    ----------
    n : int
        Joints.
    rows : int
        Rows of the reference the controller plans with (now and ahead).
    rate_radps, accel_radps2 : float
        Rate [rad/s] and acceleration [rad/s^2] limits.
    dt_s : float
        Sample time [s].
    """

    def __init__(self, n: int, rows: int, rate_radps: float, accel_radps2: float,
                 dt_s: float):
        self.n, self.rows = n, rows
        f = shaper_function(n, rows)
        self._call = None
        if compile_enabled():
            try:
                self._call = CCall(f)
            except RuntimeError:
                self._call = None
        self._f = f
        self._lim = np.array([rate_radps, accel_radps2, dt_s])
        if self._call is not None:
            ins = self._call.inputs
            ins[f.index_in("lim")][:] = self._lim
            self._i_r, self._i_v = f.index_in("r"), f.index_in("v")
            self._i_t = f.index_in("targets")
            self._o_rows = f.index_out("rows")
            self._o_r, self._o_v = f.index_out("r_now"), f.index_out("v_now")
        self.r = np.zeros(n)
        self.v = np.zeros(n)

    def reset(self, theta0: np.ndarray) -> None:
        """Start at the angles ``theta0`` [rad], at rest."""
        self.r = np.array(theta0, dtype=float).ravel()[:self.n].copy()
        self.v = np.zeros(self.n)

    def __call__(self, targets: np.ndarray) -> np.ndarray:
        """Advance one sample towards ``targets`` (rows: now, 1, ... samples ahead; at
        least :attr:`rows` of them) and return the internal reference's rows (now and
        ahead, shape (rows, n)) [rad]."""
        tg = np.ascontiguousarray(targets[:self.rows].T)  # column k: k samples ahead
        c = self._call
        if c is None:
            out, r, v = self._f(self.r, self.v, tg, self._lim)
            self.r, self.v = np.array(r).ravel(), np.array(v).ravel()
            return np.array(out).T
        ins = c.inputs
        ins[self._i_r][:] = self.r
        ins[self._i_v][:] = self.v
        ins[self._i_t][:] = tg.ravel(order="F")
        c()
        self.r = c.outputs[self._o_r].copy()
        self.v = c.outputs[self._o_v].copy()
        return c.outputs[self._o_rows].reshape(self.rows, self.n).copy()
