"""The RTI's hard QPs replayed with other HPIPM settings: the QPs of the samples that
took many iterations (the Fig 16 step's onset without preview, the 4 deg Table III hold
at its stops) recorded from the closed loop, then solved again by solvers of other
``mu0``, ``mode`` and iteration limits beside those of a quiet stretch, to see which
setting needs fewer iterations where it matters and no more where it does not.

Columns per case: HPIPM iterations (mean/max), QPs not solved, ms a QP, and the largest
difference of the first duty from the recorded solution (of a truncated iterate too,
as taking it would apply).

Found on the default spine (2 cores, the CasADi wheel's HPIPM at about 0.2 ms an
iteration): the onset's two QPs (the feedback's for the new reference, 12-16
iterations, and the next one ahead, around the plan it gave, 22) are the whole of the
slow sample; a larger ``mu0`` (1e-3 to 1) takes the onset's QPs to 15-19 iterations
but the quiet ones from 3 to 5-6 (the median sample would grow by a third); a QP cut at
10-15 iterations is up to 0.07-0.26 off in the first duty (of 1) where it matters; in
the 4 deg hold the soft QP's 61-66 iterations fall to 20 with ``mu0 = 1``, but in the closed
loop that hold then meets QPs that fail even relaxed (190 iterations a sample for
10-20 samples at 0.73 s) with any soft ``mu0`` from 1e-4 up: the defaults stay. See
also ``rti_tail.py`` (the slow samples of the default comparison's scenarios).

Usage::

    python benchmarks/experiments/qp_onset.py [--min-iterations 10]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from spinectl import scenarios as scn  # noqa: E402
from spinectl.model import Spine  # noqa: E402
from spinectl.mpc import NMPC, _hpipm  # noqa: E402
from spinectl.mpc._rti_direct import soft_weights  # noqa: E402
from spinectl.params import load_params  # noqa: E402
from spinectl.simulate import run_python  # noqa: E402


def record(params, model, sc, window):
    """Every QP the direct RTI solved in ``window`` [s] of ``sc``: dicts of its data,
    whether it was the soft one, and HPIPM's iterations and status."""
    ctrl = NMPC(params, "rti")
    now = {"t": 0.0}
    step = ctrl.step

    def timed(t, *a, **k):
        now["t"] = t
        return step(t, *a, **k)

    ctrl.step = timed
    out = []
    solve = _hpipm.OcpQP.solve

    def spy(self, h, g, a, ba, lbx, ubx):
        dz, st, it = solve(self, h, g, a, ba, lbx, ubx)
        if window[0] <= now["t"] <= window[1]:
            out.append({"t": now["t"], "soft": self.soft is not None, "data": tuple(
                np.array(v, copy=True) for v in (h, g, a, ba, lbx, ubx)),
                "iterations": it, "status": st, "dz": dz.copy()})
        return dz, st, it

    _hpipm.OcpQP.solve = spy
    try:
        run_python(model, sc, ctrl)
    finally:
        _hpipm.OcpQP.solve = solve
    return ctrl, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--min-iterations", type=int, default=10)
    a = ap.parse_args(argv)
    params = load_params()
    model = Spine(params)
    cases = {"step 3 deg onset": (scn.fig16(params.n, 3.0, duration_s=0.3), (0.19, 0.24)),
             "step 3 deg quiet": (scn.fig16(params.n, 3.0, duration_s=0.3), (0.1, 0.12)),
             "hold 4 deg at the stops": (scn.table3(params.n, 4.0, duration_s=0.8), (0.6, 0.8))}
    recs = {}
    for name, (sc, win) in cases.items():
        ctrl, qps = record(params, model, sc, win)
        if "quiet" not in name:
            qps = [q for q in qps if q["iterations"] >= a.min_iterations]
        recs[name] = qps
        print(f"{name}: {len(qps)} QPs, iterations {[q['iterations'] for q in qps][:20]}")
    ocp, s = ctrl._ocp, ctrl.settings
    maps = _hpipm.block_maps(ocp.N, ocp.nx, ocp.nu, ocp.iu, ocp.ix, ocp.scale,
                             ocp.prepare.sparsity_out("H"), ocp.prepare.sparsity_out("A"))
    variants = {"default": {}}
    for mu0 in (1e-4, 1e-2, 1.0, 1e2):
        variants[f"mu0 {mu0:g}"] = {"mu0": mu0}
    for mode in ("speed", "balance", "robust"):
        variants[mode] = {"mode": mode}
    for it in (10, 15):
        variants[f"iter_max {it}"] = {"iter_max": it}
    base = dict(mode=s.qp_mode, iter_max=s.qp_max_iter, mu0=s.qp_mu0, tol_comp=s.qp_comp_tol,
                gain=True)
    print(f"\n{'variant':<14} " + " ".join(f"{n[:24]:>34}" for n in recs))
    print(f"{'':<14} " + " ".join(f"{'its mean/max  fail  ms  |du|max':>34}" for _ in recs))
    for vname, kw in variants.items():
        cells = []
        for qps in recs.values():
            its, fails, ts, dus = [], 0, [], []
            for q in qps:
                opts = dict(base, **kw)
                if q["soft"]:
                    opts["iter_max"] = max(opts["iter_max"], s.qp_soft_max_iter)
                    opts["soft"] = soft_weights(ocp, s)
                qp = _hpipm.OcpQP(ocp.N, ocp.nx, ocp.nu, maps, **opts)
                t0 = time.perf_counter()
                dz, st, it = qp.solve(*q["data"])
                ts.append(time.perf_counter() - t0)
                its.append(it)
                fails += st != 0
                if q["status"] == 0:  # a truncated iterate too: what taking it would apply
                    dus.append(np.abs(dz[:ocp.nu] - q["dz"][:ocp.nu]).max() * 0.1)
            du = max(dus) if dus else float("nan")
            cells.append(f"{np.mean(its):6.1f}/{max(its):3d} {fails:5d} {np.mean(ts) * 1e3:5.2f} "
                         f"{du:8.1e}" if its else "-")
        print(f"{vname:<14} " + " ".join(f"{c:>34}" for c in cells))


if __name__ == "__main__":
    main()
