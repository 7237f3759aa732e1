"""Operating points (trim) and linear models of the spine from exact CasADi Jacobians.

Trim: for target joint angles theta* and a tip load, the steady state of the full
model has omega = 0, zero joint acceleration and constant flux. With the spine at
rest the joint balance (eq 14, reconstructed) reads::

    tau_e(theta*, i) = g(theta*) + K theta* - tau_ext

(spring + gravity + load, and any external torque), and a constant flux needs
v = R i, i.e. the duty cycle d = R i / V_dc of the averaged buck converter (eq 17).
Each coil pulls one way only, so the coil whose torque has the sign of the needed
torque conducts and the other one is off. The current is found with CasADi's
Newton rootfinder on the model's own torque output (:attr:`Spine.outputs`), so no
equation is written twice.

Linearization: :func:`linearize` returns the Jacobians of :attr:`Spine.ode` and
:attr:`Spine.outputs` at an operating point as a :class:`control.StateSpace` with
named states, inputs and outputs (deviations from the operating point). Contact is
excluded (interior points only). :func:`joint_plant` condenses them into the
single-joint plants the cascaded loops see (the other joints held at their
operating point): duty -> coil current at fixed angle, torque -> position at fixed
current, and the full three-state joint (angle, velocity, flux).
"""

from __future__ import annotations

import argparse
import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import control
import numpy as np

from . import flux as fx
from .errors import DomainError, SolverError
from .mechanics import mech_vector, mechanics_function
from .model import Spine
from .params import SpineParams, load_params

#: Flux [Wb] given to an idle coil when linearizing: the diode clamp i = max(i, 0) has a
#: kink at zero current, and the Jacobian is taken on the conducting side of it.
IDLE_FLUX_WB = 1e-12

#: Relative tolerance on the torque balance accepted from the rootfinder.
TRIM_TOL = 1e-9


# ------------------------------------------------------------------ model cache

@functools.cache
def model_for(params: SpineParams) -> Spine:
    """The :class:`Spine` of ``params`` (built once per parameter set)."""
    return Spine(params)


def _as_model(obj) -> Spine:
    return obj if isinstance(obj, Spine) else model_for(obj)


def _pindex(model: Spine, name: str) -> int:
    return model.layout.p_names().index(name)


def _coeff_slices(model: Spine):
    names = model.layout.p_names()
    d = model.layout.degree
    a0 = names.index("alpha1")
    b0 = names.index("beta1")
    return slice(a0, a0 + d + 1), slice(b0, b0 + d + 1)


_FUNS: dict = {}


