"""Mechanics of the planar N-link stacked spine (eq 12-14, reconstructed; eq 21).

Module k (k = 1..N) turns about joint k; its absolute angle from the upright is
phi_k = theta_1 + ... + theta_k. It is a point mass m at l_c from its joint plus a
rotational inertia I_c about its centre of mass; the tip load is a point mass m_L
at l_cL from joint N. From the Lagrangian L = T - V::

    M(theta) theta_dd + c(theta, theta_d) + g(theta) + K theta + D theta_d = tau_e + tau_c

M = d^2 T / d theta_d^2, c from the Christoffel symbols of M (c = dM/dt theta_d -
dT/dtheta), g = dV/dtheta. All three are built generically for N joints with
CasADi from the positions of the masses; nothing is expanded by hand.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .params import SpineParams

#: Order of the mechanical parameter vector used by the symbolic functions.
MECH_PARAMS = ("module_mass_kg", "link_length_m", "com_distance_m", "inertia_com_kgm2",
               "load_kg", "load_arm_m", "gravity_mps2")


def mech_vector(p: SpineParams, load_kg: float = 0.0) -> np.ndarray:
    """Numeric mechanical parameter vector in the order of :data:`MECH_PARAMS`.

    Parameters
    ----------
    p : SpineParams
        Spine parameters (mechanics and the load arm).
    load_kg : float
        Tip load mass [kg].

    Returns
    -------
    numpy.ndarray
        Module mass [kg], link length [m], centre-of-mass distance [m], inertia about the
        centre of mass [kg m^2], load [kg], load arm [m], gravity [m/s^2].
    """
    m = p.mechanics
    return np.array([m.module_mass_kg, m.link_length_m, m.com_distance_m, m.inertia_com_kgm2,
                     float(load_kg), p.load.arm_m, m.gravity_mps2])


def _chain(theta, omega, mp):
    """Kinematics of every point mass: (mass, Jacobian rows Jx, Jy, centripetal ax, ay, y)."""
    m, l_link, l_c, _, m_l, l_cl, _ = (mp[k] for k in range(7))
    n = theta.numel()
    phi = [theta[0]]
    for k in range(1, n):
        phi.append(phi[-1] + theta[k])
    dphi = [omega[0]]
    for k in range(1, n):
        dphi.append(dphi[-1] + omega[k])
    sp = [ca.sin(f) for f in phi]
    cp = [ca.cos(f) for f in phi]
    points = []
    for k in range(n + 1):  # modules 1..N, then the load
        if k < n:
            segs = [(j, l_link) for j in range(k)] + [(k, l_c)]
            mass = m
        else:
            segs = [(j, l_link) for j in range(n - 1)] + [(n - 1, l_cl)]
            mass = m_l
        # d(x, y)/d theta_i = sum over segments j >= i of r_j (cos phi_j, -sin phi_j)
        jx, jy = [0] * n, [0] * n
        accx, accy = 0, 0
        for j, r in reversed(segs):
            accx, accy = accx + r * cp[j], accy - r * sp[j]
            jx[j], jy[j] = accx, accy
        ax = sum(-r * sp[j] * dphi[j] ** 2 for j, r in segs)  # d(J) / dt omega
        ay = sum(-r * cp[j] * dphi[j] ** 2 for j, r in segs)
        y = sum(r * cp[j] for j, r in segs)
        points.append((mass, jx, jy, ax, ay, y))
    return points


@functools.cache
def mechanics_function(n: int) -> ca.Function:
    """CasADi Function ``(theta, omega, mech) -> (M, c, g, T, V)`` for ``n`` joints.

    ``mech`` is the vector of :data:`MECH_PARAMS`. M [kg m^2], c and g [N m],
    kinetic and potential energy T, V [J] (V = 0 with the spine upright).

    With point masses, T = 1/2 sum m |J_k omega|^2 + 1/2 I_c sum phi_k_dot^2, so
    M = sum m J_k^T J_k + I_c S_k^T S_k (eq 13), and the Christoffel terms of M reduce
    to c = sum m J_k^T (dJ_k/dt omega) (eq 14); g = dV/dtheta = sum m g0 J_k,y.
    """
    th = ca.SX.sym("theta", n)
    om = ca.SX.sym("omega", n)
    mp = ca.SX.sym("mech", len(MECH_PARAMS))
    i_c, g0 = mp[3], mp[6]
    mass = ca.SX.zeros(n, n)
    cor = ca.SX.zeros(n)
    grav = ca.SX.zeros(n)
    pot = 0
    for k in range(n):  # rotational inertia: phi_k depends on theta_1..theta_k
        mass[: k + 1, : k + 1] += i_c
    for mk, jx, jy, ax, ay, y in _chain(th, om, mp):
        jx, jy = ca.vertcat(*jx), ca.vertcat(*jy)
        mass += mk * (ca.mtimes(jx, jx.T) + ca.mtimes(jy, jy.T))
        cor += mk * (jx * ax + jy * ay)
        grav += mk * g0 * jy
        pot += mk * g0 * y
    kin = 0.5 * ca.dot(om, ca.mtimes(mass, om))
    pot0 = ca.substitute(pot, th, ca.DM.zeros(n))
    return ca.Function("mechanics", [th, om, mp], [mass, cor, grav, kin, pot - pot0],
                       ["theta", "omega", "mech"], ["M", "c", "g", "T", "V"])


@functools.cache
def gravity_paper_function(n: int) -> ca.Function:
    """Eq 21 as printed, ``(theta, mech) -> g`` [N m], for comparison only.

    The paper measures angles from the horizontal; in the upright convention used
    here its cos(phi) is sin(phi) and the torque changes sign. Its load term
    m_L g l_cL cos(phi_N) in every row is exact only for the top joint.
    """
    th = ca.SX.sym("theta", n)
    mp = ca.SX.sym("mech", len(MECH_PARAMS))
    m, l_link, l_c, _, m_l, l_cl, g0 = (mp[k] for k in range(7))
    phi = [ca.sum1(th[: k + 1]) for k in range(n)]
    # sigma_j of eq 21, indexed by the module k they belong to (k = 0 is the bottom one)
    sigma = [(k * l_link + l_c) * ca.sin(phi[n - 1 - k]) for k in range(n)][::-1]
    # here sigma[k] belongs to absolute angle phi_k: arm (N-1-k) l_link + l_c
    rows = []
    for i in range(n):
        rows.append(-m * g0 * sum(sigma[i:]) - m_l * g0 * l_cl * ca.sin(phi[-1]))
    return ca.Function("gravity_paper", [th, mp], [ca.vertcat(*rows)], ["theta", "mech"], ["g"])


# ----------------------------------------------------------------- numeric API

def _eval(theta, omega, p, load_kg):
    theta = np.asarray(theta, dtype=float).ravel()
    omega = np.zeros_like(theta) if omega is None else np.asarray(omega, dtype=float).ravel()
    return mechanics_function(theta.size)(theta, omega, mech_vector(p, load_kg))


def mass_matrix(theta, params: SpineParams, load_kg: float = 0.0) -> np.ndarray:
    """Mass matrix M(theta) [kg m^2], shape (N, N) (eq 13, reconstructed).

    Parameters
    ----------
    theta : array_like
        Joint angles [rad], N values, each relative to the module below (upright = 0).
    params : SpineParams
        Spine parameters (module mass, link length, centre of mass, inertia, load arm,
        gravity).
    load_kg : float
        Tip load mass [kg].

    Returns
    -------
    numpy.ndarray
        M(theta) [kg m^2], symmetric positive definite, shape (N, N).
    """
    return np.asarray(_eval(theta, None, params, load_kg)[0])


def coriolis(theta, omega, params: SpineParams, load_kg: float = 0.0) -> np.ndarray:
    """Coriolis and centrifugal torques c(theta, theta_d) [N m], shape (N,) (eq 14,
    reconstructed).

    Parameters
    ----------
    theta : array_like
        Joint angles [rad], N values, each relative to the module below (upright = 0).
    omega : array_like
        Joint angular velocities [rad/s], N values.
    params : SpineParams
        Spine parameters (module mass, link length, centre of mass, inertia, load arm,
        gravity).
    load_kg : float
        Tip load mass [kg].

    Returns
    -------
    numpy.ndarray
        c(theta, theta_d) [N m], shape (N,).
    """
    return np.asarray(_eval(theta, omega, params, load_kg)[1]).ravel()


def gravity_torque(theta, params: SpineParams, load_kg: float = 0.0) -> np.ndarray:
    """Gravity torques g(theta) = dV/dtheta [N m], exact tip-load term, shape (N,).

    Parameters
    ----------
    theta : array_like
        Joint angles [rad], N values, each relative to the module below (upright = 0).
    params : SpineParams
        Spine parameters (module mass, link length, centre of mass, inertia, load arm,
        gravity).
    load_kg : float
        Tip load mass [kg].

    Returns
    -------
    numpy.ndarray
        g(theta) [N m], shape (N,).
    """
    return np.asarray(_eval(theta, None, params, load_kg)[2]).ravel()


def gravity_torque_paper(theta, params: SpineParams, load_kg: float = 0.0) -> np.ndarray:
    """Gravity torques as printed in eq 21 (approximate load term), shape (N,).

    For comparison with :func:`gravity_torque` only (see :func:`gravity_paper_function`).

    Parameters
    ----------
    theta : array_like
        Joint angles [rad], N values, each relative to the module below (upright = 0).
    params : SpineParams
        Spine parameters (module mass, link length, centre of mass, inertia, load arm,
        gravity).
    load_kg : float
        Tip load mass [kg].

    Returns
    -------
    numpy.ndarray
        g(theta) of eq 21 [N m], shape (N,).
    """
    theta = np.asarray(theta, dtype=float).ravel()
    g = gravity_paper_function(theta.size)(theta, mech_vector(params, load_kg))
    return np.asarray(g).ravel()


def energy(theta, omega, params: SpineParams, load_kg: float = 0.0) -> tuple[float, float]:
    """Kinetic and potential energy (T, V) [J].

    V = 0 with the spine upright.

    Parameters
    ----------
    theta : array_like
        Joint angles [rad], N values, each relative to the module below (upright = 0).
    omega : array_like
        Joint angular velocities [rad/s], N values.
    params : SpineParams
        Spine parameters (module mass, link length, centre of mass, inertia, load arm,
        gravity).
    load_kg : float
        Tip load mass [kg].

    Returns
    -------
    tuple of float
        Kinetic energy T [J] and potential energy V [J].
    """
    r = _eval(theta, omega, params, load_kg)
    return float(r[3]), float(r[4])
