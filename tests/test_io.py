"""Output files: refused without --force, atomic, usual permissions."""

import os
import stat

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
