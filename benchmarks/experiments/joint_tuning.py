"""Experiment: all joints' position gains tuned together at loaded operating points."""
import sys
import time

import numpy as np
from scipy.optimize import minimize

from spinectl import linearize as lz
from spinectl.gains import GainTargets, Requirements, certify, coupled_points, design_inner
from spinectl.gains._loops import loop_models
from spinectl.params import load_params

par = load_params()
arch = sys.argv[1] if len(sys.argv) > 1 else "torque"
deg = float(sys.argv[2]) if len(sys.argv) > 2 else 3.0
load = float(sys.argv[3]) if len(sys.argv) > 3 else 0.458
rate = (sys.argv[4] == "pid") if len(sys.argv) > 4 else True
t = GainTargets.from_params(par)
req = Requirements.from_targets(t)
model = lz.model_for(par)
n = par.n
th = np.deg2rad(deg)
theta = np.zeros((2, n))
theta[1] = th
ops = lz.trim_many(model, theta, load, params=par)
cps = coupled_points(model, ops, arch, t, None, par)
lms = loop_models(model, [ops[1]] * n, list(range(n)), arch, t, None, par)
inner = np.array([[d.kp, d.ki] for d in (design_inner(lm, t) for lm in lms)]).T
print("inner", inner)
cp = cps[1]
print(cp, "holding current", cp.current_A)
go = np.array([[9.0, 7, 5, 4, 2], [2.25, 1.75, 1.25, 1.0, 4.0], [0.03] * 5])
if not rate:
    go = go[:2]
t0 = time.perf_counter()
for _ in range(20):
    c = certify(cp, go, inner, req, exact_disk=False)
print("quick cert", (time.perf_counter() - t0) / 20 * 1e3, "ms")
print(c)
min_decay = 0.5 if rate else 0.1


def score(x):
    g = np.exp(x.reshape(go.shape))
    c = certify(cp, g, inner, req, exact_disk=False)
    if not c.stable:
        return 1.0 + c.max_real
    decay = -c.max_real / min_decay
    return -min(c.slack + 1.0, decay) + 1.0


x0 = np.log(go).ravel()
best = None
t0 = time.perf_counter()
for it in range(4):
    r = minimize(score, x0, method="Nelder-Mead",
                 options={"maxfev": 3000, "xatol": 1e-3, "fatol": 1e-4, "adaptive": True})
    x0 = r.x
    print(it, r.fun, r.nfev, time.perf_counter() - t0)
g = np.exp(r.x.reshape(go.shape))
print(np.array2string(g, precision=4))
c = certify(cp, g, inner, req)
print(c, "slowest", -c.max_real)
