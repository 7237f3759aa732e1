"""Section II sizing analysis (eq 1-11, Table I, Figs 5-7): physics checks and errors.

Expected values here come from the paper (Table I, the 400 kPa remark, the 0.136
optimum) or from arithmetic written out in the test, never from the code under test.
"""

import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from spinectl import cli
from spinectl import design as d
from spinectl.errors import ConfigError, DataError
from spinectl.params import data_path

MU0 = 4e-7 * math.pi  # classical value; differs from CODATA 2018 by 5e-10 relative
RHO = 1.72e-8
TABLE1 = {  # name: (theta_f deg, L mm, D mm, torque N m, stress kPa), printed Table I
    "P1": (9, 50.0, 10.0, 0.5, 250), "P2": (4, 60.0, 12.7, 1.34, 592.1),
    "P3": (4, 76.0, 17.1, 4.07, 789.5), "P4": (4, 86.0, 18.7, 7.77, 1113),
    "P5": (4, 101, 24.7, 11.3, 753.5), "P6": (2, 63.0, 16.4, 4.95, 1282),
    "P7": (2, 79.0, 20.8, 12.8, 1642), "P8": (2, 91.0, 22.4, 19.6, 1712),
    "P9": (2, 103, 22.7, 26.4, 1729)}


@pytest.fixture(scope="module")
def designs():
    return {a.name: a for a in d.load_designs()}


@pytest.fixture(scope="module")
def motors():
    return d.load_motors()


# ---------------------------------------------------------------- eq 1-2

def test_stresses_eq1_eq2():
    # Section II: "a modest normal airgap flux density of 1 T allows a theoretical limit
    # of 400 kPa"
    assert d.normal_stress(1.0) == pytest.approx(1.0 / (2 * MU0), rel=1e-8)
    assert 390e3 < d.normal_stress(1.0) < 400e3
    assert d.normal_stress(1.0, 0.3) == pytest.approx((1 - 0.09) / (2 * MU0), rel=1e-8)
    assert d.shear_stress(0.9, 0.05) == pytest.approx(0.045 / MU0, rel=1e-8)
    assert d.flux_density_for_stress(d.normal_stress(1.37)) == pytest.approx(1.37)


# ---------------------------------------------------------------- Table I

def test_table1_file_matches_the_paper(designs):
    assert list(designs) == list(TABLE1)
    for name, (th, L, D, tau, f) in TABLE1.items():
        a = designs[name]
        assert a.flexibility_rad == pytest.approx(math.radians(th), rel=1e-12)
        assert (a.length_m, a.depth_m) == pytest.approx((L / 1e3, D / 1e3), rel=1e-12)
        assert (a.torque_at_0_Nm, a.normal_stress_at_0_Pa) == pytest.approx((tau, f * 1e3))


def test_table1_limb_width_reproduces_torque_and_stress(designs):
    for name, (th, L, D, tau, f) in TABLE1.items():
        L, D, f, th = L / 1e3, D / 1e3, f * 1e3, math.radians(th)
        a = designs[name].limb_m
        assert 0 < a < L / 3, name
        # Table I's normal stress equals tau / (a D (L - a)/2)
        assert tau / (a * D * (L - a) / 2) == pytest.approx(f, rel=1e-12), name
        # eq 9 at the B_g J_coil this stress needs (eq 2, 4, 5, 6 by hand) gives the torque
        b = math.sqrt(2 * MU0 * f)
        ni = b * L * math.tan(th / 4) / MU0
        j = 2 * ni / (0.5 * (L - 3 * a) * (L - a))
        assert d.actuator_torque(L, D, a, th, 0.5, b * j) == pytest.approx(tau, rel=1e-8), name
    assert designs["P1"].limb_m == pytest.approx(0.010, rel=1e-12)  # P1: a = 10 mm exactly


def test_G_a_bracket_peaks_at_0136():
    x = np.linspace(0, 1 / 3, 200_001)
    br = d.limb_bracket(x)
    assert br[0] == 0 and abs(br[-1]) < 1e-15 and np.all(br[1:-1] > 0)
    peak = x[np.argmax(br)]
    assert peak == pytest.approx(0.136, abs=1e-3)
    assert d.optimal_limb_ratio() == pytest.approx(peak, abs=1e-5)
    # the optimised Table I designs P5-P9 sit near it; P1 (the built module) does not
    table = d.design_table(d.load_designs(), RHO)
    assert np.all(np.abs(table.set_index("design").limb_ratio[["P5", "P6", "P7", "P8", "P9"]]
                         - 0.136) < 0.015)


