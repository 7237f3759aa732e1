"""The QPs an RTI NMPC hands CasADi's ``conic`` solver, recorded in a closed loop (for
comparing QP solvers on real problems: ``benchmarks/bench_mpc.py``, ``tests/test_mpc_qp.py``)."""

from __future__ import annotations

import numpy as np

from ..simulate import run_python


def record_qps(ctrl, model, scenario) -> list[dict]:
    """Run ``scenario`` with ``ctrl`` (an RTI NMPC on the ``qp_solver = "hpipm"`` path) and
    return every QP its conic solver got: one dict of numpy arrays (the inputs' nonzeros,
    keyed by the conic's input names) per call, in order.

    Parameters
    ----------
    ctrl : NMPC
        The controller; its ``reset`` is wrapped for the run and restored afterwards.
    model : Spine
        The plant model the scenario is simulated on.
    scenario : Scenario
        The closed-loop run (references, loads, duration).

    Returns
    -------
    list of dict
        One dict per QP solved, mapping the conic's input names to numpy arrays.
    """
    rec: list[dict] = []
    orig = ctrl.reset

    def reset(m, x0, p):
        orig(m, x0, p)
        real = ctrl._qp

        class Recorder:
            def __call__(self, **kw):
                rec.append({k: np.array(v.nonzeros()) for k, v in kw.items()})
                return real(**kw)

            def stats(self):
                return real.stats()

        ctrl._qp = Recorder()

    ctrl.reset = reset
    try:
        run_python(model, scenario, ctrl)
    finally:
        ctrl.reset = orig
    return rec
