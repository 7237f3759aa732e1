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

#: The paper's Table III input power at 0..4 deg with 0.458 kg [W].
PAPER_TABLE3_W = {0: 3.905, 1: 5.278, 2: 6.400, 3: 5.637, 4: 4.189}
SCHEDULED = ["pi-current", "pi-torque", "pid-current", "pid-torque"]


def _envelope_from(cert_rows):
    """The largest |theta| [rad] with every check point at or inside it passing."""
    th = np.abs(cert_rows.theta_rad.to_numpy())
    bad = th[~cert_rows.passed.astype(bool).to_numpy()]
    if not bad.size:
        return th.max()
    inside = th[th < bad.min()]
    return inside.max() if inside.size else 0.0


@pytest.mark.parametrize("arch", SCHEDULED)
def test_the_shipped_default_schedules_are_current_and_certified_inside_their_envelope(arch):
    """data/schedules holds the design of the shipped spine by this code (else regenerate
    it: python -m spinectl.gains._ship); its certificate covers the check grid (twice as
    fine as the design grid) at the design loads and 1.2x the largest; every check point
    inside the stated envelope passes, with the decay floor; the PIDF schedules certify
    +-3.5 deg at 0 and 0.458 kg."""
    from spinectl.gains import _files as sc

    folder = sc.shipped_folder(arch)
    assert (folder / "key.txt").read_text().strip() == sc.design_key(P, arch, T)
    s = gn.default_gain_schedule(P, arch)
    assert s.rate == arch.startswith("pid-") and s.name == arch
    assert set(s.loads_kg) >= {0.0, 0.458}
    c = s.certificate
    m = 2 * (T.grid_points - 1) + 1
    assert sorted(c.load_kg.unique()) == pytest.approx([0.0, 0.458, 0.458 * 1.2])
    assert len(c) == 3 * (N + 1) * m
    rate_req = cert.Requirements.from_targets(T, s.rate)
    for (load, sit, joint), g in c.groupby(["load_kg", "situation", "joint"]):
        row = s.envelope[(np.isclose(s.envelope.load_kg, load)) & (s.envelope.situation == sit)
                         & (s.envelope.joint == joint)]
        assert row.envelope_rad.iloc[0] == pytest.approx(_envelope_from(g))
        inside = g[np.abs(g.theta_rad) <= row.envelope_rad.iloc[0] + 1e-12]
        assert (-inside.max_real_per_s >= rate_req.min_decay_per_s).all()
    if s.rate:
        for load in (0.0, 0.458):
            g = c[np.isclose(c.load_kg, load) & (np.abs(c.theta_deg) <= 3.5 + 1e-9)]
            assert g.passed.astype(bool).all(), g[~g.passed.astype(bool)]
    # what the certificate says is what the gains do: re-certify a few check points
    for load in (0.0, 0.458):
        outer, inner = s.gains(load)
        for deg, j in ((-2.07, 4), (1.17, 0), (3.24, 2)):
            th = np.zeros(N)
            th[j] = deg * DEG
            g = c[np.isclose(c.load_kg, load) & (c.situation == "fig16") & (c.joint == j + 1)]
            k = int(np.argmin(np.abs(g.theta_rad.to_numpy() - th[j])))
            th[j] = g.theta_rad.iloc[k]
            _, cp = _point(th, load, s.arch)
            got = cert.certify(cp, outer.matrix_at(th), np.array(inner.at(th)), rate_req)
            assert got.passed == bool(g.passed.iloc[k])
            assert got.disk_margin == pytest.approx(g.disk_margin.iloc[k], rel=1e-6)


def _late(r, t_from):
    d = r.data
    return d[d.t_s >= t_from]


def _judge_holds(r, ref_deg, t_from, tol_deg, what, held=range(1, N + 1),
                 tracked=range(1, N + 1)):
    """The ``tracked`` joints within ``tol_deg`` of their (limited) reference from
    ``t_from`` on; the ``held`` joints' peak-to-peak <= 0.02 deg over the last second and
    not growing; no stop contact after 2 s."""
    t = r.data.t_s.to_numpy()
    for j in tracked:
        late = np.rad2deg(_late(r, t_from)[f"theta{j}_rad"].to_numpy())
        assert np.max(np.abs(late - ref_deg[j - 1])) <= tol_deg, (what, j, late[-1])
    for j in held:
        th = np.rad2deg(r.data[f"theta{j}_rad"].to_numpy())
        last, before = th[t >= t[-1] - 1.0], th[(t >= t[-1] - 2.0) & (t < t[-1] - 1.0)]
        assert np.ptp(last) <= 0.02, (what, j, np.ptp(last))
        # not growing: the oscillation about the trend no larger than the second before
        # (0.002 deg, a tenth of the bound, for the curvature of a slow creep)
        assert _oscillation(last) <= 1.02 * _oscillation(before) + 2e-3, (what, j)
    contacts = _late(r, 2.0)[[f"contact{j}" for j in range(1, N + 1)]].to_numpy()
    assert not np.any(contacts != 0), what


