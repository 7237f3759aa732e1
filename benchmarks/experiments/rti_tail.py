"""The RTI's slow samples in the default comparison's scenarios: every sample whose call
took over twice the 2 ms sample (wall) or whose QPs took over ``--iterations`` HPIPM
iterations, with its phases (feedback, preparation), its QP iterations and which bounds
its QPs needed.

The report's real-time rule flags a call over twice the sample; with HPIPM at about
0.2 ms an iteration (the CasADi wheel's BLASFEO) a sample of 20 iterations is such a
call. Iteration counts do not depend on the machine's load: read them first.

Found on the default spine (2 cores, the CasADi wheel's HPIPM): per Fig 16 step
without preview one sample over 4 ms, the reference's onset, whose feedback solves the
QP for the new reference (12-16 iterations, not foreseen by the QP solved ahead) and
whose preparation the next one around the plan it gave (22); a reference limited to
50 rad/s^2 instead of 200 leaves 10 + 15. The 4 deg Table III hold rides the soft
angle bound for about 0.1 s after its ramp (13-21 iterations a sample, under 4 ms) and
once solves the QP hard to its limit (30) and then soft (66). With acados's HPIPM
(about a third of the time an iteration) the onsets' 34-38 iterations take about
2.5 ms, the hold's 96 still about 7 ms. What the
QPs of those samples need under other HPIPM settings: ``qp_onset.py``.

Usage::

    python benchmarks/experiments/rti_tail.py [--steps 1 2 3 4] [--holds 0 1 2 3 4]
        [--duration-step 4.0] [--duration-hold 12.0] [--iterations 20] [--set key=value]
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
from spinectl.mpc import NMPC  # noqa: E402
from spinectl.params import load_params  # noqa: E402
from spinectl.simulate import run_python  # noqa: E402


def _value(text):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text, text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=float, nargs="*", default=[1, 2, 3, 4])
    ap.add_argument("--holds", type=float, nargs="*", default=[0, 1, 2, 3, 4])
    ap.add_argument("--duration-step", type=float, default=4.0)
    ap.add_argument("--duration-hold", type=float, default=12.0)
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--only-iterations", action="store_true",
                    help="list only the samples over --iterations (the wall time of a loaded "
                         "machine says little)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an [mpc] setting of the RTI (repeatable)")
    a = ap.parse_args(argv)
    params = load_params()
    model = Spine(params)
    kw = {k: _value(v) for k, v in (s.split("=", 1) for s in a.set)}
    runs = [(f"fig16 {d:g} deg", scn.fig16(params.n, d, duration_s=a.duration_step))
            for d in a.steps]
    runs += [(f"table3 {d:g} deg", scn.table3(params.n, d, duration_s=a.duration_hold))
             for d in a.holds]
    print(f"load average {os.getloadavg()[0]:.2f}; settings {kw or 'defaults'}")
    total = {"samples": 0, "over": 0, "many": 0}
    for label, sc in runs:
        ctrl = NMPC(params, "rti", **kw)
        c0, t0 = time.process_time(), time.perf_counter()
        res = run_python(model, sc, ctrl)
        st = res.stats
        t = np.asarray(st["solve_time_s"], float)
        it = np.asarray(st["iterations"], float)
        over = t > 2 * ctrl.dt_s
        many = it > a.iterations
        total["samples"] += t.size
        total["over"] += int(over.sum())
        total["many"] += int(many.sum())
        print(f"{label:<15} {t.size:5d} samples in {time.perf_counter() - t0:5.1f} s "
              f"(CPU {time.process_time() - c0:5.1f} s): over 2 dt {int(over.sum())}, over "
              f"{a.iterations} iterations {int(many.sum())}, iterations p50/p99/max "
              f"{np.median(it):.0f}/{np.percentile(it, 99):.0f}/{it.max():.0f}")
        cols = [c for c in ("feedback_time_s", "prep_time_s", "iterations", "qp_retry",
                            "qp_bounds", "qp_in_feedback", "prep_iterations") if c in st]
        for k in np.flatnonzero(many if a.only_iterations else over | many)[:12]:
            vals = " ".join(f"{c.replace('_time_s', '')}="
                            f"{float(st[c][k]) * (1e3 if 'time' in c else 1):.3g}" for c in cols)
            print(f"    t={k * ctrl.dt_s:6.3f} s  {t[k] * 1e3:6.2f} ms  {vals}")
    print(f"all: {total['samples']} samples, over 2 dt {total['over']}, over "
          f"{a.iterations} iterations {total['many']}; load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
