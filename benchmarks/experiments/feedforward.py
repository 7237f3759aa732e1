"""The holding-torque feedforward on the Fig 16 steps: none, and shares of it.

    python benchmarks/experiments/feedforward.py [controller ...]

Each shipped schedule (default: all four) with its governor, joint 5 stepped to 1-4 deg
(the 4 deg step limited to the certified envelope), with no feedforward and with 0.5,
0.6, 0.7, 0.85 and 1.0 of the model's holding torque: joint 5's largest and final error
against its (limited) reference, and the samples spent at a stop. Also printed: the
steady tau* the PI schedule's loops settle on against the model's holding torque (the
eq-20 estimate's bias: 0.84-0.90 of it on these holds).

Measured (PI schedules): without feedforward joint 5 ends 0.08-0.22 deg short after 4 s;
with 0.6 every step ends within 0.07 deg and with 0.7 within 0.05 deg, no contact
(feedforward_share.py adds the loaded holds, where 0.7 puts pi-current-sched's base joint on
its stop once in the limited 4 deg hold: the scheduled PI controllers use 0.6; pi-torque's
limited 4 deg step
passes its 3.6 deg target by 0.22 deg on the way); with 0.85 pi-torque overshoots onto the
stop at the limited 4 deg step, with 1.0 both do. PIDF schedules: without feedforward
within 0.001 deg; with 0.7 or more the limited 4 deg step reaches the stop, with the whole
of it every step overshoots (by 0.05-0.57 deg).
"""

import sys

import numpy as np

from spinectl import controllers, linearize, scenarios
from spinectl.cascaded import CascadedPI
from spinectl.model import Spine
from spinectl.params import load_params


def main():
    par = load_params()
    model = Spine(par)
    names = sys.argv[1:] or ["pi-current-sched", "pi-torque-sched", "pid-current-sched",
                             "pid-torque-sched"]
    for name in names:
        base = controllers.make(name, par, load_kg=0.0)
        env5 = np.rad2deg(base.governor.envelope_rad[4])
        for share in (None, 0.5, 0.6, 0.7, 0.85, 1.0):
            c = CascadedPI(par, base.arch, base.outer, base.inner, governor=base.governor,
                           feedforward_load_kg=None if share is None else 0.0,
                           feedforward_fraction=share or 1.0)
            for step in (1.0, 2.0, 3.0, 4.0):
                d = controllers.run(model, scenarios.fig16(par.n, step_deg=step), c).data
                th5 = np.rad2deg(d.theta5_rad.to_numpy())
                tgt = min(step, env5)
                contact = int((d[[f"contact{j}" for j in range(1, par.n + 1)]] != 0).sum().sum())
                print(f"{name} share {share}: {step:g} deg step, joint 5 max error "
                      f"{th5.max() - tgt:+.3f} deg, final {th5[-1] - tgt:+.3f} deg, samples at "
                      f"a stop {contact}", flush=True)
                if share is None and not base.outer.rate and step < env5:
                    th = d[[f"theta{j}_rad" for j in range(1, par.n + 1)]].to_numpy()[-1]
                    hold = linearize.holding_torque(par, th, 0.0)[4]
                    print(f"    steady tau*5 / holding torque at the final pose: "
                          f"{d.tau_ref5_Nm.iloc[-1] / hold:.3f}", flush=True)


if __name__ == "__main__":
    main()
