"""Output files: refused without --force, atomic, usual permissions."""

import io as _io
import os
import stat

import numpy as np
import pandas as pd
import pytest

from spinectl import io
from spinectl.errors import OutputExistsError


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.csv"

    def fail(p):
        p.write_text("half")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        io.atomic_write(target, fail)
    assert list(tmp_path.iterdir()) == []


def test_refuses_overwrite_without_force(tmp_path):
    target = tmp_path / "out.txt"
    io.write_text(target, "one")
    with pytest.raises(OutputExistsError, match="pass `force=True` to overwrite"):
        io.write_text(target, "two")
    io.write_text(target, "two", force=True)
    assert target.read_text() == "two"


def test_mode_follows_umask(tmp_path):
    old = os.umask(0o022)
    try:
        f = io.write_text(tmp_path / "a.txt", "x")
        assert stat.S_IMODE(f.stat().st_mode) == 0o644
    finally:
        os.umask(old)


def test_output_dir_is_atomic(tmp_path):
    target = tmp_path / "report"
    with pytest.raises(ValueError), io.output_dir(target) as d:
        (d / "index.html").write_text("partial")
        raise ValueError("fail midway")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    with io.output_dir(target) as d:
        (d / "index.html").write_text("done")
    assert (target / "index.html").read_text() == "done"
    with pytest.raises(OutputExistsError), io.output_dir(target):
        pass


def test_csv_bytes_round_trips_to_seven_significant_digits():
    df = pd.DataFrame({"t_s": np.arange(4) * 1e-4, "theta1_rad": [1 / 3, -2e-9, 7.0, np.nan]})
    text = io.csv_bytes(df)
    assert text.splitlines()[0] == b"t_s,theta1_rad"
    back = pd.read_csv(_io.BytesIO(text))
    assert list(back.columns) == list(df.columns)
    np.testing.assert_allclose(back.to_numpy(), df.to_numpy(), rtol=5e-7, equal_nan=True)
    assert back["theta1_rad"].iloc[0] != df["theta1_rad"].iloc[0]  # 7 digits, not 17


def _bad_cell_csv(tmp_path, name, header, rows, col, bad_row):
    """A CSV with two comment lines and a blank line before the header, whose data row
    ``bad_row`` (0-based) holds 'x1' in column ``col``; returns (path, its file line)."""
    cols = header.split(",")
    rows = [r.split(",") for r in rows]
    rows[bad_row][cols.index(col)] = "x1"
    f = tmp_path / name
    f.write_text("# a comment\n#\n\n" + header + "\n" + "\n".join(",".join(r) for r in rows)
                 + "\n")
    return f, 5 + bad_row


def _readers():
    from identification.data import read_flux_csv
    from spinectl import scenarios
    from spinectl.design import load_motors
    from spinectl.gains import read_schedule
    from spinectl.io import data_path
    from spinectl.lookup import TorqueTable

    motors = [ln for ln in data_path("motors.csv").read_text().splitlines()
              if ln and not ln.startswith("#")]
    yield "torque table", lambda f: TorqueTable.from_csv(f), "t.csv", \
        "theta_rad,torque_Nm_per_A2", ["-0.07,1e-3", "0,2e-3", "0.07,3e-3"], "torque_Nm_per_A2"
    yield "scenario", lambda f: scenarios.from_csv(f, 5), "s.csv", \
        "t_s,theta_ref5_rad", ["0,0", "0.1,0.01", "0.2,0.02"], "theta_ref5_rad"
    yield "gain schedule", lambda f: read_schedule(f, "current"), "g.csv", \
        "joint,load_kg,theta_rad,outer_kp,outer_ki,inner_kp,inner_ki", \
        ["1,0,0,1,1,1,1", "2,0,0,1,1,1,1", "3,0,0,1,1,1,1"], "inner_ki"
    yield "motor table", lambda f: load_motors(f), "m.csv", motors[0], motors[1:], "a_r"
    yield "flux data", lambda f: read_flux_csv(f), "f.csv", "theta_rad,current_A,flux_Wb", \
        ["0,1,0.01", "0,2,0.02", "0.01,1,0.011"], "flux_Wb"


@pytest.mark.parametrize("what,read,name,header,rows,col", list(_readers()),
                         ids=[r[0] for r in _readers()])
def test_one_csv_reader_names_file_row_and_column_alike(tmp_path, what, read, name, header,
                                                         rows, col):
    """Every CSV the package reads goes through one reader: a cell that is no number is
    named the same way everywhere, with its line in the file (comments and blank lines
    counted) and its column."""
    from spinectl.errors import DataError

    f, line = _bad_cell_csv(tmp_path, name, header, rows, col, bad_row=1)
    with pytest.raises(DataError) as e:
        read(f)
    msg = str(e.value)
    assert msg.startswith(f"{f}: row {line}") and f"column '{col}'" in msg, msg
    assert "expected a number, got 'x1'" in msg and "\n" not in msg
