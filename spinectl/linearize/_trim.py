"""Operating points: the steady coil currents and duties that hold target joint angles."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DomainError, SolverError
from ..mechanics import mech_vector, mechanics_function
from ..params import SpineParams
from ._model import _as_model, _funs

#: Relative tolerance on the torque balance accepted from the rootfinder.
TRIM_TOL = 1e-9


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
        """Number of joints."""
        return self.theta_rad.size

    @property
    def current_A(self) -> np.ndarray:
        """Current of the conducting coil per joint [A] (0 where none conducts)."""
        return self.i_left_A + self.i_right_A

    def to_dict(self) -> dict:
        """The operating point as plain numbers.

        Returns
        -------
        dict
            JSON-ready: angles [rad], load [kg], torques [N m], coils, currents [A],
            duties and the ODE residual.
        """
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
    """Duty cycle that holds a coil current at steady flux.

    Eq 17 with d lambda/dt = 0: d V_dc = R i (the averaged buck converter).

    Parameters
    ----------
    params : SpineParams
        Coil resistance [ohm] and bus voltage [V].
    current_A : float or array_like
        Coil current(s) [A].

    Returns
    -------
    numpy.ndarray
        Duty cycle(s), the shape of ``current_A``.
    """
    e = params.electrical
    return e.coil_resistance_ohm * np.asarray(current_A, dtype=float) / e.bus_voltage_V


def holding_torque(params: SpineParams, theta, load_kg=0.0, tau_ext=None) -> np.ndarray:
    """Electromagnetic torque that holds the spine at rest.

    g(theta) + K theta - tau_ext (eq 14 at rest, exact tip-load term); all rows in one
    mapped call of the mechanics.

    Parameters
    ----------
    params : SpineParams
    theta : array_like
        Joint angles [rad]: one vector (N,) or K of them (K, N).
    load_kg : float or array_like
        Tip load [kg], broadcast to the rows.
    tau_ext : array_like, optional
        External joint torques [N m], broadcast to the rows (default 0).

    Returns
    -------
    numpy.ndarray
        Torque per joint [N m], the shape of ``theta``.

    Examples
    --------
    >>> import numpy as np
    >>> from spinectl import load_params
    >>> from spinectl.linearize import holding_torque
    >>> np.round(holding_torque(load_params(), np.radians([2.0] * 5), 0.458), 4)   # N m
    array([0.0744, 0.0313, 0.0061, 0.0246, 0.0082])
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
    i_max = par.electrical.current_limit_A
    th_coil = np.where(sgn < 0, -theta, theta)  # left-coil angle of the conducting coil
    # feasibility at the current limit (the torque of one coil grows with its current)
    tau_max = par.coil_torque(th_coil, i_max)
    over = np.argwhere((sgn != 0) & (np.abs(tau) > tau_max))
    if over.size:
        k, j = over[0]
        side = "left" if sgn[k, j] > 0 else "right"
        raise DomainError(
            f"trim: joint {j + 1} at {np.rad2deg(theta[k, j]):.3f} deg with tip load "
            f"{loads[k]:g} kg needs {abs(tau[k, j]):.4g} N m, more than the {side} coil gives at "
            f"the current limit {i_max:g} A ({tau_max[k, j]:.4g} N m)")
    # eq 20-style start: i = sqrt(|tau| / tau(theta, 1 A))
    tau1 = par.coil_torque(th_coil, 1.0)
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
    il_m, ir_m, te = (np.asarray(o).T for o in model.outputs.map(kk)(
        xs.T, np.zeros((model.layout.nu, kk)), pv.T)[:3])
    # the currents of the model at that state (a flux map's plant tabulates i(flux, theta):
    # within 2e-4 A of the map's inverse), so that the duties hold the fluxes exactly
    i_l, i_r = np.where(sgn > 0, il_m, 0.0), np.where(sgn < 0, ir_m, 0.0)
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

    Examples
    --------
    >>> import numpy as np
    >>> from spinectl import Spine, load_params
    >>> from spinectl.linearize import trim
    >>> model = Spine(load_params())
    >>> op = trim(model, np.radians([2.0] * 5), load_kg=0.458)   # Table III at 2 deg
    >>> np.round(op.i_left_A, 2)           # the left coils hold the pose [A]
    array([0.71, 0.44, 0.18, 0.39, 0.22])
    >>> float(np.max(op.i_right_A))
    0.0
    """
    return trim_many(model, np.asarray(theta, dtype=float)[None, :], load_kg,
                     None if tau_ext is None else np.asarray(tau_ext, dtype=float)[None, :],
                     params)[0]
