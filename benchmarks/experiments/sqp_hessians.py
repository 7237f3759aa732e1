"""Why the Gauss-Newton SQP stalls: full-step SQP iterations on a recorded closed-loop
problem (the 3 deg Fig 16 step without preview, sample 11) with three Hessians,
each QP solved exactly (IPOPT on the convex QP), against IPOPT's optimum at 1e-10:

  stage-GN  the QP's Hessian as the RTI has it (stage blocks; the duty-rate coupling
            between consecutive stages dropped)
  full-GN   the Gauss-Newton Hessian with that coupling
  exact     full-GN plus the constraints' curvature (the multipliers times the
            shooting maps' second derivatives) and the cost residuals' own curvature,
            projected onto the positive semidefinite cone

Run: python benchmarks/experiments/sqp_hessians.py
"""
import sys
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
from test_mpc_sqp import MODEL, P, _recorded_problem  # noqa: E402

from spinectl.mpc import NMPC  # noqa: E402

x0, u_prev, ref = _recorded_problem(11)
c = NMPC(P, "converged", converged_solver="ipopt", linearization_current_A=0.0,
         ipopt_tol=1e-10, ipopt_acceptable_tol=1e-10, ipopt_max_iter=1000)
c.reset(MODEL, MODEL.x0(), MODEL.pvec())
c.u_prev = np.asarray(u_prev, float)
w_rest = c.w.copy()
u_star, info = c.solve(x0, ref)
w_star, f_star = c.w.copy(), info["cost"]
ocp = c._ocp
prm = c._prm(x0, c.u_prev, ref)
w0 = np.asarray(c._warm(w_rest, prm, 0.0)).ravel()
lbw, ubw = c._lbw, c._ubw
nw, ng, ngap = ocp.nw, ocp.ng, ocp.N * ocp.nx
W = ca.MX.sym("w", nw)
LG = ca.MX.sym("lg", ng)
f, g = ocp.fg(W, prm)
lag = f + ca.dot(LG, g)
h_exact = ca.Function("h", [W, LG], [ca.hessian(lag, W)[0]])
jac = ca.Function("j", [W], [f, ca.gradient(f, W), g, ca.jacobian(g, W)])
h_full = ca.Function("hf", [W], [ocp.hess_l(W, prm, 1.0, np.zeros(ng))])
h_stage = ca.Function("hs", [W], [ocp.prepare(W, np.zeros(nw), x0, np.r_[prm, 0.0])[2]])
sc = ocp.scale
print(f"IPOPT: cost {f_star:.8g}")


def psd(h):
    h = 0.5 * (h + h.T)
    e, v = np.linalg.eigh(h)
    return (v * np.maximum(e, 1e-8)) @ v.T


def qp(h, grad, a, gval):
    H = ca.sparsify(ca.DM(np.triu(h) + np.triu(h, 1).T))
    A = ca.sparsify(ca.DM(a))
    solver = ca.conic("q", "nlpsol", {"h": H.sparsity(), "a": A.sparsity()},
                      {"nlpsol": "ipopt", "print_time": False,
                       "nlpsol_options": {"print_time": False, "ipopt": {
                           "print_level": 0, "tol": 1e-12, "sb": "yes"}}})
    lba = -gval
    uba = -gval.copy()
    uba[ngap:] = c.i_max - gval[ngap:]
    lba[ngap:] = -np.inf
    r = solver(h=H, g=grad, a=A, lba=lba, uba=uba, lbx=lbw - w, ubx=ubw - w)
    return np.asarray(r["x"]).ravel(), np.asarray(r["lam_a"]).ravel()


START = float(sys.argv[1]) if len(sys.argv) > 1 else 0.05
def per_stage_psd(h, pattern=None):
    """Each stage's block of h (u_k with x_k) projected onto the PSD cone; entries off
    the stage blocks (and, with ``pattern``, off it) dropped."""
    out = np.zeros_like(h)
    for k in range(ocp.N):
        idx = np.r_[ocp.iu[k], ocp.ix[k - 1]] if k else ocp.iu[0]
        blk = h[np.ix_(idx, idx)]
        if pattern is not None:
            blk = blk * pattern[np.ix_(idx, idx)]
        out[np.ix_(idx, idx)] = psd(blk)
    idx = ocp.ix[-1]
    blk = h[np.ix_(idx, idx)] * (1 if pattern is None else pattern[np.ix_(idx, idx)])
    out[np.ix_(idx, idx)] = psd(blk)
    return out


sp = ocp.prepare.sparsity_out("H")
PATTERN = np.asarray(ca.DM(sp, 1.0))
PATTERN = ((PATTERN + PATTERN.T) != 0).astype(float)
KINDS = sys.argv[2].split(",") if len(sys.argv) > 2 else ["stage-GN", "exact-stage", "exact"]
for kind in KINDS:
    w = w_star + START * (w0 - w_star)  # START of the way from the optimum to the warm start
    lam = np.zeros(ng)
    print(kind)
    for it in range(8):
        fv, gr, gv, jg = (np.asarray(v) for v in jac(w))
        fv = fv.item()
        gr, gv = gr.ravel(), gv.ravel()
        if kind == "stage-GN":
            h = np.asarray(h_stage(w)) / np.outer(sc, sc)
        elif kind == "full-GN":
            h = np.asarray(h_full(w))
            h = h + np.triu(h, 1).T
        elif kind == "exact-stage":  # on the QP's own sparsity, stage blocks PSD
            h = per_stage_psd(np.nan_to_num(np.asarray(h_exact(w, lam))), PATTERN)
        else:
            h = psd(np.nan_to_num(np.asarray(h_exact(w, lam))))
        dw, lam = qp(h, gr, jg, gv)
        err = np.abs((w - w_star) / sc).max()
        print(f"  it {it:2d} cost {float(fv):.8g} rel {float(fv) / f_star - 1:+.2e} "
              f"|w-w*|_scaled {err:.2e} gaps {np.abs(gv[:ngap] / sc[ocp.ix].ravel()).max():.1e}"
              f" |dw|_scaled {np.abs(dw / sc).max():.1e}")
        w = w + dw
