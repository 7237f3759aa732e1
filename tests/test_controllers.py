"""Cascaded PI controllers (paper Section IV): the controller step, the closed loop, and the
behaviours of Fig 16 and Table III the model reproduces."""

import functools
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

from spinectl import controllers as ctl
from spinectl import flux as fx
from spinectl import mechanics as me
from spinectl import metrics
from spinectl import scenarios as scn
from spinectl import simulate as sim
from spinectl.errors import ConfigError, SimulationError, SpinectlError
from spinectl.lookup import TorqueTable
from spinectl.model import Spine
from spinectl.params import load_params

P = load_params()
N = P.n
MODEL = Spine(P)
TABLE = TorqueTable.from_coeffs(P.flux, P.mechanics.joint_limit_rad)
DEG = np.pi / 180


@functools.cache
def fig16_run(arch: str, step_deg: float):
    return sim.run(MODEL, scn.fig16(N, step_deg), ctl.make(f"pi-{arch}", P))


def joint5(res):
    return metrics.compute(res, P)[4]


# --------------------------------------------------------------------------- gains

def test_pigains_validate_shapes_and_grid():
    g = ctl.PIGains.fixed(2.0, 4.0, N)
    assert g.kp.shape == (N,) and not g.scheduled
    with pytest.raises(ConfigError, match="same shape"):
        ctl.PIGains(np.ones(N), np.ones(N - 1))
    with pytest.raises(ConfigError, match="theta_grid_rad"):
        ctl.PIGains(np.ones((N, 3)), np.ones((N, 3)))
    with pytest.raises(ConfigError, match="increase strictly"):
        ctl.PIGains(np.ones((N, 3)), np.ones((N, 3)), [0.0, 0.0, 0.1])
    with pytest.raises(ConfigError, match=">= 0"):
        ctl.PIGains.fixed(-1.0, 1.0, N)
    with pytest.raises(ConfigError, match=f"spine has {N}"):
        ctl.CascadedPI(P, "current", outer=ctl.PIGains.fixed(1.0, 1.0, N - 1))
    with pytest.raises(ConfigError, match="architecture"):
        ctl.CascadedPI(P, "voltage")


def _outer_torque(c: ctl.CascadedPI, theta5: float, err: float) -> float:
    """tau* of joint 5 on the first (outer) sample from rest: kp(theta) * error."""
    f = c.build(MODEL)
    meas = np.zeros(3 * N)
    meas[4] = theta5
    ref = np.zeros(N)
    ref[4] = theta5 + err
    _, _, aux = f(c.xc0(MODEL, None), meas, ref, c.pvec())
    return float(np.asarray(aux).ravel()[4])  # tau_ref5_Nm


def test_gain_schedule_interpolates_linearly_in_the_measured_angle_and_clamps():
    grid = np.deg2rad([-4.0, 0.0, 4.0])
    kp = np.tile([1.0, 2.0, 6.0], (N, 1))
    sched = ctl.PIGains(kp, np.zeros((N, 3)), grid)
    c = ctl.CascadedPI(P, "torque", outer=sched)
    err = 1e-3  # small: no torque saturation
    for th_deg, expect in ((0.0, 2.0), (2.0, 4.0), (-2.0, 1.5), (4.4, 6.0), (-4.4, 1.0)):
        tau = _outer_torque(c, np.deg2rad(th_deg), err)
        assert tau == pytest.approx(expect * err, rel=1e-9)
        assert sched.at(np.full(N, np.deg2rad(th_deg)))[0][4] == pytest.approx(expect)


def test_new_gains_reuse_the_compiled_structure():
    a = ctl.make("pi-current", P)
    b = a.with_gains(ctl.PIGains.fixed(1.0, 0.5, N))
    assert a.cache_key() == b.cache_key() and not np.array_equal(a.pvec(), b.pvec())
    sched = ctl.PIGains(np.ones((N, 4)), np.ones((N, 4)), np.linspace(-0.07, 0.07, 4))
    assert a.with_gains(sched).cache_key() != a.cache_key()


# --------------------------------------------------------------------------- one step

