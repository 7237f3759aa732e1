"""Gain-schedule design speed: the joint tuning and its check-grid certificate.

For each architecture asked (default ``pid-torque`` and ``pi-torque``) this times
:func:`spinectl.gains.schedule` on the shipped spine's ``[gains]`` grid (5 joints, the
design loads 0 and 0.458 kg): every joint's position gains tuned together on the coupled
spine at each design angle, then the certificate on the check grid (twice as fine, and
1.2x the largest load) with the envelope. Interleaved with it, in the same process, runs
the baseline: the fast per-joint PI design of the same grid without a certificate
(``coupled=False``). Target: design plus certificate of one schedule <= 300 s on 2 cores.

Wall time, CPU time (this process and its finished workers) and the load average are
printed for every round; with ``--repeat`` rounds the wall times are given as p50 / p99
(nearest rank).

Usage: ``python benchmarks/bench_gains.py [--arch pid-torque pi-torque] [--repeat 1]``
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from spinectl import gains as gn
from spinectl.params import load_params

TARGET_S = 300.0


def _cpu() -> float:
    """CPU time of this process and of its finished worker processes [s]."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _timed(fn):
    t0, c0 = time.perf_counter(), _cpu()
    out = fn()
    return out, time.perf_counter() - t0, _cpu() - c0


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"


def _pct(v, q) -> float:
    v = np.sort(np.asarray(v, float))
    return float(v[min(v.size - 1, int(np.ceil(q / 100 * v.size)) - 1)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arch", nargs="+", default=["pid-torque", "pi-torque"],
                    choices=gn.NAMES, help="architectures to time")
    ap.add_argument("--repeat", type=int, default=1, help="rounds per architecture")
    a = ap.parse_args()
    par = load_params()
    targets = gn.GainTargets.from_params(par)
    print(f"before: {_load()}")
    print(f"grid: {par.n} joints x {targets.grid_points} angles x loads "
          f"{list(targets.loads_kg)} kg; check grid refine {targets.check_refine}, check "
          f"load factor {targets.check_load_factor:g}")
    for arch in a.arch:
        walls, cpus, base_w, base_c = [], [], [], []
        for r in range(a.repeat):
            _, bw, bc = _timed(lambda arch=arch: gn.schedule(
                par, arch.replace("pid-", "pi-"), targets, coupled=False))
            s, wall, cpu = _timed(lambda arch=arch: gn.schedule(par, arch, targets))
            walls.append(wall)
            cpus.append(cpu)
            base_w.append(bw)
            base_c.append(bc)
            print(f"  {arch} round {r + 1}: tuned + certified {wall:.1f} s wall, {cpu:.1f} s "
                  f"CPU; per-joint PI baseline {bw:.2f} s wall, {bc:.2f} s CPU; {_load()}")
        c = s.certificate
        env = ", ".join(f"+-{s.envelope_deg(v):.2f} deg at {v:g} kg" for v in s.loads_kg)
        print(f"{arch}: design + check-grid certificate wall p50 {_pct(walls, 50):.1f} s, "
              f"p99 {_pct(walls, 99):.1f} s (CPU p50 {_pct(cpus, 50):.1f} s) over "
              f"{a.repeat} round(s); target <= {TARGET_S:g} s: "
              f"{'met' if _pct(walls, 50) <= TARGET_S else 'NOT met'}; "
              f"{int(c.passed.astype(bool).sum())}/{len(c)} check points pass; envelope {env}; "
              f"ratio to the per-joint PI design (no certificate) "
              f"{_pct(walls, 50) / _pct(base_w, 50):.0f}x")
    print(f"after: {_load()}")


if __name__ == "__main__":
    main()
