"""The configuration schema: one validator built from the records' fields."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from spinectl.config import check, parse, setting, show
from spinectl.errors import ConfigError
from spinectl.params import MPCSettings, load_params


@dataclass(frozen=True)
class Rec:
    n: int = setting(ge=1)
    gain: float = setting(gt=0)
    springs: tuple[float, ...] = setting(ge=0, per_joint=True)
    kp: tuple[float, ...] | None = setting(None, ge=0, per_joint=True, scalar_ok=True)
    mode: str = setting("a", choices=("a", "b"))
    flag: bool = setting(False)


GOOD = {"n": 2, "gain": 1.5, "springs": [1, 2]}


def err(table, joints=2) -> str:
    with pytest.raises(ConfigError) as e:
        parse(Rec, table, "f.toml", "sec", joints=joints)
    msg = str(e.value)
    assert msg.startswith("f.toml: ") and "\n" not in msg
    return msg


def test_a_good_table_is_typed_and_broadcast():
    r = parse(Rec, {**GOOD, "kp": 3}, "f.toml", "sec", joints=2)
    assert r.springs == (1.0, 2.0) and isinstance(r.springs[0], float)
    assert r.kp == (3.0, 3.0) and r.mode == "a" and r.flag is False


@pytest.mark.parametrize("change, expect", [
    ({"gian": 1.0}, "field 'sec.gian': unknown (did you mean 'gain'?)"),
    ({"zzz": 1.0}, "unknown (expected one of n, gain, springs, kp, mode, flag)"),
    ({"gain": 0.0}, "field 'sec.gain': expected a number > 0, got 0.0"),
    ({"gain": float("nan")}, "field 'sec.gain': expected a finite number > 0, got nan"),
    ({"gain": "2"}, "field 'sec.gain': expected a number > 0, got '2'"),
    ({"gain": True}, "expected a number > 0, got true"),
    ({"n": 1.0}, "field 'sec.n': expected an integer >= 1, got 1.0"),
    ({"springs": [1, float("nan")]}, "element 2 of [1, nan]: expected a number >= 0, got nan"),
    ({"springs": [1, -1]}, "element 2 of [1, -1]: expected a number >= 0, got -1"),
    ({"springs": [1, 2, 3]}, "expected 2 numbers (one per joint), each >= 0, got 3 values"),
    ({"springs": 4}, "field 'sec.springs': expected 2 numbers (one per joint)"),
    ({"kp": [1, 2, 3]}, "expected one number or 2 numbers (one per joint)"),
    ({"mode": "c"}, "field 'sec.mode': expected one of 'a', 'b', got 'c'"),
    ({"flag": 1}, "field 'sec.flag': expected true or false, got 1"),
])
def test_every_bad_value_is_one_line_naming_the_field(change, expect):
    assert expect in err({**GOOD, **change})


def test_missing_required_field_is_named():
    assert "missing field 'sec.gain'" in err({"n": 2, "springs": [1, 2]})


@dataclass(frozen=True)
class Checked(Rec):
    """A record that checks itself when built, as the settings records do."""

    def __post_init__(self):
        check(self, "sec")
        if self.n > len(self.springs):
            raise ConfigError(f"field 'sec.n': expected at most one joint per spring, "
                              f"got {self.n}")


def test_a_record_built_in_code_is_refused_as_the_file_is():
    with pytest.raises(ConfigError) as built:
        Checked(n=2, gain=0.0, springs=(1.0, 2.0))
    assert str(built.value) == "field 'sec.gain': expected a number > 0, got 0.0"
    with pytest.raises(ConfigError) as read:
        parse(Checked, {**GOOD, "gain": 0.0}, "f.toml", "sec", joints=2)
    assert str(read.value) == f"f.toml: {built.value}"
    with pytest.raises(ConfigError, match="expected an integer >= 1, got 0"):
        Checked(n=0, gain=1.0, springs=(1.0,))
    assert Checked(n=1, gain=1.0, springs=(0.0,), kp=5.0).kp == 5.0  # stored as given


def test_the_file_is_named_in_a_record_s_own_check():
    with pytest.raises(ConfigError) as e:
        parse(Checked, {"n": 3, "gain": 1.0, "springs": [1, 2]}, "f.toml", "sec")
    assert str(e.value) == "f.toml: field 'sec.n': expected at most one joint per spring, got 3"


def test_show_gives_plain_numbers():
    import numpy as np
    assert show(np.float64("nan")) == "nan" and show(np.array([1.0, 2.0])) == "[1.0, 2.0]"


def variant(tmp_path, old, new):
    from spinectl.params import data_path
    text = data_path("spine_p1.toml").read_text()
    assert old in text
    f = tmp_path / "spine.toml"
    f.write_text(text.replace(old, new, 1))
    return f


@pytest.mark.parametrize("old, new, expect", [
    ("damping_ratio = 0.2", "damping_ratio = 0.2\ndamping_Nms_per_rads = [0, 0, 0, 0, 0]",
     "'mechanics.damping_Nms_per_rads': unknown (did you mean 'damping_Nms_per_rad'?)"),
    ("current_noise_A = 0.0", "current_noise_a = 0.0",
     "'control.current_noise_a': unknown (did you mean 'current_noise_A'?)"),
    ("springs_Nm_per_rad = [9.0, 7.0, 5.0, 4.0, 2.0]", "springs_Nm_per_rad = [nan, 7, 5, 4, 2]",
     "'mechanics.springs_Nm_per_rad': element 1"),
    ("current_kp_per_A = 0.0525", "current_kp_per_A = nan", "'control.current_kp_per_A'"),
    ("current_kp_per_A = 0.0525", "current_kp_per_A = [1, 2]",
     "'control.current_kp_per_A': expected one number or 5 numbers"),
    ("current_kp_per_A = 0.0525", 'current_kp_per_A = "fast"', "'control.current_kp_per_A'"),
    ("bus_voltage_V = 47.6", "bus_voltage_V = 1e9", "'electrical.bus_voltage_V': expected at most"),
    ("horizon = 20", "horizon = 1", "'mpc.horizon': expected an integer >= 2, got 1"),
    ('qp_solver = "hpipm-ocp"', 'qp_solver = "cplex"', "'mpc.qp_solver': expected one of"),
    ("grid_span = 0.8 ", "grid_span = [1.5, 0.72]",
     "'gains.grid_span': element 1 of [1.5, 0.72]: expected a number > 0 and < 1"),
    ("grid_span = 0.8 ", "grid_span = [0.8, 0.7, 0.6]",
     "'gains.grid_span': expected one number or 2 (one per load of loads_kg)"),
    ("alpha = [2.5242, -1.1867, 0.1599]", "alpha = [2.5242, nan, 0.1599]",
     "'flux.alpha': expected finite numbers"),
    ("flexibility_rad = 0.15707963268", "flexibility_rad = 0.1",
     "'mechanics.joint_limit_rad': expected at most geometry.flexibility_rad / 2"),
    ('name = "P1 spine, 6 modules"', 'name = "P1"\nnmae = "x"', "'nmae': unknown (did you mean"),
])
def test_parameter_file_errors_name_file_and_field(tmp_path, old, new, expect):
    f = variant(tmp_path, old, new)
    with pytest.raises(ConfigError) as e:
        load_params(f)
    msg = str(e.value)
    assert expect in msg and str(f) in msg and "\n" not in msg and "np." not in msg


def test_settings_in_code_are_checked_by_the_same_schema():
    p = load_params()
    with pytest.raises(ConfigError, match="'mechanics.springs_Nm_per_rad': element 3"):
        p.with_(springs_Nm_per_rad=(1.0, 2.0, -3.0, 4.0, 5.0))
    assert p.with_(coil_resistance_ohm=3).electrical.coil_resistance_ohm == 3.0
    with pytest.raises(ConfigError, match="'mpc.horizon'"):
        MPCSettings.from_params(p, horizon=0)
    assert MPCSettings.from_params(p, horizon=8).horizon == 8


@pytest.mark.parametrize("old, new, expect", [
    ("fill_factor = 0.5", "fill_factor = 1.5", "'actuator.fill_factor': expected a number > 0"),
    ("fill_factor = 0.5", "fill_factr = 0.5", "'actuator.fill_factr': unknown (did you mean"),
    ("torque_points = 60", "torque_points = 1", "'comparison.torque_points': expected an integer"),
    ("[copper]", "[coper]", "'coper': unknown (did you mean 'copper'?)"),
])
def test_design_settings_errors_name_file_and_field(tmp_path, old, new, expect):
    from spinectl.design import load_settings
    from spinectl.params import data_path
    text = data_path("design.toml").read_text()
    assert old in text
    f = tmp_path / "design.toml"
    f.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError) as e:
        load_settings(f)
    msg = str(e.value)
    assert expect in msg and str(f) in msg and "\n" not in msg


@pytest.mark.parametrize("change, expect", [
    ({"sweep": {"nmae": "x"}}, "field 'sweep.nmae': unknown (did you mean 'name'?)"),
    ({"sweep": {"max_points": 3}}, "field 'sweep.max_points': expected an integer >= 10, got 3"),
    ({"sweep": {"seeds": [0, "1"]}}, "field 'sweep.seeds': expected a list of integers"),
    ({"sweep": {"run_time_limit_s": float("nan")}}, "'sweep.run_time_limit_s': expected a finite"),
    ({"sensors": {"current_noise_A": -1.0}}, "'sensors.current_noise_A': expected a number >= 0"),
    ({"sensor": {}}, "'sensor': unknown (did you mean 'sensors'?)"),
])
def test_sweep_spec_errors_name_file_and_field(change, expect):
    from spinectl.sweep import parse_spec
    doc = {"scenarios": [{"kind": "fig16"}], **change}
    with pytest.raises(ConfigError) as e:
        parse_spec(doc, "spec.toml")
    msg = str(e.value)
    assert expect in msg and msg.startswith("spec.toml: ") and "\n" not in msg