def _step(c, theta, i_l, i_r, ref, xc=None):
    f = c.build(MODEL)
    xc = c.xc0(MODEL, None) if xc is None else xc
    xn, u, aux = f(xc, np.concatenate([theta, i_l, i_r]), ref, c.pvec())
    return np.asarray(xn).ravel(), np.asarray(u).ravel(), np.asarray(aux).ravel()


def test_coil_selection_and_eq20_torque_to_current_conversion():
    c = ctl.make("pi-current", P)
    th = np.deg2rad([0.5, -1.0, 2.0, 0.0, 3.0])
    ref = th + np.array([1, -1, 1, -1, 1]) * 0.01
    _, u, aux = _step(c, th, np.zeros(N), np.zeros(N), ref)
    tau_ref, i_ref_l, i_ref_r = aux[:N], aux[2 * N:3 * N], aux[3 * N:]
    pos = tau_ref > 0
    # the left coil (coil 1) drives positive torque, the right coil negative; the other is off
    assert np.all(u[:N][pos] > 0) and np.all(u[N:][pos] == 0)
    assert np.all(u[N:][~pos] > 0) and np.all(u[:N][~pos] == 0)
    # eq 20 with the mirrored table for the right coil, independent numpy evaluation
    exp_l = np.sqrt(np.maximum(tau_ref, 0) / TABLE(th, "left"))
    exp_r = np.sqrt(np.maximum(-tau_ref, 0) / TABLE(th, "right"))
    np.testing.assert_allclose(i_ref_l, exp_l, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(i_ref_r, exp_r, rtol=1e-9, atol=1e-12)
    # tau* limited to what the selected coil gives at the current limit
    stiff = c.with_gains(ctl.PIGains.fixed(1000.0, 0.0, N))
    _, _, aux = _step(stiff, th, np.zeros(N), np.zeros(N), ref)
    i_max = P.electrical.current_limit_A
    lim = np.where(aux[:N] > 0, TABLE(th, "left"), TABLE(th, "right")) * i_max**2
    np.testing.assert_allclose(np.abs(aux[:N]), lim, rtol=1e-9)


def test_torque_architecture_estimates_torque_by_eq20():
    c = ctl.make("pi-torque", P)
    th = np.deg2rad([1.0, 2.0, -1.0, 3.0, 0.5])
    i_l = np.array([0.3, 0.6, 0.0, 1.0, 0.2])
    i_r = np.array([0.0, 0.0, 0.4, 0.0, 0.0])
    ref = th + np.array([1, 1, -1, 1, 1]) * 0.02
    _, _, aux = _step(c, th, i_l, i_r, ref)
    tau_hat = aux[N:2 * N]
    exp = np.where(aux[:N] >= 0, TABLE(th, "left") * i_l**2, TABLE(th, "right") * i_r**2)
    np.testing.assert_allclose(tau_hat, exp, rtol=1e-9)


def test_multirate_outer_loop_holds_tau_between_its_samples():
    c = ctl.make("pi-current", P)
    r = c.r_outer
    assert r == round(P.timing.outer_dt_s / P.timing.plant_dt_s) > 1
    th = np.zeros(N)
    xc = None
    taus = []
    for k in range(2 * r + 1):
        ref = np.full(N, 0.01 * (k + 1))  # a reference that changes every sample
        xc, _, aux = _step(c, th, np.zeros(N), np.zeros(N), ref, xc)
        taus.append(aux[0])
    taus = np.array(taus)
    assert np.all(taus[1:r] == taus[0]) and taus[r] != taus[r - 1]
    assert np.all(taus[r + 1:2 * r] == taus[r]) and taus[2 * r] != taus[r]


def test_duty_saturates_with_anti_windup():
    # stiff outer gains: tau* sits at its limit; the coil current is held at 0 A, so the
    # current error stays large and the inner PI runs into duty = 1
    c = ctl.make("pi-current", P).with_gains(ctl.PIGains.fixed(100.0, 100.0, N))
    n = N
    th = np.zeros(N)
    ref = np.full(N, 0.05)
    xc = None
    for _ in range(600):
        xc, u, aux = _step(c, th, np.zeros(N), np.zeros(N), ref, xc)
    assert np.all(u[:N] == 1.0) and np.all(u[N:] == 0.0)
    held = xc.copy()
    for _ in range(3 * c.r_outer):
        xc, u, _ = _step(c, th, np.zeros(N), np.zeros(N), ref, xc)
    # neither integrator winds up while its output is saturated
    np.testing.assert_array_equal(xc[1 + 2 * n:1 + 3 * n], held[1 + 2 * n:1 + 3 * n])
    np.testing.assert_array_equal(xc[1:1 + n], held[1:1 + n])
    kp_i = c.inner.kp
    i_ref = aux[2 * N:3 * N]
    assert np.all(kp_i * i_ref + xc[1 + 2 * n:1 + 3 * n] >= 1.0)
    assert np.all(xc[1 + 2 * n:1 + 3 * n] <= 1.0)  # stopped right after reaching the limit


# --------------------------------------------------------------------------- closed loop

@pytest.mark.parametrize("step", [1.0, 2.0])
def test_architecture1_tracks_small_steps_with_coil1(step):
    res = fig16_run("current", step)
    m = joint5(res)
    assert not any(x.chattering for x in metrics.compute(res, P))
    assert m.stop_contacts == 0 and abs(m.steady_state_error_rad) < 0.05 * DEG
    assert m.overshoot_pct < 5 and np.isfinite(m.settling_time_s)
    d = res.data[res.data.t_s > 3.0]
    # coil 1 (left) carries the positive step at the current eq 20 asks for; coil 2 is off
    assert d["i_right5_A"].max() < 1e-6 and d["i_left5_A"].mean() > 0.4
    np.testing.assert_allclose(d["i_left5_A"], d["i_ref_left5_A"], atol=0.02)
    # more spring torque at 2 deg needs more current (Fig 16)
    if step == 2.0:
        i1 = fig16_run("current", 1.0).data["i_left5_A"].iloc[-1]
        assert d["i_left5_A"].iloc[-1] > i1


@pytest.mark.parametrize("step", [3.0, 4.0])
def test_architecture1_chatters_from_3deg(step):
    m = joint5(fig16_run("current", step))
    assert m.chattering and m.stop_contacts >= 5  # snaps into the stop again and again
    assert m.oscillation_p2p_rad > 1.5 * DEG


@pytest.mark.parametrize("step", [3.0, 4.0])
def test_architecture2_holds_where_architecture1_chatters(step):
    res = fig16_run("torque", step)
    m = joint5(res)
    assert not any(x.chattering for x in metrics.compute(res, P))
    assert m.stop_contacts == 0 and abs(m.steady_state_error_rad) < 0.05 * DEG
    assert m.oscillation_p2p_rad < 0.25 * DEG


def _hold_point(theta5: float):
    """Joint-5 holding current of the left coil at theta5 (others upright), from eq 19."""
    th = np.zeros(N)
    th[4] = theta5
    need = P.mechanics.springs_Nm_per_rad[4] * theta5 + me.gravity_torque(th, P)[4]
    return brentq(lambda i: fx.torque(theta5, i, P.flux) - need, 1e-6, 5.0)


def _reduced_max_real(theta5: float, inner_bw, stiffness_scale: float = 1.0) -> float:
    """Largest real part of the linearised closed loop at a joint-5 hold point.

    Mechanics M th'' + D th' + (K + dg/dth) th = tau; per joint tau* = -(kp + ki/s) th and
    the inner loop closed with bandwidth w (first order) acting on the coil current (or the
    torque estimate), so that tau = w/(s+w) tau* + s/(s+w) F th: the magnetic stiffness
    F = dtau/dtheta at fixed current is compensated by eq 20 only within the inner
    bandwidth. Written here independently of the controller code.
    """
    th = np.zeros(N)
    th[4] = theta5
    h = 1e-6
    mass = me.mass_matrix(th, P)
    grav = np.column_stack([(me.gravity_torque(th + h * e, P) - me.gravity_torque(th - h * e, P))
                            / (2 * h) for e in np.eye(N)])
    damp = np.diag(MODEL.pvec(P)[len(me.MECH_PARAMS) + N:len(me.MECH_PARAMS) + 2 * N])
    stiff = np.diag(P.mechanics.springs_Nm_per_rad) + grav
    i5 = _hold_point(theta5)
    f = np.zeros((N, N))
    f[4, 4] = stiffness_scale * (fx.torque(theta5 + h, i5, P.flux)
                                 - fx.torque(theta5 - h, i5, P.flux)) / (2 * h)
    outer, _ = ctl.default_gains(P, "current")
    kp, ki = np.diag(outer.kp), np.diag(outer.ki)
    w = np.diag(np.broadcast_to(inner_bw, (N,)))
    z, i = np.zeros((N, N)), np.eye(N)
    mi = np.linalg.inv(mass)
    a = np.block([[z, i, z, z], [-mi @ (stiff - f), -mi @ damp, z, mi], [i, z, z, z],
                  [w @ (-kp - f), z, -w @ ki, -w]])
    return float(np.linalg.eigvals(a).real.max())


def test_cause_of_the_chattering_is_the_magnetic_negative_stiffness():
    """dtau/dtheta at fixed current grows past the net spring stiffness from 2-3 deg on; the
    current loop compensates it (eq 20 uses the measured angle) only within its bandwidth,
    which falls as the inductance grows; the reduced model predicts the simulated pattern."""
    k_net = P.mechanics.springs_Nm_per_rad[4] - P.mechanics.module_mass_kg * \
        P.mechanics.gravity_mps2 * P.mechanics.com_distance_m  # gravity destabilises joint 5
    stiff, unstable, bws = [], [], []
    kp_i = ctl.default_gains(P, "current")[1].kp[4]
    kp_t = ctl.default_gains(P, "torque")[1].kp[4]
    v = P.electrical.bus_voltage_V
    for deg in (1.0, 2.0, 3.0, 4.0):
        th = deg * DEG
        i5 = _hold_point(th)
        h = 1e-6
        stiff.append((fx.torque(th + h, i5, P.flux) - fx.torque(th - h, i5, P.flux)) / (2 * h))
        ind = fx.incremental_inductance(th, i5, P.flux)
        bw_current = kp_i * v / ind  # current-loop crossover ~ kp V / L
        bw_torque = kp_t * 2 * TABLE(th) * i5 * v / ind  # torque loop: d tau_hat/di = 2 tl i
        bws.append((bw_current, bw_torque))
        unstable.append((_reduced_max_real(th, bw_current) > 0,
                         _reduced_max_real(th, bw_current, 0.0) > 0,
                         _reduced_max_real(th, bw_torque) > 0,
                         _reduced_max_real(th, 4 * bw_current) > 0))
    stiff = np.array(stiff)
    assert stiff[0] < 0.5 * k_net and stiff[2] > 2 * k_net and stiff[3] > 4 * k_net
    arch1, no_stiffness, arch2, fast_current = zip(*unstable, strict=True)
    assert arch1 == (False, False, True, True)  # the pattern of Fig 16 and of the simulation
    assert not any(no_stiffness)  # without the negative stiffness nothing is unstable
    # the torque loop's gain grows with tau_lookup(theta) i while the current loop's falls with
    # the inductance: stable at 3 deg; at 4 deg this first-order picture puts it at the edge
    # (the nonlinear simulation holds 4 deg, test_architecture2_holds_where_...)
    assert arch2[:3] == (False, False, False)
    assert bws[3][1] > 5 * bws[3][0] and bws[0][1] < 2 * bws[0][0]
    assert fast_current == (False, False, False, True)  # 4x faster current loop: 3 deg holds
    # the nonlinear simulation agrees on the 4x faster current loop at 3 deg
    c = ctl.make("pi-current", P)
    fast = c.with_gains(inner=ctl.PIGains(4 * c.inner.kp, 4 * c.inner.ki), name="fast")
    m = joint5(sim.run(MODEL, scn.fig16(N, 3.0), fast))
    assert not m.chattering and m.stop_contacts == 0


def _static_copper_loss(deg: float) -> float:
    """Copper loss [W] holding every joint at deg with the Table III load, eq 19 exactly."""
    th = np.full(N, deg * DEG)
    need = np.array(P.mechanics.springs_Nm_per_rad) * th + me.gravity_torque(th, P, 0.458)
    cur = [brentq(lambda i, j=j: fx.torque(th[j], i, P.flux) - need[j], 0, 5) if need[j] > 0
           else 0.0 for j in range(N)]
    return P.electrical.coil_resistance_ohm * float(np.sum(np.square(cur)))


@pytest.mark.slow
def test_table3_input_power_rises_to_2deg_then_falls():
    c = ctl.make("pi-torque", P)
    runs = [sim.run(MODEL, sc, c) for sc in scn.table3_angles(N)]
    power = np.array([metrics.steady_power(r) for r in runs])
    assert power[0] < power[1] < power[2] > power[3] > power[4]
    # at rest the bus only feeds the copper loss: the static eq 19 check of the model page
    # (docs/model.md, section "What the model must show")
    static = np.array([_static_copper_loss(a) for a in scn.TABLE3_ANGLES_DEG])
    np.testing.assert_allclose(power[1:], static[1:], rtol=0.2)
    assert power[0] == pytest.approx(0.0, abs=1e-6)
    for r in runs:
        ms = metrics.compute(r, P)
        assert not any(m.chattering for m in ms)
        assert max(abs(m.steady_state_error_rad) for m in ms) < 0.1 * DEG


def test_compiled_and_vm_give_the_same_trajectories():
    from spinectl.codegen import compile_enabled

    if not compile_enabled():
        pytest.skip("no C compiler: the compiled path is the VM")
    for arch in ("current", "torque"):
        c = ctl.make(f"pi-{arch}", P)
        sc = scn.fig16(N, 2.0, duration_s=0.6)
        a = sim.run(MODEL, sc, c, native=True).data
        b = sim.run(MODEL, sc, c, native=False).data
        for col in ("theta5_rad", "theta1_rad", "i_left5_A", "duty_left5", "tau_ref5_Nm"):
            np.testing.assert_allclose(a[col], b[col], rtol=1e-9, atol=1e-12)


class SamePIFromPython(sim.PyController):
    """The same controller step Function, called from Python every plant sample."""

    def __init__(self, c: ctl.CascadedPI):
        self.c = c
        self.name = c.name
        self.dt_s = P.timing.plant_dt_s
        self.f = c.build(MODEL)
        self.pc = c.pvec()

    def reset(self, model, x0, p):
        self.xc = self.c.xc0(model, x0)

    def step(self, t, meas, ref):
        xc, u, _ = self.f(self.xc, meas, ref[0], self.pc)
        self.xc = np.asarray(xc).ravel()
        return np.asarray(u).ravel(), {}


@pytest.mark.parametrize("arch", ["current", "torque"])
def test_python_side_controller_equals_the_rolled_loop(arch):
    c = ctl.make(f"pi-{arch}", P)
    sc = scn.fig16(N, 2.0, t_step_s=0.05, duration_s=0.25)
    a = sim.run(MODEL, sc, c).data
    b = sim.run_python(MODEL, sc, SamePIFromPython(c)).data
    assert len(a) == len(b)
    for col in ("theta5_rad", "theta2_rad", "i_left5_A", "i_right3_A", "duty_left5"):
        np.testing.assert_allclose(a[col], b[col], rtol=1e-9, atol=1e-12)


def test_seeded_sensor_noise_and_encoder_quantisation():
    sens = sim.Sensors(encoder_rad=0.01 * DEG, current_noise_A=0.005, seed=3)
    c = ctl.make("pi-torque", P)
    sc = scn.fig16(N, 1.0, duration_s=3.0)
    a = sim.run(MODEL, sc, c, sensors=sens).data
    b = sim.run(MODEL, sc, c, sensors=sens).data
    np.testing.assert_array_equal(a["theta5_rad"], b["theta5_rad"])
    clean = fig16_run("torque", 1.0).data
    assert not np.array_equal(a["duty_left5"].to_numpy(), clean["duty_left5"].to_numpy()[:len(a)])
    assert abs(a["theta5_rad"].iloc[-1] - 1.0 * DEG) < 0.1 * DEG  # still tracks


def test_default_sensors_come_from_the_control_table():
    import tomllib

    s = ctl.default_sensors(P)
    tab = tomllib.loads(Path(P.source).read_text())["control"]
    assert (s.encoder_rad, s.current_noise_A, s.seed) == (
        tab["encoder_resolution_rad"], tab["current_noise_A"], tab["sensor_seed"])


# --------------------------------------------------------------------------- registry

def test_registry_builds_and_reports_what_it_can():
    names = ctl.available()
    assert {"open-loop", "pi-current", "pi-torque"} <= set(names)
    assert set(names) <= set(ctl.names())
    assert isinstance(ctl.make("open-loop", P), sim.OpenLoop)
    c = ctl.make("pi-torque", P, name="mine")
    assert c.arch == "torque" and c.name == "mine"
    with pytest.raises(SpinectlError, match="unknown name"):
        ctl.make("pid", P)


def test_simulate_run_takes_every_kind_of_controller_as_controllers_run_does():
    """One entry point: simulate.run dispatches a rolled PI, a scheduled PI and the NMPC
    (a Python-side controller) exactly as controllers.run does (same sensors)."""
    sc = scn.fig16(N, 1.0, t_step_s=0.01, duration_s=0.04)
    sens = ctl.default_sensors(P)
    for name in ("pi-torque", "pi-current-sched", "nmpc"):
        a = sim.run(MODEL, sc, ctl.make(name, P), sensors=sens)
        b = ctl.run(MODEL, sc, ctl.make(name, P))
        assert a.controller == b.controller == name
        assert len(a.data) == len(b.data) == round(0.04 / P.timing.plant_dt_s)
        assert np.isfinite(a.data["theta5_rad"]).all()
        pd.testing.assert_frame_equal(a.data, b.data, check_exact=True)
        assert (a.stats is None) == (name != "nmpc")
    with pytest.raises(SimulationError, match="neither a RolledController nor a PyController"):
        sim.run(MODEL, sc, object())


def test_every_registered_controller_satisfies_the_protocol():
    for name in ctl.names():
        c = ctl.make(name, P)
        assert isinstance(c, sim.RolledController | sim.PyController)
        assert isinstance(c.name, str) and isinstance(c.stats, dict)
        assert c.dt_s is None or c.dt_s > 0
        assert callable(c.reset)


def test_scheduled_controllers_build():
    c = ctl.make("pi-current-sched", P)
    assert c.outer.scheduled and c.name == "pi-current-sched"
    res = sim.run(MODEL, scn.fig16(N, 1.0, duration_s=0.3), c)
    assert np.isfinite(res.data["theta5_rad"]).all()


# --------------------------------------------------------------------------- scenarios

def test_closed_loop_scenarios_carry_their_labels():
    s = scn.fig16(N, 3.0)
    ref = s.reference.sample([0.0, 0.19, 0.21, 3.0])
    assert ref[0, 4] == 0 and ref[2, 4] == pytest.approx(3 * DEG) and np.all(ref[:, :4] == 0)
    assert s.meta["amplitude_deg"] == 3.0 and s.meta["joint"] == 5 and s.load_kg == 0.0
    assert [x.meta["amplitude_deg"] for x in scn.fig16_steps(N)] == [1.0, 2.0, 3.0, 4.0]
    t = scn.table3(N, 4.0)
    assert t.load_kg == scn.TABLE3_LOAD_KG == 0.458 and t.meta["load_kg"] == 0.458
    np.testing.assert_allclose(t.reference.sample([t.duration_s])[0], np.full(N, 4 * DEG))
    r = t.reference.sample(np.linspace(0, 1, 201))[:, 0]
    assert np.all(np.diff(r) >= 0) and r[0] == 0  # a ramp, not a jump
    with pytest.raises(SpinectlError, match="joint 7"):
        scn.fig16(N, 1.0, joint=7)


def test_tip_torque_is_a_generalised_torque_on_every_joint():
    """A pure torque T on the top link: the coil-free spine settles where K th + g(th) = T."""
    torque = 0.01
    s = scn.tip_disturbance(N, torque_Nm=torque, t_on_s=0.1, t_off_s=5.0, duration_s=3.0)
    np.testing.assert_allclose(s.torque.sample([1.0])[0], np.full(N, torque))
    assert np.all(s.torque.sample([0.0, 5.0]) == 0)
    passive = scn.Scenario("passive", 3.0, torque=s.torque)
    d = sim.run(MODEL, passive).data
    th = np.array([d[f"theta{j}_rad"].iloc[-1] for j in range(1, N + 1)])
    residual = np.array(P.mechanics.springs_Nm_per_rad) * th + me.gravity_torque(th, P) - torque
    assert np.abs(residual).max() < 0.05 * torque and th[-1] > th[0] > 0


def test_reference_csv_scenario(tmp_path):
    f = tmp_path / "refs.csv"
    f.write_text("t_s,ref5_deg,ref1_rad\n0,0,0\n0.1,1.0,0.001\n")
    s = scn.reference_from_csv(f, N)
    np.testing.assert_allclose(s.reference.sample([0.2])[0], [0.001, 0, 0, 0, 1 * DEG])
    g = tmp_path / "duty.csv"
    g.write_text("t_s,duty_left1\n0,0.1\n")
    with pytest.raises(SpinectlError, match="no reference columns"):
        scn.reference_from_csv(g, N)
    assert scn.closed_loop(str(f), N).reference is not None


# --------------------------------------------------------------------------- CLI

def test_cli_simulate_closed_loop_writes_the_folder(tmp_path, capsys):
    import pandas as pd

    from spinectl.cli import main

    out = tmp_path / "run"
    args = ["simulate", "--controller", "pi-torque", "--scenario", "fig16", "--step-deg", "1",
            "--duration", "0.5", "--out", str(out)]
    assert main(args) == 0
    ts = pd.read_csv(out / "timeseries.csv")
    mt = pd.read_csv(out / "metrics.csv")
    assert {"t_s", "theta5_rad", "ref5_rad", "i_left5_A", "i_ref_left5_A"} <= set(ts.columns)
    assert len(mt) == N and (out / "plot.png").stat().st_size > 1000
    assert ts["ref5_rad"].iloc[-1] == pytest.approx(DEG)
    assert main(args) == 2 and "--force" in capsys.readouterr().err  # not overwritten
    assert main(args + ["--force"]) == 0


@pytest.mark.parametrize("args,msg", [
    (["--controller", "pid"], "unknown name"),
    (["--controller", "pi-current", "--scenario", "fig9"], "open-loop scenario"),
    (["--controller", "pi-current", "--scenario", "nope"], "unknown closed-loop scenario"),
    (["--scenario", "fig16"], "closed-loop scenario"),
])
def test_cli_simulate_bad_input_is_one_line(args, msg, capsys, tmp_path):
    from spinectl.cli import main

    assert main(["simulate", *args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1 and not (tmp_path / "x").exists()


def test_cli_simulate_open_loop_still_writes_a_csv(tmp_path):
    import pandas as pd

    from spinectl.cli import main

    out = tmp_path / "fig9.csv"
    assert main(["simulate", "--duration", "0.2", "--out", str(out)]) == 0
    assert pd.read_csv(out)["theta1_rad"].iloc[-1] > 0


def test_a_run_as_python_controls_time_response_names_its_signals():
    """SimResult.to_timeresponse: python-control's TimeResponseData with the run's signals
    under their own labels; the angle states differentiate into the rate states (the
    labels name the right rows), the inputs are the duties the plant got, and a column the
    run lacks is named."""
    import control

    r = ctl.run(MODEL, scn.fig16(N, step_deg=2.0, duration_s=0.4), ctl.make("pi-torque", P))
    resp = r.to_timeresponse()
    assert isinstance(resp, control.TimeResponseData)
    t = resp.time
    for j in range(1, N + 1):
        th = resp.states[resp.state_labels.index(f"theta{j}_rad")]
        om = resp.states[resp.state_labels.index(f"omega{j}_radps")]
        np.testing.assert_allclose(np.gradient(th, t)[5:-5], om[5:-5],
                                   atol=0.02 * np.abs(om).max() + 1e-6)
        np.testing.assert_array_equal(resp.inputs[resp.input_labels.index(f"duty_left{j}")],
                                      r.data[f"duty_left{j}"].to_numpy())
    np.testing.assert_array_equal(resp.outputs[resp.output_labels.index("i_left5_A")],
                                  r.data["i_left5_A"].to_numpy())
    own = r.to_timeresponse(outputs=["power_W"])
    assert own.output_labels == ["power_W"] and own.outputs.shape == (1, t.size)
    with pytest.raises(SimulationError, match="nowhere_W"):
        r.to_timeresponse(outputs=["nowhere_W"])