def _funs(model: Spine) -> dict:
    """Symbolic helpers of one model: state from currents, trim rootfinder, Jacobians."""
    key = id(model)
    if key in _FUNS and _FUNS[key][0] is model:
        return _FUNS[key][1]
    n, lay = model.n, model.layout
    sa, sb = _coeff_slices(model)
    th = ca.SX.sym("theta", n)
    i_l = ca.SX.sym("i_left", n)
    i_r = ca.SX.sym("i_right", n)
    p = ca.SX.sym("p", lay.np)
    lam_l = ca.vertcat(*[fx.coil_symbolic(th[j], i_l[j], p[sa], p[sb], "left")[0]
                         for j in range(n)])
    lam_r = ca.vertcat(*[fx.coil_symbolic(th[j], i_r[j], p[sa], p[sb], "right")[0]
                         for j in range(n)])
    x = ca.vertcat(th, ca.SX.zeros(n), lam_l, lam_r)
    state = ca.Function("state_from_currents", [th, i_l, i_r, p], [x])

    # ---- trim rootfinder: unknown currents of the conducting coils
    cur = ca.SX.sym("i", n)
    tau_req = ca.SX.sym("tau_req", n)
    sgn = ca.SX.sym("sign", n)  # +1 left coil, -1 right coil, 0 none
    on_l = sgn > 0
    on_r = sgn < 0
    xs = state(th, on_l * cur, on_r * cur, p)
    tau_e = model.outputs(xs, ca.DM.zeros(lay.nu), p)[2]
    # sqrt form: tau ~ i^2 near zero, so sqrt(|tau|) is nearly linear in i (well posed
    # Newton steps); joints that need no torque keep i = 0.
    active = sgn * sgn
    res = ca.if_else(active > 0,
                     ca.sqrt(ca.fmax(sgn * tau_e, 0)) - ca.sqrt(ca.fmax(sgn * tau_req, 0)), cur)
    g = ca.Function("trim_residual", [cur, ca.vertcat(th, tau_req, sgn, p)], [res])
    rf = ca.rootfinder("trim", "newton", g, {"abstol": 1e-14, "max_iter": 60,
                                             "error_on_fail": False})

    # ---- Jacobians of the ODE and of the outputs
    xx = ca.SX.sym("x", lay.nx)
    uu = ca.SX.sym("u", lay.nu)
    ww = ca.SX.sym("w", n)
    f = model.ode(xx, uu, ww, p)
    il, ir, te, _, _ = model.outputs(xx, uu, p)
    y = ca.vertcat(xx[:n], il, ir, te)
    jac = ca.Function("spine_jacobians", [xx, uu, ww, p],
                      [ca.jacobian(f, xx), ca.jacobian(f, uu), ca.jacobian(f, ww),
                       ca.jacobian(y, xx), ca.jacobian(y, uu), f],
                      ["x", "u", "w", "p"], ["A", "B", "Bw", "C", "D", "xdot"])
    out = dict(state=state, rootfinder=rf, residual=g, jac=jac)
    _FUNS[key] = (model, out)
    return out


# ------------------------------------------------------------------ trim

@dataclass(frozen=True)
class OperatingPoint:
    """A steady state of the spine holding target angles (see :func:`trim`).

    Attributes
    ----------
    theta_rad : ndarray (N,)
        Joint angles [rad].
    load_kg : float
        Tip load [kg].
    tau_ext_Nm : ndarray (N,)
        External joint torques [N m] acting on the spine.
    torque_Nm : ndarray (N,)
        Electromagnetic torque each joint needs, g + K theta - tau_ext [N m].
    coil : tuple of str
        Conducting coil per joint: "left" (positive torque), "right" or "none".
    i_left_A, i_right_A : ndarray (N,)
        Coil currents [A].
    duty_left, duty_right : ndarray (N,)
        Steady duty cycles d = R i / V_dc.
    x, u : ndarray
        Model state (4N) and input (2N) at the operating point.
    residual : float
        max |xdot| of the nonlinear ODE at (x, u) [SI units of each state].
    """

    theta_rad: np.ndarray
    load_kg: float
    tau_ext_Nm: np.ndarray
    torque_Nm: np.ndarray
    coil: tuple[str, ...]
    i_left_A: np.ndarray
    i_right_A: np.ndarray
    duty_left: np.ndarray
    duty_right: np.ndarray
    x: np.ndarray = field(repr=False)
    u: np.ndarray = field(repr=False)
    residual: float = 0.0

    @property
    def n(self) -> int:
        return self.theta_rad.size

    @property
    def current_A(self) -> np.ndarray:
        """Current of the conducting coil per joint [A] (0 where none conducts)."""
        return self.i_left_A + self.i_right_A

    def to_dict(self) -> dict:
        """Plain-number dict (JSON-ready)."""
        return {"theta_rad": self.theta_rad.tolist(), "load_kg": self.load_kg,
                "tau_ext_Nm": self.tau_ext_Nm.tolist(), "torque_Nm": self.torque_Nm.tolist(),
                "coil": list(self.coil), "i_left_A": self.i_left_A.tolist(),
                "i_right_A": self.i_right_A.tolist(), "duty_left": self.duty_left.tolist(),
                "duty_right": self.duty_right.tolist(), "residual": self.residual}

    def __str__(self) -> str:
        rows = [f"operating point, tip load {self.load_kg:g} kg, ODE residual "
                f"{self.residual:.2e}",
                f"{'joint':>5} {'theta_deg':>9} {'torque_Nm':>10} {'coil':>5} {'current_A':>9} "
                f"{'duty':>7}"]
        for j in range(self.n):
            d = self.duty_left[j] + self.duty_right[j]
            rows.append(f"{j + 1:>5} {np.rad2deg(self.theta_rad[j]):>9.3f} "
                        f"{self.torque_Nm[j]:>10.5f} {self.coil[j]:>5} "
                        f"{self.current_A[j]:>9.5f} {d:>7.5f}")
        return "\n".join(rows)

    __repr__ = __str__


