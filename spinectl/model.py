"""The assembled electromechanical spine: one set of CasADi expressions for everything.

State ``x`` (4N): joint angles theta [rad], velocities omega [rad/s], and the flux
linkages of the left and right coils lam_L, lam_R [Wb] (flux as the state avoids
dividing by the incremental inductance: the model page, docs/model.md, section "Coil
electrical dynamics (eq 17)"). Input ``u`` (2N): buck
converter duty cycles d_L, d_R in [0, 1]. External joint torques ``w`` (N) [N m]
(disturbances, or the fig9 test torques). Parameters ``p``: see :data:`P_NAMES`;
they are symbolic so that one compiled Function serves every perturbation, load
and flux coefficient set of a sweep.

The discrete step (:meth:`Spine.step`) adds the three contact states per joint
(Fig 8): ``s`` (N) in {-1, 0, +1} (lower stop, free, upper stop).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import flux as fx
from .mechanics import MECH_PARAMS, mech_vector, mechanics_function
from .params import SpineParams, damping

#: Guard that keeps the explicit flux update below saturation: lam <= FLUX_CAP alpha.
FLUX_CAP = 0.999


@dataclass(frozen=True)
class Layout:
    """Index ranges of the state, input and parameter vectors for N joints."""

    n: int
    degree: int

    @property
    def nx(self):
        return 4 * self.n

    @property
    def nu(self):
        return 2 * self.n

    def x_names(self):
        """Names of the 4N state components, with units: angles [rad], velocities
        [rad/s], left then right coil flux linkages [Wb].

        Returns
        -------
        list of str
        """
        n = self.n
        return ([f"theta{j + 1}_rad" for j in range(n)] + [f"omega{j + 1}_radps" for j in range(n)]
                + [f"flux_left{j + 1}_Wb" for j in range(n)]
                + [f"flux_right{j + 1}_Wb" for j in range(n)])

    def u_names(self):
        """Names of the 2N inputs: the left then the right buck duty cycles (in [0, 1]).

        Returns
        -------
        list of str
        """
        return ([f"duty_left{j + 1}" for j in range(self.n)]
                + [f"duty_right{j + 1}" for j in range(self.n)])

    def p_names(self):
        """Names of the parameter vector ``p``: mechanics (:data:`MECH_PARAMS`), spring
        stiffness [N m/rad] and damping [N m s/rad] per joint, coil resistance [ohm], bus
        voltage [V], joint limit [rad], then the alpha and beta flux coefficients (eq 16).

        Returns
        -------
        list of str
        """
        n, d = self.n, self.degree
        return (list(MECH_PARAMS) + [f"spring{j + 1}" for j in range(n)]
                + [f"damping{j + 1}" for j in range(n)]
                + ["coil_resistance_ohm", "bus_voltage_V", "joint_limit_rad"]
                + [f"alpha{k + 1}" for k in range(d + 1)] + [f"beta{k + 1}" for k in range(d + 1)])

    @property
    def np(self):
        return len(self.p_names())


def spd_solve(a, b):
    """Solve a x = b for a symmetric positive definite (symbolic) a by LDL^T.

    The factorisation is written out element by element, so it stays a CasADi expression
    without pivoting.

    Parameters
    ----------
    a : casadi.SX
        Symmetric positive definite n x n matrix (the mass matrix, eq 13).
    b : casadi.SX
        Right-hand side, n x 1.

    Returns
    -------
    casadi.SX
        The solution x, n x 1.
    """
    n = a.shape[0]
    lo = [[None] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        d[j] = a[j, j] - sum(lo[j][k] ** 2 * d[k] for k in range(j))
        for i in range(j + 1, n):
            lo[i][j] = (a[i, j] - sum(lo[i][k] * lo[j][k] * d[k] for k in range(j))) / d[j]
    y = [None] * n
    for i in range(n):
        y[i] = b[i] - sum(lo[i][k] * y[k] for k in range(i))
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = y[i] / d[i] - sum(lo[k][i] * x[k] for k in range(i + 1, n))
    return ca.vertcat(*x)


def _coil_model(params: SpineParams, ac, bc, degree: int):
    """The left coil's model as ``(coil(theta, i) -> (flux, dflux/di, dflux/dtheta,
    co-energy, torque), state(flux, theta) -> (i >= 0, torque), cap(theta) -> flux
    guard)``: eq 16 with the coefficients ``ac``, ``bc`` of the parameter vector, or the
    spine's flux map (:mod:`spinectl.fluxmap`, built into the Functions: its coil table
    at the flux state, and as the guard the table's normalising flux, just below the
    flux at the map's largest current)."""
    fmap = params.flux_map
    if fmap is None:
        coil_f, cur_f = fx.coil_function(degree), fx.current_function(degree)
        alpha = [ac[k] for k in range(degree + 1)]

        def state(lam, th):
            i = ca.fmax(cur_f(lam, th, ac, bc), 0)  # freewheeling diode: i >= 0
            return i, coil_f(th, i, ac, bc)[4]

        return (lambda th, i: coil_f(th, i, ac, bc), state,
                lambda th: FLUX_CAP * fx.polyval(alpha, th))
    table = fmap.state_function()  # i >= 0 already
    return fmap.coil_function(), lambda lam, th: table(lam, th), fmap.flux_end_function()


