"""PI designs checked with python-control, schedules, files, and the nonlinear closed loop."""

import tomllib
from pathlib import Path

import control
import numpy as np
import pandas as pd
import pytest

from spinectl import cli
from spinectl import gains as gn
from spinectl import linearize as lz
from spinectl.errors import DataError
from spinectl.gains import _design as gd
from spinectl.gains import _ss as gss
from spinectl.params import load_params

P = load_params()
T = gn.GainTargets.from_params(P)
N = P.n
DEG = np.pi / 180


def _op(joint, deg, load=0.0):
    th = np.zeros(N)
    th[joint] = deg * DEG
    return lz.trim(P, th, load)


def _pi_tf(kp, ki):
    return control.tf([kp, ki], [1, 0])


@pytest.mark.parametrize("arch", ["current", "torque"])
@pytest.mark.parametrize("joint, deg", [(4, 0.0), (4, 1.5), (4, -2.5), (3, 3.0), (1, 1.0)])
def test_designs_meet_margins_and_crossover_per_python_control(arch, joint, deg):
    op = _op(joint, deg)
    outer, inner = gn.design(P, op, joint, arch, T)
    lm = gn.loop_model(P, op, joint, arch, T)
    # inner loop: the linearization's duty -> current plant (times the eq-20 gain for the
    # torque loop), the PI and the sampling delay, assembled here with python-control
    jp = lz.joint_plant(P, lm_op(lm, op), joint, coil=lm.plant.coil)
    g = jp.current_plant()
    if arch == "torque":
        g = g * (2 * lm.lookup * lm.current_A)
    delay = control.tf(*control.pade(0.5 * P.timing.inner_dt_s, 1))
    loop = _pi_tf(inner.kp, inner.ki) * delay * g
    gm, pm, _, _, wgc, _ = control.stability_margins(loop)
    assert abs(wgc - T.inner_bandwidth_radps) < 0.05 * T.inner_bandwidth_radps
    assert pm >= T.inner_phase_margin_deg
    # outer loop: every gain crossing keeps the phase margin, crossover at the target
    plant = control.ss(*lm.outer_plant((inner.kp, inner.ki)))[0, 0]  # tau* -> theta
    gms, pms, _, _, wcs, _ = control.stability_margins(_pi_tf(outer.kp, outer.ki) * plant,
                                                       returnall=True)
    assert outer.met
    assert np.all(pms >= T.outer_phase_margin_deg - 0.5)
    assert np.any(np.abs(wcs - T.outer_crossover_radps[joint]) < 0.05 * T.outer_crossover_radps[0])
    assert np.all(20 * np.log10(gms) >= T.outer_gain_margin_db - 0.1)
    cl = lm.statespace((inner.kp, inner.ki), (outer.kp, outer.ki))
    assert np.all(cl.poles().real < 0)
    assert cl.input_labels[0] == f"theta_ref{joint + 1}_rad"
    info = control.step_info(cl[0, 0])
    assert info["Overshoot"] <= T.spec_overshoot_pct


def lm_op(lm, op):
    """The operating point the loop model was linearised at (current floored)."""
    j = lm.plant.joint
    i0 = op.i_left_A[j] + op.i_right_A[j]
    if lm.current_A == i0:
        return op
    return gn.with_current(P, op, j, lm.plant.coil, lm.current_A)


@pytest.mark.parametrize("arch", ["current", "torque"])
def test_candidate_margins_equal_the_loops_evaluated_on_the_grid(arch):
    """The outer search finds its candidates' gain and phase crossings from thresholds on
    sorted lags; they must be the crossings of the loops formed on the whole grid."""
    rng = np.random.default_rng(5)
    pms = []
    for joint, deg, load in [(4, 1.0, 0.0), (4, 4.2, 0.0), (2, -3.5, 0.458)]:
        lm = gn.loop_model(P, _op(joint, deg, load), joint, arch, T)
        inner = gn.design_inner(lm, T)
        plant = lm.outer_plant((inner.kp, inner.ki))
        pw = gss._freq(plant, gd._W)
        wcs = T.outer_crossover_radps[joint] * np.geomspace(0.05, 20.0, 30)
        pc = gss._freq(plant, wcs)
        tz = np.tan(np.deg2rad(rng.uniform(0.5, 45.0, (wcs.size, 24))))
        tz[:, 3:6] = tz[:, :1]  # equal lags
        kp = 1.0 / (np.abs(pc)[:, None] * np.hypot(1.0, tz))
        ki = kp * wcs[:, None] * tz
        pm, gm = gd._pi_family_margins(wcs, tz, kp, ki, np.abs(pc) ** 2, pw)
        pm0, gm0 = gss._grid_margins((kp[..., None] + ki[..., None] / (1j * gd._W)) * pw)
        assert np.array_equal(pm, pm0) and np.array_equal(gm, gm0)
        assert np.isfinite(pm).all() and np.isfinite(gm).any()
        pms.append(pm)
    pms = np.concatenate(pms)  # candidates on both sides of the target
    assert pms.min() < T.outer_phase_margin_deg < pms.max()


