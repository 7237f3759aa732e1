"""Mechanics (eq 12-14, 21) against an independent sympy Lagrangian derivation."""

import functools

import numpy as np
import pytest
import sympy as sp

from spinectl import mechanics as mech
from spinectl.params import ControlSettings, load_params

P = load_params()


@functools.cache
def sympy_chain(n):
    """M, c (Christoffel symbols of the first kind), g from the Lagrangian, by sympy."""
    q = sp.symbols(f"q0:{n}")
    qd = sp.symbols(f"qd0:{n}")
    m, l, lc, ic, ml, lcl, g0 = sp.symbols("m l lc ic ml lcl g0", positive=True)
    phi = [sum(q[: k + 1]) for k in range(n)]
    T = 0
    V = 0
    for k in range(n):
        x = sum(l * sp.sin(phi[j]) for j in range(k)) + lc * sp.sin(phi[k])
        y = sum(l * sp.cos(phi[j]) for j in range(k)) + lc * sp.cos(phi[k])
        xd = sum(sp.diff(x, q[j]) * qd[j] for j in range(n))
        yd = sum(sp.diff(y, q[j]) * qd[j] for j in range(n))
        T += m * (xd**2 + yd**2) / 2 + ic * sum(qd[: k + 1]) ** 2 / 2
        V += m * g0 * y
    xl = sum(l * sp.sin(phi[j]) for j in range(n - 1)) + lcl * sp.sin(phi[-1])
    yl = sum(l * sp.cos(phi[j]) for j in range(n - 1)) + lcl * sp.cos(phi[-1])
    xld = sum(sp.diff(xl, q[j]) * qd[j] for j in range(n))
    yld = sum(sp.diff(yl, q[j]) * qd[j] for j in range(n))
    T += ml * (xld**2 + yld**2) / 2
    V += ml * g0 * yl
    M = sp.Matrix(n, n, lambda i, j: sp.diff(T, qd[i], qd[j]))
    c = [sum((sp.diff(M[i, j], q[k]) - sp.diff(M[j, k], q[i]) / 2) * qd[j] * qd[k]
             for j in range(n) for k in range(n)) for i in range(n)]
    G = [sp.diff(V, q[i]) for i in range(n)]
    args = (q, qd, (m, l, lc, ic, ml, lcl, g0))
    return (sp.lambdify(args, M, "numpy"), sp.lambdify(args, c, "numpy"),
            sp.lambdify(args, G, "numpy"))


def params_n(n):
    # the file's per-joint gains are for 5 joints: no controller gains here
    return P.with_(joints=n, springs_Nm_per_rad=tuple([3.0] * n), control=ControlSettings(),
                   gains=None)


@pytest.mark.parametrize("n", [2, 5])
def test_mass_coriolis_gravity_match_sympy(n):
    fm, fc, fg = sympy_chain(n)
    p = params_n(n)
    rng = np.random.default_rng(n)
    for _ in range(5):
        th = rng.uniform(-0.5, 0.5, n)
        om = rng.uniform(-3, 3, n)
        load = rng.uniform(0, 0.6)
        mp = tuple(mech.mech_vector(p, load))
        np.testing.assert_allclose(mech.mass_matrix(th, p, load), np.array(fm(th, om, mp)),
                                   rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(mech.coriolis(th, om, p, load), np.array(fc(th, om, mp)),
                                   rtol=1e-9, atol=1e-13)
        np.testing.assert_allclose(mech.gravity_torque(th, p, load), np.array(fg(th, om, mp)),
                                   rtol=1e-10, atol=1e-14)


def test_mass_matrix_symmetric_positive_definite():
    th = np.array([0.07, -0.05, 0.02, 0.07, -0.07])
    M = mech.mass_matrix(th, P, 0.458)
    np.testing.assert_allclose(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    # top joint: the module's inertia about its joint, plus the load at its arm
    assert M[4, 4] == pytest.approx(3.149e-4 + 0.458 * 0.064**2, rel=1e-12)


def test_module_gravity_equals_paper_sigma_terms():
    rng = np.random.default_rng(0)
    for _ in range(5):
        th = rng.uniform(-0.3, 0.3, 5)
        np.testing.assert_allclose(mech.gravity_torque_paper(th, P, 0.0),
                                   mech.gravity_torque(th, P, 0.0), rtol=1e-12, atol=1e-15)


def test_paper_load_term_exact_only_for_top_joint():
    th = np.full(5, 0.05)
    exact = mech.gravity_torque(th, P, 0.458)
    paper = mech.gravity_torque_paper(th, P, 0.458)
    assert exact[4] == pytest.approx(paper[4], rel=1e-12)
    assert np.all(np.abs(exact[:4]) > np.abs(paper[:4]) * 1.2)  # lower joints carry more


def test_sigma_form_written_out_for_five_joints():
    """Eq 21 typed from the paper (angles from the horizontal), mapped to upright angles."""
    m, g0, l, lc, ml, lcl = 0.31, 9.81, 0.042, 0.02208, 0.458, 0.064
    th = np.array([0.03, -0.02, 0.05, 0.01, -0.04])
    # paper angles: theta1 from the horizontal = pi/2 - theta1, others flip sign
    thh = np.concatenate([[np.pi / 2 - th[0]], -th[1:]])
    c = np.cumsum(thh)
    s1 = lc * np.cos(c[4])
    s2 = (l + lc) * np.cos(c[3])
    s3 = (2 * l + lc) * np.cos(c[2])
    s4 = (3 * l + lc) * np.cos(c[1])
    s5 = (4 * l + lc) * np.cos(c[0])
    sl = lcl * np.cos(c[4])
    g_paper = m * g0 * np.array([s5 + s4 + s3 + s2 + s1, s4 + s3 + s2 + s1, s3 + s2 + s1,
                                 s2 + s1, s1]) + ml * g0 * sl
    # d/dtheta_upright = -d/dtheta_paper
    np.testing.assert_allclose(mech.gravity_torque_paper(th, P, ml), -g_paper, rtol=1e-12)


def test_energy_of_upright_rest_is_zero():
    T, V = mech.energy(np.zeros(5), np.zeros(5), P, 0.458)
    assert T == 0 and V == pytest.approx(0, abs=1e-15)
    T, V = mech.energy(np.full(5, 0.05), np.ones(5), P)
    assert T > 0 and V < 0  # tilting lowers the stack
