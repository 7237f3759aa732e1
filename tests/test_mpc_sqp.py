"""The converged NMPC's SQP (Gauss-Newton, HPIPM, full steps or an L1-merit line search)
against IPOPT on the same problems: the same optimum."""

import numpy as np
import pytest

from spinectl import codegen
from spinectl import scenarios as scn
from spinectl import simulate as sim
from spinectl.model import Spine
from spinectl.mpc import NMPC, Status, _hpipm
from spinectl.params import load_params

P = load_params()
N = P.n
MODEL = Spine(P)
DEG = np.pi / 180
IMAX = P.electrical.current_limit_A

needs_direct = pytest.mark.skipif(not (codegen.compile_enabled() and _hpipm.available()),
                                  reason="no C compiler or no HPIPM in the CasADi wheel")


def _random_problem():
    rng = np.random.default_rng(4)
    th = rng.uniform(-1, 1, N) * DEG
    x0 = MODEL.x0(th)
    x0[N:2 * N] = rng.uniform(-0.05, 0.05, N)
    lam_l, lam_r = MODEL.flux_for_current(th, rng.uniform(0.2, 0.8, N), rng.uniform(0, 0.3, N))
    x0[2 * N:3 * N], x0[3 * N:] = lam_l, lam_r
    ref = np.zeros((21, N))
    ref[5:, 4] = 1.0 * DEG
    ref[:, 0] = 0.3 * DEG
    return x0, np.zeros(2 * N), ref


def _recorded_problem(k):
    """The state, the duty applied and the internal reference rows of sample ``k`` of the
    RTI's closed loop through the 3 deg Fig 16 step without preview (the step at 20 ms)."""
    ctrl = NMPC(P, "rti")
    seen = {}
    orig = ctrl.step

    def step(t, meas, ref):
        u_prev = ctrl.u_prev.copy()
        out = orig(t, meas, ref)
        if ctrl._k == k + 1:
            seen.update(x=ctrl.x_hat.copy(), u=u_prev)
        return out

    orig_shaper = None

    def reset(model, x0, p):
        nonlocal orig_shaper
        NMPC.reset(ctrl, model, x0, p)
        orig_shaper = ctrl._shaper

        def shaper(targets):
            rows = orig_shaper(targets)
            if ctrl._k == k:
                seen["ref"] = rows[:-1].copy()
            return rows
        ctrl._shaper = shaper

    ctrl.step, ctrl.reset = step, reset
    sim.run_python(MODEL, scn.fig16(N, 3.0, t_step_s=0.02, duration_s=(k + 2) * 2e-3), ctrl)
    return seen["x"], seen["u"], seen["ref"]


def _solve(solver, x0, u_prev, ref, **extra):
    kw = ({"ipopt_tol": 1e-10, "ipopt_acceptable_tol": 1e-10, "ipopt_max_iter": 1000}
          if solver == "ipopt" else {"sqp_max_iter": 60, "sqp_tol": 1e-5, "sqp_gap_tol": 1e-4,
                                     "sqp_fallback_ipopt": False})
    c = NMPC(P, "converged", converged_solver=solver, linearization_current_A=0.0, **kw,
             **extra)
    c.reset(MODEL, MODEL.x0(), MODEL.pvec())  # the plan from rest
    c.u_prev = np.asarray(u_prev, dtype=float)
    u, info = c.solve(x0, ref)
    assert c.qp_path == solver
    return u, c.plan()[1], info


@needs_direct
@pytest.mark.parametrize("watchdog", [0, None], ids=["monotone", "default"])
@pytest.mark.parametrize("problem", ["random", "step", "moving"])
def test_the_sqp_reaches_ipopts_optimum(problem, watchdog):
    """The same NLP, from the same warm start (the plan at rest: far from the optimum for
    the recorded states mid-step), solved by the SQP alone (no IPOPT fallback, sqp_tol
    1e-5, at most 60 iterations; its full steps, and a monotone line search on the L1
    merit) and by IPOPT to 1e-10: the same cost to 5e-4 relative,
    angles to 5e-3 deg, the applied duty to 1e-3 and every duty to 1e-2 (mid-horizon
    the duties are weighted by the rate weight alone: the Gauss-Newton tail converges
    linearly there; the recorded 'moving' problem meets these at the iteration limit),
    where the current limit stays inactive."""
    x0, u_prev, ref = (_random_problem() if problem == "random" else
                       _recorded_problem({"step": 11, "moving": 15}[problem]))
    ui, xi, ii = _solve("ipopt", x0, u_prev, ref)
    us, xs, si = _solve("sqp", x0, u_prev, ref,
                        **({} if watchdog is None else {"sqp_watchdog": watchdog}))
    assert ii["status"] == Status.SOLVED
    assert si["status"] in (Status.SOLVED, Status.ACCEPTABLE)
    assert si.get("ipopt_fallback", 0) == 0
    assert abs(si["cost"] - ii["cost"]) <= 5e-4 * ii["cost"], (si["cost"], ii["cost"])
    assert np.abs(xs[:, :N] - xi[:, :N]).max() < 5e-3 * DEG
    assert np.abs(us[0] - ui[0]).max() < 1e-3
    assert np.abs(us - ui).max() < 1e-2
    i_l, i_r, *_ = MODEL.outputs(xi.T, np.zeros(2 * N), MODEL.pvec())
    assert max(np.asarray(i_l).max(), np.asarray(i_r).max()) < IMAX - 0.2  # limit inactive


