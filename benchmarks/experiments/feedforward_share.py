"""The share of the holding torque the scheduled PI controllers feed forward, and the
governor's ramp, on the loaded Table III holds at 3-4 deg and the Fig 16 steps of 1-4 deg.

    python benchmarks/experiments/feedforward_share.py

Per controller, share and ramp: each run's final error against its (limited) reference
[deg] and its samples at a stop. Measured: 0.7 with the 0.75 s ramp puts
pi-current-sched's base joint on the stop (911 samples) in the limited loaded 4 deg hold;
0.6 with the 0.75 s ramp touches no stop in any run and ends every run within 0.07 deg
(0.5: within 0.093 deg; a 1.5 s ramp is slower still). Hence SCHEDULED_PI_FEEDFORWARD = 0.6.
"""

import numpy as np

from spinectl import controllers, scenarios
from spinectl.cascaded import CascadedPI
from spinectl.gains import ReferenceGovernor
from spinectl.model import Spine
from spinectl.params import load_params


def judge(d, ref):
    """(largest final error [deg], samples with any joint at a stop)."""
    th = np.rad2deg(d[[f"theta{j}_rad" for j in range(1, 6)]].to_numpy())
    ct = d[[f"contact{j}" for j in range(1, 6)]].to_numpy()
    return np.abs(th[-1] - ref).max(), int(ct.any(1).sum())


def main():
    p = load_params()
    m = Spine(p)
    cases = ((0.458, [scenarios.table3(p.n, angle_deg=a, load_kg=0.458) for a in (3, 3.5, 4)]),
             (0.0, [scenarios.fig16(p.n, step_deg=s) for s in (1.0, 2.0, 3.0, 4.0)]))
    for name in ("pi-current-sched", "pi-torque-sched"):
        for share in (0.5, 0.6, 0.7):
            for ramp in (0.75, 1.5):
                out = []
                for load, runs in cases:
                    base = controllers.make(name, p, load_kg=load)
                    c = CascadedPI(p, base.arch, base.outer, base.inner,
                                   governor=ReferenceGovernor(base.governor.envelope_rad, ramp),
                                   feedforward_load_kg=load, feedforward_fraction=share)
                    env = np.rad2deg(base.governor.envelope_rad)
                    for sc in runs:
                        d = controllers.run(m, sc, c).data
                        ref = np.rad2deg(d[[f"ref{j}_rad" for j in range(1, 6)]].to_numpy()[-1])
                        e, nc = judge(d, np.clip(ref, -env, env))
                        out.append(f"{sc.name}:{e:.3f}/{nc}")
                print(name, share, ramp, " ".join(out), flush=True)


if __name__ == "__main__":
    main()
