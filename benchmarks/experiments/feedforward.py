"""The holding-torque feedforward on the Fig 16 steps: with and without it, two ramps.

    python benchmarks/experiments/feedforward.py

The shipped PIDF schedules, joint 5 stepped to 3 and 4 deg (the 4 deg step limited to
the certified envelope): the largest angle joint 5 reaches, its final angle and the
samples it spends at the stop. Measured: with the feedforward joint 5 overshoots to
3.4-3.7 deg on the 3 deg step and rides the 4.5 deg stop for about 0.8 s on the 4 deg one
(either ramp); without it neither overshoots. The scheduled controllers therefore run
without it (``CascadedPI(feedforward_load_kg=...)`` keeps it as an option).
"""

import numpy as np

from spinectl import controllers, scenarios
from spinectl.cascaded import CascadedPI
from spinectl.gains import ReferenceGovernor
from spinectl.model import Spine
from spinectl.params import load_params


def main():
    par = load_params()
    model = Spine(par)
    for name in ("pid-current-sched", "pid-torque-sched"):
        base = controllers.make(name, par, load_kg=0.0)
        for ff in (0.0, None):
            for ramp in (0.75, 1.5):
                for step in (3.0, 4.0):
                    c = CascadedPI(par, base.arch, base.outer, base.inner,
                                   governor=ReferenceGovernor(base.governor.envelope_rad, ramp),
                                   feedforward_load_kg=ff)
                    d = controllers.run(model, scenarios.fig16(par.n, step_deg=step), c).data
                    print(f"{name} {'feedforward' if ff is not None else 'none':11s} ramp "
                          f"{ramp:g} s, {step:g} deg step: joint 5 max "
                          f"{np.rad2deg(d.theta5_rad.max()):.3f} deg, final "
                          f"{np.rad2deg(d.theta5_rad.iloc[-1]):.3f} deg, samples at the stop "
                          f"{int((d.contact5 != 0).sum())}", flush=True)


if __name__ == "__main__":
    main()