def steady_duty(params: SpineParams, current_A) -> np.ndarray:
    """Duty cycle that holds a coil current at steady flux: eq 17 with d lambda/dt = 0,
    d V_dc = R i (the averaged buck converter)."""
    e = params.electrical
    return e.coil_resistance_ohm * np.asarray(current_A, dtype=float) / e.bus_voltage_V


def holding_torque(params: SpineParams, theta, load_kg=0.0, tau_ext=None) -> np.ndarray:
    """Electromagnetic torque [N m] that holds the spine at rest at ``theta``:
    g(theta) + K theta - tau_ext (eq 14 at rest, exact tip-load term).

    ``theta`` is one angle vector (N,) or K of them (K, N), with ``load_kg`` and
    ``tau_ext`` broadcast to the rows; all rows in one mapped call of the mechanics.
    """
    theta = np.asarray(theta, dtype=float)
    rows = np.atleast_2d(theta)
    kk, n = rows.shape
    loads = np.broadcast_to(np.asarray(load_kg, dtype=float), (kk,))
    mech = np.column_stack([mech_vector(params, load) for load in loads])
    g = np.asarray(mechanics_function(n).map(kk)(rows.T, np.zeros((n, kk)), mech)[2]).T
    k = np.asarray(params.mechanics.springs_Nm_per_rad)
    w = 0.0 if tau_ext is None else np.broadcast_to(np.asarray(tau_ext, dtype=float), rows.shape)
    tau = g + k * rows - w
    return tau.reshape(theta.shape) if theta.ndim == 1 else tau


def _check_targets(params: SpineParams, theta: np.ndarray):
    n = params.n
    if theta.ndim != 2 or theta.shape[1] != n:
        raise DomainError(f"trim: expected {n} joint angles, got shape {theta.shape[1:]}")
    lim = params.mechanics.joint_limit_rad
    bad = np.argwhere(np.abs(theta) >= lim)
    if bad.size:
        k, j = bad[0]
        raise DomainError(
            f"trim: joint {j + 1} angle {np.rad2deg(theta[k, j]):.3f} deg is at or beyond the "
            f"stop (+-{np.rad2deg(lim):.3f} deg); operating points are interior only")
    if not np.all(np.isfinite(theta)):
        raise DomainError("trim: joint angles must be finite")


