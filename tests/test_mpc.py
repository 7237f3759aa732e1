"""Nonlinear MPC (spinectl.mpc): the prediction model against the plant, the QP against the
NLP, closed-loop tracking of the Fig 16 steps, constraints, RTI vs converged, failures."""

import functools

import numpy as np
import pytest

from spinectl import controllers as ctl
from spinectl import metrics
from spinectl import scenarios as scn
from spinectl import simulate as sim
from spinectl.errors import ConfigError
from spinectl.model import Spine
from spinectl.mpc import _OCP, NMPC, MPCSettings, SolveStats, closed_loop_cost
from spinectl.params import load_params

P = load_params()
N = P.n
MODEL = Spine(P)
DEG = np.pi / 180
LIM = P.mechanics.joint_limit_rad
IMAX = P.electrical.current_limit_A


def fig16(step_deg, duration_s=0.25):
    return scn.fig16(N, step_deg, t_step_s=0.02, duration_s=duration_s)


@functools.cache
def closed_loop(mode: str, step_deg: float, duration_s: float = 0.25):
    """A closed loop through a Fig 16 step with the reference previewed over the horizon
    (the controller plans the step before it comes; see test_mpc_qp for no preview)."""
    ctrl = NMPC(P, mode, preview=True)
    return ctrl, sim.run_python(MODEL, fig16(step_deg, duration_s), ctrl)


def currents(res):
    d = res.data
    return d[[c for c in d.columns if c.startswith("i_left") or c.startswith("i_right")]]


def a_state(rng):
    """A state inside the joint range with some current in every coil."""
    th = rng.uniform(-2, 2, N) * DEG
    x = MODEL.x0(th)
    x[N:2 * N] = rng.uniform(-0.2, 0.2, N)
    lam_l, lam_r = MODEL.flux_for_current(th, rng.uniform(0.2, 1.5, N), rng.uniform(0.0, 0.5, N))
    x[2 * N:3 * N], x[3 * N:] = lam_l, lam_r
    return x


# --------------------------------------------------------------------------- settings

def test_settings_come_from_the_mpc_table_and_keywords():
    import tomllib
    from pathlib import Path

    table = tomllib.loads(Path(P.source).read_text())["mpc"]
    s = MPCSettings.from_params(P)
    assert s.horizon == table["horizon"]
    assert s.dt_s == table["dt_s"]
    c = NMPC(P, "rti", horizon=8, dt_s=2e-3, copper_weight=0.5, preview=True)
    assert (c.settings.horizon, c.settings.dt_s, c.settings.copper_weight) == (8, 2e-3, 0.5)
    assert c.name == "nmpc-rti" and c.preview == 10 and c.dt_s == 2e-3  # N + 2 rows
    assert s.preview == table["preview"]
    assert s.feedback == table["feedback"] == "sensitivity"
    assert NMPC(P).name == "nmpc"


@pytest.mark.parametrize("kw, match", [
    ({"horizont": 5}, "horizont"),
    ({"horizon": 1}, "mpc.horizon"),
    ({"track_weight": -1.0}, "mpc.track_weight"),
    ({"integrator": "euler"}, "mpc.integrator"),
    ({"dt_s": "fast"}, "dt_s"),
])
def test_bad_settings_name_the_field(kw, match):
    with pytest.raises(ConfigError, match=match):
        NMPC(P, "rti", **kw)


def test_bad_mpc_table_in_a_parameter_file_names_file_and_field(tmp_path):
    src = P.source
    text = open(src).read().replace("horizon = 20 ", "horizon = 2.5 ")
    path = tmp_path / "spine.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"spine\.toml: field 'mpc\.horizon'"):
        NMPC(load_params(path))
    with pytest.raises(ConfigError, match="mode"):
        NMPC(P, "fast")


# --------------------------------------------------------------------------- prediction model

