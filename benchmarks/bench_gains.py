"""Gain-schedule design speed: 5 joints x 41 angles x 2 loads, both architectures.

Prints the wall and CPU time of :func:`spinectl.gains.schedule` with the coupled-spine
design and certificate (the default) and without it (``coupled=False``: each joint on its
own loop model), for the tip loads 0 and 0.458 kg, with the share of certified points;
and the per-joint design's ratio against a naive per-point loop, in the same process:
each point trimmed on its own (scalar root bracketing, then
:func:`spinectl.linearize.trim`), its Jacobian by central finite differences of the ODE,
its loop model built and designed on its own. Target (coupled, with the certificate):
5 joints x 41 angles x 2 loads in at most 10 s on 2 cores.

The machine's load average is printed before and after: on a busy machine the wall time
exceeds the CPU time, and the figures of several rounds (``--repeat``) are given as
best / median.

Usage: ``python benchmarks/bench_gains.py [--points 41] [--repeat 1] [--baseline-points 6]``
(the baseline runs on a subset of the angles and is scaled per design).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from spinectl import gains as gn
from spinectl import linearize as lz
from spinectl.gains import _design as gd
from spinectl.params import load_params

TARGET_S = 10.0
LOADS = [0.0, 0.458]


def naive_point(params, model, targets, joint, theta, arch):
    """One design, the slow way: trim by bisection, finite-difference Jacobians."""
    from scipy.optimize import brentq

    from spinectl import flux as fx

    th = np.zeros(params.n)
    th[joint] = theta
    need = lz.holding_torque(params, th)
    coil = "left" if need[joint] >= 0 or (need[joint] == 0 and theta >= 0) else "right"
    s = 1.0 if coil == "left" else -1.0
    i = 0.0 if need[joint] == 0 else brentq(
        lambda c: s * fx.torque(theta, c, params.flux, coil, check="off") - abs(need[joint]),
        0.0, params.electrical.current_limit_A)
    op = lz.trim(model, th)  # the same point, for the data structure
    pv = model.pvec(params)
    f = lambda x, u: np.asarray(model.ode(x, u, np.zeros(params.n), pv)).ravel()  # noqa
    x0, u0 = op.x, op.u
    a = np.zeros((x0.size, x0.size))
    for k in range(x0.size):
        e = np.zeros(x0.size)
        e[k] = 1e-7
        a[:, k] = (f(x0 + e, u0) - f(x0 - e, u0)) / 2e-7
    del a, i
    lm = gn.loop_model(model, op, joint, arch, targets)
    inner = gn.design_inner(lm, targets)
    return gn.design_outer(lm, inner, targets)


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=41, help="angles per joint (default 41)")
    ap.add_argument("--repeat", type=int, default=1, help="schedule rounds per architecture")
    ap.add_argument("--baseline-points", type=int, default=6,
                    help="angles per joint of the naive baseline (scaled per design)")
    a = ap.parse_args()
    par = load_params()
    targets = gn.GainTargets.from_params(par).with_(grid_points=a.points)
    model = lz.model_for(par)
    print(f"before: {_load()}")
    gn.schedule(par, "current", targets.with_(grid_points=3), loads=[0.0])  # warm up
    grid = targets.grid(par)
    pick = np.linspace(0, grid.size - 1, a.baseline_points).round().astype(int)
    for arch in ("current", "torque"):
        walls, cpus = [], []
        for _ in range(a.repeat):
            gd._INNER_CHECKS.clear()
            s, wall, cpu = _timed(lambda arch=arch: gn.schedule(par, arch, targets, loads=LOADS,
                                                                coupled=False))
            walls.append(wall)
            cpus.append(cpu)
        nd = len(s.table)
        cw, cc = [], []
        for _ in range(a.repeat):
            c, wall, cpu = _timed(lambda arch=arch: gn.schedule(par, arch, targets, loads=LOADS))
            cw.append(wall)
            cc.append(cpu)
        npts = len(c.certificate)
        ok = int(c.certificate.passed.astype(bool).sum())
        print(f"arch {arch}: coupled design + certificate, {nd} designs and {npts} certified "
              f"systems ({par.n} joints x {a.points} angles x {len(LOADS)} loads): wall best "
              f"{min(cw):.2f} s, CPU {min(cc):.2f} s; {ok}/{npts} points pass; target <= "
              f"{TARGET_S:g} s: {'met' if min(cw) <= TARGET_S else 'NOT met'}; ratio to the "
              f"per-joint design without certificate {min(cw) / min(walls):.1f}x")

        def baseline(arch=arch):
            for j in range(par.n):
                for k in pick:
                    naive_point(par, model, targets, j, grid[k], arch)

        _, bwall, bcpu = _timed(baseline)
        per_naive = bwall / (par.n * pick.size)
        best, med = min(walls), statistics.median(walls)
        met = int(s.table.outer_met.sum())
        print(f"  per-joint design: outer targets met at {met}/{nd}")
        print(f"  per-joint schedule (no certificate): wall best {best:.2f} s, median "
              f"{med:.2f} s of {a.repeat} ({1e3 * best / nd:.1f} ms/design); CPU best "
              f"{min(cpus):.2f} s, median {statistics.median(cpus):.2f} s")
        nb = par.n * pick.size
        print(f"  naive per-point loop (FD Jacobian, scalar trims, {nb} designs): "
              f"{1e3 * per_naive:.1f} ms/design (CPU {1e3 * bcpu / nb:.1f}) -> "
              f"{per_naive * nd:.2f} s for the schedule; ratio {per_naive * nd / best:.2f}x "
              f"(median {per_naive * nd / med:.2f}x)")
    print(f"after: {_load()}")


if __name__ == "__main__":
    main()
