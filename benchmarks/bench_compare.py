"""Comparison speed: the default `spinectl compare` wall time and sweep throughput.

1. ``spinectl compare --out DIR`` with the shipped default spec, as a user runs it
   (a fresh process, its default executor: one local worker process per core):

   * cold: empty compile and result caches (first-time C compilation of every
     closed-loop chunk and the gain-schedule designs included), target <= 180 s on
     2 cores;
   * warm compile cache, empty result cache (what a changed spec costs);
   * warm: both caches warm (the report alone, and the runs never cached: those
     "not run" as too slow, settled from the cached builds' estimates), target
     <= 10 s.

   Each prints its wall time, its CPU time (the process and its workers), the load
   average before and after, the runs by status, the wall time of the runs per group
   and per controller (summed over the runs: the workers run them side by side), the
   NMPC's estimates against its actual times, every run not run (and why), and
   whether every controller ran every Fig 16 step and Table III hold to its end.

2. Sweep throughput (scenarios per second, compile cache warm, result cache empty)
   of a fixed sweep of the two fixed-gain PI controllers on 17 Fig 16 / Table III
   scenarios (4 s simulated each, 34 runs): in this process, and with 1 and 2 local
   worker processes (their start-up included); ratios against the in-process run and
   2 workers against 1.

The machine may be shared with other work: the load average is printed with every
figure, and the figures are indicative when it is above the number of cores.

``--converged-solver sqp`` runs the default spec with the converged NMPC on that solver
(``[controllers.options.nmpc] converged_solver``): what the comparison costs once it is
the default.

Usage: ``python benchmarks/bench_compare.py [--skip-throughput] [--skip-default]
[--repeat 1] [--keep DIR] [--converged-solver NAME]``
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

import pandas as pd

from spinectl import sweep
from spinectl.io import data_path

ROOT = Path(__file__).resolve().parents[1]
COLD_TARGET_S, WARM_TARGET_S = 180.0, 10.0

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
    """The load average (1, 5 and 15 min), as printed beside every figure."""
    try:
        return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return "load average n/a"


def counts(runs: pd.DataFrame, out: Path) -> str:
    """Runs by status and NMPC samples of a written report."""
    by = runs["status"].value_counts().to_dict()
    st = out / "solve_times.csv"
    calls = pd.read_csv(st) if st.exists() else pd.DataFrame()
    per = calls.groupby("controller").size().to_dict() if len(calls) else {}
    return (f"{len(runs)} runs ({', '.join(f'{v} {k}' for k, v in by.items())}), "
            f"{len(calls)} NMPC samples {per}")


def times(runs: pd.DataFrame) -> None:
    """Wall time of the computed runs per group and per controller, and the NMPC's
    estimates beside its actual times."""
    done = runs[(runs["status"] != "not run") & (runs["source"] == "computed")]
    if not len(done):
        print("    every run from the cache")
        return
    for col in ("group", "controller"):
        s = done.groupby(col, sort=False)["wall_s"].agg(["sum", "max", "size"])
        cells = [f"{k} {v['sum']:.1f} s ({int(v['size'])} runs, longest {v['max']:.1f} s)"
                 for k, v in s.iterrows()]
        print(f"    run wall time per {col}: " + "; ".join(cells))
    if "estimated_s" in runs:
        py = done[done["estimated_s"].notna()]
        for c, d in py.groupby("controller", sort=False):
            ratio = (d["wall_s"] / d["estimated_s"]).median()
            print(f"    {c}: estimated {d['estimated_s'].sum():.1f} s, took "
                  f"{d['wall_s'].sum():.1f} s over {len(d)} runs (median wall/estimate "
                  f"{ratio:.2f})")


def not_run(runs: pd.DataFrame) -> None:
    """Every run not run or failed, one line each."""
    bad = runs[runs["status"] != "ok"]
    print(f"    not ok: {len(bad)} runs" + (":" if len(bad) else ""))
    for _, r in bad.iterrows():
        print(f"      {r['status']:8} {r['controller']:18} {r['scenario']:36} {r['group']:18} "
              f"{r['error']}")


def coverage(runs: pd.DataFrame) -> None:
    """Per controller, how many of the Fig 16 steps (1-4 deg) and Table III holds
    (0-4 deg) it ran to the end."""
    nom = runs[(runs["perturbation"] == "nominal") & (runs["status"] == "ok")]
    fig = nom[nom["group"] == "Fig 16 steps"]
    t3 = nom[nom["group"] == "Table III holds"]
    cells = []
    for c in runs["controller"].unique():
        f = sorted(fig.loc[fig["controller"] == c, "angle_deg"].astype(float).unique())
        t = sorted(t3.loc[t3["controller"] == c, "angle_deg"].astype(float).unique())
        cells.append(f"{c} steps {[f'{x:g}' for x in f]} holds {[f'{x:g}' for x in t]}")
    print("    ran to the end: " + "; ".join(cells))


def compare_cli(out: Path, cache_root: Path, result_cache: Path,
                spec: Path | None = None) -> tuple[float, float]:
    """One `spinectl compare` process (the default spec, or ``spec``): prints what it
    did; returns its wall time and CPU time (itself and its worker processes) [s]."""
    env = {**os.environ, "SPINECTL_CACHE": str(cache_root)}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).strip(os.pathsep)
    cmd = [sys.executable, "-m", "spinectl.cli", "compare", "--out", str(out), "--force",
           "--quiet", "--cache", str(result_cache)] + (["--spec", str(spec)] if spec else [])
    before = load()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode not in (0, 1) or not (out / "runs.csv").exists():
        raise SystemExit(f"spinectl compare failed (exit status {r.returncode}):\n"
                         f"{r.stderr[-3000:]}")
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    for ln in r.stdout.strip().splitlines():  # what the command printed
        print(f"    | {ln}")
    if r.returncode:
        print(f"    exit status 1: {r.stderr.strip().splitlines()[-1]}")
    runs = pd.read_csv(out / "runs.csv", keep_default_na=False, na_values=[""])
    print(f"    {counts(runs, out)}")
    print(f"    wall {wall:.1f} s, CPU {cpu:.1f} s (this process and its workers: "
          f"{cpu / wall:.2f} cores busy on average); before: {before}, after: {load()}")
    times(runs)
    not_run(runs)
    coverage(runs)
    return wall, cpu


def verdict(wall: float, target: float) -> str:
    return f"target <= {target:g} s on 2 cores: {'met' if wall <= target else 'NOT met'}"


def default_spec(tmp: Path, converged_solver: str | None) -> Path | None:
    """The default spec, or a copy of it with the converged NMPC on another solver."""
    if not converged_solver:
        return None
    path = tmp / "compare_sqp.toml"
    text = data_path(sweep.DEFAULT_SPEC).read_text(encoding="utf-8")
    path.write_text(text + "\n[controllers.options.nmpc]\n"
                    f"converged_solver = {converged_solver!r}\n")
    return path


def bench_default(tmp: Path, repeat: int, converged_solver: str | None = None) -> None:
    """Cold, warm-compile and warm runs of the default comparison."""
    path = default_spec(tmp, converged_solver)
    spec = sweep.load_spec(path)
    what = f", converged NMPC on {converged_solver}" if converged_solver else ""
    print(f"default compare ({spec.name}: {len(sweep.expand(spec).tasks)} runs{what}), "
          f"{os.cpu_count()} cores, `spinectl compare --out DIR --cache DIR` with "
          f"SPINECTL_CACHE=DIR, {load()}")
    for k in range(repeat):
        cache = tmp / f"cold{k}"
        print("  cold (empty compile + result caches)")
        cold, _ = compare_cli(tmp / "report", cache, cache / "sweeps", path)
        print(f"    COLD wall {cold:.1f} s   ({verdict(cold, COLD_TARGET_S)})")
        print("  warm compile cache, empty result cache")
        warm, _ = compare_cli(tmp / "report", cache, tmp / f"results{k}", path)
        print(f"    wall {warm:.1f} s   ({cold / warm:.2f}x faster than cold)")
        print("  both caches warm")
        again, _ = compare_cli(tmp / "report", cache, tmp / f"results{k}", path)
        print(f"    WARM wall {again:.1f} s   ({verdict(again, WARM_TARGET_S)})")


def bench_throughput(tmp: Path) -> None:
    """Scenarios per second of a fixed PI sweep in this process and on 1 and 2 workers."""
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
    ap.add_argument("--skip-throughput", action="store_true", help="only the default compare")
    ap.add_argument("--repeat", type=int, default=1, help="cold/warm default runs")
    ap.add_argument("--keep", type=Path, metavar="DIR",
                    help="work in DIR (must not exist) and keep it: caches and the report")
    ap.add_argument("--converged-solver", metavar="NAME",
                    help="the converged NMPC's solver in the default spec (e.g. sqp)")
    a = ap.parse_args()
    if a.keep is not None:
        a.keep.mkdir(parents=True)
    tmp = a.keep or Path(tempfile.mkdtemp(prefix="bench-compare-"))
    try:
        if not a.skip_default:
            bench_default(tmp, a.repeat, a.converged_solver)
        if not a.skip_throughput:
            bench_throughput(tmp)
    finally:
        if a.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