def test_prediction_over_the_horizon_is_as_accurate_as_a_fine_integrator():
    """From the plant's states along a closed-loop run, with the duties the plant got, the
    shooting integrator (the default Heun steps) predicts the joint angles over the whole
    horizon as well as the same ODE integrated finely (Heun x16), and both follow the
    plant (whose contact-free step is the same model at 0.1 ms)."""
    ctrl, res = closed_loop("rti", 3.0)
    d = res.data
    cols = ([f"theta{j}_rad" for j in range(1, N + 1)]
            + [f"omega{j}_radps" for j in range(1, N + 1)]
            + [f"flux_left{j}_Wb" for j in range(1, N + 1)]
            + [f"flux_right{j}_Wb" for j in range(1, N + 1)])
    x_plant = d[cols].to_numpy()
    duty = d[[c for c in d.columns if c.startswith("duty_")]].to_numpy()
    ratio = int(round(ctrl.dt_s / P.timing.plant_dt_s))
    horizon = ctrl.settings.horizon
    p = MODEL.pvec()
    fine = _OCP(MODEL, horizon, 16, "heun").F
    assert ctrl._ocp.substeps < 16
    worst = {"default": 0.0, "fine": 0.0}
    for k0 in range(0, len(d) - horizon * ratio - 1, 5 * ratio):  # every 10 ms, step included
        for name, F in (("default", ctrl._ocp.F), ("fine", fine)):
            x = x_plant[k0]
            for k in range(horizon):
                x = np.asarray(F(x, duty[k0 + k * ratio], p, ctrl.dt_s)).ravel()
                err = np.abs(x[:N] - x_plant[k0 + (k + 1) * ratio, :N]).max()
                worst[name] = max(worst[name], err)
    assert worst["fine"] < 0.2 * DEG
    assert worst["default"] < 1.1 * worst["fine"] + 0.005 * DEG, worst


def test_unstable_integrator_steps_are_refused_naming_the_field():
    """One Heun step per 2 ms sample is unstable for the chain's fastest mode (an
    overdamped alternating-velocity mode near 1500 1/s): refused at reset, with the fix."""
    c = NMPC(P, "rti", substeps=1)
    with pytest.raises(ConfigError, match=r"mpc\.substeps.*unstable.*use at least 2"):
        c.reset(MODEL, MODEL.x0(), MODEL.pvec())
    NMPC(P, "rti", substeps=2).reset(MODEL, MODEL.x0(), MODEL.pvec())


def test_shooting_sensitivities_match_finite_differences():
    c = NMPC(P, "rti")
    c.reset(MODEL, MODEL.x0(), MODEL.pvec())
    F, Fs = c._ocp.F, c._ocp.F_sens
    p = MODEL.pvec()
    rng = np.random.default_rng(2)
    x = a_state(rng)
    u = rng.uniform(0, 0.2, 2 * N)
    _, a, b = Fs(x, u, p, c.dt_s)
    a, b = np.asarray(a), np.asarray(b)
    h = 1e-7
    for j in rng.choice(4 * N, 6, replace=False):
        e = np.zeros(4 * N)
        e[j] = h * max(1.0, abs(x[j]))
        fd = (np.asarray(F(x + e, u, p, c.dt_s)) - np.asarray(F(x - e, u, p, c.dt_s))).ravel()
        np.testing.assert_allclose(a[:, j], fd / (2 * e[j]), rtol=1e-4, atol=1e-6)
    for j in range(2 * N):
        e = np.zeros(2 * N)
        e[j] = 1e-6
        fd = (np.asarray(F(x, u + e, p, c.dt_s)) - np.asarray(F(x, u - e, p, c.dt_s))).ravel()
        np.testing.assert_allclose(b[:, j], fd / 2e-6, rtol=1e-4, atol=1e-8)


def test_threaded_preparation_equals_the_serial_one(tmp_path):
    """The preparation compiled with its shooting intervals on 2 OpenMP threads gives the
    numbers of CasADi's serial VM (and its C source does carry the parallel loop)."""
    import casadi as ca

    from spinectl import codegen

    if not codegen.compile_enabled():
        pytest.skip("no C compiler: nothing runs threaded")
    c = NMPC(P, "rti", threads=2)
    c.reset(MODEL, MODEL.x0(), MODEL.pvec())
    ocp = c._ocp
    assert ocp.threads == 2
    cg = ca.CodeGenerator("prep.c")
    cg.add(ocp.prepare)
    cg.generate(str(tmp_path) + "/")
    assert "#pragma omp parallel for" in (tmp_path / "prep.c").read_text()
    rng = np.random.default_rng(5)
    x = a_state(rng)
    w = ocp.join(rng.uniform(0, 0.2, (ocp.N, 2 * N)), np.tile(x, (ocp.N, 1)))
    num = np.r_[c._prm(np.zeros(4 * N), rng.uniform(0, 0.2, 2 * N), np.zeros((ocp.N + 1, N))),
                1.0]
    args = (w, np.zeros(ocp.nw), x, num)
    threaded = ocp.function("prepare", True)(*args)
    serial = ocp.prepare(*args)
    for a, b in zip(threaded, serial, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-15)


