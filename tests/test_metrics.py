"""Closed-loop metrics on synthetic runs whose answers are known in closed form."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from spinectl import metrics
from spinectl.simulate import SimResult

N = 2
DT = 1e-3
R = 2.0  # coil resistance of the synthetic runs [ohm]
V = 40.0  # bus voltage of the synthetic runs [V]


def make_run(t, theta, ref, i_left=None, i_right=None, duty_left=None, duty_right=None,
             contact=None, name="syn"):
    """A SimResult with the columns the simulator writes, for N joints."""
    k = t.size
    z = np.zeros((k, N))
    il = z if i_left is None else i_left
    ir = z if i_right is None else i_right
    dl = z if duty_left is None else duty_left
    dr = z if duty_right is None else duty_right
    c = np.zeros((k, N), int) if contact is None else contact
    cols = {"t_s": t}
    for j in range(N):
        cols[f"theta{j + 1}_rad"] = theta[:, j]
        cols[f"ref{j + 1}_rad"] = ref[:, j]
        cols[f"i_left{j + 1}_A"] = il[:, j]
        cols[f"i_right{j + 1}_A"] = ir[:, j]
        cols[f"duty_left{j + 1}"] = dl[:, j]
        cols[f"duty_right{j + 1}"] = dr[:, j]
        cols[f"contact{j + 1}"] = c[:, j]
    cols["copper_W"] = R * np.sum(il**2 + ir**2, axis=1)
    cols["power_W"] = V * np.sum(dl * il + dr * ir, axis=1)
    return SimResult(pd.DataFrame(cols), name, "test", DT, 0.0, meta={"amplitude_deg": 1.0})


def first_order(t_end=5.0, tau=0.2, t0=0.5, amp=0.02):
    t = np.arange(0, t_end, DT)
    ref = np.where(t >= t0, amp, 0.0)
    th = np.where(t >= t0, amp * (1 - np.exp(-(t - t0) / tau)), 0.0)
    return t, np.column_stack([th, np.zeros_like(t)]), np.column_stack([ref, np.zeros_like(t)])


def test_first_order_step_rise_and_settling_times():
    tau = 0.2
    t, th, ref = first_order(tau=tau)
    m = metrics.compute(make_run(t, th, ref), settle_abs_rad=0.0)[0]
    # 10 -> 90 %: tau ln 9; 2 % band: tau ln 50 (sampled on the 1 ms grid)
    assert m.rise_time_s == pytest.approx(tau * np.log(9), abs=2 * DT)
    assert m.settling_time_s == pytest.approx(tau * np.log(50), abs=2 * DT)
    assert m.overshoot_pct == 0.0 and m.step_rad == pytest.approx(0.02)
    assert abs(m.steady_state_error_rad) < 1e-6
    assert not m.chattering and m.stop_contacts == 0
    # the absolute band (default 0.05 deg) is wider than 2 % of a 0.02 rad step: settles earlier
    wide = metrics.compute(make_run(t, th, ref))[0]
    band = metrics.SETTLE_ABS_RAD
    assert wide.settling_time_s == pytest.approx(tau * np.log(0.02 / band), abs=2 * DT)


def test_joint_without_a_reference_change_has_no_step_metrics():
    t, th, ref = first_order()
    m = metrics.compute(make_run(t, th, ref))[1]
    assert np.isnan(m.rise_time_s) and np.isnan(m.settling_time_s) and np.isnan(m.overshoot_pct)
    assert m.step_rad == 0.0


def test_underdamped_overshoot_matches_the_second_order_formula():
    zeta, wn, amp, t0 = 0.3, 20.0, 0.03, 0.1
    t = np.arange(0, 4, DT)
    s = np.clip(t - t0, 0, None)
    wd = wn * np.sqrt(1 - zeta**2)
    y = amp * (1 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / np.sqrt(1 - zeta**2)
                                             * np.sin(wd * s)))
    th = np.column_stack([y, np.zeros_like(t)])
    ref = np.column_stack([np.where(t >= t0, amp, 0.0), np.zeros_like(t)])
    m = metrics.compute(make_run(t, th, ref))[0]
    expected = 100 * np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2))
    assert m.overshoot_pct == pytest.approx(expected, rel=0.01)
    # decaying: neither chattering nor large oscillation at the end
    assert not m.chattering and m.oscillation_p2p_rad < 1e-5


def test_steady_state_error_is_the_mean_offset_over_the_final_part():
    t, th, ref = first_order()
    th = th.copy()
    th[:, 0] -= np.where(t > 4.0, 0.001, 0.0)  # offset over the last 20 % (tail: last 25 %)
    m = metrics.compute(make_run(t, th, ref), tail_fraction=0.2)[0]
    assert m.steady_state_error_rad == pytest.approx(0.001, rel=1e-2)


def test_currents_copper_energy_and_bus_power_per_joint():
    t = np.arange(0, 2, DT)
    k = t.size
    il = np.column_stack([np.full(k, 1.0), np.zeros(k)])
    ir = np.column_stack([np.zeros(k), np.where(t < 1, 0.0, 2.0)])
    dl = np.column_stack([np.full(k, 0.1), np.zeros(k)])
    dr = np.column_stack([np.zeros(k), np.where(t < 1, 0.0, 0.2)])
    zero = np.zeros((k, N))
    ms = metrics.compute(make_run(t, zero, zero, il, ir, dl, dr))
    a, b = ms
    assert a.peak_current_A == 1.0 and b.peak_current_A == 2.0
    assert a.rms_current_A == pytest.approx(1.0) and b.rms_current_A == pytest.approx(np.sqrt(2.0))
    assert a.copper_energy_J == pytest.approx(R * 1.0 * 2.0, rel=1e-3)  # R i^2 T
    assert b.copper_energy_J == pytest.approx(R * 4.0 * 1.0, rel=2e-3)
    assert a.steady_power_W == pytest.approx(V * 0.1 * 1.0)
    assert b.steady_power_W == pytest.approx(V * 0.2 * 2.0)
    assert a.duty_saturation_frac == 0.0


def test_duty_saturation_fraction():
    t = np.arange(0, 1, DT)
    dl = np.column_stack([np.where(t < 0.25, 1.0, 0.5), np.zeros_like(t)])
    zero = np.zeros((t.size, N))
    m = metrics.compute(make_run(t, zero, zero, duty_left=dl))[0]
    assert m.duty_saturation_frac == pytest.approx(0.25, abs=DT)


def test_stop_to_stop_contacts_flag_chattering():
    t = np.arange(0, 2, DT)
    c = np.zeros((t.size, N), int)
    for k0, side in ((200, 1), (500, -1), (800, 1), (1100, -1)):  # alternating stops
        c[k0:k0 + 50, 0] = side
    c[300:350, 1] = 1  # one contact on joint 2, early: not chattering
    zero = np.zeros((t.size, N))
    a, b = metrics.compute(make_run(t, zero, zero, contact=c))
    assert a.stop_contacts == 4 and a.chattering
    assert b.stop_contacts == 1 and not b.chattering


def test_sustained_oscillation_flags_chattering_and_small_ripple_does_not():
    t = np.arange(0, 4, DT)
    big = np.deg2rad(1.0) * np.sin(2 * np.pi * 3 * t)
    small = np.deg2rad(0.1) * np.sin(2 * np.pi * 3 * t)
    th = np.column_stack([big, small])
    a, b = metrics.compute(make_run(t, th, np.zeros_like(th)))
    assert a.chattering and a.oscillation_p2p_rad == pytest.approx(np.deg2rad(2.0), rel=1e-3)
    assert not b.chattering and b.oscillation_p2p_rad == pytest.approx(np.deg2rad(0.2), rel=1e-3)


def test_table_has_a_row_per_run_and_joint_with_units():
    t, th, ref = first_order()
    runs = [make_run(t, th, ref, name="a"), make_run(t, th, ref, name="b")]
    df = metrics.table(runs)
    assert len(df) == 2 * N and set(df["scenario"]) == {"a", "b"}
    for col in ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_rad",
                "peak_current_A", "rms_current_A", "copper_energy_J", "steady_power_W",
                "duty_saturation_frac", "stop_contacts", "chattering", "run_steady_power_W",
                "amplitude_deg"):
        assert col in df.columns
    row = df[(df.scenario == "a") & (df.joint == 1)].iloc[0]
    assert row["rise_time_s"] == metrics.compute(runs[0])[0].rise_time_s
    # already computed metrics pass through
    assert len(metrics.table([metrics.compute(runs[0])])) == N
    assert "joint 1" in str(metrics.compute(runs[0])[0])


def test_a_run_entering_the_band_only_in_its_last_samples_did_not_settle():
    # a ramp that reaches the reference band 0.2 s before the end of a 5 s run: the dwell
    # asked for is max(0.5 s, 10 % of 5 s) = 0.5 s
    t = np.arange(0, 5, DT)
    amp = 0.02
    ref = np.column_stack([np.where(t >= 0.5, amp, 0.0), np.zeros_like(t)])
    y = np.clip((t - 0.5) / 4.3, 0, 1) * amp  # reaches amp at 4.8 s
    th = np.column_stack([y, np.zeros_like(t)])
    m = metrics.compute(make_run(t, th, ref), settle_abs_rad=0.0)[0]
    assert m.did_not_settle and np.isnan(m.settling_time_s)
    # the same ramp over 3 s settles (inside the 2 % band from 3.44 s on, 1.56 s of dwell)
    y = np.clip((t - 0.5) / 3.0, 0, 1) * amp
    m = metrics.compute(make_run(t, np.column_stack([y, np.zeros_like(t)]), ref),
                        settle_abs_rad=0.0)[0]
    assert not m.did_not_settle
    assert m.settling_time_s == pytest.approx(0.98 * 3.0, abs=2 * DT)
    # the held joint has no step: settling is undefined, not "did not settle"
    assert not metrics.compute(make_run(t, th, ref))[1].did_not_settle


def test_the_dwell_grows_with_the_run_length():
    # inside the band for the last 0.8 s: enough for a 5 s run (0.5 s), not for a 12 s one
    for t_end, settled in ((5.0, True), (12.0, False)):
        t = np.arange(0, t_end, DT)
        ref = np.column_stack([np.where(t >= 0.1, 0.02, 0.0), np.zeros_like(t)])
        y = np.where(t < t_end - 0.8, 0.0, 0.02)
        m = metrics.compute(make_run(t, np.column_stack([y, np.zeros_like(t)]), ref))[0]
        assert m.did_not_settle is (not settled)


def test_held_joint_with_a_growing_envelope_is_flagged_and_a_decaying_one_is_not():
    t = np.arange(0, 8, DT)
    ref = np.column_stack([np.where(t >= 0.5, 0.03, 0.0), np.zeros_like(t)])
    step = np.where(t >= 0.5, 0.03 * (1 - np.exp(-(t - 0.5) / 0.1)), 0.0)
    a = np.deg2rad(0.05)
    grow = a * np.exp(0.4 * t) * np.sin(2 * np.pi * 7 * t)  # held joint 2 diverging
    m1, m2 = metrics.compute(make_run(t, np.column_stack([step, grow]), ref))
    assert m2.growing_envelope and not m1.growing_envelope
    assert "growing envelope" in m2.flags and not m1.flags
    assert m2.held_error_max_rad == pytest.approx(np.max(np.abs(grow[t >= 6])), rel=1e-6)
    decay = np.deg2rad(1.0) * np.exp(-0.4 * t) * np.sin(2 * np.pi * 7 * t)
    _, m3 = metrics.compute(make_run(t, np.column_stack([step, decay]), ref))
    assert not m3.growing_envelope and not m3.limit_cycle


def test_limit_cycle_inside_the_band_is_not_flagged_and_outside_is():
    t = np.arange(0, 4, DT)
    inside = np.deg2rad(0.02) * np.sin(2 * np.pi * 15 * t)  # 0.04 deg p2p: within tolerance
    outside = np.deg2rad(0.3) * np.sin(2 * np.pi * 15 * t)
    th = np.column_stack([inside, outside])
    a, b = metrics.compute(make_run(t, th, np.zeros_like(th)))
    assert not a.limit_cycle and b.limit_cycle
    assert b.held_error_max_rad == pytest.approx(np.deg2rad(0.3), rel=1e-3)


def test_every_metric_declares_how_it_combines_over_the_joints():
    declared = set(metrics.JOINT_AGGREGATION)
    fields = {f.name for f in dataclasses.fields(metrics.JointMetrics)} - {
        "scenario", "controller", "joint"}
    assert fields | {"run_steady_power_W"} == declared
    assert set(metrics.JOINT_AGGREGATION.values()) <= {"any", "sum", "first", "max", "max_abs"}


def test_joint_aggregates_are_the_run_totals_and_the_worst_joint():
    """An all-joint run: the summed copper energy is the integral of the logged total
    copper loss, the summed steady power the mean total bus power over the final part;
    the signed error of largest magnitude and the latest settling are kept."""
    t = np.arange(0, 2, DT)
    k = t.size
    il = np.column_stack([np.full(k, 1.0), np.full(k, 0.5)])
    ir = np.column_stack([np.zeros(k), np.where(t < 1, 0.0, 2.0)])
    dl = np.column_stack([np.full(k, 0.1), np.full(k, 0.3)])
    dr = np.column_stack([np.zeros(k), np.where(t < 1, 0.0, 0.2)])
    th = np.column_stack([np.full(k, 0.001), np.full(k, -0.004)])
    run = make_run(t, th, np.zeros((k, N)), il, ir, dl, dr)
    df = metrics.table([run])
    agg = {c: metrics.aggregate_joints(c, df[c]) for c in metrics.JOINT_AGGREGATION}
    d = run.data
    assert agg["copper_energy_J"] == pytest.approx(d["copper_W"].sum() * DT, rel=1e-12)
    tail = t >= 1.5
    assert agg["steady_power_W"] == pytest.approx(d["power_W"][tail].mean(), rel=1e-12)
    assert agg["steady_power_W"] == pytest.approx(agg["run_steady_power_W"], rel=1e-12)
    assert agg["steady_state_error_rad"] == pytest.approx(0.004)  # ref - theta of joint 2
    assert agg["peak_current_A"] == 2.0
    assert agg["chattering"] is False and isinstance(agg["did_not_settle"], bool)
    flags = pd.Series([False, True])
    assert metrics.aggregate_joints("limit_cycle", flags) is True
    assert np.isnan(metrics.aggregate_joints("settling_time_s", pd.Series([np.nan, np.nan])))


# ------------------------------------------------------------------ hold check

STEP4 = float(np.deg2rad(4.0))

def _hold_series(t, th2, step=STEP4):
    """Joint 1 steps by ``step`` at 0.2 s and settles at once; joint 2 is held at 0 and
    follows ``th2``."""
    ref = np.column_stack([np.where(t >= 0.2, step, 0.0), 0 * t])
    theta = np.column_stack([np.where(t >= 0.2, step * (1 - np.exp(-(t - 0.2) / 0.05)), 0.0),
                             th2])
    return make_run(t, theta, ref).data


def test_hold_check_judges_every_joint_from_the_series():
    t = np.arange(0, 4.0, DT)
    still = metrics.hold_check(_hold_series(t, 0 * t))
    assert still["settled"].all() and still["still"].all() and not still["growing"].any()
    assert still.loc[0, "band_rad"] == pytest.approx(0.02 * np.deg2rad(4.0))
    assert still.loc[1, "band_rad"] == pytest.approx(metrics.SETTLE_ABS_RAD)
    assert still.loc[0, "dwell_s"] == pytest.approx(0.5)
    # the held joint swings 0.15 deg p2p: inside neither the band nor the stillness bound
    swing = np.deg2rad(0.075) * np.sin(2 * np.pi * t)
    hc = metrics.hold_check(_hold_series(t, swing)).set_index("joint")
    assert hc.loc[1, "settled"] and hc.loc[1, "still"]
    assert not hc.loc[2, "settled"] and not hc.loc[2, "still"]
    assert np.rad2deg(hc.loc[2, "last_p2p_rad"]) == pytest.approx(0.15, rel=1e-3)
    assert np.rad2deg(hc.loc[2, "final_dev_rad"]) == pytest.approx(0.075, rel=1e-3)
    # 0.08 deg p2p offset by 0.04 deg: still, but outside the 0.05 deg band
    off = np.deg2rad(0.04) + np.deg2rad(0.04) * np.cos(2 * np.pi * t)
    hc = metrics.hold_check(_hold_series(t, off)).set_index("joint")
    assert hc.loc[2, "still"] and not hc.loc[2, "settled"]


def test_hold_check_sees_a_growing_swing_and_a_run_too_short_to_settle():
    t = np.arange(0, 4.0, DT)
    grow = np.deg2rad(0.05) * np.exp(1.5 * t) / np.exp(6.0) * np.sin(2 * np.pi * 5 * t)
    hc = metrics.hold_check(_hold_series(t, grow)).set_index("joint")
    assert hc.loc[2, "growing"] and hc.loc[2, "last_p2p_rad"] > 3 * hc.loc[2, "prev_p2p_rad"]
    short = np.arange(0, 0.1, DT)
    hc = metrics.hold_check(_hold_series(short, 0 * short, step=0.0), duration_s=0.1)
    assert not hc["settled"].any() and hc["final_dev_rad"].isna().all()
    # the envelope the sweep keeps (min/max per bin) gives the same answer as the series
    full = _hold_series(t, np.deg2rad(0.075) * np.sin(2 * np.pi * 7 * t))
    from spinectl.sweep import envelope
    a = metrics.hold_check(full, 4.0)
    b = metrics.hold_check(envelope(full, 500), 4.0)
    np.testing.assert_allclose(b["last_p2p_rad"], a["last_p2p_rad"], rtol=0.02)
    assert list(a["settled"]) == list(b["settled"])
