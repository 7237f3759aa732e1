"""Where the converged SQP's closed loop departs from IPOPT's: the SQP NMPC runs the
scenario; at every sample IPOPT solves the same problem (the same state estimate,
reference and warm start: the SQP's own previous plan) to 1e-10, and the sample's OCP
costs, SQP iterations and statuses are printed side by side.

Run: [ILIN=0.0] python benchmarks/experiments/sqp_closed_loop.py [fig16|hold] [samples]
[--preview]  (ILIN: the SQP's linearization_current_A)
"""
import os
import sys

import numpy as np

from spinectl import scenarios as scn
from spinectl.model import Spine
from spinectl.mpc import NMPC
from spinectl.params import load_params
from spinectl.simulate import run_python

P = load_params()
MODEL = Spine(P)
kind = sys.argv[1] if len(sys.argv) > 1 else "fig16"
samples = int(sys.argv[2]) if len(sys.argv) > 2 else 60
preview = "--preview" in sys.argv
dt = 2e-3
sc = (scn.fig16(P.n, 1.0, t_step_s=0.02, duration_s=samples * dt) if kind == "fig16" else
      scn.table3(P.n, angle_deg=2.0, t_start_s=0.0, ramp_s=0.05, duration_s=samples * dt))
ilin = {"linearization_current_A": float(os.environ["ILIN"])} if "ILIN" in os.environ else {}
ctrl = NMPC(P, "converged", converged_solver="sqp", preview=preview, **ilin)
ref_c = NMPC(P, "converged", converged_solver="ipopt", preview=preview, ipopt_tol=1e-10,
             ipopt_acceptable_tol=1e-10, ipopt_max_iter=1000)
orig = ctrl._feedback_sqp
rows = []


def fb(x_hat, ref):
    w_prev, first = ctrl.w.copy(), ctrl._first
    ref_c.w, ref_c._first, ref_c.u_prev = w_prev, first, ctrl.u_prev.copy()
    _, ii = ref_c._feedback_ipopt(x_hat, ref)
    u, info = orig(x_hat, ref)
    rows.append((ctrl._k, info.get("sqp_iterations", 0), int(info["status"]),
                 info.get("qp_bounds", 0), info.get("cost", np.nan), ii["cost"],
                 int(ii["status"]), float(np.abs(u - ref_c.w[ref_c._ocp.iu[0]]).max())
                 if u is not None else np.nan))
    return u, info


ctrl._feedback_sqp = fb
orig_reset = ctrl.reset


def reset(m, x0, p):
    orig_reset(m, x0, p)
    ref_c.reset(m, x0, p)


ctrl.reset = reset
run_python(MODEL, sc, ctrl)
print(" k  its st bnd   SQP cost     IPOPT cost   rel      ist  |du0|")
for k, it, st, b, fs, fi, si, du in rows:
    print(f"{k:3d} {it:3d} {st:2d} {b:3d} {fs:12.6g} {fi:12.6g} {fs / fi - 1:+.2e} {si:3d} "
          f"{du:.1e}")
