"""The assembled spine: energy balances, Fig 9, contact states, compiled vs VM, divergence."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from spinectl import flux as fx
from spinectl import mechanics as mech
from spinectl import scenarios as scn
from spinectl import simulate as sim
from spinectl.errors import SimulationError
from spinectl.model import Spine
from spinectl.params import load_params

P = load_params()
MODEL = Spine(P)
N = P.n


def mech_energy(x, p, load=0.0):
    th, om = x[:N], x[N:2 * N]
    T, V = mech.energy(th, om, p, load)
    return T + V + 0.5 * np.dot(p.mechanics.springs_Nm_per_rad, th**2)


@pytest.fixture(scope="module")
def undamped():
    p = P.with_(damping_Nms_per_rad=(0.0,) * N)
    return p, Spine(p)


def test_ode_conserves_mechanical_energy(undamped):
    p, model = undamped
    pv = model.pvec(p, load_kg=0.458)
    x0 = model.x0([0.02, -0.015, 0.01, 0.02, -0.02])
    x0[N:2 * N] = [0.1, -0.2, 0.0, 0.3, 0.1]

    def rhs(t, x):
        return np.asarray(model.ode(x, np.zeros(2 * N), np.zeros(N), pv)).ravel()

    sol = solve_ivp(rhs, (0, 2.0), x0, rtol=1e-11, atol=1e-13, method="DOP853")
    e = [mech_energy(x, p, 0.458) for x in sol.y.T]
    assert np.max(np.abs(np.array(e) - e[0])) < 1e-8 * abs(e[0]) + 1e-12
    assert np.max(np.abs(sol.y[:N])) < p.mechanics.joint_limit_rad  # never touched a stop


def test_discrete_step_energy_drift_small(undamped):
    p, model = undamped
    th0 = np.array([0.02, -0.015, 0.01, 0.02, -0.02])
    sc = scn.Scenario("free", 2.0, theta0=tuple(th0))
    res = sim.run(model, sc, params=p)
    th = res.data[[f"theta{j + 1}_rad" for j in range(N)]].to_numpy()
    om = res.data[[f"omega{j + 1}_radps" for j in range(N)]].to_numpy()
    e = np.array([mech_energy(np.concatenate([a, b]), p) for a, b in zip(th, om, strict=True)])
    swing = np.ptp([mech.energy(a, b, p)[0] for a, b in zip(th[::50], om[::50], strict=True)])
    assert swing > 1e-5  # it really moves
    # semi-implicit Euler: a bounded O(omega dt) energy error, no secular drift
    assert np.max(np.abs(e - e[0])) < 0.02 * e[0]
    assert abs(e[-2000:].mean() - e[:2000].mean()) < 0.01 * e[0]
    assert (res.data[[f"contact{j + 1}" for j in range(N)]].to_numpy() == 0).all()


def test_electrical_energy_balance():
    """int v i dt = copper loss + field energy change + mechanical work of the coils."""
    duty = np.zeros(2 * N)
    duty[N - 1] = 0.05  # left coil of joint 5
    duty[N - 2] = 0.03
    sc = scn.Scenario("pulse", 0.4, duty=scn.Signal.from_arrays([0.0, 0.25], [duty, duty * 0]))
    res = sim.run(MODEL, sc)
    d = res.data
    dt = res.dt_s
    e_in = d["power_W"].sum() * dt
    e_cu = d["copper_W"].sum() * dt
    work, field = 0.0, 0.0
    for j in range(N):
        for side in ("left", "right"):
            th = d[f"theta{j + 1}_rad"].to_numpy()
            i = d[f"i_{side}{j + 1}_A"].to_numpy()
            tau = fx.torque(th, i, P.flux, side)
            work += np.sum(tau[:-1] * np.diff(th))
            w = fx.field_energy(th, i, P.flux, side)
            field += w[-1] - w[0]
    assert e_in > 0.01 and work > 1e-5
    assert e_in == pytest.approx(e_cu + field + work, rel=0.01)
    assert d["i_left5_A"].iloc[-1] < 0.05 * d["i_left5_A"].max()  # decays after the pulse


def test_fig9_joints_settle_as_in_paper():
    res = sim.run(MODEL, scn.fig9(N, 3.0))
    last = res.data.iloc[-1]
    contact = [int(last[f"contact{j + 1}"]) for j in range(N)]
    deg = np.rad2deg([last[f"theta{j + 1}_rad"] for j in range(N)])
    assert contact == [1, 1, 1, 0, 0]
    np.testing.assert_allclose(deg[:3], 4.5, atol=1e-9)
    assert deg[3] == pytest.approx(3.2, abs=0.1) and deg[4] == pytest.approx(1.9, abs=0.1)
    # the free joints sit at spring-gravity equilibrium: the static balance holds
    th = np.deg2rad(deg)
    g = mech.gravity_torque(th, P)
    k = np.array(P.mechanics.springs_Nm_per_rad)
    tau = np.array(scn.FIG9_TORQUES_NM)
    np.testing.assert_allclose((g + k * th)[3:], tau[3:], atol=2e-4)
    # and the stops hold the others: the net torque pushes into the stop
    assert np.all((tau - g - k * th)[:3] > 0)
    tc = [last[f"tau_contact{j + 1}_Nm"] for j in range(3)]
    assert np.all(np.array(tc) < 0)


def test_contact_release_when_torque_reverses():
    tau = np.zeros((2, N))
    tau[0, N - 1] = 0.3
    tau[1, N - 1] = -0.3
    sc = scn.Scenario("reverse", 1.0, torque=scn.Signal.from_arrays([0.0, 0.5], tau))
    d = sim.run(MODEL, sc).data
    c5 = d["contact5"].to_numpy()
    t = d["t_s"].to_numpy()
    assert c5[(t > 0.3) & (t < 0.5)].min() == 1  # held at the upper stop
    first_free = t[(t >= 0.5) & (c5 == 0)][0]
    assert 0.5 <= first_free < 0.5 + 3 * 1e-4  # released within a few samples of the reversal
    assert c5[-1] == -1
    # inelastic: at a stop the joint does not move
    held = d[d["contact5"] != 0]
    np.testing.assert_array_equal(held["omega5_radps"], 0.0)
    assert np.abs(d["theta5_rad"]).max() <= P.mechanics.joint_limit_rad + 1e-15


def test_impact_keeps_the_free_joints_momentum():
    """At an impact, the generalized momentum of the free joints is conserved."""
    x = MODEL.x0([0.0, 0.0, 0.0, 0.0, P.mechanics.joint_limit_rad - 1e-6])
    x[N:2 * N] = [0.05, -0.1, 0.2, 0.1, 1.0]
    pv = MODEL.pvec()
    xn, sn, _ = MODEL.step(x, np.zeros(N), np.zeros(2 * N), np.zeros(N), pv, 1e-4)
    xn = np.asarray(xn).ravel()
    assert list(np.asarray(sn).ravel()) == [0, 0, 0, 0, 1]
    assert xn[2 * N - 1] == 0
    M = mech.mass_matrix(x[:N], P)
    # free rows of M omega are unchanged by the impulse (up to one sample of dynamics)
    before = M @ x[N:2 * N]
    after = M @ xn[N:2 * N]
    np.testing.assert_allclose(after[:4], before[:4], atol=2e-6)


def test_compiled_and_vm_agree():
    sc = scn.constant_duty(N, 0.04, 0.01, 0.2)
    a = sim.run(MODEL, sc, native=True).data
    b = sim.run(MODEL, sc, native=False).data
    np.testing.assert_allclose(a.to_numpy(), b.to_numpy(), rtol=1e-9, atol=1e-12)


def test_divergence_names_time_and_state():
    tau = np.zeros((2, N))
    tau[1, 2] = np.nan
    sc = scn.Scenario("bad", 0.1, torque=scn.Signal.from_arrays([0.0, 0.05], tau))
    with pytest.raises(SimulationError, match=r"t = 0\.05.*theta|t = 0\.05.*omega"):
        sim.run(MODEL, sc)


def test_steady_current_is_ohmic():
    """With constant duty d, the coil settles at i = d V_dc / R."""
    res = sim.run(MODEL, scn.constant_duty(N, 0.02, 0.0, 0.3))
    i = res.data["i_left3_A"].iloc[-1]
    assert i == pytest.approx(0.02 * 47.6 / 2.5, rel=1e-3)
