"""The coupled-spine loop model and certificate of gain schedules, checked independently."""

import control
import numpy as np
import pytest

from spinectl import controllers as ct
from spinectl import gains as gn
from spinectl import linearize as lz
from spinectl import simulate
from spinectl.gains import _certificate as cert
from spinectl.gains import _coupled as cpl
from spinectl.gains import _ss as gss
from spinectl.params import load_params

P = load_params()
N = P.n
DEG = np.pi / 180
T = gn.GainTargets.from_params(P)
REQ = cert.Requirements.from_targets(T)
MODEL = lz.model_for(P)


def _fixed(arch):
    c = ct.CascadedPI(P, arch)
    return np.array([c.outer.kp, c.outer.ki]), np.array([c.inner.kp, c.inner.ki])


def _point(theta, load, arch):
    op = lz.trim(MODEL, theta, load)
    return op, cpl.coupled_points(MODEL, [op], arch, T)[0]


def test_lookup_slope_is_the_slope_of_the_interpolated_cell():
    table = ct.CascadedPI(P, "current").table
    th = np.asarray(table.theta_rad)
    x = 0.3 * th[10] + 0.7 * th[11]
    val, slope = cpl.lookup_local(table, np.array([x, th[12]]))
    h = 1e-7
    assert slope[0] == pytest.approx((table(x + h) - table(x - h)) / (2 * h), rel=1e-6)
    assert val[0] == pytest.approx(float(table(x)))
    cells = np.diff(table.torque_Nm_per_A2) / np.diff(th)
    assert slope[1] == pytest.approx(0.5 * (cells[11] + cells[12]))  # a node: the mean


@pytest.mark.parametrize("arch", ["current", "torque"])
def test_loop_at_a_time_margins_and_poles_agree_with_python_control(arch):
    """The certificate's margins come from 1 / [(I + L)^-1]_kk - 1 of all loops broken at
    once; here the position loop of joint 3 is broken on its own (its coupled plant with
    every other loop closed) and handed to python-control."""
    th = np.zeros(N)
    th[2] = 2.0 * DEG
    _, cp = _point(th, 0.458, arch)
    go, gi = _fixed(arch)
    c = cert.certify(cp, go, gi, REQ)
    plant = control.ss(*cpl.outer_plant(cp, go, gi, 2))
    pi = control.ss([[0.0]], [[1.0]], [[go[1, 2]]], [[go[0, 2]]])
    loop = control.series(pi, plant)
    w = np.logspace(-1, 5, 6000)
    gm, pm, _, _, _, _ = control.stability_margins(control.frd(loop, w))
    assert c.outer_pm_deg[2] == pytest.approx(pm, abs=0.5)
    closed = control.feedback(loop, 1)
    want = np.sort_complex(control.poles(closed))
    a_cl = cpl.closed_loop(cp, go, gi)[0]
    got = np.sort_complex(np.linalg.eigvals(a_cl))
    assert got.size == want.size
    assert np.allclose(got, want, rtol=1e-6, atol=1e-6)
    assert c.max_real == pytest.approx(np.max(want.real), rel=1e-6, abs=1e-9)


def test_large_loop_margins_match_python_control_on_a_small_loop():
    """The sampled-margin path used for large state spaces against the state-space one."""
    lm = gn.loop_model(MODEL, lz.trim(MODEL, np.zeros(N)), 4, "current", T)
    inner = gn.design_inner(lm, T)
    plant = lm.outer_plant((inner.kp, inner.ki))
    loop = gss._series(gss._pi(1.2, 3.0), plant)
    gm_s, pm_s, wgc_s = gss._margins(loop)
    gm_f, pm_f, wgc_f = gss._sampled_margins(gss._freq(loop, gss._W_FRD), gss._W_FRD)
    assert pm_f == pytest.approx(pm_s, abs=0.2)
    assert wgc_f == pytest.approx(wgc_s, rel=2e-3)
    assert gm_f == pytest.approx(gm_s, abs=0.1) or (np.isinf(gm_f) and np.isinf(gm_s))


def test_the_per_joint_schedule_destabilises_the_chain_and_the_certificate_says_so():
    """Each joint designed with the others open: closed together at the upright point the
    chain's first sway mode (about 2 Hz) grows. The certificate names it."""
    t = T.with_(grid_points=3)
    s = gn.schedule(P, "torque", t, loads=[0.0], coupled=False)
    go, gi = s.gains(0.0)
    _, cp = _point(np.zeros(N), 0.0, "torque")
    c = cert.certify(cp, np.array(go.at(np.zeros(N))), np.array(gi.at(np.zeros(N))), REQ)
    assert not c.stable and not c.passed
    assert 1.0 < c.damping_hz < 3.0 and c.min_damping < 0
    assert any("unstable" in f for f in c.failures)


