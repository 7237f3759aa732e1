"""The converged SQP's closed-loop cost against IPOPT's over the first 0.1 s of the Fig 16
steps and the loaded hold without preview, for several iteration limits, with and
without the IPOPT fallback: sample median and p99 (wall), the share of samples IPOPT
solved, the cost against IPOPT's.

Run: [SQP_LIMITS=10,40] python benchmarks/experiments/sqp_iterations.py [scenario ...]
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
SCEN = {"fig16-1": scn.fig16(P.n, 1.0, t_step_s=0.02, duration_s=0.1),
        "fig16-3": scn.fig16(P.n, 3.0, t_step_s=0.02, duration_s=0.1),
        "hold": scn.table3(P.n, angle_deg=2.0, t_start_s=0.0, ramp_s=0.05, duration_s=0.1)}
LIMITS = [int(v) for v in os.environ.get("SQP_LIMITS", "10,40").split(",")]
VARIANTS = {"ipopt": {"converged_solver": "ipopt"}}
for k in LIMITS:
    VARIANTS[f"sqp{k}"] = {"converged_solver": "sqp", "sqp_max_iter": k,
                           "sqp_fallback_ipopt": False}
    VARIANTS[f"sqp{k}+ipopt"] = {"converged_solver": "sqp", "sqp_max_iter": k}
for name in sys.argv[1:] or list(SCEN):
    sc = SCEN[name]
    base = None
    for label, kw in VARIANTS.items():
        c = NMPC(P, "converged", **kw)
        r = run_python(MODEL, sc, c)
        cost = closed_loop_cost(r, c.settings, LIM)
        base = cost if base is None else base
        st = c.stats
        print(f"{name:8s} {label:12s} cost {cost:.5f} ({cost / base - 1:+.2%}) median "
              f"{st['sample_p50_s'] * 1e3:6.2f} ms p99 {st['sample_p99_s'] * 1e3:6.1f} ms "
              f"ipopt {st['ipopt_fallbacks'] / st['samples']:.0%} "
              f"sqp its mean {np.mean(r.stats['qp_in_feedback']):.1f}")
