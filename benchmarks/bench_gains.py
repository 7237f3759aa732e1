"""Gain-schedule design speed: 5 joints x 41 angles, both architectures.

Prints the wall time of :func:`spinectl.gains.schedule` (trims and Jacobians of all
points in one mapped CasADi call each, then the python-control checked designs) and
the ratio against a naive per-point loop that trims, linearizes with central finite
differences of the ODE and designs each point on its own, in the same process.

Usage: ``python benchmarks/bench_gains.py [--points 41] [--baseline-points 8]``
(the baseline runs on a subset of the points and is scaled per design).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from spinectl import gains as gn
from spinectl import linearize as lz
from spinectl.params import load_params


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--points", type=int, default=41)
    ap.add_argument("--baseline-points", type=int, default=6)
    a = ap.parse_args()
    par = load_params()
    targets = gn.GainTargets.from_params(par).with_(grid_points=a.points)
    model = lz.model_for(par)
    gn.schedule(par, "current", targets.with_(grid_points=3), loads=[0.0])  # warm up
    for arch in ("current", "torque"):
        gn._INNER_CHECKS.clear()
        t0 = time.perf_counter()
        s = gn.schedule(par, arch, targets, loads=[0.0])
        wall = time.perf_counter() - t0
        nd = len(s.table)
        grid = targets.grid(par)
        pick = np.linspace(0, grid.size - 1, a.baseline_points).round().astype(int)
        t1 = time.perf_counter()
        for j in range(par.n):
            for k in pick:
                naive_point(par, model, targets, j, grid[k], arch)
        per_naive = (time.perf_counter() - t1) / (par.n * pick.size)
        met = int(s.table.outer_met.sum())
        print(f"arch {arch}: {nd} designs ({par.n} joints x {a.points} angles) in {wall:.2f} s "
              f"({1e3 * wall / nd:.1f} ms/design); outer targets met at {met}/{nd}")
        print(f"  naive per-point loop (FD Jacobian, scalar trims): {1e3 * per_naive:.1f} "
              f"ms/design -> {per_naive * nd:.2f} s for the schedule; ratio "
              f"{per_naive * nd / wall:.2f}x")


if __name__ == "__main__":
    main()