class Spine:
    """Symbolic model of an N-joint spine.

    Parameters
    ----------
    params : SpineParams
        Fixes N and the flux polynomial degree; the numeric values enter through
        :meth:`pvec` so that they can change without rebuilding.

    Attributes
    ----------
    ode : casadi.Function
        ``(x, u, w, p) -> xdot``: continuous dynamics, free joints (no contact).
    outputs : casadi.Function
        ``(x, u, p) -> (i_L, i_R, tau_e, copper_W, power_W)``: coil currents [A],
        joint torques [N m], copper loss and DC-bus input power [W].
    step : casadi.Function
        ``(x, s, u, w, p, dt) -> (x_next, s_next, tau_c)``: one sample with the
        contact model; tau_c is the stops' reaction torque [N m].

    Examples
    --------
    >>> import numpy as np
    >>> from spinectl import Spine, load_params
    >>> model = Spine(load_params())
    >>> model.layout.nx, model.layout.nu    # (theta, omega, flux left, flux right); duties
    (20, 10)
    >>> model.layout.x_names()[:2]
    ['theta1_rad', 'theta2_rad']
    >>> xdot = model.ode(model.x0(), np.zeros(10), np.zeros(5), model.pvec())
    >>> float(np.abs(np.asarray(xdot)).max())   # upright and unpowered: at rest
    0.0
    """

    def __init__(self, params: SpineParams):
        self.params = params
        self.n = n = params.n
        self.layout = lay = Layout(n, params.flux.degree)
        d = lay.degree
        x = ca.SX.sym("x", lay.nx)
        u = ca.SX.sym("u", lay.nu)
        w = ca.SX.sym("w", n)
        p = ca.SX.sym("p", lay.np)
        s = ca.SX.sym("s", n)
        dt = ca.SX.sym("dt")
        self._sym = dict(x=x, u=u, w=w, p=p, s=s, dt=dt)
        th, om, lam_l, lam_r = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
        k0 = len(MECH_PARAMS)
        mech = p[:k0]
        kspr = p[k0:k0 + n]
        kdmp = p[k0 + n:k0 + 2 * n]
        res, vbus, lim = p[k0 + 2 * n], p[k0 + 2 * n + 1], p[k0 + 2 * n + 2]
        ac = p[k0 + 2 * n + 3:k0 + 2 * n + 4 + d]
        bc = p[k0 + 2 * n + 4 + d:]

        coil, state, cap_of = _coil_model(params, ac, bc, d)
        # coil currents (inverse of eq 16; i >= 0, freewheeling diode) and torques from the
        # flux state, the right coil mirrored
        left = [state(lam_l[j], th[j]) for j in range(n)]
        right = [state(lam_r[j], -th[j]) for j in range(n)]
        i_l = ca.vertcat(*[c[0] for c in left])
        i_r = ca.vertcat(*[c[0] for c in right])
        tau_l = ca.vertcat(*[c[1] for c in left])
        tau_r = -ca.vertcat(*[c[1] for c in right])
        tau_e = tau_l + tau_r  # eq 19, tau_R(theta, i) = -tau_L(-theta, i)
        mass, cor, grav, _, _ = mechanics_function(n)(th, om, mech)
        # eq 14 (reconstructed): M th_dd = tau_e + tau_ext - c - g - K th - D om
        force = tau_e + w - cor - grav - kspr * th - kdmp * om
        acc = spd_solve(mass, force)  # M is symmetric positive definite (eq 13): LDL^T
        # eq 17 (reconstructed) in flux form: dlam/dt = v - R i, v = d V_dc (averaged buck)
        v_l, v_r = u[:n] * vbus, u[n:] * vbus
        dlam_l = v_l - res * i_l
        dlam_r = v_r - res * i_r
        xdot = ca.vertcat(om, acc, dlam_l, dlam_r)
        copper = res * (ca.sumsqr(i_l) + ca.sumsqr(i_r))
        power = ca.dot(v_l, i_l) + ca.dot(v_r, i_r)

        self.ode = ca.Function("ode", [x, u, w, p], [xdot], ["x", "u", "w", "p"], ["xdot"])
        self.outputs = ca.Function(
            "outputs", [x, u, p], [i_l, i_r, tau_e, copper, power],
            ["x", "u", "p"], ["i_left", "i_right", "tau_e", "copper_W", "power_W"])

        # ---- discrete step with the three-state inelastic contact model (Fig 8)
        def constrained(rhs, active):
            """Solve M a = rhs on the free joints with a_j = 0 on the active ones."""
            free = 1 - active
            a_mat = ca.diag(active) + ca.mtimes(free, free.T) * mass
            return spd_solve(a_mat, free * rhs)

        in_c = s * s  # 1 where in contact
        acc_c = constrained(force, in_c)  # in contact: theta_dd = 0
        tau_c = in_c * (ca.mtimes(mass, acc_c) - force)  # stop reaction on the joints
        om_new = (1 - in_c) * (om + dt * acc_c)  # semi-implicit Euler
        th_new = th + dt * om_new
        # release (from the next sample on) when the stop would have to pull
        s_kept = in_c * (s * tau_c < 0) * s
        hit_up = (1 - in_c) * (th_new >= lim)
        hit_lo = (1 - in_c) * (th_new <= -lim)
        s_new = s_kept + hit_up - hit_lo
        th_new = ca.if_else(hit_up, lim, ca.if_else(hit_lo, -lim, th_new))
        # inelastic impact: the velocity closest in kinetic energy with omega_j = 0 at the
        # joints that hit a stop (the impulse acts on those joints only)
        om_new = constrained(ca.mtimes(mass, om_new), in_c + hit_up + hit_lo)
        # the coils' flux guard, and the coils' flux at given currents (eq 16, right mirrored)
        th_s = ca.SX.sym("theta", n)
        i_ls, i_rs = ca.SX.sym("i_left", n), ca.SX.sym("i_right", n)
        cap = [ca.vertcat(*[cap_of(sg * th_s[j]) for j in range(n)]) for sg in (1, -1)]
        self.flux_cap = ca.Function("flux_cap", [th_s, p], cap, ["theta", "p"],
                                    ["cap_left", "cap_right"])
        self.flux_of_current = ca.Function(
            "flux_of_current", [th_s, i_ls, i_rs, p],
            [ca.vertcat(*[coil(th_s[j], i_ls[j])[0] for j in range(n)]),
             ca.vertcat(*[coil(-th_s[j], i_rs[j])[0] for j in range(n)])],
            ["theta", "i_left", "i_right", "p"], ["flux_left", "flux_right"])
        cap_l, cap_r = self.flux_cap(th_new, p)
        lam_l_new = ca.fmin(ca.fmax(lam_l + dt * dlam_l, 0), cap_l)
        lam_r_new = ca.fmin(ca.fmax(lam_r + dt * dlam_r, 0), cap_r)
        x_new = ca.vertcat(th_new, om_new, lam_l_new, lam_r_new)
        self.step = ca.Function(
            "step", [x, s, u, w, p, dt], [x_new, s_new, tau_c],
            ["x", "s", "u", "w", "p", "dt"], ["x_next", "s_next", "tau_c"])

    # ------------------------------------------------------------ numeric helpers
    def pvec(self, params: SpineParams | None = None, load_kg: float = 0.0) -> np.ndarray:
        """Numeric parameter vector (order :meth:`Layout.p_names`) for ``params``
        (default: the ones the model was built with) and a tip load [kg].

        Parameters
        ----------
        params : SpineParams, optional
            Parameters with the model's number of joints and flux degree.
        load_kg : float
            Tip load mass [kg].

        Returns
        -------
        numpy.ndarray
            The parameter vector ``p``.

        Raises
        ------
        ValueError
            When ``params`` has another number of joints, flux degree or flux map than the
            model.
        """
        p = params or self.params
        if p.n != self.n or p.flux.degree != self.layout.degree:
            raise ValueError("parameters do not match the model's joints / flux degree")
        if p.flux_map != self.params.flux_map:
            raise ValueError("parameters do not match the model's flux map (built into it)")
        mech = mech_vector(p, load_kg)
        mdiag = np.diag(np.asarray(mechanics_function(self.n)(np.zeros(self.n), np.zeros(self.n),
                                                              mech_vector(p, 0.0))[0]))
        return np.concatenate([
            mech, p.mechanics.springs_Nm_per_rad, damping(p, mdiag),
            [p.electrical.coil_resistance_ohm, p.electrical.bus_voltage_V,
             p.mechanics.joint_limit_rad],
            p.flux.alpha, p.flux.beta,
        ])

    def x0(self, theta=None) -> np.ndarray:
        """State at rest with the coils off, at angles ``theta`` (default upright).

        Parameters
        ----------
        theta : array_like, optional
            Joint angles [rad], N values; zero (upright) by default.

        Returns
        -------
        numpy.ndarray
            The state vector (4N): angles, zero velocities, zero flux linkages.
        """
        x = np.zeros(self.layout.nx)
        if theta is not None:
            x[: self.n] = np.asarray(theta, dtype=float)
        return x

    def flux_for_current(self, theta, i_left, i_right, p=None) -> tuple[np.ndarray, np.ndarray]:
        """Flux states [Wb] that give coil currents i_left, i_right [A] at angles theta
        (:attr:`flux_of_current` at the parameter vector ``p``, default :meth:`pvec`).

        Parameters
        ----------
        theta : array_like
            Joint angles [rad], N values.
        i_left, i_right : array_like
            Currents [A] of the left and the right coils, N values each.
        p : array_like, optional
            Parameter vector (:meth:`pvec`); the model's own parameters by default.

        Returns
        -------
        tuple of numpy.ndarray
            Flux linkages of the left and the right coils [Wb] (eq 16, right coil mirrored).
        """
        p = self.pvec() if p is None else p
        lam_l, lam_r = self.flux_of_current(np.asarray(theta, float), np.asarray(i_left, float),
                                            np.asarray(i_right, float), p)
        return np.asarray(lam_l).ravel(), np.asarray(lam_r).ravel()
