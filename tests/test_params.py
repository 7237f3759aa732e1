"""Parameter files: the default loads, bad files give one-line errors naming the field."""

import re
import subprocess
import sys

import numpy as np
import pytest

from spinectl import cli
from spinectl.errors import ConfigError
from spinectl.params import data_path, load_params

DEFAULT = data_path("spine_p1.toml").read_text()


def test_default_holds_design_values():
    p = load_params()
    m = p.mechanics
    assert (p.n, m.module_mass_kg, m.link_length_m, m.com_distance_m) == (5, 0.31, 0.042, 0.02208)
    assert m.joint_limit_rad == pytest.approx(np.deg2rad(4.5))
    assert m.inertia_com_kgm2 == pytest.approx(3.149e-4 - 0.31 * 0.02208**2)
    assert p.flux.alpha == (2.5242, -1.1867, 0.1599)
    assert p.electrical.bus_voltage_V == 47.6
    # every value line of the default file says where it comes from
    for line in DEFAULT.splitlines():
        if "=" in line and not line.lstrip().startswith("#") and not line.startswith("name"):
            if line.split("=")[0].strip() in ("alpha", "beta"):
                continue
            assert re.search(r"#\s*(sourced|derived|assumed)", line), line


def variant(tmp_path, old, new):
    assert old in DEFAULT
    f = tmp_path / "spine.toml"
    f.write_text(DEFAULT.replace(old, new, 1))
    return f


@pytest.mark.parametrize("old,new,field", [
    ("module_mass_kg = 0.31", "module_mass_kg = -0.31", "mechanics.module_mass_kg"),
    ("module_mass_kg = 0.31", "", "mechanics.module_mass_kg"),
    ("joints = 5", 'joints = "five"', "mechanics.joints"),
    ("coil_resistance_ohm = 2.5", "coil_resistance_ohm = 0", "electrical.coil_resistance_ohm"),
    ("joint_limit_rad = 0.07853981634", "joint_limit_rad = 0.1", "mechanics.joint_limit_rad"),
    ("springs_Nm_per_rad = [9.0, 7.0, 5.0, 4.0, 2.0]", "springs_Nm_per_rad = [9.0, 7.0]",
     "mechanics.springs_Nm_per_rad"),
    ("alpha = [2.5242, -1.1867, 0.1599]", "alpha = [2.5242, -1.1867]", "flux.alpha"),
    ("outer_dt_s = 1e-3", "outer_dt_s = 1.5e-4", "timing.outer_dt_s"),
])
def test_bad_field_is_named(tmp_path, old, new, field):
    f = variant(tmp_path, old, new)
    with pytest.raises(ConfigError) as e:
        load_params(f)
    msg = str(e.value)
    assert field in msg and str(f) in msg and "\n" not in msg


def test_not_toml(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text("[mechanics\njoints = 5")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_params(f)


def test_perturbed_copy_is_validated():
    p = load_params()
    assert p.with_(coil_resistance_ohm=3.0).electrical.coil_resistance_ohm == 3.0
    with pytest.raises(ConfigError, match="coil_resistance_ohm"):
        p.with_(coil_resistance_ohm=-1.0)


def test_cli_one_line_error_and_exit_2(tmp_path, capsys):
    f = variant(tmp_path, "module_mass_kg = 0.31", "module_mass_kg = -0.31")
    out = tmp_path / "run.csv"
    assert cli.main(["simulate", "--params", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "module_mass_kg" in err
    assert not out.exists()


def test_cli_subprocess_no_traceback(tmp_path):
    f = variant(tmp_path, "bus_voltage_V = 47.6", "bus_voltage_V = nan")
    r = subprocess.run([sys.executable, "-m", "spinectl.cli", "simulate", "--params", str(f)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "bus_voltage_V" in r.stderr


def test_cli_simulate_writes_csv_and_refuses_overwrite(tmp_path, capsys):
    out = tmp_path / "fig9.csv"
    assert cli.main(["simulate", "--scenario", "fig9", "--duration", "0.2", "--out",
                     str(out)]) == 0
    import pandas as pd
    df = pd.read_csv(out)
    assert {"t_s", "theta1_rad", "i_left1_A", "contact1"} <= set(df.columns)
    assert cli.main(["simulate", "--duration", "0.1", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err


def test_every_command_is_registered_by_its_module():
    ap = cli.parser()  # imports every command's module
    sub = next(a for a in ap._actions if a.dest == "command")
    assert set(cli.COMMANDS) | {"simulate"} <= set(sub.choices)
    for cmd in cli.COMMANDS:
        assert sub.choices[cmd].get_default("func") is not None, cmd


def test_every_command_parses_its_help(capsys):
    for cmd in cli.COMMANDS:
        with pytest.raises(SystemExit) as e:
            cli.main([cmd, "--help"])
        assert e.value.code == 0
        assert cmd in capsys.readouterr().out
