"""The RTI's direct QP path (HPIPM's OCP-QP interface, ``qp_solver = "hpipm-ocp"``) against
CasADi's ``conic`` HPIPM, its failures and fallbacks, the latency statistics and the
reference preview setting."""

import functools

import casadi as ca
import numpy as np
import pytest

from spinectl import codegen
from spinectl import scenarios as scn
from spinectl import simulate as sim
from spinectl.model import Spine
from spinectl.mpc import NMPC, _hpipm, closed_loop_cost, latency_summary
from spinectl.mpc._record import record_qps
from spinectl.mpc._settings import Bounds
from spinectl.params import load_params

P = load_params()
N = P.n
MODEL = Spine(P)
DEG = np.pi / 180
LIM = P.mechanics.joint_limit_rad

needs_direct = pytest.mark.skipif(not (codegen.compile_enabled() and _hpipm.available()),
                                  reason="no C compiler or no HPIPM in the CasADi wheel")


def fig16(step_deg, duration_s):
    return scn.fig16(N, step_deg, t_step_s=0.02, duration_s=duration_s)


@functools.cache
def recorded_qps():
    """The QPs CasADi's conic HPIPM gets in a closed loop through the Fig 16 3 deg step."""
    ctrl = NMPC(P, "rti", qp_solver="hpipm", preview=True)
    rec = record_qps(ctrl, MODEL, fig16(3.0, 0.05))
    return ctrl._ocp, rec


def _solvers(ocp, tol):
    conic = ca.conic("ref_qp", "hpipm", {"h": ocp.H_sp, "a": ocp.A_sp},
                     dict(ocp.hpipm_struct, error_on_fail=False,
                          hpipm={"mode": "speed_abs", "iter_max": 200, "mu0": 5e-7,
                                 "res_g_max": tol, "res_b_max": tol, "res_d_max": tol,
                                 "res_m_max": tol}))
    maps = _hpipm.block_maps(ocp.N, ocp.nx, ocp.nu, ocp.iu, ocp.ix, ocp.scale, ocp.H_sp,
                             ocp.A_sp)
    direct = _hpipm.OcpQP(ocp.N, ocp.nx, ocp.nu, maps, iter_max=200, mu0=5e-7, tol_stat=tol,
                          tol_eq=tol, tol_ineq=tol, tol_comp=tol)
    return conic, direct


def _conic_solve(conic, ocp, q):
    sol = conic(h=ca.DM(ocp.H_sp, q["h"]), g=q["g"], a=ca.DM(ocp.A_sp, q["a"]), lba=q["lba"],
                uba=q["uba"], lbx=q["lbx"], ubx=q["ubx"])
    return np.array(sol["x"]).ravel(), conic.stats()


@needs_direct
def test_direct_qp_returns_conics_solution_on_recorded_qps():
    """The QPs conic HPIPM got in a closed loop, solved by both paths to convergence
    (tolerances below reach: both iterate to the limit, where their steps vanish).

    With a unit Hessian added (the solution then well determined) the two agree to 1e-8:
    the stage-wise blocks, signs, scaling and bounds are the same QP. The QPs as recorded
    agree to 1e-7 in the plan's units (rad, rad/s, Wb, duty): their duties are weighted
    by the rate weight alone (1e-3 per duty^2), so the last digits of two differently
    ordered factorisations show there; at the RTI's own tolerances the two stop at
    different iterates altogether (3-4 iterations, the same to the QP's tolerance)."""
    ocp, qps = recorded_qps()
    assert len(qps) >= 20
    conic, direct = _solvers(ocp, 1e-16)
    rows, cols = (np.array(v) for v in ocp.H_sp.get_triplet())
    eye = (rows == cols).astype(float)
    active = 0
    for q in qps[1::4]:
        for reg, tol in ((1.0, 1e-8), (0.0, 1e-7)):
            qq = dict(q, h=q["h"] + reg * eye)
            x_ref, _ = _conic_solve(conic, ocp, qq)
            assert np.all(np.isfinite(x_ref))
            dz, status, _ = direct.solve(qq["h"], qq["g"], qq["a"], qq["lba"], qq["lbx"],
                                         qq["ubx"])
            assert status in (0, 1)  # 1: the iteration limit, reached at the converged point
            if reg:
                np.testing.assert_allclose(dz, x_ref, rtol=0, atol=tol)
            else:
                np.testing.assert_allclose(ocp.scale * dz, ocp.scale * x_ref, rtol=0, atol=tol)
        active += int(np.sum(np.isclose(dz, q["lbx"], atol=1e-6)
                             | np.isclose(dz, q["ubx"], atol=1e-6)))
    assert active > 0  # bounds are active: the comparison covers them


