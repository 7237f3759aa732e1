"""Signals to a running `spinectl compare`: SIGINT and SIGTERM stop the whole sweep at
once (workers terminated, no half-written report or temporary folder left, exit
130 / 143); after SIGKILL of the parent its workers leave by themselves."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# long enough that the sweep is still running when the signal arrives; the workers are
# first busy designing controllers (gain schedules, NMPC), which must not delay the stop
BUILDING = """
[sweep]
name = "signals"
seeds = [0]
max_points = 200

[controllers]
include = ["pi-current-sched", "pi-torque-sched", "nmpc"]

[[scenarios]]
kind = "fig16"
duration_s = 4.0
t_step_s = 0.1
vary.step_deg = [1, 2, 3]
"""

# quick to run (every run of it is cached before its report is interrupted)
SPEC = """
[sweep]
name = "signals"
seeds = [0, 1, 2]
max_points = 200

[controllers]
include = ["pi-current", "pi-torque"]

[[scenarios]]
kind = "fig16"
duration_s = 1.0
t_step_s = 0.1
vary.step_deg = [1, 2, 3]
"""

pytestmark = pytest.mark.skipif(not Path("/proc/self/task").exists(),
                                reason="reads the process tree from Linux /proc")


def _children(pid):
    """Process ids of the descendants of ``pid`` (from /proc)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for f in Path(f"/proc/{p}/task").glob("*/children"):
            try:
                kids = [int(c) for c in f.read_text().split()]
            except OSError:
                continue
            out += kids
            todo += kids
    return out


def _alive(pid):
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has exited


def _workers(pid):
    """The sweep's worker processes (spawned Python children; not the resource tracker)."""
    out = []
    for c in _children(pid):
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(b"spawn_main" in a for a in cmd):
            out.append(c)
    return out


def _start(tmp_path, out="out", text=BUILDING):
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    cmd = [sys.executable, "-m", "spinectl.cli", "compare", "--spec", str(spec), "--out",
           str(tmp_path / out), "--cache", str(tmp_path / "cache"), "--workers", "2", "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)


def _wait_for_workers(proc, n=2, timeout=120):
    end = time.time() + timeout
    while time.time() < end and proc.poll() is None:
        w = _workers(proc.pid)
        if len(w) >= n:
            time.sleep(1.0)  # the workers are importing and building controllers now
            return _workers(proc.pid)
        time.sleep(0.05)
    raise AssertionError(f"no workers started: {proc.stderr.read().decode()[-2000:]}")


def _hidden(tmp_path):
    """Hidden (temporary, half-written) files and folders under ``tmp_path``."""
    return sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob(".*"))


@pytest.mark.slow
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_the_sweep_at_once_and_leaves_nothing(tmp_path, sig, code):
    proc = _start(tmp_path)
    try:
        workers = _wait_for_workers(proc)
        t0 = time.perf_counter()
        proc.send_signal(sig)  # to the main process only, as `kill -INT <pid>` does
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pytest.fail(f"still running 10 s after {sig.name}")
        dt = time.perf_counter() - t0
        err = proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert dt < 2.0, f"{sig.name}: stopped after {dt:.2f} s"
    assert proc.returncode == code, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    left = [w for w in workers if _alive(w)]
    assert not left, f"workers {left} survived the sweep"
    assert not (tmp_path / "out").exists()
    assert _hidden(tmp_path) == []


@pytest.mark.slow
def test_sigterm_while_the_report_is_written_removes_its_temporary_folder(tmp_path):
    """With every run cached the report starts at once: SIGTERM while its hidden temporary
    folder is being filled removes that folder."""
    first = _start(tmp_path, out="first", text=SPEC)
    first.wait(timeout=600)
    assert first.returncode == 0, first.stderr.read().decode()[-2000:]
    proc = _start(tmp_path, out="out", text=SPEC)
    try:
        end = time.time() + 120
        while time.time() < end and proc.poll() is None:
            if any(p.name.startswith(".out.") for p in tmp_path.iterdir()):
                break
            time.sleep(0.005)
        else:
            pytest.skip("the report was written before it could be interrupted")
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if proc.returncode == 0:  # it finished between seeing the folder and the signal
        assert (tmp_path / "out" / "index.html").exists() and _hidden(tmp_path) == []
        pytest.skip("the report was written before the signal arrived")
    assert proc.returncode == 143
    assert not (tmp_path / "out").exists()
    assert _hidden(tmp_path) == []


@pytest.mark.slow
def test_workers_leave_when_their_parent_is_killed(tmp_path):
    proc, workers = _start(tmp_path), []
    try:
        workers = _wait_for_workers(proc)
        proc.kill()  # SIGKILL: the parent cannot clean up
        proc.wait()
        end = time.time() + 5
        while time.time() < end and any(_alive(w) for w in workers):
            time.sleep(0.05)
        left = [w for w in workers if _alive(w)]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for w in workers:
            if _alive(w):
                os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their parent by 5 s"


def test_worker_set_up_runs_before_any_heavy_import():
    """A spawned worker runs its initializer (which watches the parent) after importing
    only what the initializer's module needs: if that pulled in CasADi or SciPy, a worker
    whose parent is killed while it imports would outlive it by the whole import."""
    import pickle

    from spinectl.sweep._executors import ProcessExecutor
    ex = ProcessExecutor(workers=1)
    try:
        blob = pickle.dumps(ex.pool._initializer)
    finally:
        ex.pool.shutdown()
    code = ("import pickle, sys; pickle.loads(sys.stdin.buffer.read()); "
            "print(sorted({'casadi', 'scipy', 'numpy', 'pandas'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], input=blob, capture_output=True,
                         check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.stdout.decode().strip() == "[]", out.stdout.decode()



LATE_FINALIZER = """
import multiprocessing, sys
from multiprocessing import resource_tracker
from spinectl import _signals
lock = multiprocessing.get_context("spawn").Lock()  # registered with the resource tracker
assert _signals._tracker_pid() is not None, "no resource tracker started"
name = lock._semlock.name
_signals._release_pools()
# a finalizer already under way in another thread when the pools were released (a
# pool's thread dropping its queue's semaphore) ends by telling the tracker
resource_tracker.unregister(name, "semaphore")
print(len(_signals.descendants()))
"""


def test_a_finalizer_after_the_pools_are_released_is_quiet(tmp_path):
    """A semaphore's finalizer that finishes after the stop released the pools (in the
    sweep, a pool's thread drops its queues at any moment) writes nowhere and starts no
    new tracker: no traceback of a closed descriptor, no process left behind."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    r = subprocess.run([sys.executable, "-c", LATE_FINALIZER], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert r.stdout.split() == ["0"], "a resource tracker was started again"
