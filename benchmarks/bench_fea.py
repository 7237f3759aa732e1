"""Benchmark: the 9 x 10 FEA map of the P1 actuator (`spinectl fea`) on 2 cores.

Runs :func:`spinectl.fea.sweep.run_map` on the shipped geometry (9 angles over +-4.5 deg,
10 currents up to 5 A) with 1 and with 2 worker processes, into a temporary folder, and
prints the wall time of each, their ratio, and the meshing / solve split of the rows'
diagnostics (solve_s per point). Baseline: the single-process run in the same process
tree. Target: the 2-core sweep in <= 60 s.

    .venv/bin/python benchmarks/bench_fea.py [--angles 9] [--currents 10] [--skip-serial]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from spinectl.fea.geometry import load_geometry
from spinectl.fea.sweep import run_map


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--angles", type=int, default=9)
    ap.add_argument("--currents", type=int, default=10)
    ap.add_argument("--skip-serial", action="store_true", help="only the 2-process run")
    a = ap.parse_args(argv)
    g = load_geometry()
    thetas = np.linspace(-g.theta_max_rad, g.theta_max_rad, a.angles)
    currents = np.linspace(5.0 / a.currents, 5.0, a.currents)
    print(f"{a.angles} angles x {a.currents} currents, shipped P1 geometry; cores "
          f"{os.cpu_count()}, load average at start {os.getloadavg()[0]:.2f}")
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        for jobs in ((2,) if a.skip_serial else (1, 2)):
            t0 = time.perf_counter()
            df = run_map(g, thetas, currents, Path(tmp) / f"map{jobs}.csv", jobs=jobs,
                         progress=False)
            times[jobs] = time.perf_counter() - t0
            print(f"jobs {jobs}: {times[jobs]:.1f} s wall; solves {df['solve_s'].sum():.1f} s "
                  f"(median {df['solve_s'].median():.2f} s per point, Newton iterations "
                  f"median {df['newton_iterations'].median():.0f}, max "
                  f"{df['newton_iterations'].max()}); elements {df['elements'].min()}-"
                  f"{df['elements'].max()}")
    if 1 in times:
        print(f"speed-up of 2 processes over 1: {times[1] / times[2]:.2f}x")
    print(f"target: 2-core sweep <= 60 s: {'met' if times[2] <= 60 else 'NOT met'} "
          f"({times[2]:.1f} s)")


if __name__ == "__main__":
    main()