@needs_direct
def test_the_qps_gain_on_the_initial_state_is_its_sensitivity():
    """``OcpQP.gain`` (HPIPM's Riccati factorisation at the solution, x_0 eliminated:
    d u_0 / d b_0 = -(Lr_0 Lr_0')^-1 B_0' P_1) against finite differences of the QP's
    solution when the first stage's gap moves, on the recorded QPs solved tightly."""
    ocp, qps = recorded_qps()
    maps = _hpipm.block_maps(ocp.N, ocp.nx, ocp.nu, ocp.iu, ocp.ix, ocp.scale, ocp.H_sp,
                             ocp.A_sp)
    tol = 1e-11

    def solver():
        return _hpipm.OcpQP(ocp.N, ocp.nx, ocp.nu, maps, iter_max=200, mu0=5e-7,
                            tol_stat=tol, tol_eq=tol, tol_ineq=tol, tol_comp=tol, gain=True)

    qp, other = solver(), solver()
    nx, nu = ocp.nx, ocp.nu
    b_mul = maps[3][:nx]
    rng = np.random.default_rng(1)
    errors = []
    for q in qps[1::2]:
        dz0 = qp.solve(q["h"], q["g"], q["a"], q["lba"], q["lbx"], q["ubx"])[0].copy()
        gain = qp.gain().copy()
        dba = np.zeros(q["lba"].size)
        dba[:nx] = rng.standard_normal(nx) / b_mul * 1e-6  # the gaps as conic has them
        predicted = gain @ (-dba[:nx] * b_mul)  # HPIPM's b_0 = -ba / scale
        moved = other.solve(q["h"], q["g"], q["a"], q["lba"] + dba, q["lbx"], q["ubx"])[0]
        fd = moved[:nu] - dz0[:nu]
        errors.append(np.abs(fd - predicted).max() / np.abs(fd).max())
    # the interior point's sensitivity: exact for the active set at a vanishing barrier;
    # a wrong sign, transpose or scale is off by order 1
    assert len(errors) >= 10
    assert np.median(errors) < 0.03, errors
    assert np.mean(np.array(errors) < 0.1) >= 0.7, errors


@needs_direct
def test_sensitivity_feedback_closed_loop_matches_the_qp_feedback():
    """The advanced step (the QP solved ahead at the prediction, the duty moved by its
    gain) against the QP solved after the measurement, on the Fig 16 step and the loaded
    Table III hold, with preview: the same closed-loop cost within 0.1 % and duties that
    differ by little, far less than without the gain (the duty solved ahead applied as
    it is); the feedback solves no QP, and its duty is out in a fraction of the time."""
    def duty(r):
        return r.data[[c for c in r.data.columns if c.startswith("duty_")]].to_numpy()

    for sc in (fig16(3.0, 0.1), scn.table3(N, angle_deg=2.0, t_start_s=0.0, ramp_s=0.05,
                                             duration_s=0.1)):
        out = {}
        for fb in ("qp", "sensitivity"):
            ctrl = NMPC(P, "rti", preview=True, feedback=fb)
            res = sim.run_python(MODEL, sc, ctrl)
            assert ctrl.feedback_path == fb
            assert (res.stats["success"] == 1).all()
            out[fb] = closed_loop_cost(res, ctrl.settings, LIM), res, ctrl.stats
        (jq, rq, sq), (js, rs, ss) = out["qp"], out["sensitivity"]
        assert abs(js - jq) <= 1e-3 * jq, (sc.name, js, jq)
        err = duty(rs) - duty(rq)
        assert np.abs(err).max() < 0.02, sc.name
        with pytest.MonkeyPatch.context() as mp:  # the same without the gain
            mp.setattr(_hpipm.OcpQP, "gain", lambda self: np.zeros((self.nu, self.nx)))
            r0 = sim.run_python(MODEL, sc, NMPC(P, "rti", preview=True))
        err0 = duty(r0) - duty(rq)
        assert np.sqrt(np.mean(err**2)) < 0.5 * np.sqrt(np.mean(err0**2)), sc.name
        assert ss["qp_in_feedback"] == 0 and sq["qp_in_feedback"] == sq["samples"]
        assert ss["feedback_p50_s"] < 0.5 * sq["feedback_p50_s"], (ss, sq)