# ---------------------------------------------------------------- eq 4-9

def test_eq9_equals_force_times_arm_step_by_step():
    rng = np.random.default_rng(8)
    for _ in range(20):
        L = rng.uniform(0.03, 0.15)
        a = rng.uniform(0.05, 0.3) * L
        D = rng.uniform(0.005, 0.05)
        th = rng.uniform(0.01, 0.5)
        k = rng.uniform(0.3, 0.7)
        ni = rng.uniform(100, 3000)
        g = L * math.tan(th / 4)                 # eq 5
        b = MU0 * ni / g                         # eq 4
        j = 2 * ni / (k * (L - 3 * a) * (L - a))  # eq 6
        stress = b**2 / (2 * MU0)                # eq 7, left
        force = stress * a * D
        r = (L - a) / 2                          # eq 8
        tau = force * r
        assert d.actuator_torque(L, D, a, th, k, b * j) == pytest.approx(tau, rel=1e-9)
        assert d.actuator_stress_bj(L, a, th, k, b * j) == pytest.approx(stress, rel=1e-9)
        act = d.Actuator("x", L, L, D, a, th, k)
        assert act.torque_from_ampere_turns(ni) == pytest.approx(tau, rel=1e-9)
        assert act.ampere_turns_for_torque(tau) == pytest.approx(ni, rel=1e-9)
        assert act.ampere_turns_for_bj(b * j) == pytest.approx(ni, rel=1e-9)


def test_eq10_eq11_against_direct_computation():
    tau, G, J_r, J_a = 11.3, 9.5, 1.3e-4, 2.0598e-3
    shaft_torque = tau / G
    rotor_acc = shaft_torque / J_r      # Newton on the rotor
    joint_acc = rotor_acc / G           # the joint turns G times slower
    assert d.geared_acceleration(tau, G, J_r) == pytest.approx(joint_acc, rel=1e-12)
    # work-energy: torque x joint angle = rotor kinetic energy after a short time t
    t = 1e-3
    w_joint = joint_acc * t
    work = tau * 0.5 * joint_acc * t**2
    assert work == pytest.approx(0.5 * J_r * (G * w_joint) ** 2, rel=1e-12)
    assert d.direct_acceleration(tau, J_a) == pytest.approx(tau / J_a, rel=1e-12)


def test_eq3_against_shear_stress_of_the_slot_geometry():
    """Eq 3 with a_r, b_r from the flux-density ratios equals the torque of the air-gap
    shear built from the slot geometry (teeth and yoke drawn explicitly)."""
    Do, Di, ls, B, J, k, eta, pf = 0.085, 0.056, 0.026, 0.85, 5e6, 0.45, 0.88, 0.9
    kt, ky, p = 0.5, 0.6, 7
    a_r, b_r = d.slot_constants(kt, ky, p)
    m = d.Motor("m", Do, Di, ls, B, J, k, eta, pf, a_r, b_r, 1e-4)
    h_y = B * Di / (2 * p * (B / ky))            # yoke carries half the flux per pole
    h_s = (Do - 2 * h_y - Di) / 2
    slots = math.pi / 4 * ((Do - 2 * h_y) ** 2 - Di**2) - kt * math.pi * Di * h_s
    a_rms = J * k * slots / (math.pi * Di)       # electric loading [A/m]
    sigma = B * a_rms / math.sqrt(2)             # sinusoidal air-gap shear
    tau = sigma * math.pi * Di * ls * Di / 2 * eta * pf
    assert m.torque_capability_Nm == pytest.approx(tau, rel=1e-12)
    assert m.slot_area_m2 == pytest.approx(slots, rel=1e-12)


def test_shipped_motors_are_labelled_typical_and_shear_is_far_below_table1_stress(
        motors, designs):
    assert len(motors) >= 3
    text = data_path("motors.csv").read_text().upper()
    assert "TYPICAL VALUES, NOT DATASHEET VALUES" in text
    for m in motors:
        assert set(d.MOTOR_COLUMNS) <= set(m.typical), m.name
        # the paper: feasible average shear stress of small motors is of order tens of kPa
        assert 1e3 < m.shear_stress_Pa < 1e5, m.name
    worst_actuator = min(a.normal_stress_at_0_Pa for a in designs.values())
    assert worst_actuator > 10 * max(m.shear_stress_Pa for m in motors)


