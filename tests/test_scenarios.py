"""Scenario signals and CSV time series."""

import numpy as np
import pytest

from spinectl import scenarios as scn
from spinectl import simulate as sim
from spinectl.errors import DataError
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
