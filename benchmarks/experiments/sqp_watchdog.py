"""The converged SQP's globalisation: the watchdog's non-monotone full steps
(``sqp_watchdog``: 0 a monotone L1-merit line search, 100 in effect full steps always)
over the first 0.1 s of the Fig 16 steps and the loaded hold, with and without
preview: the closed-loop cost against IPOPT's, the sample median, the SQP iterations per
sample (median / p90 / max), the samples IPOPT solved.

Run: [WATCHDOG=0,2,100] python benchmarks/experiments/sqp_watchdog.py [scenario ...] [--preview]
"""
import os
import sys

import numpy as np

from spinectl import scenarios as scn
from spinectl.model import Spine
from spinectl.mpc import NMPC, closed_loop_cost
from spinectl.params import load_params
from spinectl.simulate import run_python

P = load_params()
MODEL = Spine(P)
LIM = P.mechanics.joint_limit_rad
SCEN = {f"fig16-{a}": scn.fig16(P.n, float(a), t_step_s=0.02, duration_s=0.1)
        for a in (1, 2, 3, 4)}
SCEN["hold"] = scn.table3(P.n, angle_deg=2.0, t_start_s=0.0, ramp_s=0.05, duration_s=0.1)
preview = "--preview" in sys.argv
names = [a for a in sys.argv[1:] if not a.startswith("--")] or list(SCEN)
for name in names:
    c = NMPC(P, "converged", converged_solver="ipopt", preview=preview)
    base = closed_loop_cost(run_python(MODEL, SCEN[name], c), c.settings, LIM)
    for wd in [int(v) for v in os.environ.get("WATCHDOG", "0,1,2,3,100").split(",")]:
        c = NMPC(P, "converged", preview=preview, sqp_watchdog=wd)
        r = run_python(MODEL, SCEN[name], c)
        cost = closed_loop_cost(r, c.settings, LIM)
        its, st = np.asarray(r.stats["qp_in_feedback"]), c.stats
        print(f"{name:8s} watchdog {wd:3d}: cost {cost / base - 1:+.2%} median "
              f"{st['sample_p50_s'] * 1e3:5.2f} ms its {np.median(its):.0f}/"
              f"{np.percentile(its, 90):.0f}/{its.max()} ipopt {st['ipopt_fallbacks']}")