@needs_direct
def test_an_unforeseen_reference_is_fed_back_through_the_qp():
    """Without preview the reference step comes unforeseen: in that sample the QP solved
    ahead is for the old reference, so the feedback solves the QP after the measurement
    (once, counted), and the closed loop is the QP feedback's; the samples around it
    use the QP solved ahead."""
    out = {}
    for fb in ("qp", "sensitivity"):
        ctrl = NMPC(P, "rti", feedback=fb)
        res = sim.run_python(MODEL, fig16(1.0, 0.06), ctrl)
        out[fb] = closed_loop_cost(res, ctrl.settings, LIM), res.stats
    (jq, _), (js, st) = out["qp"], out["sensitivity"]
    at = np.flatnonzero(st["qp_in_feedback"].to_numpy())
    assert list(at) == [10]  # t = 20 ms, the step
    assert (st["success"] == 1).all()
    assert abs(js - jq) <= 2e-3 * jq, (js, jq)


@needs_direct
def test_direct_path_closed_loop_matches_the_conic_path():
    """The same closed loop with both QP paths (no start-up: the conic path has none):
    the same duties to the QP's tolerance and a closed-loop cost within 1 %."""
    out = {}
    for qs in ("hpipm", "hpipm-ocp"):
        ctrl = NMPC(P, "rti", qp_solver=qs, preview=True, rti_startup=False)
        res = sim.run_python(MODEL, fig16(3.0, 0.1), ctrl)
        assert ctrl.qp_path == qs
        assert (res.stats["success"] == 1).all()
        out[qs] = closed_loop_cost(res, ctrl.settings, LIM), res
    (jc, rc), (jd, rd) = out["hpipm"], out["hpipm-ocp"]
    assert abs(jd - jc) <= 0.01 * jc, (jd, jc)
    duty = [r.data[[c for c in r.data.columns if c.startswith("duty_")]].to_numpy()
            for r in (rc, rd)]
    assert np.abs(duty[0] - duty[1]).max() < 0.02


def _bad_bounds(ctrl, bad_when):
    """Make the QP infeasible (a duty's lower bound above its upper bound, for the relaxed
    retry too) in the feedback Function's calls for which ``bad_when(call number)``."""
    orig_reset = ctrl.reset
    calls = {"n": 0}

    def reset(model, x0, p):
        orig_reset(model, x0, p)
        d = ctrl._direct
        const = d.fb.inp("const")
        good = const.copy()
        bad = const.copy()
        bad[0] = 1.5  # the lower bound of u_0's first duty; its upper bound is 1
        real = d.feedback

        def feedback(num, x_prev):
            calls["n"] += 1
            const[:] = bad if bad_when(calls["n"]) else good
            real(num, x_prev)

        d.feedback = feedback

    ctrl.reset = reset


@needs_direct
def test_infeasible_qp_falls_back_and_is_counted():
    """Three samples whose QP is made infeasible: each is retried, fails, applies the
    shifted previous plan, and is counted; the loop then recovers."""
    ctrl = NMPC(P, "rti", preview=True, feedback="qp")
    _bad_bounds(ctrl, lambda n: 20 <= n < 23)
    res = sim.run_python(MODEL, fig16(2.0, 0.08), ctrl)
    st = res.stats
    hit = st.index[19:22]
    assert (st.loc[hit, "success"] == 0).all()
    assert (st.loc[hit, "fallback"] == 1).all()  # the shifted previous plan
    assert (st.loc[hit, "qp_retry"] == 1).all() and (st.loc[hit, "qp_status"] != 0).all()
    assert (st.drop(index=hit)["success"] == 1).all()
    s = ctrl.stats
    assert (s["failures"], s["fallbacks"], s["qp_retries"]) == (3, 3, 3)
    assert len(res.events) == 3 and all(e["fallback"] == 1 for e in res.events)
    assert abs(res.data["theta5_rad"].to_numpy()[-50:].mean() - 2 * DEG) < 0.05 * DEG


