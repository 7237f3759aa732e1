"""The converged SQP's stopping tolerances against its cost and time: over the first
0.1 s of a scenario (the loaded hold by default), IPOPT's closed-loop cost and, for each
(sqp_tol, sqp_gap_tol) pair, the SQP's cost against it, its sample median, the SQP
iterations per sample (median, p90) and the share of samples IPOPT solved.

Run: python benchmarks/experiments/sqp_tolerances.py [hold|fig16-1|fig16-3] [--preview]
"""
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
args = [a for a in sys.argv[1:] if not a.startswith("--")]
preview = "--preview" in sys.argv
sc = SCEN[args[0] if args else "hold"]
PAIRS = [(1e-4, 1e-3), (3e-4, 1e-3), (1e-3, 1e-3), (1e-4, 3e-3), (3e-4, 3e-3), (1e-3, 3e-3)]
c = NMPC(P, "converged", converged_solver="ipopt", preview=preview)
base = closed_loop_cost(run_python(MODEL, sc, c), c.settings, LIM)
print(f"ipopt cost {base:.6f} median {c.stats['sample_p50_s'] * 1e3:.2f} ms")
for tol, gap in PAIRS:
    c = NMPC(P, "converged", preview=preview, sqp_tol=tol, sqp_gap_tol=gap)
    r = run_python(MODEL, sc, c)
    cost = closed_loop_cost(r, c.settings, LIM)
    st, its = c.stats, np.asarray(r.stats["qp_in_feedback"])
    print(f"tol {tol:.0e} gap {gap:.0e}: cost {cost / base - 1:+.2%} median "
          f"{st['sample_p50_s'] * 1e3:5.2f} ms p99 {st['sample_p99_s'] * 1e3:6.1f} ms "
          f"its {np.median(its):.0f}/{np.percentile(its, 90):.0f} "
          f"ipopt {st['ipopt_fallbacks'] / st['samples']:.0%}")
