"""Scenario signals and CSV time series."""

import numpy as np
import pytest

from spinectl import scenarios as scn
from spinectl import simulate as sim
from spinectl.errors import ConfigError, DataError
from spinectl.model import Spine
from spinectl.params import load_params

P = load_params()


def test_zero_order_hold():
    s = scn.Signal.from_arrays([0.0, 0.5], [[1.0, 2.0], [3.0, 4.0]])
    np.testing.assert_array_equal(s.sample([0.0, 0.49, 0.5, 2.0]),
                                  [[1, 2], [1, 2], [3, 4], [3, 4]])


def test_key_is_stable_and_distinguishes():
    a = scn.fig9(5, 1.0)
    assert a.key() == scn.fig9(5, 1.0).key() != scn.fig9(5, 2.0).key()


def test_csv_time_series_drives_the_model(tmp_path):
    f = tmp_path / "steps.csv"
    f.write_text("t_s,duty_left5,tau1_Nm\n0,0.0,0.0\n0.05,0.04,0.1\n")
    sc = scn.from_csv(f, 5)
    assert sc.duration_s == 0.05
    sc = scn.Scenario(sc.name, 0.2, duty=sc.duty, torque=sc.torque)
    d = sim.run(Spine(P), sc).data
    assert d["i_left5_A"].iloc[400] == 0 and d["i_left5_A"].iloc[-1] > 0.3
    assert d["theta1_rad"].iloc[-1] > 0.002 and d["i_left4_A"].abs().max() == 0


@pytest.mark.parametrize("text,match", [
    ("time,duty_left1\n0,0.1\n", "missing column 't_s'"),
    ("t_s,duty_left1\n0,0.1\n0.1,abc\n", "row 3, column 'duty_left1'"),
    ("t_s,duty_left1\n0,0.1\n0.1,1.5\n", r"row 3: duty cycles must lie in \[0, 1\]"),
    ("t_s,duty_left1\n0,0.1\n0.1,\n", "row 3, column 'duty_left1'"),
    ("t_s,foo\n0,0.1\n", "no signal columns"),
    ("t_s,tau1_Nm\n0.1,0.1\n0.0,0.2\n", "increasing times starting at 0"),
])
def test_bad_csv_names_the_problem(tmp_path, text, match):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(DataError, match=match) as e:
        scn.from_csv(f, 5)
    assert str(f) in str(e.value)


def test_constant_torque_and_duty_validate():
    with pytest.raises(DataError, match="duty"):
        scn.constant_duty(5, 1.2)
    with pytest.raises(DataError, match="finite"):
        scn.constant_torque(5, np.nan)


def test_one_registry_builds_every_named_kind_with_the_generic_options(tmp_path):
    f = tmp_path / "refs.csv"
    f.write_text("t_s,ref5_deg\n0,0\n0.1,2\n")
    kinds = {"fig16": {"step_deg": 2.0}, "table3": {"angle_deg": 1.0},
             "tip-torque": {"torque_Nm": 0.01}, "csv": {"file": str(f)}}
    assert set(kinds) == set(scn.CLOSED_LOOP)
    for kind, opts in kinds.items():
        names, any_option = scn.options(kind)
        assert not any_option and set(opts) <= set(names)
        assert set(scn.GENERIC_OPTIONS) <= set(names)
        (sc,) = scn.build(kind, 5, **opts, duration_s=0.7)
        assert sc.duration_s == 0.7 and sc.reference is not None
        assert sc.reference.width == 5
    # fig16 has no load argument: the generic option sets the tip load and the name
    (sc,) = scn.build("fig16", 5, step_deg=1.0, load_kg=0.3)
    assert sc.load_kg == 0.3 and sc.meta["load_kg"] == 0.3 and sc.name.endswith("-0.3kg")
    assert sc.key() != scn.fig16(5, step_deg=1.0).key()
    # the csv kind reads degrees: 2 deg on joint 5 from 0.1 s
    (sc,) = scn.build("csv", 5, file=str(f), load_kg=0.1)
    assert sc.load_kg == 0.1 and sc.reference.sample([0.2])[0, 4] == pytest.approx(
        np.deg2rad(2.0))
    assert scn.closed_loop("table3", 5, angle_deg=1.0) == scn.table3(5, angle_deg=1.0)
    with pytest.raises(DataError, match="unknown closed-loop scenario"):
        scn.closed_loop("fig99", 5)


