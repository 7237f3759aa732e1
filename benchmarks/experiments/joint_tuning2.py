"""Experiment: all joints' position gains tuned together (epigraph SLSQP) at loaded points."""
import sys
import time

import numpy as np
from scipy.optimize import minimize

from spinectl import linearize as lz
from spinectl.gains import GainTargets, Requirements, certify, coupled_points, design_inner
from spinectl.gains._loops import loop_models
from spinectl.params import load_params

par = load_params()
arch = sys.argv[1]
deg = float(sys.argv[2])
load = float(sys.argv[3])
rate = sys.argv[4] == "pid"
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
cp = cps[1]
go = np.array([[9.0, 7, 5, 4, 2], [2.25, 1.75, 1.25, 1.0, 4.0], [0.03] * 5])
if not rate:
    go = go[:2]
min_decay = 0.5 if rate else 0.1
CAP = 3.0
cache = {}


def ratios(x):
    key = x.tobytes()
    if key not in cache:
        g = np.exp(x.reshape(go.shape))
        c = certify(cp, g, inner, req, exact_disk=False)
        r = np.r_[-c.max_real / min_decay, c.min_damping / req.min_damping,
                  c.outer_pm_deg / req.phase_margin_deg, c.inner_pm_deg / req.phase_margin_deg,
                  c.outer_gm_db / req.gain_margin_db, c.inner_gm_db / req.gain_margin_db,
                  c.disk_margin / req.disk_margin]
        cache[key] = np.minimum(r, CAP)
    return cache[key]


x0 = np.r_[np.log(go).ravel(), 0.0]
x0[-1] = ratios(x0[:-1]).min()
t0 = time.perf_counter()
for it in range(3):
    r = minimize(lambda z: -z[-1], x0, jac=lambda z: np.r_[np.zeros(z.size - 1), -1.0],
                 method="SLSQP",
                 constraints=[{"type": "ineq", "fun": lambda z: ratios(z[:-1]) - z[-1]}],
                 bounds=[(np.log(1e-3), np.log(1e3))] * (x0.size - 1) + [(-10, CAP)],
                 options={"maxiter": 100, "ftol": 1e-6})
    x0 = r.x
    x0[-1] = ratios(x0[:-1]).min()
    print(it, x0[-1], r.nfev, r.message, time.perf_counter() - t0, len(cache))
g = np.exp(x0[:-1].reshape(go.shape))
print(np.array2string(g, precision=4))
c = certify(cp, g, inner, req)
print(c, "slowest", -c.max_real)