def trim_many(model, theta, load_kg=0.0, tau_ext=None, params: SpineParams | None = None
              ) -> list[OperatingPoint]:
    """Operating points for many target angle vectors in one vectorised solve.

    Parameters
    ----------
    model : Spine or SpineParams
    theta : array_like (K, N)
        Target joint angles [rad], one row per operating point.
    load_kg : float or array_like (K,)
        Tip load per point [kg].
    tau_ext : array_like (N,) or (K, N), optional
        External joint torques [N m].
    params : SpineParams, optional
        Numeric parameters (default the model's).

    Returns
    -------
    list of OperatingPoint

    Raises
    ------
    DomainError
        A target at or beyond a stop, or one that needs more torque than the coil gives
        at the current limit (or a duty cycle above 1).
    SolverError
        The rootfinder did not reach the torque balance.
    """
    model = _as_model(model)
    par = params or model.params
    n = model.n
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    _check_targets(par, theta)
    kk = theta.shape[0]
    loads = np.broadcast_to(np.asarray(load_kg, dtype=float), (kk,))
    w = np.zeros((kk, n)) if tau_ext is None else np.broadcast_to(
        np.asarray(tau_ext, dtype=float), (kk, n)).copy()
    tau = holding_torque(par, theta, loads, w)
    sgn = np.sign(tau)
    sgn[np.abs(tau) < 1e-14] = 0.0
    coeffs = par.flux
    i_max = par.electrical.current_limit_A
    th_coil = np.where(sgn < 0, -theta, theta)  # left-coil angle of the conducting coil
    # feasibility at the current limit (the torque of one coil grows with its current)
    tau_max = fx.torque(th_coil, i_max, coeffs, check="off")
    over = np.argwhere((sgn != 0) & (np.abs(tau) > tau_max))
    if over.size:
        k, j = over[0]
        side = "left" if sgn[k, j] > 0 else "right"
        raise DomainError(
            f"trim: joint {j + 1} at {np.rad2deg(theta[k, j]):.3f} deg with tip load "
            f"{loads[k]:g} kg needs {abs(tau[k, j]):.4g} N m, more than the {side} coil gives at "
            f"the current limit {i_max:g} A ({tau_max[k, j]:.4g} N m)")
    # eq 20-style start: i = sqrt(|tau| / tau(theta, 1 A))
    tau1 = fx.torque(th_coil, 1.0, coeffs, check="off")
    i0 = np.where(sgn != 0, np.sqrt(np.abs(tau) / tau1), 0.0)
    pv = np.vstack([model.pvec(par, loads[k]) for k in range(kk)])
    fns = _funs(model)
    rf = fns["rootfinder"].map(kk)
    pars = np.hstack([theta, tau, sgn, pv]).T
    i_sol = np.asarray(rf(i0.T, pars)).T.reshape(kk, n)
    i_sol = np.where(sgn != 0, i_sol, 0.0)
    i_l = np.where(sgn > 0, i_sol, 0.0)
    i_r = np.where(sgn < 0, i_sol, 0.0)
    # check the balance on the model's own torque output
    xs = np.asarray(fns["state"].map(kk)(theta.T, i_l.T, i_r.T, pv.T)).T
    te = np.asarray(model.outputs.map(kk)(xs.T, np.zeros((model.layout.nu, kk)), pv.T)[2]).T
    err = np.abs(te - tau)
    tol = TRIM_TOL * np.maximum(1.0, np.abs(tau))
    if not np.all(np.isfinite(i_sol)) or np.any(err > tol) or np.any(i_sol < 0):
        k, j = np.unravel_index(int(np.nanargmax(np.where(np.isfinite(err), err / tol, np.inf))),
                                err.shape)
        raise SolverError(
            f"trim: the Newton rootfinder did not balance joint {j + 1} at "
            f"{np.rad2deg(theta[k, j]):.3f} deg (torque error {err[k, j]:.3g} N m, current "
            f"{i_sol[k, j]:.4g} A)")
    d_l, d_r = steady_duty(par, i_l), steady_duty(par, i_r)
    if np.any(d_l > 1) or np.any(d_r > 1):
        raise DomainError("trim: the holding current needs a duty cycle above 1 "
                          f"(R i > V_dc = {par.electrical.bus_voltage_V:g} V)")
    u = np.hstack([d_l, d_r])
    xdot = np.asarray(model.ode.map(kk)(xs.T, u.T, w.T, pv.T)).T
    out = []
    for k in range(kk):
        coil = tuple("left" if s > 0 else "right" if s < 0 else "none" for s in sgn[k])
        out.append(OperatingPoint(
            theta[k].copy(), float(loads[k]), w[k].copy(), tau[k].copy(), coil,
            i_l[k].copy(), i_r[k].copy(), d_l[k].copy(), d_r[k].copy(), xs[k].copy(),
            u[k].copy(), float(np.max(np.abs(xdot[k])))))
    return out


def trim(model, theta, load_kg: float = 0.0, tau_ext=None,
         params: SpineParams | None = None) -> OperatingPoint:
    """Steady coil currents and duty cycles that hold the joint angles ``theta``.

    Parameters
    ----------
    model : Spine or SpineParams
    theta : array_like (N,)
        Target joint angles [rad], inside the joint range.
    load_kg : float
        Tip load [kg].
    tau_ext : array_like (N,), optional
        External joint torques [N m].
    params : SpineParams, optional
        Numeric parameters (default the model's).

    Returns
    -------
    OperatingPoint

    Raises
    ------
    DomainError
        Target at a stop or beyond what the coils give at the current limit.
    SolverError
        The rootfinder failed.
    """
    return trim_many(model, np.asarray(theta, dtype=float)[None, :], load_kg,
                     None if tau_ext is None else np.asarray(tau_ext, dtype=float)[None, :],
                     params)[0]


