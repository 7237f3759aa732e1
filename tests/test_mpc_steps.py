"""Steps without preview handled by the NMPC's formulation: the internal reference the
prediction can reach (rate- and acceleration-limited), the soft angle bounds inside the
stops (an exact L1 penalty), and the Fig 16 steps that solve every QP off the stops."""

import functools

import numpy as np
import pytest

import spinectl.controllers as controllers
import spinectl.scenarios as scenarios
from spinectl import codegen
from spinectl import simulate as sim
from spinectl.model import Spine
from spinectl.mpc import NMPC, _hpipm
from spinectl.mpc._record import record_qps
from spinectl.mpc._reference import ReferenceShaper
from spinectl.mpc._rti_direct import soft_weights
from spinectl.params import load_params

P = load_params()
N = P.n
MODEL = Spine(P)
DEG = np.pi / 180
LIM = P.mechanics.joint_limit_rad

needs_direct = pytest.mark.skipif(not (codegen.compile_enabled() and _hpipm.available()),
                                  reason="no C compiler or no HPIPM in the CasADi wheel")


@functools.cache
def fig16_without_preview(step_deg: float):
    """The paper's Fig 16 step of joint 5 (4 s), the RTI as the registry builds it (the
    [mpc] defaults: no preview), the [control] table's sensors."""
    ctrl = controllers.make("nmpc-rti", P)
    assert not ctrl.preview
    return ctrl, controllers.run(MODEL, scenarios.fig16(N, step_deg=step_deg), ctrl)


def _check_step(step_deg):
    ctrl, res = fig16_without_preview(step_deg)
    d, st = res.data, res.stats
    assert len(st) == 2000
    # every QP solved at once: none at its iteration limit, none retried, no fallback
    assert (st["qp_status"] == 0).all(), st[st["qp_status"] != 0].head()
    assert (st["qp_retry"] == 0).all() and (st["success"] == 1).all()
    assert (st["fallback"] == 0).all() and not res.events
    # no joint touches a stop, and every one stays inside the soft bounds
    contact = d[[f"contact{j}" for j in range(1, N + 1)]].to_numpy()
    assert (contact == 0).all(), contact.sum(axis=0)
    th = d[[f"theta{j}_rad" for j in range(1, N + 1)]].to_numpy()
    assert np.abs(th).max() <= ctrl.theta_soft
    # the step is taken and held
    late = d["t_s"].to_numpy() > 1.0
    assert abs(th[late, 4].mean() - step_deg * DEG) < 0.03 * DEG
    assert np.abs(th[late, :4]).max() < 0.25 * DEG
    assert th[:, 4].max() < (step_deg + 0.1) * DEG  # no overshoot worth the name


@needs_direct
def test_a_3_deg_step_without_preview_solves_every_qp_off_the_stops():
    _check_step(3.0)


@needs_direct
@pytest.mark.slow
@pytest.mark.parametrize("step_deg", [1.0, 2.0, 4.0])
def test_the_other_fig16_steps_without_preview_solve_every_qp_off_the_stops(step_deg):
    _check_step(step_deg)


# --------------------------------------------------------------------------- the reference

def test_the_internal_reference_is_rate_and_acceleration_limited_and_arrives_at_rest():
    rate, acc, dt = 3.0, 200.0, 2e-3
    sh = ReferenceShaper(N, 22, rate, acc, dt)
    sh.reset(np.zeros(N))
    target = np.zeros((1, N))
    target[0, 4], target[0, 1] = 3 * DEG, -1 * DEG
    now, ahead = [], []
    for _ in range(60):
        rows = sh(np.repeat(target, 22, axis=0))
        now.append(rows[0].copy())
        ahead.append(rows.copy())
    r = np.array(now)
    v = np.diff(np.vstack([np.zeros(N), r]), axis=0) / dt
    a = np.diff(np.vstack([np.zeros(N), v]), axis=0) / dt
    assert np.abs(v).max() <= rate * (1 + 1e-9)
    # the discrete braking curve meets the acceleration limit to within 15 % at the last
    # samples of a braking phase (where the braking velocity is less than one sample's
    # worth of acceleration), exactly elsewhere
    assert np.abs(a).max() <= 1.15 * acc
    assert np.mean(np.abs(a) <= acc * (1 + 1e-9)) > 0.95
    np.testing.assert_allclose(r[-1], target[0], atol=1e-15)  # at the target
    assert np.all(sh.v == 0)  # at rest
    # monotone, no overshoot
    assert np.all(np.diff(r[:, 4]) >= 0) and r[:, 4].max() <= 3 * DEG
    # the rows ahead are what the next samples give (the reference is foreseen)
    for k in range(10):
        np.testing.assert_array_equal(ahead[k][1:], ahead[k + 1][:-1])


def test_the_shaped_reference_is_the_same_for_rti_and_converged():
    out = {}
    for mode in ("rti", "converged"):
        c = NMPC(P, mode)
        c.reset(MODEL, MODEL.x0(), MODEL.pvec())
        tg = np.zeros((1, N))
        tg[0, 4] = 2 * DEG
        out[mode] = np.array([c._shaper(np.repeat(tg, c.settings.horizon + 2, 0))
                              for _ in range(5)])
    np.testing.assert_array_equal(out["rti"], out["converged"])