def test_a_bad_schedule_is_rejected_with_the_failing_loops_named():
    _, cp = _point(np.zeros(N), 0.458, "current")
    go, gi = _fixed("current")
    good = cert.certify(cp, go, gi, REQ)
    bad = cert.certify(cp, go * np.array([[3.0], [3.0]]) * [[1], [30]], gi, REQ)
    assert bad.slack < good.slack and not bad.passed
    assert any("joint" in f for f in bad.failures)


def _equilibrium(ctrl, op, model):
    """The closed loop's steady state at ``op``: the plant at the trim, the outer
    integrators at the torque eq 20 asks for the trim current, the inner integrators and
    held duties at the trim duty (architecture 1, left coils conducting)."""
    n = model.n
    tl = np.array([ctrl.table(th) for th in op.theta_rad])
    tau = tl * op.i_left_A ** 2
    xc = np.zeros(ctrl.nxc)
    xc[1:1 + n] = tau
    xc[1 + n:1 + 2 * n] = tau
    xc[1 + 2 * n:1 + 3 * n] = op.duty_left
    xc[1 + 4 * n:1 + 5 * n] = op.duty_left
    return np.concatenate([op.x, np.zeros(n), xc])


@pytest.mark.slow
def test_closed_loop_poles_agree_with_a_finite_difference_linearisation_of_the_step():
    """The nonlinear closed-loop sample (plant, contacts, the compiled cascaded PI) over one
    position-loop period, linearised by central differences at the loaded Table III hold
    at 2 deg: its slow eigenvalues, mapped to continuous time, are the certificate's
    closed-loop poles (which model the sampling as Pade delays)."""
    arch = "current"
    th = np.full(N, 2.0 * DEG)
    op, cp = _point(th, 0.458, arch)
    assert all(c == "left" for c in op.coil) and np.all(op.i_left_A > T.min_current_A)
    ctrl = ct.CascadedPI(P, arch)
    step = simulate.loop_step(MODEL, ctrl)
    p = MODEL.pvec(P, 0.458)
    pc = ctrl.pvec()
    dt = P.timing.plant_dt_s
    periods = ctrl.r_outer

    def period(z):
        for _ in range(periods):
            z = np.asarray(step(z, op.theta_rad, np.zeros(N), np.zeros(2 * N), p, pc, [0.0],
                                dt)[0]).ravel()
        return z

    z0 = _equilibrium(ctrl, op, MODEL)
    assert np.max(np.abs(period(z0) - z0)) < 1e-9
    n = N
    nx = 4 * n
    # the active states: theta, omega, left fluxes; outer integrators, held tau*, the left
    # coils' inner integrators and held duties (the idle right coils stay at 0)
    act = (list(range(3 * n)) + [nx + n + 1 + k for k in range(2 * n)]
           + [nx + n + 1 + 2 * n + k for k in range(n)]
           + [nx + n + 1 + 4 * n + k for k in range(n)])
    phi = np.zeros((len(act), len(act)))
    for c, i in enumerate(act):
        h = 1e-7 * max(1.0, abs(z0[i]))
        e = np.zeros_like(z0)
        e[i] = h
        phi[:, c] = (period(z0 + e) - period(z0 - e))[act] / (2 * h)
    mu = np.linalg.eigvals(phi)
    mu = mu[np.abs(mu) > 1e-12]  # the held values: no continuous counterpart
    lam_fd = np.log(mu.astype(complex)) / (periods * dt)
    go, gi = np.array([ctrl.outer.kp, ctrl.outer.ki]), np.array([ctrl.inner.kp, ctrl.inner.ki])
    poles = np.linalg.eigvals(cpl.closed_loop(cp, go, gi)[0])
    slow_fd = lam_fd[np.abs(lam_fd) < 60]
    slow_cert = poles[np.abs(poles) < 60]
    assert slow_fd.size == slow_cert.size >= n
    for lam in slow_fd:
        d = np.min(np.abs(slow_cert - lam))
        assert d <= 0.03 * abs(lam) + 0.05, (lam, slow_cert[np.argmin(np.abs(slow_cert - lam))])


# ------------------------------------------------------------------ the default schedules

#: Static copper loss of the Table III holds at 0..4 deg (DESIGN.md section 4) [W].
TABLE3_COPPER_W = {0: 0.0, 1: 1.83, 2: 2.32, 3: 1.83, 4: 0.86}