# ---------------------------------------------------------------- Fig 5 and the crossover

@pytest.mark.parametrize("basis", d.BASES)
def test_crossover_is_where_the_curves_cross(motors, designs, basis):
    cr = d.find_crossover(motors, basis, designs["P5"])
    found = 0
    for p in cr.points:
        m = next(m for m in motors if m.name == p.motor)
        if not math.isfinite(p.flexibility_rad):
            # no crossover: the actuator wins on the whole searched range
            c = d.torque_curves([m], np.geomspace(*cr.search_rad, 50), basis, designs["P5"])
            assert np.all(c.actuator_torque_Nm > c.motor_torque_Nm)
            continue
        found += 1
        th = p.flexibility_rad * np.array([1 - 1e-4, 1 + 1e-4])
        c = d.torque_curves([m], th, basis, designs["P5"])
        below, above = c.actuator_torque_Nm - c.motor_torque_Nm
        assert below > 0 > above, (p.motor, below, above)
        # at the crossover eq 9 by hand equals eq 3 at J_s
        act = d.equal_volume_actuator(m, p.flexibility_rad, basis, designs["P5"])
        x = act.limb_m / act.length_m
        G_a = x * (1 - 3 * x) * (1 - x) ** 2 / (8 * math.tan(p.flexibility_rad / 4))
        tau_a = G_a * m.fill_factor * act.depth_m * act.length_m**3 * m.B_g1_T * m.J_s_A_per_m2
        assert tau_a == pytest.approx(m.torque_capability_Nm, rel=1e-9)
        assert act.volume_m3 == pytest.approx(math.pi / 4 * m.outer_diameter_m**2
                                              * m.stack_length_m, rel=1e-12)
    assert found >= len(motors) - 1


def test_envelope_crossover_depends_on_G_m_only(motors):
    m = motors[0]
    big = replace(m, name="big", outer_diameter_m=2 * m.outer_diameter_m,
                  inner_diameter_m=2 * m.inner_diameter_m, stack_length_m=3 * m.stack_length_m)
    better = replace(m, name="better", efficiency=min(1.0, 1.1 * m.efficiency))
    cr = d.find_crossover([m, big, better])
    assert cr["big"].flexibility_rad == pytest.approx(cr[m.name].flexibility_rad, rel=1e-9)
    assert cr["better"].flexibility_rad < cr[m.name].flexibility_rad  # stronger motor
    # equal sizing term and equal k_cu B J: G_a(theta_c) = G_m (eq 3 = eq 9)
    x = d.optimal_limb_ratio()
    th = cr[m.name].flexibility_rad
    assert x * (1 - 3 * x) * (1 - x) ** 2 / (8 * math.tan(th / 4)) == pytest.approx(m.G_m)


def test_crossover_prints_degrees_and_keeps_radians(motors):
    cr = d.find_crossover(motors, paper_rad=math.radians(14))
    p = cr.points[0]
    assert f"{math.degrees(p.flexibility_rad):.1f} deg" in str(cr)
    assert "paper: 14 deg" in str(cr)
    df = cr.to_frame()
    assert np.allclose(np.degrees(df.crossover_rad), df.crossover_deg)
    assert 0 < p.flexibility_rad < math.pi


# ---------------------------------------------------------------- Fig 6 and Fig 7

def test_copper_loss_scaling_and_winding_resistance(motors):
    m = motors[2]
    act = d.equal_volume_actuator(m, math.radians(4))
    tau = 0.5 * m.torque_capability_Nm
    p1, p2 = act.copper_loss([tau, 2 * tau], RHO)
    assert p2 == pytest.approx(2 * p1, rel=1e-12)      # reluctance torque ~ i^2: P ~ tau
    q1, q2 = m.copper_loss([tau, 2 * tau], RHO)
    assert q2 == pytest.approx(4 * q1, rel=1e-12)      # motor torque ~ i: P ~ tau^2
    # the same loss from an explicit coil of N turns: I^2 R
    N = 150
    current = act.ampere_turns_for_torque(tau) / N
    wire = act.copper_area_m2 / N
    R = RHO * N * act.mean_turn_m / wire
    assert current**2 * R == pytest.approx(p1, rel=1e-12)
    # a smaller gap needs fewer ampere-turns: loss ~ g_nom^2 at fixed torque
    act2 = act.with_flexibility(math.radians(2))
    ratio = (math.tan(math.radians(1)) / math.tan(math.radians(0.5))) ** 2
    assert act.copper_loss(tau, RHO) / act2.copper_loss(tau, RHO) == pytest.approx(ratio)