def test_unreachable_target_is_reported_with_the_best_margins():
    # past ~3.7 deg the eq-20 conversion leaves joint 5 open-loop unstable: no PI gets 60 deg
    op = _op(4, 4.2)
    lm = gn.loop_model(P, op, 4, "current", T)
    plant = lm.outer_plant((1.0, 50.0))
    assert np.max(np.linalg.eigvals(plant[0]).real) > 0
    outer, _ = gn.design(P, op, 4, "current", T)
    assert not outer.met and "cannot be met" in outer.note
    assert outer.stable  # the best one found still stabilises the linear loop
    assert f"{outer.phase_margin_deg:.1f}" in outer.note
    # a crossover beyond reach at a feasible point is moved, and said so
    hard = T.with_(outer_crossover_radps=200.0)
    o2, _ = gn.design(P, _op(4, 1.0), 4, "current", hard)
    assert not o2.met and "moved" in o2.note


@pytest.fixture(scope="module")
def small_schedule():
    return gn.schedule(P, "current", T.with_(grid_points=7), loads=[0.0, 0.458])


def test_schedule_table_gains_and_files(small_schedule, tmp_path):
    s = small_schedule
    assert len(s.table) == N * 7 * 2
    outer, inner = s.gains(0.0)
    assert outer.kp.shape == (N, 7) and np.allclose(outer.theta_grid_rad, s.theta_grid_rad)
    assert np.all(inner.kp > 0) and np.all(outer.ki >= 0)
    # the inner gain follows the inductance: larger near the stops than upright
    mid = 3
    assert np.all(inner.kp[:, -1] > inner.kp[:, mid])
    doc = tomllib.loads(s.to_toml())
    assert doc["arch"] == "current" and len(doc["schedule"]) == 2 * N
    assert len(doc["schedule"][0]["outer_kp"]) == 7
    s.plot(tmp_path / "g.png")
    assert (tmp_path / "g.png").stat().st_size > 10_000
    assert "joint 5" in s.summary()


def test_default_schedule_is_cached_and_consistent():
    o1, i1 = gn.default_schedule(P, "current")
    o2, i2 = gn.default_schedule(P, "pi-current-sched")
    assert o1 is o2 and i1 is i2
    assert o1.kp.shape == (N, T.grid_points)


def test_targets_validation(tmp_path):
    from spinectl.errors import ConfigError
    from spinectl.params import load_params
    text = Path(P.source).read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("outer_phase_margin_deg = 60.0", "outer_phase_margin_deg = 120.0"))
    with pytest.raises(ConfigError, match="gains.outer_phase_margin_deg"):
        load_params(bad)
    bad.write_text(text.replace("grid_points = 21", "# no grid points"))
    with pytest.raises(ConfigError, match="missing field 'gains.grid_points'"):
        load_params(bad)
    bad.write_text(text.replace("[mpc]", "[mcp]"))
    with pytest.raises(ConfigError, match="unknown.*did you mean 'mpc'"):
        load_params(bad)