def test_state_estimate_flux_and_velocity():
    """Flux from the measured currents equals Spine.flux_for_current; the velocity
    observer follows the plant's velocity during a coil pull."""
    c = NMPC(P, "rti")
    c.reset(MODEL, MODEL.x0(), MODEL.pvec())
    rng = np.random.default_rng(3)
    th = rng.uniform(-3, 3, N) * DEG
    il, ir = rng.uniform(0, 2, N), rng.uniform(0, 2, N)
    x_hat, _ = c._estimate(np.r_[th, il, ir], MODEL.x0(th), np.zeros(2 * N), c.p, c.dt_s,
                           1.0, 1.0)
    lam_l, lam_r = MODEL.flux_for_current(th, il, ir)
    np.testing.assert_allclose(np.asarray(x_hat).ravel()[2 * N:], np.r_[lam_l, lam_r],
                               rtol=1e-12)
    # open loop: joint 5's left coil driven; estimate omega from the sensed signals
    duty = np.zeros(2 * N)
    duty[4] = 0.03  # about 0.6 A: joint 5 swings to about 1 deg, clear of the stop
    sc = scn.Scenario("pull", 0.1, duty=scn.Signal.constant(duty))
    d = sim.run(MODEL, sc).data
    assert (d["contact5"] == 0).all()
    ratio = int(round(c.dt_s / P.timing.plant_dt_s))
    xh, up, err, peak = MODEL.x0(), np.zeros(2 * N), 0.0, 0.0
    for k in range(0, len(d), ratio):
        row = d.iloc[k]
        meas = np.r_[[row[f"theta{j}_rad"] for j in range(1, N + 1)],
                     [row[f"i_left{j}_A"] for j in range(1, N + 1)],
                     [row[f"i_right{j}_A"] for j in range(1, N + 1)]]
        xh, _ = c._estimate(meas, xh, up, c.p, c.dt_s, 1.0, float(k == 0))
        xh, up = np.asarray(xh).ravel(), duty
        om = np.array([row[f"omega{j}_radps"] for j in range(1, N + 1)])
        err = max(err, np.abs(xh[N:2 * N] - om).max())
        peak = max(peak, np.abs(om).max())
    assert peak > 0.3  # the joint really moved
    assert err < 0.05 * peak


def test_rti_iterated_to_convergence_reaches_the_ipopt_optimum():
    """Repeated Gauss-Newton SQP steps with the RTI's QP (HPIPM, x0 eliminated, stage-wise
    Hessian, scaled variables) and IPOPT on the NLP give the same plan. (Where the current
    limit stays inactive: the QP's limit, a bound on the flux at the planned angle, drops
    the limit's angle dependence.)"""
    rng = np.random.default_rng(4)
    th = rng.uniform(-1, 1, N) * DEG
    x0 = MODEL.x0(th)
    x0[N:2 * N] = rng.uniform(-0.05, 0.05, N)
    lam_l, lam_r = MODEL.flux_for_current(th, rng.uniform(0.2, 0.8, N), rng.uniform(0, 0.3, N))
    x0[2 * N:3 * N], x0[3 * N:] = lam_l, lam_r
    ref = np.zeros((21, N))
    ref[5:, 4] = 1.0 * DEG
    ref[:, 0] = 0.3 * DEG
    plans = {}
    for mode, kw in (("converged", {"converged_solver": "ipopt", "ipopt_tol": 1e-10,
                                    "ipopt_acceptable_tol": 1e-10, "ipopt_max_iter": 1000}),
                     ("rti", {})):
        c = NMPC(P, mode, linearization_current_A=0.0, copper_weight=0.01, **kw)
        c.reset(MODEL, x0, MODEL.pvec())
        u, info = c.solve(x0, ref, sqp_iterations=40)
        assert info["status"] == 0
        plans[mode] = (u, c.plan()[1])
    (uc, xc), (ur, xr) = plans["converged"], plans["rti"]
    assert np.abs(ur - uc).max() < 2e-3
    assert np.abs(xr[:, :N] - xc[:, :N]).max() < 1e-3 * DEG
    assert np.abs(uc).max() > 0.1  # the plan does drive the coils
    i_l, i_r, *_ = MODEL.outputs(xc.T, np.zeros(2 * N), MODEL.pvec())
    assert max(np.asarray(i_l).max(), np.asarray(i_r).max()) < IMAX - 0.5  # limit inactive