def _oscillation(th):
    """Peak-to-peak [deg] of ``th`` about its straight-line trend."""
    t = np.arange(th.size)
    return float(np.ptp(th - np.polyval(np.polyfit(t, th, 1), t)))


def _limited_ref(c, ref_deg):
    env = np.rad2deg(np.asarray(c.governor.envelope_rad))
    return np.clip(ref_deg, -env, env), bool(np.any(np.abs(ref_deg) > env + 1e-12))


@pytest.mark.slow
@pytest.mark.parametrize("arch", SCHEDULED)
def test_scheduled_controllers_hold_the_loaded_table3_poses(arch):
    """Every joint to 0-4 deg with the 0.458 kg tip load (12 s), the reference limited
    to the envelope where it lies outside (and the run says so). The PIDF schedules: every
    joint within 0.05 deg of it from 6 s on, still over the last second (<= 0.02 deg), no
    stop contact after 2 s, steady power <= 1.5x the paper's + 0.3 W. The PI schedules keep
    integral action but cannot damp the loaded sway mode (slowest closed-loop poles about
    0.1 1/s), so their controllers feed forward most of the holding torque: the same but
    within 0.1 deg from 6 s on (without the feedforward they reach 0.1 deg only at 12 s)."""
    from spinectl import metrics as mt
    from spinectl import scenarios as scn

    c = ct.make(f"{arch}-sched", P, load_kg=0.458)
    pid = arch.startswith("pid-")
    for deg, paper_w in PAPER_TABLE3_W.items():
        r = ct.run(MODEL, scn.table3(N, angle_deg=deg, duration_s=12.0), c)
        ref, limited = _limited_ref(c, np.full(N, float(deg)))
        what = f"{arch} table3 {deg} deg"
        _judge_holds(r, ref, 6.0, 0.05 if pid else 0.1, what)
        m = mt.compute(r, P)
        assert all(x.reference_limited == limited for x in m), what
        if limited:  # a limited reference is never at a stop, not even on the way
            contacts = r.data[[f"contact{j}" for j in range(1, N + 1)]].to_numpy()
            assert not np.any(contacts != 0), what
        else:
            power = float(_late(r, 10.0).power_W.mean())
            assert power <= 1.5 * paper_w + 0.3, (what, power)


@pytest.mark.slow
@pytest.mark.parametrize("arch", SCHEDULED)
def test_scheduled_controllers_track_the_fig16_steps_on_every_joint(arch):
    """Joint 5 steps to 1-4 deg, unloaded (4 s), the step limited to the envelope: with a
    PIDF schedule every joint is within 0.1 deg of its reference from 2.5 s after the step
    on; with a PI schedule (slow, see above, but with the holding-torque feedforward) the
    held joints are within 0.1 deg of 0 from 2.7 s on and joint 5 ends within 0.1 deg of
    its reference (without the feedforward it ends up to 0.24 deg short). The held joints
    still over the last second, and no joint ever at a stop, either way."""
    from spinectl import scenarios as scn

    c = ct.make(f"{arch}-sched", P, load_kg=0.0)
    pid = arch.startswith("pid-")
    for step in (1.0, 2.0, 3.0, 4.0):
        r = ct.run(MODEL, scn.fig16(N, step_deg=step, duration_s=4.0), c)
        ref = np.zeros(N)
        ref[4] = step
        ref, _ = _limited_ref(c, ref)
        what = f"{arch} fig16 {step} deg"
        if pid:
            _judge_holds(r, ref, 0.2 + 2.5, 0.1, what, held=range(1, N))
        else:
            _judge_holds(r, ref, 2.7, 0.1, what, held=range(1, N), tracked=range(1, N))
            assert abs(np.rad2deg(r.data.theta5_rad.iloc[-1]) - ref[4]) <= 0.1, what
        contacts = r.data[[f"contact{j}" for j in range(1, N + 1)]].to_numpy()
        assert not np.any(contacts != 0), what