@pytest.mark.parametrize("fmt", ["csv", "toml"])
def test_a_schedule_file_with_a_bad_gain_is_refused_naming_where(small_schedule, tmp_path, fmt):
    """A gain that is no finite number: one line naming the file and the row (CSV) or the
    entry and field (TOML)."""
    s = small_schedule
    f = tmp_path / f"schedule.{fmt}"
    if fmt == "csv":
        s.to_csv(f)
        lines = f.read_text().splitlines()
        cols = lines[0].split(",")
        cells = lines[3].split(",")
        cells[cols.index("outer_ki")] = "nan"
        lines[3] = ",".join(cells)
        f.write_text("\n".join(lines) + "\n")
        want = f"{f}: row 4, column 'outer_ki': expected a number, got 'nan' (missing value)"
    else:
        text = s.to_toml()
        k = text.index("outer_ki = [") + len("outer_ki = [")
        end = text.index(",", k)
        f.write_text(text[:k] + '"fast"' + text[end:])
        want = "entry 1, field 'outer_ki': expected finite numbers, got 'fast'"
    with pytest.raises(DataError) as e:
        gn.read_schedule(f, "current")
    assert want in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_cli_gains(tmp_path, capsys):
    out = tmp_path / "sched"
    assert cli.main(["gains", "--arch", "pi-torque", "--points", "5", "--load-kg", "0",
                     "--out", str(out), "--quiet"]) == 0
    assert (out / "schedule.csv").exists() and (out / "schedule.toml").exists()
    assert (out / "gains_load0kg.png").exists() and (out / "certificate_load0kg.png").exists()
    cert = pd.read_csv(out / "certificate.csv")
    # the check grid: twice as fine as the 5 design angles; no load beyond 0 kg to check
    assert len(cert) == (N + 1) * 9 and sorted(cert.load_kg.unique()) == [0.0]
    env = pd.read_csv(out / "envelope.csv")
    assert list(env.columns[:4]) == ["load_kg", "joint", "situation", "envelope_rad"]
    printed = capsys.readouterr().out
    assert "certified envelope" in printed and "0 kg (design load): +-" in printed
    assert cli.main(["gains", "--points", "5", "--out", str(out), "--quiet"]) == 2
    assert "exists" in capsys.readouterr().err


def test_cli_gains_names_the_points_it_cannot_certify(tmp_path, capsys):
    """A requirement no design meets (a disk margin of 1.9): the schedule and its
    certificate are written, the envelope printed and the exit status 0; asked for a
    +-1 deg envelope, exit 3 naming the points that fail."""
    text = (load_params().source and open(load_params().source).read())
    text = text.replace("cert_disk_margin = 0.3", "cert_disk_margin = 1.9")
    par = tmp_path / "spine.toml"
    par.write_text(text)
    out = tmp_path / "sched"
    args = ["gains", "--params", str(par), "--points", "3", "--loads-kg", "0", "--quiet"]
    assert cli.main([*args, "--out", str(out)]) == 0
    assert "+-0.00 deg" in capsys.readouterr().out
    cert = pd.read_csv(out / "certificate.csv")
    assert not cert.passed.any()
    assert cli.main([*args, "--out", str(out), "--force", "--envelope-deg", "1"]) == 3
    err = capsys.readouterr().err
    assert "less than +-1 deg certified" in err and "fig16 joint 1 at 0.000 deg" in err
    assert cert.failures.str.contains("disk margin").all()


def test_cli_gains_pidf_schedule_round_trips_with_its_envelope(tmp_path):
    """A PIDF schedule written by spinectl gains reads back with its kd and its envelope;
    the governor of that folder limits each joint to its least certified envelope."""
    out = tmp_path / "pid"
    assert cli.main(["gains", "--arch", "pid-torque", "--points", "5", "--load-kg", "0",
                     "--out", str(out), "--quiet"]) == 0
    tab = pd.read_csv(out / "schedule.csv")
    assert (tab.outer_kd > 0).all()
    sch, _ = gn.read_schedule(out, "torque")
    assert sch.rate and sch.name == "pid-torque"
    outer, _ = sch.gains(0.0)
    assert outer.rate and outer.kd.shape == (N, 5)
    toml_only, _ = gn.read_schedule(out / "schedule.toml", "torque")  # kd to 10 digits
    assert toml_only.rate
    np.testing.assert_allclose(toml_only.gains(0.0)[0].kd, outer.kd, rtol=1e-9)
    env = pd.read_csv(out / "envelope.csv")
    gov = gn.governor_for(out, 0.0)
    for j in range(N):
        rows = env[(env.joint == j + 1) | (env.joint == 0)]
        assert gov.envelope_rad[j] == pytest.approx(rows.envelope_rad.min())
    assert gov.ramp_s > 0