# --------------------------------------------------------------------------- soft bounds

@functools.cache
def _recorded():
    ctrl = NMPC(P, "rti", qp_solver="hpipm", preview=True)
    rec = record_qps(ctrl, MODEL, scenarios.fig16(N, 3.0, t_step_s=0.02, duration_s=0.04))
    return ctrl, rec


@needs_direct
def test_soft_angle_bounds_are_an_exact_penalty():
    """On a recorded QP with its angle steps bounded to +-0.05 deg: with the default
    weights the soft QP's solution is the hard QP's (the penalty is exact); with the
    bounds made infeasible (node 1's angle must move by more than the state allows) the
    hard QP fails and the soft one is solved, its violation priced."""
    ctrl, rec = _recorded()
    ocp, s = ctrl._ocp, ctrl.settings
    maps = _hpipm.block_maps(ocp.N, ocp.nx, ocp.nu, ocp.iu, ocp.ix, ocp.scale, ocp.H_sp,
                             ocp.A_sp)
    kw = dict(iter_max=200, mu0=s.qp_mu0, tol_comp=1e-10)
    hard = _hpipm.OcpQP(ocp.N, ocp.nx, ocp.nu, maps, **kw)
    soft = _hpipm.OcpQP(ocp.N, ocp.nx, ocp.nu, maps, soft=soft_weights(ocp, s), **kw)
    ix = ocp.ix[:, :N].ravel()
    q = rec[12]
    lbx, ubx = q["lbx"].copy(), q["ubx"].copy()
    ubx[ix], lbx[ix] = np.minimum(ubx[ix], 0.05), np.maximum(lbx[ix], -0.05)
    dh, st_h, _ = hard.solve(q["h"], q["g"], q["a"], q["lba"], lbx, ubx)
    dh = dh.copy()
    ds, st_s, _ = soft.solve(q["h"], q["g"], q["a"], q["lba"], lbx, ubx)
    assert st_h == st_s == 0
    assert np.abs(dh[ix]).max() > 0.049  # the bounds are active
    # the angles agree to 1e-4 deg; the duties (weighted by the rate weight alone, so
    # ill-determined at the QP's tolerance) to 2e-4
    np.testing.assert_allclose(ds[ix], dh[ix], atol=1e-4)
    np.testing.assert_allclose(ocp.scale * ds, ocp.scale * dh, atol=2e-4)
    # infeasible as hard bounds: node 1's angles cannot leave x0's (x0 eliminated)
    lbx2, ubx2 = lbx.copy(), ubx.copy()
    first = ocp.ix[0, :N]
    ubx2[first] = -0.5
    lbx2[first] = -1.0
    _, st_h, _ = hard.solve(q["h"], q["g"], q["a"], q["lba"], lbx2, ubx2)
    ds, st_s, _ = soft.solve(q["h"], q["g"], q["a"], q["lba"], lbx2, ubx2)
    assert st_h != 0 and st_s == 0
    assert np.all(ds[first] > -0.5 + 1e-3)  # violated, where it must be
    assert np.all(np.isfinite(ds))


@needs_direct
def test_a_reference_step_past_the_soft_bound_holds_at_it_without_preview():
    ctrl = NMPC(P, "rti")
    res = sim.run_python(MODEL, scenarios.fig16(N, 4.4, t_step_s=0.02, duration_s=0.2), ctrl)
    th5 = res.data["theta5_rad"].to_numpy()
    assert th5.max() <= ctrl.theta_soft + 0.01 * DEG
    assert abs(th5[-50:].mean() - ctrl.theta_soft) < 0.02 * DEG
    assert (res.data["contact5"] == 0).all() and (res.stats["success"] == 1).all()


@needs_direct
def test_the_compiled_calls_are_linked_by_name():
    """The preparation's outputs are the feedback's inputs of the same names: a renamed
    output breaks the build (KeyError naming it), never the numbers."""
    import casadi as ca

    from spinectl.mpc._calls import NamedCall, link
    from spinectl.mpc._rti_direct import LINKS

    c = NMPC(P, "rti")
    c.reset(MODEL, MODEL.x0(), MODEL.pvec())
    ocp, d = c._ocp, c._direct
    assert set(LINKS) <= set(ocp.prepare.name_out()) & set(ocp.feedback.name_in())
    for name in LINKS:  # shared buffers or copies, by name
        shared = d.fb.inp(name) is d.prep.out(name)
        assert shared or any(cp.name == name for cp in d._copies)
    # the preparation with its "gaps" output renamed
    names = list(ocp.prepare.name_out())
    names[names.index("gaps")] = "gap"
    ins = ocp.prepare.mx_in()
    renamed = ca.Function(ocp.prepare.name(), ins, ocp.prepare(*ins),
                          ocp.prepare.name_in(), names)
    with pytest.raises(KeyError, match="gaps"):
        link(NamedCall(renamed), d.fb, LINKS)
