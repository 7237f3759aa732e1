"""HPIPM time per iteration on the HPIPM/BLASFEO build ``SPINECTL_HPIPM`` chooses: the
RTI and the converged SQP on the Fig 16 3 deg step and the loaded hold (0.5 s each,
preview on): closed-loop cost, sample median, HPIPM time per iteration, iterations.

Run it once per build, alternately, and compare (the costs and iteration counts should
agree to the QP's tolerance, the times not):

    SPINECTL_HPIPM=casadi python benchmarks/experiments/hpipm_blasfeo.py
    spinectl hpipm fetch    # once: acados's build (BLASFEO's Haswell target)
    SPINECTL_HPIPM=auto python benchmarks/experiments/hpipm_blasfeo.py
"""
import numpy as np

from spinectl import scenarios as scn
from spinectl.model import Spine
from spinectl.mpc import NMPC, _hpipm, closed_loop_cost
from spinectl.params import load_params
from spinectl.simulate import run_python

P = load_params()
MODEL = Spine(P)
LIM = P.mechanics.joint_limit_rad
SCEN = {"fig16 3deg": scn.fig16(P.n, 3.0, t_step_s=0.02, duration_s=0.5),
        "hold": scn.table3(P.n, angle_deg=2.0, t_start_s=0.0, ramp_s=0.05, duration_s=0.5)}
print("HPIPM build:", _hpipm.build_name())
for name, sc in SCEN.items():
    for mode in ("rti", "converged"):
        c = NMPC(P, mode, preview=True)
        r = run_python(MODEL, sc, c)
        st = c.stats
        print(f"{name:10s} {mode:9s} cost {closed_loop_cost(r, c.settings, LIM):.6f} sample "
              f"median {st['sample_p50_s'] * 1e3:.3f} ms, HPIPM "
              f"{st['qp_time_per_iteration_s'] * 1e3:.4f} ms/iteration, "
              f"{np.mean(r.stats['iterations']):.2f} iterations/sample")