def test_fig6_actuator_loses_less_at_the_motor_torque_for_small_flexibility(motors):
    c = d.copper_loss_curves(motors, [math.radians(2), math.radians(4)], RHO, 20)
    for name, g in c.groupby("motor"):
        top = g[g.torque_Nm == g.torque_Nm.max()]
        mot = top[top.machine == "motor"].copper_loss_W.iloc[0]
        assert np.all(top[top.machine == "actuator"].copper_loss_W < mot), name


def test_fig7_gears_each_motor_to_P5(motors, designs):
    p5 = designs["P5"]
    c = d.acceleration_curves(motors, p5, RHO, 30)
    for m in motors:
        g = c[c.name == m.name]
        G = g.gear_ratio.iloc[0]
        assert G * m.torque_capability_Nm == pytest.approx(11.3)   # Table I, P5 at 0 deg
        last = g.iloc[-1]
        assert last.torque_Nm == pytest.approx(11.3)
        assert last.acceleration_rad_per_s2 == pytest.approx(
            m.torque_capability_Nm**2 / (11.3 * m.rotor_inertia_kgm2), rel=1e-12)
        assert last.copper_loss_W == pytest.approx(
            float(m.copper_loss(m.torque_capability_Nm, RHO)), rel=1e-12)
    a = c[c.machine == "actuator"].iloc[-1]
    assert a.acceleration_rad_per_s2 == pytest.approx(11.3 / 0.0020598, rel=1e-12)


# ---------------------------------------------------------------- errors

@pytest.mark.parametrize("kw,field", [
    ({"flexibility_rad": 0.0}, "flexibility_rad"),
    ({"flexibility_rad": -0.1}, "flexibility_rad"),
    ({"flexibility_rad": 4.0}, "flexibility_rad"),
    ({"limb_m": 0.05 / 3}, "limb_m"),
    ({"limb_m": 0.02}, "limb_m"),
    ({"length_m": -0.05}, "length_m"),
    ({"depth_m": 0.0}, "depth_m"),
    ({"fill_factor": 1.2}, "fill_factor"),
])
def test_unphysical_actuator_inputs(kw, field):
    base = {"name": "x", "length_m": 0.05, "height_m": 0.04, "depth_m": 0.01, "limb_m": 0.01,
            "flexibility_rad": 0.157, "fill_factor": 0.5}
    with pytest.raises(ConfigError, match=field) as e:
        d.Actuator(**(base | kw))
    assert "\n" not in str(e.value)


def test_unphysical_function_inputs(motors):
    with pytest.raises(ConfigError, match="flexibility_rad"):
        d.nominal_gap(0.05, 0.0)
    with pytest.raises(ConfigError, match="flexibility_rad"):
        d.actuator_torque_coefficient(0.136, np.array([0.1, -0.1]))
    with pytest.raises(ConfigError, match="inner_diameter_m"):
        replace(motors[0], inner_diameter_m=motors[0].outer_diameter_m)
    with pytest.raises(ConfigError, match="basis"):
        d.equal_volume_actuator(motors[0], 0.1, basis="sideways")
    with pytest.raises(ConfigError, match="torque_at_0_Nm"):
        d.Actuator.from_table("x", 0.05, 0.04, 0.01, 0.157, 50.0, 250e3, 0.5)


def _edit_csv(src, dst, row, col, value):
    lines = src.read_text().splitlines()
    hdr = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    cols = lines[hdr].split(",")
    cells = lines[row].split(",")
    cells[cols.index(col)] = value
    lines[row] = ",".join(cells)
    dst.write_text("\n".join(lines) + "\n")
    return row + 1  # 1-based line number


@pytest.mark.parametrize("col,value,msg", [
    ("outer_diameter_m", "-0.05", "outer_diameter_m: must be > 0"),
    ("stack_length_m", "abc", "column 'stack_length_m': expected a number, got 'abc'"),
    ("efficiency", "1.5", "efficiency: must lie in (0, 1]"),
    ("inner_diameter_m", "0.2", "inner_diameter_m"),
])
def test_bad_motor_csv_names_file_line_and_column(tmp_path, col, value, msg):
    f = tmp_path / "motors.csv"
    src = data_path("motors.csv")
    hdr = next(i for i, ln in enumerate(src.read_text().splitlines()) if not ln.startswith("#"))
    line = _edit_csv(src, f, hdr + 2, col, value)
    with pytest.raises(DataError) as e:
        d.load_motors(f)
    s = str(e.value)
    assert f"{f}: row {line} (" in s and msg in s and "\n" not in s


