"""Rate feedback, the corrected certificate, the joint tuning and the reference governor."""

import casadi as ca
import control
import numpy as np
import pytest

from spinectl import controllers as ct
from spinectl import gains as gn
from spinectl import linearize as lz
from spinectl.gains import _certificate as cert
from spinectl.gains import _coupled as cpl
from spinectl.gains import _joint
from spinectl.gains import _ss as gss
from spinectl.params import load_params

P = load_params()
N = P.n
DEG = np.pi / 180
T = gn.GainTargets.from_params(P)
MODEL = lz.model_for(P)


def _point(theta, load, arch):
    op = lz.trim(MODEL, theta, load)
    return cpl.coupled_points(MODEL, [op], arch, T)[0]


# ------------------------------------------------------------------ the certificate's margins

def test_a_gain_crossing_near_plus_one_has_its_true_phase_margin():
    """L(jw) crossing |L| = 1 at +10 deg (near +1) is 170 deg from -1, not -170 deg; one at
    -120 deg keeps its 60 deg; the distance is symmetric in the phase's sign."""
    w = np.logspace(-1, 1, 400)
    for phase, want in ((10.0, 170.0), (-120.0, 60.0), (120.0, 60.0), (-175.0, 5.0),
                        (190.0, 10.0)):
        lw = (w ** -1.0) * np.exp(1j * np.deg2rad(phase))  # |L| = 1 at w = 1
        pm, _ = gss._grid_margins(lw[None])
        assert pm[0] == pytest.approx(want, abs=1e-6), phase
        gm_s, pm_s, _ = gss._sampled_margins(lw, w)
        assert pm_s == pytest.approx(want, abs=1e-6), phase


def test_a_loop_with_a_crossing_near_plus_one_matches_python_control_distance_to_minus_one():
    """A positive-feedback-like loop L = k / (s + 1) with k = 3: |L| = 1 at w = sqrt(8),
    phase -70.5 deg, so its phase margin is 109.5 deg (python-control's convention
    gives the same number for this loop)."""
    sys = control.tf([3.0], [1.0, 1.0])
    w = np.logspace(-2, 2, 4000)
    lw = control.frequency_response(sys, w).complex.ravel()
    pm, _ = gss._grid_margins(lw[None])
    _, pm_ref, *_ = control.stability_margins(sys)
    assert pm[0] == pytest.approx(pm_ref, abs=0.2)
    # the same loop with its sign flipped crosses |L| = 1 at phase 109.5 deg: 70.5 deg
    pm_neg, _ = gss._grid_margins(-lw[None])
    assert pm_neg[0] == pytest.approx(180.0 - pm_ref, abs=0.2)


def test_switching_the_integrators_off_fails_the_decay_floor():
    """A design whose position integrators are (almost) off keeps its margins but leaves a
    closed-loop pole near 0: the decay floor fails it, with the integrators on it passes."""
    cp = _point(np.zeros(N), 0.0, "torque")
    c = ct.CascadedPI(P, "torque")
    gi = np.array([c.inner.kp, c.inner.ki])
    req = cert.Requirements.from_targets(T)
    assert req.min_decay_per_s == T.cert_min_decay_per_s > 0
    off = cert.certify(cp, np.array([c.outer.kp, 1e-4 * np.asarray(c.outer.ki)]), gi, req)
    assert off.stable and -off.max_real < req.min_decay_per_s
    assert any("slowest pole" in f for f in off.failures)
    on = cert.certify(cp, np.array([c.outer.kp, c.outer.ki]), gi, req)
    assert not any("slowest pole" in f for f in on.failures)


def test_a_gain_above_its_ceiling_fails():
    cp = _point(np.zeros(N), 0.0, "torque")
    c = ct.CascadedPI(P, "torque")
    gi = np.array([c.inner.kp, c.inner.ki])
    req = cert.Requirements.from_targets(T, rate=True)
    go = np.array([c.outer.kp, c.outer.ki, np.full(N, 0.01)])
    go[2, 3] = 2.0 * T.max_position_kd_Nms_per_rad
    got = cert.certify(cp, go, gi, req)
    assert any("kd joint 4" in f and "ceiling" in f for f in got.failures)


# ------------------------------------------------------------------ the PIDF loop model

def test_the_pidf_block_is_kp_plus_ki_over_s_minus_filtered_kd_s_on_theta():
    kp, ki, kd, tf = 3.0, 2.0, 0.4, 5e-3
    blk = cpl._pidf(kp, ki, kd, tf)
    s = 1j * np.logspace(-1, 4, 50)
    a, b, c, d = blk
    for col, want in ((0, kp + ki / s), (1, -kd * s / (tf * s + 1))):
        got = np.array([(c @ np.linalg.solve(si * np.eye(2) - a, b[:, col]) + d[0, col])[0]
                        for si in s])
        np.testing.assert_allclose(got, want, rtol=1e-10)