@needs_direct
def test_an_infeasible_qp_ahead_is_solved_again_after_the_measurement():
    """Sensitivity feedback: the QP solved ahead in sample 18's preparation made
    infeasible, and every QP of samples 19 and 20. Samples 19 and 20 find no QP solved
    ahead, solve it after the measurement (counted in ``qp_in_feedback``), fail, and
    apply the shifted previous plan; sample 21 solves it after the measurement again,
    feasible now, and the loop goes on with QPs solved ahead."""
    ctrl = NMPC(P, "rti", preview=True)
    assert ctrl.settings.feedback == "sensitivity"
    # the feedback Function's calls: sample 0 prepares in its feedback (call 1) and
    # after it (2), so sample k's preparation is call k + 2; a sample without a QP
    # solved ahead calls it once more in its feedback: calls 20-24 are sample 18's
    # preparation, then the feedback and the preparation of samples 19 and 20
    _bad_bounds(ctrl, lambda n: 20 <= n <= 24)
    res = sim.run_python(MODEL, fig16(2.0, 0.08), ctrl)
    st = res.stats
    assert ctrl.feedback_path == "sensitivity"
    hit = st.index[19:21]
    assert (st.loc[hit, "success"] == 0).all() and (st.loc[hit, "fallback"] == 1).all()
    assert (st.loc[hit, "qp_retry"] == 1).all()
    assert list(st["qp_in_feedback"].to_numpy()[18:23]) == [0, 1, 1, 1, 0]
    assert (st.drop(index=hit)["success"] == 1).all()
    s = ctrl.stats
    assert (s["failures"], s["fallbacks"], s["qp_in_feedback"]) == (2, 2, 3)
    assert abs(res.data["theta5_rad"].to_numpy()[-50:].mean() - 2 * DEG) < 0.05 * DEG


@needs_direct
def test_a_qp_exception_falls_back_on_the_direct_path():
    ctrl = NMPC(P, "rti", horizon=6, preview=True, feedback="qp")
    orig_reset = ctrl.reset
    calls = {"n": 0}

    def reset(model, x0, p):
        orig_reset(model, x0, p)
        real = ctrl._direct.solve

        def solve(bounds=Bounds.HARD):
            calls["n"] += 1
            if 30 <= calls["n"] < 32:
                raise RuntimeError("injected QP failure")
            return real(bounds)

        ctrl._direct.solve = solve

    ctrl.reset = reset
    res = sim.run_python(MODEL, fig16(2.0, 50 * ctrl.dt_s), ctrl)
    fb = res.stats["fallback"].to_numpy()
    assert list(fb[29:31]) == [1, 1] and (fb[31:] == 0).all()
    assert all("injected QP failure" in e["message"] for e in res.events)


def _hold_ramp(duration_s):
    """The loaded Table III 2 deg hold, its reference ramped over 50 ms from t = 0."""
    return scn.table3(N, angle_deg=2.0, t_start_s=0.0, ramp_s=0.05, duration_s=duration_s)


@needs_direct
def test_a_ramping_reference_is_predicted_from_the_qp_solved_ahead():
    """Without preview a ramping reference is one the preparation did not foresee at every
    sample of the ramp (0.08 deg a sample): the feedback predicts the QP's solution from
    the one solved ahead (one HPIPM Newton step) instead of solving it again. The
    prediction is that QP's solution (re-solved in the same sample: duties within 5e-3
    at the median sample), no QP is solved in the feedback, and the closed loop costs what
    the QP feedback's does (2 %), with no failure and no contact."""
    ctrl = NMPC(P, "rti")
    orig = ctrl._feedback_predict
    diffs = []

    def predict(meas, ref):
        out = orig(meas, ref)
        dz_pred = ctrl._dz.copy()
        dz, _ = ctrl._direct.solve_or_relax()  # the same QP, solved
        diffs.append(np.abs(dz - dz_pred)[:ctrl._ocp.nu].max() * ctrl._ocp.scale[0])
        return out

    ctrl._feedback_predict = predict
    sim.run_python(MODEL, _hold_ramp(0.06), ctrl)
    assert len(diffs) >= 20  # the ramp's samples
    assert np.median(diffs) < 5e-3, np.median(diffs)
    out = {}
    for fb in ("qp", "sensitivity"):
        ctrl = NMPC(P, "rti", feedback=fb)
        res = sim.run_python(MODEL, _hold_ramp(0.1), ctrl)
        out[fb] = closed_loop_cost(res, ctrl.settings, LIM), ctrl.stats, res
    (jq, _, _), (js, st, res) = out["qp"], out["sensitivity"]
    assert st["qp_in_feedback"] == 0 and st["failures"] == 0
    contact = res.data[[c for c in res.data.columns if c.startswith("contact")]].to_numpy()
    assert not contact.any()
    assert abs(js - jq) <= 2e-2 * jq, (js, jq)
    # with the prediction off, the ramp's QPs are solved in the feedback
    ctrl = NMPC(P, "rti", predict_reference_rad=0.0)
    sim.run_python(MODEL, _hold_ramp(0.1), ctrl)
    assert ctrl.stats["qp_in_feedback"] >= 20