# --------------------------------------------------------------------------- closed loop

@pytest.mark.parametrize("step_deg", [1.0, 2.0, 3.0, 4.0])
def test_rti_tracks_the_fig16_steps_without_chattering(step_deg):
    ctrl, res = closed_loop("rti", step_deg)
    d = res.data
    m = metrics.compute(res, P)
    th5 = d["theta5_rad"].to_numpy()
    t = d["t_s"].to_numpy()
    late = t > 0.1
    assert abs(th5[late].mean() - step_deg * DEG) < 0.02 * DEG
    assert np.ptp(th5[late]) < 0.05 * DEG  # holds still: no limit cycle
    assert m[4].rise_time_s < 0.03 and m[4].overshoot_pct < 5
    assert not any(j.chattering for j in m)
    assert (d[[f"contact{j}" for j in range(1, N + 1)]].to_numpy() == 0).all()
    # the other joints stay near 0 (joint 4 takes the step's reaction torque)
    others = d[[f"theta{j}_rad" for j in range(1, N)]].to_numpy()
    assert np.abs(others).max() < 0.5 * DEG
    assert np.abs(others[late]).max() < 0.25 * DEG
    assert np.abs(d[[f"theta{j}_rad" for j in range(1, N + 1)]].to_numpy()).max() <= LIM
    assert currents(res).to_numpy().max() <= IMAX
    # the left coil (coil 1) holds a positive step, the right one is (nearly) off
    assert d["i_left5_A"].to_numpy()[late].mean() > 0.2
    assert d["i_right5_A"].to_numpy()[late].mean() < 0.05
    assert (res.stats["fallback"] == 0).all() and not res.events
    assert {"solve_time_s", "iterations", "status", "fallback"} <= set(res.stats.columns)


def _rti_vs_converged(step_deg):
    s = MPCSettings.from_params(P)
    sc = fig16(step_deg, duration_s=0.12)
    out = {}
    for mode in ("converged", "rti"):
        ctrl = ctl.make("nmpc" if mode == "converged" else "nmpc-rti", P, preview=True)
        assert isinstance(ctrl, NMPC) and ctrl.mode == mode
        res = sim.run_python(MODEL, sc, ctrl)
        assert (res.stats["success"] == 1).all(), res.events[:3]
        out[mode] = closed_loop_cost(res, s, LIM), res
    jc, rc = out["converged"]
    jr, rr = out["rti"]
    assert abs(jr - jc) <= 0.05 * jc, (jr, jc)
    # both track: the end of the run at the step
    for r in (rc, rr):
        assert abs(r.data["theta5_rad"].to_numpy()[-200:].mean() - step_deg * DEG) < 0.03 * DEG
    # RTI does one QP per sample, the converged NMPC several
    assert rc.stats["iterations"].mean() > 3


def test_rti_closed_loop_cost_within_5_percent_of_converged():
    _rti_vs_converged(3.0)


@pytest.mark.slow
@pytest.mark.parametrize("step_deg", [1.0, 4.0])
def test_rti_closed_loop_cost_within_5_percent_of_converged_other_steps(step_deg):
    _rti_vs_converged(step_deg)


@pytest.mark.parametrize("mode, target_deg", [("rti", 6.0), ("rti", -6.0),
                                               pytest.param("converged", 6.0,
                                                            marks=pytest.mark.slow)])
def test_reference_beyond_the_range_is_held_at_the_soft_bound(mode, target_deg):
    """A reference past the stop is clipped to the soft angle bound inside it: the joint
    holds there, off the stop, with the coil on the stop's side only."""
    ctrl = NMPC(P, mode, preview=True)
    dur = 0.15 if mode == "rti" else 0.08
    res = sim.run_python(MODEL, fig16(target_deg, dur), ctrl)
    d = res.data
    th = d[[f"theta{j}_rad" for j in range(1, N + 1)]].to_numpy()
    soft = LIM - ctrl.settings.angle_margin_rad
    assert 0 < ctrl.settings.angle_margin_rad and ctrl.theta_soft == pytest.approx(soft)
    assert np.abs(th).max() <= soft + 0.02 * DEG
    assert (d[[f"contact{j}" for j in range(1, N + 1)]].to_numpy() == 0).all()
    assert currents(res).to_numpy().max() <= IMAX
    late = d["t_s"].to_numpy() > 0.06
    th5 = th[late, 4]
    sign = np.sign(target_deg)
    assert np.all(np.abs(sign * th5 - soft) < 0.02 * DEG)  # held at the soft bound
    # held with the coil on the stop's side only: no antagonistic pair
    far = d["i_right5_A" if sign > 0 else "i_left5_A"].to_numpy()[late]
    assert far.mean() < 0.1
    assert (res.stats["fallback"] == 0).all() and (res.stats["success"] == 1).all()