@pytest.mark.parametrize("col,value,msg", [
    ("length_m", "-0.086", "length_m: must be > 0"),
    ("flexibility_rad", "0", "flexibility_rad"),
    ("normal_stress_at_0_Pa", "1000", "torque_at_0_Nm / normal_stress_at_0_Pa"),
])
def test_bad_design_csv_names_file_line_and_column(tmp_path, col, value, msg):
    f = tmp_path / "designs.csv"
    src = data_path("table1.csv")
    hdr = next(i for i, ln in enumerate(src.read_text().splitlines()) if not ln.startswith("#"))
    line = _edit_csv(src, f, hdr + 4, col, value)
    with pytest.raises(DataError) as e:
        d.load_designs(f)
    s = str(e.value)
    assert f"row {line} (P4)" in s and msg in s and "\n" not in s


def test_design_csv_with_limb_at_a_third_of_L(tmp_path):
    df = pd.read_csv(data_path("table1.csv"), comment="#")
    df["limb_m"] = df.length_m / 3
    f = tmp_path / "designs.csv"
    df.to_csv(f, index=False)
    with pytest.raises(DataError, match=r"row 2 \(P1\): limb_m: .* must be < length_m/3"):
        d.load_designs(f)


def test_missing_column(tmp_path):
    df = pd.read_csv(data_path("motors.csv"), comment="#").drop(columns="a_r")
    f = tmp_path / "m.csv"
    df.to_csv(f, index=False)
    with pytest.raises(DataError, match="missing column 'a_r'"):
        d.load_motors(f)


# ---------------------------------------------------------------- CLI

def test_cli_writes_every_figure_and_the_crossover_lies_on_the_curves(tmp_path, capsys):
    out = tmp_path / "sizing"
    assert cli.main(["design", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "deg" in printed and "paper: 14 deg" in printed
    for stem in ("fig5_torque_vs_flexibility", "fig6_copper_loss_vs_torque",
                 "fig7_acceleration_vs_copper_loss"):
        assert (out / f"{stem}.csv").is_file() and (out / f"{stem}.png").stat().st_size > 1000
    fig5 = pd.read_csv(out / "fig5_torque_vs_flexibility.csv")
    cross = pd.read_csv(out / "crossover.csv")
    assert {"flexibility_rad", "actuator_torque_Nm", "motor_torque_Nm"} <= set(fig5.columns)
    for _, r in cross.dropna(subset=["crossover_rad"]).iterrows():
        g = fig5[(fig5.basis == r.basis) & (fig5.motor == r.motor)]
        diff = (g.actuator_torque_Nm - g.motor_torque_Nm).to_numpy()
        k = np.flatnonzero(np.diff(np.sign(diff)))[0]
        th = g.flexibility_rad.to_numpy()
        assert th[k] <= r.crossover_rad <= th[k + 1]
    t1 = pd.read_csv(out / "table1_derived.csv")
    assert np.allclose(t1.torque_eq9_Nm, t1.torque_at_0_Nm)
    # no overwrite without --force; with --force it is replaced
    assert cli.main(["design", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert cli.main(["design", "--out", str(out), "--force"]) == 0


def test_cli_bad_input_exit_2_one_line_no_output(tmp_path, capsys):
    f = tmp_path / "motors.csv"
    src = data_path("motors.csv")
    hdr = next(i for i, ln in enumerate(src.read_text().splitlines()) if not ln.startswith("#"))
    _edit_csv(src, f, hdr + 1, "outer_diameter_m", "-1")
    out = tmp_path / "sizing"
    assert cli.main(["design", "--out", str(out), "--motors", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "outer_diameter_m" in err and str(f) in err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["motors.csv"]


def test_settings_reference_must_be_a_design(tmp_path):
    s = data_path("design.toml").read_text().replace('"P5"', '"P42"')
    f = tmp_path / "design.toml"
    f.write_text(s)
    with pytest.raises(ConfigError, match="reference_design 'P42'"):
        d.run_design(tmp_path / "out", settings=f)
    assert not (tmp_path / "out").exists()