def test_pidf_with_zero_kd_is_the_pi_cascade():
    """The coupled closed loop with a PIDF outer loop at kd = 0 has the PI's poles (and the
    derivative filter's pole at -1/tf, which nothing drives)."""
    cp = _point(np.full(N, 2 * DEG), 0.458, "torque")
    c = ct.CascadedPI(P, "torque")
    go = np.array([c.outer.kp, c.outer.ki])
    gi = np.array([c.inner.kp, c.inner.ki])
    p_pi = np.sort_complex(np.linalg.eigvals(cpl.closed_loop(cp, go, gi)[0]))
    p_d = np.linalg.eigvals(cpl.closed_loop(cp, np.vstack([go, np.zeros(N)]), gi)[0])
    p_d = np.sort_complex(p_d[np.abs(p_d + 1 / cp.filter_s) > 1e-6])
    np.testing.assert_allclose(p_d, p_pi, rtol=1e-8, atol=1e-8)


def test_rate_feedback_damps_the_loaded_sway_mode():
    """At the loaded Table III 2 deg hold, the fixed PI's slowest sway mode is barely
    damped; the same PI with a derivative on every joint's angle damps it more."""
    cp = _point(np.full(N, 2 * DEG), 0.458, "torque")
    c = ct.CascadedPI(P, "torque")
    gi = np.array([c.inner.kp, c.inner.ki])
    go = np.array([c.outer.kp, c.outer.ki])
    req = cert.Requirements.from_targets(T)
    pi = cert.certify(cp, go, gi, req)
    pid = cert.certify(cp, np.vstack([go, np.full(N, 0.05)]), gi, req)
    assert pid.stable and pid.min_damping > 2 * pi.min_damping


# ------------------------------------------------------------------ the PIDF controller

def _step_fn(ctrl):
    f = ctrl.build()
    return lambda xc, th, ref: f(xc, np.r_[th, np.zeros(2 * N)], ref, ctrl.pvec())


def test_the_controller_derivative_is_the_backward_euler_filter_of_the_angle():
    """A ramp of joint 2's angle at 0.1 rad/s: the filtered rate follows
    y_k = (tf y_k-1 + theta_k - theta_k-1) / (tf + dt) on every outer sample, and tau* =
    kp e + ki int e - kd y (integrators off here: ki = 0)."""
    kd, tf = 0.2, 5e-3
    outer = gn.PIGains.fixed(1.0, 0.0, N, kd=kd, filter_s=tf)
    c = ct.CascadedPI(P, "torque", outer=outer)
    step = _step_fn(c)
    xc = c.xc0(None, np.zeros(4 * N))
    dt = P.timing.outer_dt_s
    y = 0.0
    for k in range(1, 3 * c.r_outer * 10):
        t = k * P.timing.plant_dt_s
        th = np.zeros(N)
        th[1] = 0.1 * t
        out = step(xc, th, np.zeros(N))
        if float(xc[0]) == 0:  # an outer sample
            y = (tf * y + th[1] - (0.1 * (t - dt) if k > c.r_outer else 0.0)) / (tf + dt)
            tau = float(np.asarray(out[2]).ravel()[1])
            assert tau == pytest.approx(-1.0 * th[1] - kd * y, rel=1e-9, abs=1e-12)
        xc = np.asarray(out[0]).ravel()


def test_the_governor_limits_and_ramps_the_reference():
    """A 3 deg reference against a 2 deg envelope: the shaped reference ramps from 0 to
    2 deg over ramp_s, and the limited flag is raised."""
    gov = gn.ReferenceGovernor(tuple([2 * DEG] * N), 0.2)
    c = ct.CascadedPI(P, "torque", governor=gov)
    step = _step_fn(c)
    xc = c.xc0(None, np.zeros(4 * N))
    names = list(c.aux_names)
    ref = np.full(N, 3 * DEG)
    shaped = []
    for _ in range(int(0.3 / P.timing.plant_dt_s)):
        out = step(xc, np.zeros(N), ref)
        aux = np.asarray(out[2]).ravel()
        shaped.append(aux[names.index("ref_shaped3_rad")])
        assert aux[names.index("ref_limited3")] == 1.0
        xc = np.asarray(out[0]).ravel()
    shaped = np.array(shaped)
    t = np.arange(shaped.size) * P.timing.plant_dt_s
    assert np.all(np.diff(shaped) >= -1e-15) and shaped.max() == pytest.approx(2 * DEG)
    mid = np.argmin(np.abs(t - 0.1))
    assert shaped[mid] == pytest.approx(1 * DEG, abs=0.02 * DEG)  # halfway after ramp_s / 2
    with pytest.raises(gn.ReferenceGovernor.__init__.__globals__["ConfigError"]):
        gn.ReferenceGovernor((0.0,) * N, 0.2)