def test_perturbed_parameters_reuse_the_compiled_problem():
    a = NMPC(P, "rti")
    a.reset(MODEL, MODEL.x0(), MODEL.pvec())
    pert = P.with_(coil_resistance_ohm=3.0)
    b = NMPC(pert, "rti", preview=True)
    b.reset(MODEL, MODEL.x0(), MODEL.pvec(pert))
    assert a._ocp is b._ocp
    assert b.p[a._ocp.i_res] == 3.0
    res = sim.run_python(MODEL, fig16(2.0, 0.08), b, params=pert)
    assert abs(res.data["theta5_rad"].to_numpy()[-100:].mean() - 2 * DEG) < 0.05 * DEG


# --------------------------------------------------------------------------- failures

def test_forced_solver_failure_is_survived_and_recorded():
    """IPOPT allowed no iteration: every call fails; the loop runs on with coils off."""
    ctrl = NMPC(P, "converged", converged_solver="ipopt", ipopt_max_iter=0)
    res = sim.run_python(MODEL, fig16(2.0, 10 * ctrl.dt_s), ctrl)
    st = res.stats
    assert len(st) == 10 and len(res.events) == 10
    assert (st["success"] == 0).all() and (st["status"] == 2).all()
    assert (st["fallback"] == 2).all()  # no previous plan: the safe duty
    assert np.all(res.data[[c for c in res.data.columns if c.startswith("duty_")]] == 0)
    assert res.events[0]["fallback"] == 2 and "Maximum_Iterations" in res.events[0]["message"]


def test_solver_exception_falls_back_to_the_shifted_plan_then_coils_off():
    """(CasADi's conic path; test_mpc_qp injects the same into the direct path.)"""
    ctrl = NMPC(P, "rti", horizon=6, qp_solver="hpipm", preview=True)
    ctrl.reset(MODEL, MODEL.x0(), MODEL.pvec())
    real_qp = ctrl._qp
    calls = {"n": 0}
    seen = []

    class Boom:
        def __call__(self, **kw):
            calls["n"] += 1
            if 30 <= calls["n"] < 40:
                raise RuntimeError("injected QP failure")
            return real_qp(**kw)

        def stats(self):
            return real_qp.stats()

    orig_reset = ctrl.reset

    def reset(model, x0, p):
        orig_reset(model, x0, p)
        ctrl._qp = Boom()

    ctrl.reset = reset
    orig_apply = ctrl._apply

    def spy(t, u, info):
        plan = None if ctrl._ok_plan is None else ctrl._ok_plan.copy()
        out = orig_apply(t, u, info)
        seen.append((plan, out[0].copy(), out[1]["fallback"]))
        return out

    ctrl._apply = spy
    res = sim.run_python(MODEL, fig16(2.0, 60 * ctrl.dt_s), ctrl)
    fb = res.stats["fallback"].to_numpy()
    assert list(fb[29:39]) == [1] * 5 + [2] * 5  # horizon 6: 5 shifted samples, then safe
    assert (fb[:29] == 0).all() and (fb[39:] == 0).all()  # recovers
    plan = seen[29][0]
    for k in range(5):
        np.testing.assert_array_equal(seen[29 + k][1], plan[k + 1])
    for k in range(5, 10):
        assert np.all(seen[29 + k][1] == 0)
    assert len(res.events) == 10
    assert all("injected QP failure" in e["message"] and e["status"] == 5 for e in res.events)
    assert abs(res.data["theta5_rad"].to_numpy()[-50:].mean() - 2 * DEG) < 0.1 * DEG


def test_solve_stats_summary():
    _, res = closed_loop("rti", 1.0)
    s = SolveStats.of(res)
    assert s.calls == len(res.stats) and s.failures == 0
    assert 0 < s.median_s <= s.p95_s <= s.max_s
    assert "nmpc-rti" in str(s) and "median" in str(s)