@needs_direct
def test_a_sample_the_sqp_does_not_converge_in_is_solved_by_ipopt():
    """Early in a 4 deg step one sample's Gauss-Newton SQP does not converge in
    ``sqp_max_iter`` (its QP linearises the torque at the plan's flux): with
    ``sqp_fallback_ipopt`` IPOPT solves that sample, and the closed loop costs what
    IPOPT's own does (0.5 %); without it the sample applies the SQP's last iterate,
    status ACCEPTABLE."""
    from spinectl.mpc import closed_loop_cost

    sc = scn.fig16(N, 4.0, t_step_s=0.004, duration_s=0.03)
    lim = P.mechanics.joint_limit_rad
    runs = {}
    for name, kw in {"ipopt": {"converged_solver": "ipopt"},
                     "sqp": {"converged_solver": "sqp"},
                     "sqp-alone": {"converged_solver": "sqp", "sqp_fallback_ipopt": False}
                     }.items():
        ctrl = NMPC(P, "converged", **kw)
        res = sim.run_python(MODEL, sc, ctrl)
        runs[name] = (closed_loop_cost(res, ctrl.settings, lim), ctrl.stats, res.stats)
    cost_i, _, _ = runs["ipopt"]
    cost_s, st_s, _ = runs["sqp"]
    _, st_a, log_a = runs["sqp-alone"]
    assert st_s["failures"] == 0 and st_s["ipopt_fallbacks"] >= 1, st_s
    assert st_s["ipopt_fallbacks"] < st_s["samples"]  # the SQP solves the samples at rest
    assert abs(cost_s - cost_i) <= 5e-3 * cost_i, (cost_s, cost_i)
    assert st_a["ipopt_fallbacks"] == 0
    assert (np.asarray(log_a["status"]) == Status.ACCEPTABLE).any()


@needs_direct
def test_the_plan_returned_meets_the_gap_tolerance():
    """The SQP's stopping test is made on the plan it returns (the iterate plus the last
    full step): its shooting gaps, evaluated afresh, are within ``sqp_gap_tol`` (in the
    QP's scaled variables) at every converged sample of the loaded hold's ramp."""
    ctrl = NMPC(P, "converged", sqp_fallback_ipopt=False)
    checked = 0
    orig = ctrl._feedback_sqp

    def feedback(x_hat, ref):
        nonlocal checked
        u, info = orig(x_hat, ref)
        if info["status"] == Status.SOLVED:
            gaps = ctrl._fg_eval(ctrl.w)[1] / ctrl._gap_scale
            assert np.abs(gaps).max() <= ctrl.settings.sqp_gap_tol
            checked += 1
        return u, info

    ctrl._feedback_sqp = feedback
    sim.run_python(MODEL, scn.table3(N, angle_deg=2.0, t_start_s=0.0, ramp_s=0.05,
                                     duration_s=0.02), ctrl)
    assert checked >= 8


@needs_direct
def test_the_rti_starts_from_the_converged_plan():
    """The RTI's start-up (``rti_startup``): its first sample's plan is the SQP's,
    converged, and on the loaded hold with preview (the ramp starts at once) its closed
    loop costs what the converged NMPC's does (3 %); without it the RTI builds the
    coils' flux up over several samples and costs over 10 % more."""
    from spinectl.mpc import closed_loop_cost

    sc = scn.table3(N, angle_deg=2.0, t_start_s=0.0, ramp_s=0.05, duration_s=0.1)
    lim = P.mechanics.joint_limit_rad
    costs = {}
    for name, mode, kw in (("converged", "converged", {}), ("rti", "rti", {}),
                           ("cold", "rti", {"rti_startup": False})):
        ctrl = NMPC(P, mode, preview=True, **kw)
        res = sim.run_python(MODEL, sc, ctrl)
        costs[name] = closed_loop_cost(res, ctrl.settings, lim)
        if name == "rti":
            assert res.stats["startup_status"][0] == Status.SOLVED
            assert res.stats["startup_sqp_iterations"][0] >= 2
            assert not np.isfinite(np.asarray(res.stats["startup_sqp_iterations"])[1:]).any()
            assert res.stats["startup_time_s"][0] > 0  # logged apart from the sample's
    assert abs(costs["rti"] - costs["converged"]) <= 0.03 * costs["converged"], costs
    assert costs["cold"] > 1.1 * costs["converged"], costs


@needs_direct
def test_the_start_up_prepares_the_first_qp_before_the_loop(monkeypatch):
    """With the start-up, the first QP is prepared inside it (before the loop, timed
    apart), so that the first sample's feedback is the advanced step of any other: no
    preparation and no QP between its measurement and its duty; without the start-up,
    that first preparation is the first sample's own."""
    from spinectl.mpc import _rti

    where = []
    inside = []
    start, prepare = _rti._RTI._start, _rti._RTI._prepare

    def spy_start(self, *a, **k):
        inside.append(True)
        try:
            return start(self, *a, **k)
        finally:
            inside.pop()

    def spy_prepare(self, *a, **k):
        where.append("start-up" if inside else "sample")
        return prepare(self, *a, **k)

    monkeypatch.setattr(_rti._RTI, "_start", spy_start)
    monkeypatch.setattr(_rti._RTI, "_prepare", spy_prepare)
    meas = np.zeros(3 * N)
    ref = np.zeros((1, N))
    for startup, first in ((True, ["start-up", "sample"]), (False, ["sample", "sample"])):
        where.clear()
        ctrl = NMPC(P, "rti", rti_startup=startup)
        ctrl.reset(MODEL, np.zeros(4 * N), MODEL.pvec(P))
        _, info = ctrl.step(0.0, meas, ref)
        assert where == first, (startup, where)  # the sample's own: after its duty
        assert info["qp_in_feedback"] == 0
        assert ("startup_time_s" in info) == startup
