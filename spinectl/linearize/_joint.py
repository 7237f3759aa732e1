"""Single-joint plants: the loops' view of one joint, the other joints held."""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from ..params import SpineParams
from ._linear import jacobians
from ._model import _as_model
from ._trim import OperatingPoint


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
        """+1 for the left coil (pulls theta positive), -1 for the right coil."""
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
        """Viscous damping of the joint at the operating point [N m s/rad]."""
        return -self.f_omega

    def plant(self) -> control.StateSpace:
        """The three-state joint.

        Returns
        -------
        control.StateSpace
            States (theta [rad], omega [rad/s], flux of the conducting coil [Wb]),
            inputs (duty, tau_ext [N m]), outputs (theta [rad], i [A], tau_e [N m]).
        """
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
        """Duty -> coil current at fixed angle: V_dc / (L s + R) in flux form.

        Returns
        -------
        control.StateSpace
            One state (the coil's flux [Wb]), input duty, output current [A].
        """
        k = self.joint + 1
        return control.ss([[self.e_flux]], [[self.e_duty]], [[self.i_flux]], [[0.0]],
                          states=[f"flux_{self.coil}{k}_Wb"], inputs=[f"duty_{self.coil}{k}"],
                          outputs=[f"i_{self.coil}{k}_A"], name=f"current_plant{k}")

    def torque_plant(self) -> control.StateSpace:
        """Torque -> position at fixed coil current: 1 / (M s^2 + D s + K_i).

        Returns
        -------
        control.StateSpace
            States (theta [rad], omega [rad/s]), input torque [N m], output theta [rad].
        """
        m = self.inertia
        k = self.joint + 1
        return control.ss([[0.0, 1.0], [-self.stiffness_fixed_current / m, -self.damping / m]],
                          [[0.0], [1.0 / m]], [[1.0, 0.0]], [[0.0]],
                          states=[f"theta{k}_rad", f"omega{k}_radps"], inputs=[f"tau{k}_Nm"],
                          outputs=[f"theta{k}_rad"], name=f"torque_plant{k}")


def joint_plants(model, ops: list[OperatingPoint], joints, jac: dict | None = None,
                 params: SpineParams | None = None, coils=None) -> list[JointPlant]:
    """Single-joint plants at many operating points (one mapped Jacobian call).

    Parameters
    ----------
    model : Spine or SpineParams
    ops : list of OperatingPoint
        Operating points.
    joints : sequence of int
        The joint (0-based) of each plant, one per operating point.
    jac : dict, optional
        Jacobians at ``ops`` from :func:`jacobians` (computed when not given).
    params : SpineParams, optional
        Numeric parameters (default the model's).
    coils : sequence of {"left", "right"}, optional
        Overrides the conducting coil per plant (needed where no coil conducts;
        default: the operating point's coil, or the one matching the angle's sign).

    Returns
    -------
    list of JointPlant
        ``joints[k]`` at ``ops[k]`` for every k.
    """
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
    """Single-joint plant of one joint at an operating point (see :class:`JointPlant`).

    Parameters
    ----------
    model : Spine or SpineParams
    op : OperatingPoint
    joint : int
        The joint, 0-based.
    coil : {"left", "right"}, optional
        The conducting coil (default: the operating point's).
    params : SpineParams, optional
        Numeric parameters (default the model's).

    Returns
    -------
    JointPlant
    """
    return joint_plants(model, [op], [joint], params=params,
                        coils=None if coil is None else [coil])[0]
