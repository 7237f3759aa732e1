"""The RTI's first sample against the others: its wall time and phases (feedback,
preparation) and the start-up's, on the default comparison's scenarios (0.1 s each).

Measured on the default spine (2 cores, load average 0.6, the CasADi wheel's HPIPM),
this script run twice, alternating with a checkout of the code before the start-up
prepared the first QP: before, the first sample's feedback took 1.6-3.0 ms (the first
preparation and its QP inside it) and its call 2.7-5.0 ms; since, its feedback takes
0.3-0.5 ms and its call 1.4-2.6 ms, the start-up 3.1-5.4 ms instead of 1.8-3.5 ms,
the other samples' median 1.1-2.1 ms either way (the machine's speed drifted by
nearly 2x within minutes).

Usage::

    python benchmarks/experiments/rti_first_sample.py
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from spinectl import scenarios as scn  # noqa: E402
from spinectl.model import Spine  # noqa: E402
from spinectl.mpc import NMPC  # noqa: E402
from spinectl.params import load_params  # noqa: E402
from spinectl.simulate import run_python  # noqa: E402


def main():
    params = load_params()
    model = Spine(params)
    runs = [scn.fig16(params.n, d, duration_s=0.1) for d in (1, 2, 3, 4)]
    runs += [scn.table3(params.n, d, duration_s=0.1) for d in (0, 2, 4)]
    print(f"load average {os.getloadavg()[0]:.2f}")
    for sc in runs:
        st = run_python(model, sc, NMPC(params, "rti")).stats
        t = np.asarray(st["solve_time_s"], float) * 1e3
        print(f"{sc.name:<15} first sample {t[0]:5.2f} ms (feedback "
              f"{st['feedback_time_s'][0] * 1e3:5.2f}, preparation "
              f"{st['prep_time_s'][0] * 1e3:5.2f}); start-up {st['startup_time_s'][0] * 1e3:5.2f}"
              f" ms; the others: median {np.median(t[1:]):5.2f}, max {t[1:].max():5.2f} ms")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
