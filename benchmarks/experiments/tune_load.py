"""Experiment: the joint tuning of one tip load (spinectl.gains._joint.tune_load)."""
import sys
import time

import numpy as np

from spinectl import linearize as lz
from spinectl.gains import GainTargets, Requirements, certify, coupled_points, design_inner
from spinectl.gains._joint import tune_load
from spinectl.gains._loops import loop_models
from spinectl.params import load_params

par = load_params()
arch, load, rate, m = sys.argv[1], float(sys.argv[2]), sys.argv[3] == "pid", int(sys.argv[4])
t = GainTargets.from_params(par)
req = Requirements.from_targets(t, rate)
model = lz.model_for(par)
n = par.n
grid = np.linspace(-1, 1, m) * t.span(load) * par.mechanics.joint_limit_rad
grid[m // 2] = 0.0
up = m // 2
theta = np.zeros((n * m + m, n))
for j in range(n):
    theta[j * m:(j + 1) * m, j] = grid
theta[n * m:] = grid[:, None]
t0 = time.perf_counter()
ops = lz.trim_many(model, theta, load, params=par)
lms = loop_models(model, ops[:n * m], [j for j in range(n) for _ in range(m)], arch, t, None, par)
inner = np.zeros((2, n, m))
for j in range(n):
    for k in range(m):
        d = design_inner(lms[j * m + k], t)
        inner[:, j, k] = d.kp, d.ki
cps = coupled_points(model, ops, arch, t, None, par)
fig16 = [cps[j * m:(j + 1) * m] for j in range(n)]
table3 = cps[n * m:]
print("setup", time.perf_counter() - t0)
start = np.array([[9.0, 7, 5, 4, 2], [2.25, 1.75, 1.25, 1.0, 4.0], [0.03] * 5])[:3 if rate else 2]
t0 = time.perf_counter()
tu = tune_load(fig16, table3, up, inner, start, req)
print("tune", time.perf_counter() - t0, "evals", tu.evaluations)
print("slack", np.round(tu.slack, 3))
np.set_printoptions(precision=3, linewidth=200)
for r in range(tu.outer.shape[0]):
    print(["kp", "ki", "kd"][r])
    print(tu.outer[r])
bad = 0
worst = []
for k in range(m):
    cs = [certify(table3[k], tu.gains(k, up), inner[:, :, k], req)] + [
        certify(fig16[j][k], tu.gains(k, up, j),
                np.where(np.arange(n) == j, inner[:, :, k], inner[:, :, up]), req)
        for j in range(n)]
    worst.append(min(-c.max_real for c in cs))
    for c in cs:
        if not c.passed:
            bad += 1
            print(np.rad2deg(grid[k]), c.failures)
print("exact failures", bad, "slowest per angle", np.round(worst, 2))
