"""SIGINT, SIGTERM and SIGHUP end every command, its workers and its children within 2 s:
exit 130 / 143 / 129, one line on stderr, no process and no temporary left (the FEA's
finished solves aside, kept in the partial file its message names)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

psutil = pytest.importorskip("psutil")

pytestmark = pytest.mark.skipif(not Path("/proc/self/task").exists(),
                                reason="reads the process tree from Linux /proc")

SPEC = """
[sweep]
name = "sig"
seeds = [0]
max_points = 50

[controllers]
include = ["pi-current", "pi-torque"]

[[scenarios]]
kind = "fig16"
duration_s = 3.0
t_step_s = 0.1
vary.step_deg = [1, 2, 3]
"""


def _caught(pid: int, sig: int) -> bool:
    """Whether ``pid`` has a handler for ``sig`` (its SigCgt mask in /proc)."""
    try:
        for ln in Path(f"/proc/{pid}/status").read_text().splitlines():
            if ln.startswith("SigCgt:"):
                return bool(int(ln.split()[1], 16) >> (sig - 1) & 1)
    except OSError:
        pass
    return False


def _kids(pid: int) -> list:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def _gone(procs, timeout_s: float = 1.0) -> list:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        left = [p for p in procs if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        if not left:
            return []
        time.sleep(0.05)
    return left


def _stop(argv, tmp, sig, ready, group=False, timeout_s=120.0):
    """Start ``spinectl argv`` in ``tmp``; once ``ready(pid)`` send ``sig``; return
    (exit status, seconds to exit, stderr, the descendants it had)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen([sys.executable, "-m", "spinectl.cli", *argv], cwd=tmp,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                         start_new_session=True)
    try:
        end = time.monotonic() + timeout_s
        while not (_caught(p.pid, signal.SIGHUP) and ready(p.pid)):
            assert p.poll() is None, f"ended before the signal: {p.stderr.read()[-800:]}"
            assert time.monotonic() < end, "never got to work"
            time.sleep(0.05)
        kids = _kids(p.pid)
        t0 = time.monotonic()
        (os.killpg if group else os.kill)(p.pid, sig)
        try:
            code = p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            code = None
        took = time.monotonic() - t0
        err = p.stderr.read().decode()
        return code, took, err, kids
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _workers(n):
    return lambda pid: len([k for k in _kids(pid) if "python" in k.name().lower()]) >= n


def _after(seconds):
    t = []

    def ready(pid):
        t.append(time.monotonic())
        return t[-1] - t[0] >= seconds
    return ready


def _check(res, code, tmp, keep=()):
    got, took, err, kids = res
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert got == code, f"exit {got}: {err[-800:]}"
    assert took <= 2.0, f"took {took:.2f} s"
    assert len(lines) == 1 and "Traceback" not in err, err[-800:]
    assert not _gone(kids), "a worker or child process is left"
    hidden = [p.name for p in Path(tmp).rglob(".*") if p.name not in keep]
    assert not hidden, f"temporaries left: {hidden}"
    return lines[0]


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143),
                                      (signal.SIGHUP, 129)])
def test_gains_stops_with_its_workers(tmp_path, sig, code):
    res = _stop(["gains", "--points", "3", "--quiet", "--out", "g"], tmp_path, sig,
                _workers(2), group=sig == signal.SIGINT)
    line = _check(res, code, tmp_path)
    assert line.startswith("spinectl gains: ")
    assert not (tmp_path / "g").exists()


def test_compare_stops_on_sighup(tmp_path):
    (tmp_path / "spec.toml").write_text(SPEC)
    res = _stop(["compare", "--spec", "spec.toml", "--workers", "2", "--quiet", "--cache",
                 "cache", "--out", "r"], tmp_path, signal.SIGHUP, _workers(2))
    _check(res, 129, tmp_path)
    assert not (tmp_path / "r").exists()


def test_simulate_stops_on_sigterm(tmp_path):
    res = _stop(["simulate", "--controller", "pi-torque", "--duration", "30", "--vm",
                 "--out", "run"], tmp_path, signal.SIGTERM, _after(1.5))
    _check(res, 143, tmp_path)
    assert not (tmp_path / "run").exists()


def test_export_stops_on_sigterm_without_its_hidden_folder(tmp_path):
    def building(pid):
        return any(p.name.startswith(".ctrl.") for p in tmp_path.iterdir())
    res = _stop(["export-c", "--arch", "pi-torque", "--out", "ctrl"], tmp_path,
                signal.SIGTERM, building)
    _check(res, 143, tmp_path)
    assert not (tmp_path / "ctrl").exists()


def test_fit_stops_on_sighup(tmp_path):
    from spinectl.io import data_path

    res = _stop(["fit", str(data_path("p1_fea_flux.csv")), "--out", "c.toml"], tmp_path,
                signal.SIGHUP, _after(0.3))
    got = res[0]
    if got == 0:
        pytest.skip("the fit finished before the signal")
    _check(res, 129, tmp_path)
    assert not (tmp_path / "c.toml").exists()


def test_fea_keeps_its_finished_solves_in_the_partial_file(tmp_path):
    pytest.importorskip("ngsolve")
    partial = tmp_path / "map.csv.partial"

    def one_angle(pid):
        if not partial.exists():
            return False
        rows = [ln for ln in partial.read_text().splitlines() if not ln.startswith("#")]
        return len(rows) > 1

    res = _stop(["fea", "--angles", "9", "--currents", "2", "--jobs", "2", "--refine", "0.4",
                 "--quiet", "--out", "map.csv"], tmp_path, signal.SIGINT, one_angle, group=True)
    line = _check(res, 130, tmp_path)
    assert str(partial.name) in line and "resume" in line
    assert partial.exists() and not (tmp_path / "map.csv").exists()