# ------------------------------------------------------------------ linearization

def _lin_state(op: OperatingPoint, model: Spine) -> np.ndarray:
    x = op.x.copy()
    n = model.n
    for j in range(n):  # idle coils: conducting side of the diode kink
        if op.i_left_A[j] == 0:
            x[2 * n + j] = max(x[2 * n + j], IDLE_FLUX_WB)
        if op.i_right_A[j] == 0:
            x[3 * n + j] = max(x[3 * n + j], IDLE_FLUX_WB)
    return x


def jacobians(model, ops: list[OperatingPoint], params: SpineParams | None = None) -> dict:
    """Exact Jacobians at many operating points in one mapped call.

    Returns a dict of arrays with a leading point axis: ``A`` (K, 4N, 4N), ``B``
    (K, 4N, 2N) duty inputs, ``Bw`` (K, 4N, N) external-torque inputs, ``C`` (K, 4N, 4N)
    and ``D`` (K, 4N, 2N) for the outputs [theta, i_left, i_right, tau_e].
    """
    model = _as_model(model)
    par = params or model.params
    kk = len(ops)
    lay = model.layout
    xs = np.vstack([_lin_state(op, model) for op in ops])
    us = np.vstack([op.u for op in ops])
    ws = np.vstack([op.tau_ext_Nm for op in ops])
    pv = np.vstack([model.pvec(par, op.load_kg) for op in ops])
    res = _funs(model)["jac"].map(kk)(xs.T, us.T, ws.T, pv.T)
    nx, nu, n = lay.nx, lay.nu, model.n
    shapes = {"A": (nx, nx), "B": (nx, nu), "Bw": (nx, n), "C": (4 * n, nx), "D": (4 * n, nu)}
    out = {}
    for name, r in zip(("A", "B", "Bw", "C", "D"), res[:5], strict=True):
        r = np.asarray(r)  # (rows, K * cols), column blocks per point
        rows, cols = shapes[name]
        out[name] = r.reshape(rows, kk, cols).transpose(1, 0, 2)
    return out


def output_names(n: int) -> list[str]:
    """Names of the linear model's outputs."""
    j = range(1, n + 1)
    return ([f"theta{k}_rad" for k in j] + [f"i_left{k}_A" for k in j]
            + [f"i_right{k}_A" for k in j] + [f"tau{k}_Nm" for k in j])


def linearize(model, op: OperatingPoint, disturbance: bool = True,
              params: SpineParams | None = None) -> control.StateSpace:
    """Linear model of the full spine at an operating point (exact CasADi Jacobians).

    Parameters
    ----------
    model : Spine or SpineParams
    op : OperatingPoint
        From :func:`trim`.
    disturbance : bool
        Add the external joint torques tau_ext [N m] as inputs after the duties.

    Returns
    -------
    control.StateSpace
        Deviations from ``op``: states theta [rad], omega [rad/s], flux_left,
        flux_right [Wb] per joint (the model's layout); inputs the duty cycles (and
        tau_ext); outputs theta, i_left, i_right [A] and tau_e [N m] per joint. An idle
        coil is linearized on the conducting side of its diode (d/dt i = (V d - R i)/L).
    """
    model = _as_model(model)
    jac = jacobians(model, [op], params)
    a, b, bw, c, d = (jac[k][0] for k in ("A", "B", "Bw", "C", "D"))
    n = model.n
    lay = model.layout
    inputs = lay.u_names()
    if disturbance:
        b = np.hstack([b, bw])
        d = np.hstack([d, np.zeros((4 * n, n))])
        inputs = inputs + [f"tau_ext{k + 1}_Nm" for k in range(n)]
    return control.ss(a, b, c, d, states=lay.x_names(), inputs=inputs,
                      outputs=output_names(n), name="spine_linear")


