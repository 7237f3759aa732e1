"""Per-step time of the exported C controller on the host against calling the same
CasADi controller Function from Python.

For both cascaded PI architectures (5 joints, default fixed gains, and a gain schedule
when spinectl.gains provides one) the controller is exported (double and single
precision), compiled with -O2 and timed inside C (the timing loop of the host
harness, median of 7 batches of ~50 ms each); the baselines step the same Function
from a Python loop with the same kind of inputs:

* (a) the CasADi Function (virtual machine) called with numpy arguments;
* (b) the same Function compiled to a shared library (spinectl.codegen.compiled),
  called from Python the same way.

Target: <= 1 us per step for 5 joints. Timings on a shared machine are noisy: the
script prints what it measured.

    python benchmarks/bench_cexport.py [--steps 3000]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from spinectl import export
from spinectl.codegen import compiled, compiler
from spinectl.controllers import CascadedPI
from spinectl.model import Spine
from spinectl.params import load_params


def python_loop_ns(f, ctrl, model, ins, repeats=3) -> float:
    """Median over ``repeats`` of the time per step [ns] of stepping ``f`` from Python."""
    th, il, ir, ref = ins
    meas = np.hstack([th, il, ir])
    pc = ctrl.pvec()
    out = []
    for _ in range(repeats):
        xc = ctrl.xc0(model, model.x0())
        t0 = time.perf_counter()
        for k in range(meas.shape[0]):
            xc, u, _ = f(xc, meas[k], ref[k], pc)
        out.append((time.perf_counter() - t0) / meas.shape[0] * 1e9)
    return float(np.median(out))


def variants(par):
    yield "pi-current fixed", CascadedPI(par, "current")
    yield "pi-torque fixed", CascadedPI(par, "torque")
    try:
        from spinectl import gains
        sched = gains.default_schedule
    except (ImportError, AttributeError):
        print("(spinectl.gains.default_schedule not available: scheduled gains skipped)")
        return
    for arch in ("current", "torque"):
        outer, inner = sched(par, arch)
        yield f"pi-{arch} scheduled", CascadedPI(par, arch, outer=outer, inner=inner)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="steps of each Python baseline")
    a = ap.parse_args(argv)
    cc = compiler()
    if cc is None:
        raise SystemExit("no C compiler: nothing to benchmark")
    par = load_params()
    model = Spine(par)
    ins = export.synthetic_inputs(model, a.steps, seed=1)
    print(f"host: {platform.processor() or platform.machine()}, {cc}, N = {model.n} joints, "
          f"Python baseline over {a.steps} steps")
    hdr = (f"{'controller':24s} {'prec':6s} {'C us/step':>10s} {'C min':>8s} "
           f"{'(a) VM us':>10s} {'ratio':>8s} {'(b) .so us':>11s} {'ratio':>8s} "
           f"{'text B':>8s} {'state B':>8s}")
    print(hdr)
    print("-" * len(hdr))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, ctrl in variants(par):
            f = ctrl.build(model)
            vm = python_loop_ns(f, ctrl, model, ins)
            so = python_loop_ns(compiled(f), ctrl, model, ins)
            for prec in ("double", "single"):
                out = Path(tmp, f"{label.replace(' ', '_')}_{prec}")
                res = export.export_c(ctrl, model, out, precision=prec, timing=False,
                                      check_steps=0)
                host = export.compile_host(out)
                med, best = host.time_per_step_ns(repeats=7)
                rows.append((label, prec, med))
                print(f"{label:24s} {prec:6s} {med / 1e3:10.3f} {best / 1e3:8.3f} "
                      f"{vm / 1e3:10.2f} {vm / med:8.0f} {so / 1e3:11.2f} {so / med:8.0f} "
                      f"{res.object_bytes['text']:8d} {host.state_bytes:8d}")
    worst = max(r[2] for r in rows)
    print(f"\nworst median C step: {worst / 1e3:.3f} us for {model.n} joints "
          f"(target <= 1 us: {'met' if worst <= 1e3 else 'NOT met'})")


if __name__ == "__main__":
    main()