@needs_direct
def test_a_predicted_step_stays_inside_the_bounds():
    """The paper's 4 deg Table III hold without preview: its ramp is predicted, and a
    predicted step past its bounds (the current limit coming on) is clipped to them, or
    solved again when far past: no QP fails over the first second (a step taken past
    them, the next linearisation point, failed every QP from 0.73 s on)."""
    ctrl = NMPC(P, "rti")
    assert ctrl.settings.predict_reference_rad > 0
    res = sim.run_python(MODEL, scn.table3(N, angle_deg=4.0, duration_s=1.0), ctrl)
    assert ctrl.stats["failures"] == 0, res.events[:2]
    assert (res.stats["qp_in_feedback"].to_numpy()[1:] == 0).mean() > 0.9


@pytest.mark.parametrize("feedback", ["qp", "sensitivity"])
def test_stats_carry_the_latency_and_qp_fields(feedback):
    ctrl = NMPC(P, "rti", preview=True, feedback=feedback)
    res = sim.run_python(MODEL, fig16(1.0, 0.05), ctrl)
    s = ctrl.stats
    assert s["samples"] == len(res.stats) == 25
    for phase in ("feedback", "prep", "sample"):
        q = [s[f"{phase}_p{k}_s"] for k in (50, 95, 99)] + [s[f"{phase}_max_s"]]
        assert 0 < q[0] <= q[1] <= q[2] <= q[3]
    assert s["sample_p50_s"] >= s["feedback_p50_s"]
    assert 0 <= s["over_sample_share"] <= 1 and 0 <= s["feedback_over_half_share"] <= 1
    assert s["qp_iterations_mean"] >= 1 and s["qp_time_per_iteration_s"] > 0
    assert s["failures"] == s["fallbacks"] == 0
    st = res.stats
    assert {"qp_time_s", "qp_status", "qp_retry", "feedback_time_s", "prep_time_s",
            "qp_in_feedback"} <= set(st)
    assert (st["feedback_time_s"] <= st["solve_time_s"]).all()
    if ctrl.feedback_path == "qp":  # the QP is part of the feedback
        assert (st["qp_time_s"] <= st["feedback_time_s"]).all()
        assert s["qp_in_feedback"] == 25
    else:  # of the preparation before (the first sample prepares in its feedback)
        assert (st["qp_time_s"].to_numpy()[1:] <= st["prep_time_s"].to_numpy()[:-1]).all()
        assert s["qp_in_feedback"] == 0
    # the same summary from the simulator's table
    assert latency_summary(st, ctrl.dt_s)["feedback_p99_s"] == s["feedback_p99_s"]
    # after a new reset the statistics start again
    sim.run_python(MODEL, fig16(1.0, 0.01), ctrl)
    assert ctrl.stats["samples"] == 5


def test_preview_setting():
    """Default: no preview (one reference row, held); with preview the controller sees the
    step coming and moves before it, without it not."""
    off = NMPC(P, "rti")
    on = NMPC(P, "rti", preview=True)
    assert not off.preview and int(off.preview) == 1
    assert on.preview and int(on.preview) == on.settings.horizon + 2
    assert off.settings.preview is False and "off" in repr(off.preview)
    text = open(P.source).read()
    assert "\npreview = false" in text  # the [mpc] table says it
    before = {}
    for name, ctrl in (("off", off), ("on", on)):
        res = sim.run_python(MODEL, fig16(2.0, 0.03), ctrl)
        d = res.data
        early = d["t_s"].to_numpy() < 0.0195
        before[name] = np.abs(d["theta5_rad"].to_numpy()[early]).max()
    assert before["off"] < 1e-6 * DEG
    assert before["on"] > 0.01 * DEG
    # without preview the rows after the first are ignored
    c = NMPC(P, "rti")
    c.reset(MODEL, MODEL.x0(), MODEL.pvec())
    meas = np.zeros(3 * N)
    ref = np.zeros((c.settings.horizon + 1, N))
    ref[5:, 4] = 2 * DEG
    u1, _ = c.step(0.0, meas, ref)
    c.reset(MODEL, MODEL.x0(), MODEL.pvec())
    u2, _ = c.step(0.0, meas, ref[:1])
    np.testing.assert_array_equal(u1, u2)