# ------------------------------------------------------------------ single-joint plants

@dataclass(frozen=True)
class JointPlant:
    """Small-signal model of one joint with the other joints held at the operating point.

    All numbers are read off the exact Jacobians (:func:`jacobians`); the conducting
    coil ``coil`` (sign ``s`` = +1 left, -1 right) is the one that holds the joint.

    Attributes
    ----------
    joint : int
        0-based joint index.
    theta_rad, current_A : float
        Operating angle [rad] and conducting-coil current [A].
    inertia : float
        M_jj [kg m^2].
    f_theta, f_omega, f_flux : float
        d(net joint torque)/d(theta, omega, flux) at fixed flux [N m/rad, N m s/rad, N m/Wb].
    e_theta, e_flux, e_duty : float
        d(dflux/dt)/d(theta, flux, duty) [Wb/(s rad), 1/s, Wb/s].
    i_theta, i_flux : float
        d i / d(theta, flux) [A/rad, A/Wb].
    t_theta, t_flux : float
        d tau_e / d(theta, flux) [N m/rad, N m/Wb].
    """

    joint: int
    coil: str
    theta_rad: float
    current_A: float
    inertia: float
    f_theta: float
    f_omega: float
    f_flux: float
    e_theta: float
    e_flux: float
    e_duty: float
    i_theta: float
    i_flux: float
    t_theta: float
    t_flux: float

    @property
    def sign(self) -> float:
        return 1.0 if self.coil == "left" else -1.0

    @property
    def inductance_H(self) -> float:
        """Incremental inductance d lambda / d i at fixed angle [H]."""
        return 1.0 / self.i_flux

    @property
    def flux_per_rad(self) -> float:
        """d lambda / d theta at fixed current [Wb/rad] (motional coefficient)."""
        return -self.i_theta / self.i_flux

    @property
    def torque_per_amp(self) -> float:
        """d tau_e / d i at fixed angle [N m/A] (signed: negative for the right coil)."""
        return self.t_flux / self.i_flux

    @property
    def magnetic_stiffness(self) -> float:
        """d tau_e / d theta at fixed current [N m/rad] (positive: negative stiffness)."""
        return self.t_theta + self.t_flux * self.flux_per_rad

    @property
    def stiffness_fixed_current(self) -> float:
        """Net stiffness at fixed coil current [N m/rad]: k + dg/dtheta - dtau_e/dtheta|_i."""
        return -(self.f_theta + self.f_flux * self.flux_per_rad)

    @property
    def damping(self) -> float:
        return -self.f_omega

    def plant(self) -> control.StateSpace:
        """Three-state joint: states (theta, omega, flux of the conducting coil), inputs
        (duty, tau_ext), outputs (theta, i, tau_e)."""
        m = self.inertia
        a = np.array([[0.0, 1.0, 0.0],
                      [self.f_theta / m, self.f_omega / m, self.f_flux / m],
                      [self.e_theta, 0.0, self.e_flux]])
        b = np.array([[0.0, 0.0], [0.0, 1.0 / m], [self.e_duty, 0.0]])
        c = np.array([[1.0, 0.0, 0.0], [self.i_theta, 0.0, self.i_flux],
                      [self.t_theta, 0.0, self.t_flux]])
        k = self.joint + 1
        return control.ss(a, b, c, np.zeros((3, 2)),
                          states=[f"theta{k}_rad", f"omega{k}_radps", f"flux_{self.coil}{k}_Wb"],
                          inputs=[f"duty_{self.coil}{k}", f"tau_ext{k}_Nm"],
                          outputs=[f"theta{k}_rad", f"i_{self.coil}{k}_A", f"tau{k}_Nm"],
                          name=f"joint{k}")

    def current_plant(self) -> control.StateSpace:
        """Duty -> coil current at fixed angle: V_dc / (L s + R) in flux form."""
        k = self.joint + 1
        return control.ss([[self.e_flux]], [[self.e_duty]], [[self.i_flux]], [[0.0]],
                          states=[f"flux_{self.coil}{k}_Wb"], inputs=[f"duty_{self.coil}{k}"],
                          outputs=[f"i_{self.coil}{k}_A"], name=f"current_plant{k}")

    def torque_plant(self) -> control.StateSpace:
        """Torque -> position at fixed coil current: 1 / (M s^2 + D s + K_i)."""
        m = self.inertia
        k = self.joint + 1
        return control.ss([[0.0, 1.0], [-self.stiffness_fixed_current / m, -self.damping / m]],
                          [[0.0], [1.0 / m]], [[1.0, 0.0]], [[0.0]],
                          states=[f"theta{k}_rad", f"omega{k}_radps"], inputs=[f"tau{k}_Nm"],
                          outputs=[f"theta{k}_rad"], name=f"torque_plant{k}")