def _oscillation(th):
    """Peak-to-peak [deg] of ``th`` about its straight-line trend (a slow creep towards
    the reference is not an oscillation)."""
    t = np.arange(th.size)
    return float(np.ptp(th - np.polyval(np.polyfit(t, th, 1), t)))


def _held_ok(r, joints, dt, what):
    """No joint chatters or grows: peak-to-peak over the last second <= 0.05 deg, and its
    oscillation about the trend not larger than over the second before (2 % and 1e-4 deg
    allowed for a steady cycle)."""
    for j in joints:
        th = np.rad2deg(r.data[f"theta{j}_rad"].to_numpy())
        k = int(round(1.0 / dt))
        assert np.ptp(th[-k:]) <= 0.05, (what, j, np.ptp(th[-k:]))
        last, before = _oscillation(th[-k:]), _oscillation(th[-2 * k:-k])
        assert last <= 1.02 * before + 1e-4, (what, j, last, before)


@pytest.mark.parametrize("arch", ["current", "torque"])
def test_the_shipped_default_schedules_are_current_and_certified_unloaded(arch):
    """data/schedules holds the design of the shipped spine by this code (else regenerate
    it: python -m spinectl.gains._ship); unloaded, every point passes its certificate."""
    from spinectl.gains import _files as sc

    folder = sc.shipped_folder(arch)
    assert (folder / "key.txt").read_text().strip() == sc.design_key(P, arch, T)
    s = gn.default_gain_schedule(P, arch)
    assert set(s.loads_kg) >= {0.0, 0.458}
    assert s.table.outer_kp.dtype == float and s.certificate.damping_hz.dtype == float
    assert "certificate on the coupled spine" in s.summary()
    cert_mod = cert
    table = s.certificate
    unloaded = table[table.load_kg == 0.0]
    assert len(unloaded) == (N + 1) * T.grid_points
    assert unloaded.passed.astype(bool).all(), unloaded[~unloaded.passed.astype(bool)]
    # what the certificate says is what the gains do: re-certify a few shipped points
    outer, inner = s.gains(0.0)
    for deg in (-2.0, 1.0, 3.5):
        th = np.zeros(N)
        th[4] = deg * DEG
        k = int(np.argmin(np.abs(s.theta_grid_rad - th[4])))
        th[4] = s.theta_grid_rad[k]
        _, cp = _point(th, 0.0, arch)
        got = cert_mod.certify(cp, np.array(outer.at(th)), np.array(inner.at(th)), REQ)
        row = unloaded[(unloaded.situation == "fig16") & (unloaded.joint == 5)].iloc[k]
        assert got.passed and got.disk_margin == pytest.approx(row.disk_margin, rel=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("arch", ["current", "torque"])
def test_default_schedules_hold_every_joint_on_the_fig16_steps(arch):
    """Joint 5 steps to 1-4 deg (4 s), unloaded: no joint chatters or grows."""
    from spinectl import scenarios as scn

    dt = P.timing.plant_dt_s
    c = ct.make(f"pi-{arch}-sched", P, load_kg=0.0)
    for step in (1.0, 2.0, 3.0, 4.0):
        r = ct.run(MODEL, scn.fig16(N, step_deg=step, duration_s=4.0), c)
        _held_ok(r, range(1, N + 1), dt, f"fig16 {step:g} deg")


@pytest.mark.slow
@pytest.mark.parametrize("arch", ["current", "torque"])
def test_default_schedules_hold_the_table3_loads_without_a_limit_cycle(arch):
    """Every joint to 0-4 deg with the 0.458 kg tip load (12 s), the loaded schedule: no
    joint moves more than 0.05 deg over the last second (no limit cycle between the stops)
    and the steady power stays within twice the static copper loss."""
    from spinectl import scenarios as scn

    dt = P.timing.plant_dt_s
    k = int(round(1.0 / dt))
    c = ct.make(f"pi-{arch}-sched", P, load_kg=0.458)
    for deg, copper in TABLE3_COPPER_W.items():
        r = ct.run(MODEL, scn.table3(N, angle_deg=deg, duration_s=12.0), c)
        for j in range(1, N + 1):
            th = np.rad2deg(r.data[f"theta{j}_rad"].to_numpy()[-k:])
            assert np.ptp(th) <= 0.05, (deg, j, np.ptp(th))
        power = float(np.mean(r.data["power_W"].to_numpy()[-k:]))
        assert power <= 2.0 * copper + 0.05, (deg, power, copper)
