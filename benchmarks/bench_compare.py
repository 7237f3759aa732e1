"""Comparison speed: the default `spinectl compare` wall time and sweep throughput.

1. ``spinectl compare --out DIR`` with the shipped default spec, as a user runs it
   (a fresh process), twice:

   * cold: empty compile and result caches (first-time C compilation of every
     closed-loop chunk and the gain-schedule designs included), target <= 120 s on
     2 cores;
   * warm compile cache, empty result cache (what a changed spec costs);
   * warm: both caches warm (the report alone, and the runs never cached: those
     "not run" as too slow), target <= 10 s.

   Each prints the number of runs (ok / failed / not run) and of NMPC samples (calls
   of the Python-side controllers).

2. Sweep throughput (scenarios per second, compile cache warm, result cache empty)
   of a fixed sweep of the two fixed-gain PI controllers on 17 Fig 16 / Table III
   scenarios (4 s simulated each, 34 runs): in this process, and with 1 and 2 local
   worker processes (their start-up included); ratios against the in-process run and
   2 workers against 1.

The machine may be shared with other work: the load average is printed with every
figure.

Usage: ``python benchmarks/bench_compare.py [--skip-default] [--repeat 1]``
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from spinectl import sweep

ROOT = Path(__file__).resolve().parents[1]

THROUGHPUT_SPEC = """
[sweep]
name = "throughput"
[controllers]
include = ["pi-current", "pi-torque"]
[[scenarios]]
kind = "fig16"
duration_s = 4.0
vary.step_deg = [0.5, 1, 1.5, 2, 2.5, 3, 3.5, 4]
[[scenarios]]
kind = "table3"
duration_s = 4.0
vary.angle_deg = [0, 0.5, 1, 1.5, 2, 2.5, 3, 3.5, 4]
"""
DURATION_S = 4.0


def load() -> str:
    try:
        return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return "load average n/a"


def counts(out: Path) -> str:
    """Runs by status and NMPC samples of a written report."""
    import pandas as pd
    runs = pd.read_csv(out / "runs.csv")
    by = runs["status"].value_counts().to_dict()
    st = out / "solve_times.csv"
    calls = len(pd.read_csv(st)) if st.exists() else 0
    per = (pd.read_csv(st).groupby("controller").size().to_dict() if calls else {})
    return (f"{len(runs)} runs ({', '.join(f'{v} {k}' for k, v in by.items())}), "
            f"{calls} NMPC samples {per}")


def compare_cli(out: Path, cache_root: Path, result_cache: Path) -> float:
    """Wall time of one `spinectl compare` process; prints its CPU time (itself and its
    worker processes) and what that CPU time would take on otherwise idle cores."""
    env = {**os.environ, "SPINECTL_CACHE": str(cache_root)}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).strip(os.pathsep)
    cmd = [sys.executable, "-m", "spinectl.cli", "compare", "--out", str(out), "--force",
           "--quiet", "--cache", str(result_cache)]
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"spinectl compare failed:\n{r.stderr[-3000:]}")
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    last = [ln for ln in r.stdout.splitlines() if ln.startswith("SweepResult")]
    print(f"    {last[0] if last else r.stdout.strip()}")
    print(f"    {counts(out)}")
    print(f"    CPU {cpu:.1f} s (this process and its workers) = {cpu / wall:.2f} cores busy on "
          f"average over the wall time")
    return wall


def bench_default(tmp: Path, repeat: int) -> None:
    print(f"default compare ({sweep.load_spec().name}: "
          f"{len(sweep.expand(sweep.load_spec()).tasks)} runs), {os.cpu_count()} cores")
    for k in range(repeat):
        cache = tmp / f"cold{k}"
        print(f"  cold (empty compile + result caches), {load()}")
        cold = compare_cli(tmp / "report", cache, cache / "sweeps")
        print(f"    wall {cold:.1f} s   (target <= 120 s on 2 cores: "
              f"{'met' if cold <= 120 else 'NOT met'})")
        print(f"  warm compile cache, empty result cache, {load()}")
        warm = compare_cli(tmp / "report", cache, tmp / f"results{k}")
        print(f"    wall {warm:.1f} s   ({cold / warm:.2f}x faster than cold)")
        print(f"  both caches warm, {load()}")
        again = compare_cli(tmp / "report", cache, tmp / f"results{k}")
        print(f"    wall {again:.1f} s   (target <= 10 s: {'met' if again <= 10 else 'NOT met'})")


def bench_throughput(tmp: Path) -> None:
    spec_path = tmp / "throughput.toml"
    spec_path.write_text(THROUGHPUT_SPEC)
    spec = sweep.load_spec(spec_path)
    n = len(sweep.expand(spec).tasks)
    sweep.run_sweep(spec, workers=1, cache=tmp / "warmup", progress=False)  # compile once
    rates = {}
    runs = [("in-process", lambda: sweep.SerialExecutor()),
            ("1 worker process", lambda: sweep.ProcessExecutor(1)),
            ("2 worker processes", lambda: sweep.ProcessExecutor(2))]
    print(f"sweep throughput: {n} runs of {DURATION_S:g} s simulated (10 kHz plant), result "
          "cache empty")
    for label, make in runs:
        ex = make()
        try:
            t0 = time.perf_counter()
            res = sweep.run_sweep(spec, cache=tmp / f"tp-{label}", progress=False, executor=ex)
            wall = time.perf_counter() - t0
        finally:
            ex.close()
        assert len(res.computed) == n
        rates[label] = n / wall
        print(f"  {label:<20} {wall:6.2f} s  {rates[label]:6.2f} scenarios/s  "
              f"({n * DURATION_S / wall:6.1f} s simulated per s)  {load()}")
    base = rates["in-process"]
    print(f"  ratio 1 worker / in-process {rates['1 worker process'] / base:.2f}, "
          f"2 workers / in-process {rates['2 worker processes'] / base:.2f}, "
          f"2 workers / 1 worker {rates['2 worker processes'] / rates['1 worker process']:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-default", action="store_true", help="only the throughput part")
    ap.add_argument("--repeat", type=int, default=1, help="cold/warm default runs")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-compare-"))
    try:
        if not a.skip_default:
            bench_default(tmp, a.repeat)
        bench_throughput(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