# ------------------------------------------------------------------ values of a sweep spec

SPEC = """
[sweep]
name = "values"
seeds = [0]

[controllers]
include = ["pi-current"]

[[scenarios]]
kind = "{kind}"
{opts}
"""


def _expand(tmp_path, kind, opts):
    from spinectl import sweep

    p = tmp_path / "spec.toml"
    p.write_text(SPEC.format(kind=kind, opts=opts))
    return sweep.expand(sweep.load_spec(p)), p


@pytest.mark.parametrize("kind, opts, field, words", [
    ("table3", "load_kg = -5\nduration_s = 1", "scenarios[0].load_kg", ">= 0 kg"),
    ("fig16", "load_kg = -1\nduration_s = 1", "scenarios[0].load_kg", ">= 0 kg"),
    ("fig16", "vary.load_kg = [0.1, nan]\nduration_s = 1", "scenarios[0].vary.load_kg",
     "finite"),
    ("fig16", "step_deg = 1000\nduration_s = 1", "scenarios[0].step_deg", "joint range"),
    ("fig16", "vary.step_deg = [1, -5]\nduration_s = 1", "scenarios[0].vary.step_deg",
     "joint range"),
    ("table3", "angle_deg = 5\nduration_s = 1", "scenarios[0].angle_deg", "joint range"),
    ("fig16", "step_deg = nan\nduration_s = 1", "scenarios[0].step_deg", "finite"),
    ("fig16", 'step_deg = "2"\nduration_s = 1', "scenarios[0].step_deg", "finite number"),
    ("fig16", "t_step_s = 1.0\nduration_s = 0.8", "scenarios[0].t_step_s", "outside the run"),
    ("fig16", "t_step_s = -0.1\nduration_s = 0.8", "scenarios[0].t_step_s", "outside the run"),
    ("table3", "t_start_s = 2\nduration_s = 1", "scenarios[0].t_start_s", "outside the run"),
    ("tip-torque", "t_on_s = 1\nt_off_s = 2\nduration_s = 0.5", "scenarios[0].t_on_s",
     "outside the run"),
    ("fig16", "duration_s = -1", "scenarios[0].duration_s", "positive"),
    ("fig16", "duration_s = 0", "scenarios[0].duration_s", "positive"),
    ("fig16", "duration_s = nan", "scenarios[0].duration_s", "finite"),
    ("fig16", "duration_s = inf", "scenarios[0].duration_s", "finite"),
    ("fig16", "duration_s = 1e7", "scenarios[0].duration_s", "GB"),
    ("table3", "vary.duration_s = [1, 1e5]", "scenarios[0].vary.duration_s", "GB"),
])
def test_impossible_scenario_values_are_refused_naming_the_field(tmp_path, kind, opts, field,
                                                                 words):
    with pytest.raises(ConfigError) as e:
        _expand(tmp_path, kind, opts)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and f"'{field}'" in msg and words in msg, msg
    assert str(tmp_path / "spec.toml") in msg
    assert "np.float64" not in msg


def test_scenario_values_at_their_bounds_are_accepted(tmp_path):
    lim = np.rad2deg(P.mechanics.joint_limit_rad)
    plan, _ = _expand(tmp_path, "fig16", f"vary.step_deg = [{-lim * 0.999}, {lim * 0.999}]\n"
                                         "t_step_s = 0\nduration_s = 0.5\nload_kg = 0")
    assert len(plan.tasks) == 2


def test_memory_bound_counts_the_columns_a_run_logs():
    """The duration bound's memory estimate uses the width of a real run's time series."""
    from spinectl import controllers
    from spinectl.scenario_limits import series_columns

    r = controllers.run(Spine(P), scn.fig16(P.n, duration_s=0.01, t_step_s=0.0),
                        controllers.make("pi-current", P))
    assert series_columns(P.n) == r.data.shape[1]