def joint_plants(model, ops: list[OperatingPoint], joints, jac: dict | None = None,
                 params: SpineParams | None = None, coils=None) -> list[JointPlant]:
    """:class:`JointPlant` of joint ``joints[k]`` at ``ops[k]`` for every k (one mapped
    Jacobian call). ``coils[k]`` overrides the conducting coil (needed where no coil
    conducts; default: the operating point's coil, or the one matching the angle's sign)."""
    model = _as_model(model)
    jac = jac or jacobians(model, ops, params)
    n = model.n
    out = []
    for k, (op, j) in enumerate(zip(ops, joints, strict=True)):
        coil = coils[k] if coils is not None else op.coil[j]
        if coil == "none":
            coil = "right" if op.theta_rad[j] < 0 else "left"
        lam = 2 * n + j if coil == "left" else 3 * n + j
        a, b, bw, c = (jac[name][k] for name in ("A", "B", "Bw", "C"))
        m_full = np.linalg.inv(bw[n:2 * n, :])  # d acc / d tau_ext = M^-1
        force = m_full @ a[n:2 * n, :]  # d(net torque)/dx = M d acc/dx at rest
        du = j if coil == "left" else n + j
        i_row = n + j if coil == "left" else 2 * n + j
        t_row = 3 * n + j
        out.append(JointPlant(
            joint=j, coil=coil, theta_rad=float(op.theta_rad[j]),
            current_A=float(op.i_left_A[j] if coil == "left" else op.i_right_A[j]),
            inertia=float(m_full[j, j]), f_theta=float(force[j, j]),
            f_omega=float(force[j, n + j]), f_flux=float(force[j, lam]),
            e_theta=float(a[lam, j]), e_flux=float(a[lam, lam]), e_duty=float(b[lam, du]),
            i_theta=float(c[i_row, j]), i_flux=float(c[i_row, lam]),
            t_theta=float(c[t_row, j]), t_flux=float(c[t_row, lam])))
    return out


def joint_plant(model, op: OperatingPoint, joint: int, coil: str | None = None,
                params: SpineParams | None = None) -> JointPlant:
    """Single-joint plant of ``joint`` (0-based) at ``op``; see :class:`JointPlant`."""
    return joint_plants(model, [op], [joint], params=params,
                        coils=None if coil is None else [coil])[0]


# ------------------------------------------------------------------ files

def save_statespace(sys: control.StateSpace, path: Path, op: OperatingPoint | None = None,
                    force: bool = False) -> Path:
    """Write a linear model to ``.npz`` (arrays A, B, C, D and names) or ``.json``."""
    from . import io

    path = Path(path)
    names = {"states": list(sys.state_labels), "inputs": list(sys.input_labels),
             "outputs": list(sys.output_labels)}
    if path.suffix == ".npz":
        def write(p):
            with open(p, "wb") as fh:
                np.savez(fh, A=sys.A, B=sys.B, C=sys.C, D=sys.D,
                         **{k: np.array(v) for k, v in names.items()},
                         operating_point=json.dumps(op.to_dict() if op else {}))
    elif path.suffix == ".json":
        doc = {"A": sys.A.tolist(), "B": sys.B.tolist(), "C": sys.C.tolist(),
               "D": sys.D.tolist(), **names,
               "operating_point": op.to_dict() if op else None,
               "note": "deviations from the operating point; SI units, radians"}

        def write(p):
            p.write_text(json.dumps(doc, indent=1))
    else:
        raise DomainError(f"{path}: --out must end in .npz or .json")
    return io.atomic_write(path, write, force)