def test_cli_gains_refuses_a_rate_design_without_the_certificate(capsys):
    assert cli.main(["gains", "--arch", "pid-torque", "--no-certify", "--out", "x"]) == 2
    assert "--no-certify" in capsys.readouterr().err


# ------------------------------------------------------------------ nonlinear closed loop

def _hold_step(th0_deg, th1_deg, joint=5, t_step=1.5, duration=3.5):
    from spinectl.scenarios import Scenario, Signal
    r0 = np.zeros(N)
    r0[joint - 1] = th0_deg * DEG
    r1 = r0.copy()
    r1[joint - 1] = th1_deg * DEG
    return Scenario(f"hold{th0_deg:g}-step{th1_deg:g}", duration,
                    reference=Signal.from_arrays([0.0, t_step], [r0, r1]), theta0=tuple(r0))


@pytest.mark.slow
@pytest.mark.parametrize("arch", ["current", "torque"])
def test_scheduled_pidf_gains_meet_the_spec_for_small_steps(arch):
    """Small steps of joint 5 from holds across the range (the governor's 0.75 s ramp
    counted in the settling time): the [gains] step spec, no stop contact."""
    from spinectl import controllers as ct
    from spinectl import metrics as mt

    model = lz.model_for(P)
    c = ct.make(f"pid-{arch}-sched", P)
    for th0, th1 in [(0.0, 0.5), (2.0, 2.5), (2.5, 3.0), (-2.0, -2.5)]:
        r = ct.run(model, _hold_step(th0, th1), c)
        m = mt.compute(r, P)[4]
        assert not m.chattering and m.stop_contacts == 0, (th0, th1)
        assert m.settling_time_s <= T.spec_settling_s, (th0, th1, m.settling_time_s)
        assert m.overshoot_pct <= T.spec_overshoot_pct, (th0, th1, m.overshoot_pct)
        assert abs(m.steady_state_error_rad) < 0.05 * DEG  # the 0.05 deg band of the holds
        others = r.data[[f"theta{j}_rad" for j in range(1, N)]].to_numpy()
        assert np.max(np.abs(others)) < 0.5 * DEG  # the coupled joints are disturbed a little
        assert np.max(np.abs(others[-1])) < 0.1 * DEG  # and come back (slowly)


@pytest.mark.slow
def test_schedule_removes_the_chattering_of_architecture_1():
    """Fig 16 steps of joint 5: with the fixed [control] gains architecture 1 chatters
    between the stops at 3 and 4 deg; with the PIDF schedule over the same current loop
    (inner loop at the [gains] bandwidth, the position gains tuned jointly and certified
    on the coupled spine, the 4 deg step limited to the certified envelope) the model
    tracks all four steps."""
    from spinectl import controllers as ct
    from spinectl import metrics as mt
    from spinectl.scenarios import fig16

    model = lz.model_for(P)
    fixed = ct.make("pi-current", P)
    sched = ct.make("pid-current-sched", P)
    for step in (1.0, 2.0, 3.0, 4.0):
        sc = fig16(N, step_deg=step, duration_s=3.0)
        mf = mt.compute(ct.run(model, sc, fixed), P)[4]
        ms = mt.compute(ct.run(model, sc, sched), P)[4]
        assert mf.chattering == (step >= 3.0), (step, mf)
        assert not ms.chattering and ms.stop_contacts == 0, (step, ms)
        assert ms.reference_limited == (step > 3.6), (step, ms)
        assert abs(ms.steady_state_error_rad) < 0.05 * DEG
        assert ms.settling_time_s < 2.8  # settles within the run (2 % band)


def test_design_key_refuses_a_listed_source_that_is_missing(monkeypatch):
    """A module moved or split must not silently drop out of the schedules' key."""
    from spinectl.gains import _files as sc
    t = gn.GainTargets.from_params(P)
    assert len(sc.design_key(P, "current", t)) == 24
    monkeypatch.setattr(sc, "_DESIGN_SOURCES", (*sc._DESIGN_SOURCES, "linearize.py"))
    with pytest.raises(FileNotFoundError, match="linearize.py"):
        sc.design_key(P, "current", t)