def test_a_governed_pidf_controller_is_one_casadi_function_with_named_signals():
    gov = gn.ReferenceGovernor(tuple([2 * DEG] * N), 0.5)
    c = ct.CascadedPI(P, "current", outer=gn.PIGains.fixed(5.0, 1.0, N, kd=0.05), governor=gov)
    f = c.build()
    assert isinstance(f, ca.Function) and f.name_in() == ["xc", "meas", "cmd", "pc"]
    assert f.numel_in(0) == c.nxc == 1 + 6 * N + 2 * N + 3 * N
    assert c.name == "pid-current" and "gov" in c.cache_key()


# ------------------------------------------------------------------ the joint tuning

@pytest.mark.slow
def test_joint_tuning_certifies_a_loaded_point_the_fixed_gains_fail():
    """The loaded Table III 3 deg point with the Fig 16 points of every joint at 3 deg:
    the fixed [control] gains fail their certificate there; the joint PIDF tuning (from
    those gains) passes every model with the decay floor met."""
    grid = np.array([-3 * DEG, 0.0, 3 * DEG])
    theta = np.zeros((N * 3 + 3, N))
    for j in range(N):
        theta[j * 3:(j + 1) * 3, j] = grid
    theta[N * 3:] = grid[:, None]
    ops = lz.trim_many(MODEL, theta, 0.458)
    cps = cpl.coupled_points(MODEL, ops, "torque", T)
    lms = gn.loop_models(MODEL, ops[:N * 3], [j for j in range(N) for _ in range(3)], "torque",
                         T)
    gi = np.zeros((2, N, 3))
    for j in range(N):
        for k in range(3):
            d = gn.design_inner(lms[j * 3 + k], T)
            gi[:, j, k] = d.kp, d.ki
    req = cert.Requirements.from_targets(T, rate=True)
    c = ct.CascadedPI(P, "torque")
    start = np.array([c.outer.kp, c.outer.ki, np.full(N, 0.03)])
    assert not cert.certify(cps[N * 3 + 2], start, gi[:, :, 2], req).passed
    tu = _joint.tune_load([cps[j * 3:(j + 1) * 3] for j in range(N)], cps[N * 3:], 1, gi,
                          start, req)
    assert np.all(tu.slack >= 0), tu.slack
    got = cert.certify(cps[N * 3 + 2], tu.gains(2, 1), gi[:, :, 2], req)
    assert got.passed and -got.max_real >= req.min_decay_per_s
    assert np.all(tu.outer[2] <= T.max_position_kd_Nms_per_rad * (1 + 1e-9))


def test_the_feedforward_is_the_holding_torque_of_the_reference_pose():
    """At rest on its reference with empty integrators, the controller asks for exactly
    the torque that holds the pose with the tip load (lz.holding_torque: the statics
    evaluated on its own), so the integrators are left only the model's error."""
    load = 0.458
    c = ct.CascadedPI(P, "torque", feedforward_load_kg=load)
    step = _step_fn(c)
    ref = np.deg2rad([1.0, 2.0, -1.5, 3.0, 0.5])
    out = step(c.xc0(None, np.r_[ref, np.zeros(3 * N)]), ref, ref)
    names = list(c.aux_names)
    aux = np.asarray(out[2]).ravel()
    tau = np.array([aux[names.index(f"tau_ref{j + 1}_Nm")] for j in range(N)])
    np.testing.assert_allclose(tau, lz.holding_torque(P, ref, load), rtol=1e-9, atol=1e-12)
    plain = ct.CascadedPI(P, "torque")
    aux0 = np.asarray(_step_fn(plain)(plain.xc0(None, None), ref, ref)[2]).ravel()
    assert np.allclose(aux0[:N], 0.0)  # no feedforward: no torque at zero error
    part = ct.CascadedPI(P, "torque", feedforward_load_kg=load, feedforward_fraction=0.7)
    aux7 = np.asarray(_step_fn(part)(part.xc0(None, None), ref, ref)[2]).ravel()
    np.testing.assert_allclose(aux7[:N], 0.7 * lz.holding_torque(P, ref, load), rtol=1e-9,
                               atol=1e-12)
    err = gn.ReferenceGovernor.__init__.__globals__["ConfigError"]
    with pytest.raises(err):
        ct.CascadedPI(P, "torque", feedforward_load_kg=-1.0)
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(err, match="feedforward_fraction"):
            ct.CascadedPI(P, "torque", feedforward_load_kg=load, feedforward_fraction=bad)