# ------------------------------------------------------------------ CLI

def _numbers(text: str, n: int, what: str) -> np.ndarray:
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise DomainError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if len(vals) == 1:
        vals = vals * n
    if len(vals) != n:
        raise DomainError(f"{what}: expected 1 or {n} values, got {len(vals)}")
    return np.array(vals)


def _common(p):
    p.add_argument("--params", type=Path, help="spine parameter file (default: shipped P1)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--at-deg", metavar="DEG[,DEG...]",
                   help="target joint angles in degrees: one value for all joints or N values "
                   "(default 0)")
    g.add_argument("--at-rad", metavar="RAD[,RAD...]", help="the same in radians")
    p.add_argument("--load-kg", type=float, default=0.0, help="tip load [kg] (default 0)")


def _target_angles(a, par: SpineParams) -> np.ndarray:
    if a.at_rad is not None:
        return _numbers(a.at_rad, par.n, "--at-rad")
    return np.deg2rad(_numbers(a.at_deg or "0", par.n, "--at-deg"))


def _cmd_trim(a) -> int:
    par = load_params(a.params)
    op = trim(par, _target_angles(a, par), a.load_kg)
    print(op)
    if a.out is not None:
        from . import io
        io.write_text(a.out, json.dumps(op.to_dict(), indent=1), a.force)
        print(f"wrote {a.out}")
    return 0


def _cmd_linearize(a) -> int:
    par = load_params(a.params)
    op = trim(par, _target_angles(a, par), a.load_kg)
    sys = linearize(par, op)
    poles = np.linalg.eigvals(sys.A)
    print(op)
    print(f"linear model: {sys.nstates} states, {sys.ninputs} inputs, {sys.noutputs} outputs; "
          f"slowest / fastest pole {np.min(np.abs(poles)):.3g} / {np.max(np.abs(poles)):.3g} "
          f"rad/s, max real part {np.max(poles.real):.3g} 1/s")
    if a.out is not None:
        save_statespace(sys, a.out, op, a.force)
        print(f"wrote {a.out}")
    return 0


def add_cli(sub) -> None:
    """Register ``spinectl trim`` and ``spinectl linearize``."""
    p = sub.add_parser(
        "trim", help="steady coil currents and duties that hold target joint angles",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Solve the balance tau_e(theta, i) = g(theta) + K theta (spring, gravity, tip "
        "load) for the current of the coil that pulls the right way, and the steady duty cycle "
        "d = R i / V_dc. Targets at a stop, or beyond what the coil gives at the current limit, "
        "are refused.",
        epilog="examples:\n  spinectl trim --at-deg 2                 all joints at 2 deg\n"
        "  spinectl trim --at-deg 0,0,0,0,3 --load-kg 0.458 --out op.json\n")
    _common(p)
    p.add_argument("--out", type=Path, help="write the operating point as JSON")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=_cmd_trim)

    q = sub.add_parser(
        "linearize", help="linear state-space model of the spine at an operating point",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Trim the spine at the target angles and linearize the full nonlinear model "
        "there with exact CasADi Jacobians (contact excluded). The model maps deviations of the "
        "duty cycles and external joint torques to deviations of the angles, velocities and "
        "coil fluxes; outputs are angles, coil currents and joint torques.",
        epilog="examples:\n  spinectl linearize --at-deg 0,0,0,0,2 --out ss.npz\n"
        "  spinectl linearize --at-deg 1 --load-kg 0.458 --out ss.json\n")
    _common(q)
    q.add_argument("--out", type=Path, help="output file: .npz (numpy arrays) or .json")
    q.add_argument("--force", action="store_true", help="overwrite an existing --out")
    q.set_defaults(func=_cmd_linearize)
