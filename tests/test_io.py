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
    with pytest.raises(OutputExistsError, match="--force"):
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
