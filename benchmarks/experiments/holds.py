"""The scheduled controllers on the paper's load test, judged on every joint.

    python benchmarks/experiments/holds.py [controller ...]

Table III holds at 0.458 kg (0-4 deg, 12 s) and Fig 16 steps of joint 5 (1-4 deg, 4 s):
per run the largest final error, the held joints' last-second peak-to-peak, stop
contacts after 2 s, the steady input power (last 2 s) against 1.5 x the paper's + 0.3 W,
and whether the reference was limited to the certified envelope.
"""

import sys

import numpy as np

from spinectl import controllers, scenarios
from spinectl.model import Spine
from spinectl.params import load_params


def make(name, par, load):
    """The registry's scheduled controller at a tip load (its schedule, governor and, for
    the PI ones, the holding-torque feedforward)."""
    return controllers.make(name, par, load_kg=load)

PAPER_W = {0: 3.905, 1: 5.278, 2: 6.400, 3: 5.637, 4: 4.189}


def judge(res, n, ref_deg, t_from, power_limit=None):
    d = res.data
    t = d["t_s"].to_numpy()
    th = np.rad2deg(np.column_stack([d[f"theta{j + 1}_rad"] for j in range(n)]))
    late = t >= t[-1] - 1.0
    p2p = th[late].max(axis=0) - th[late].min(axis=0)
    prev = (t >= t[-1] - 2.0) & (t < t[-1] - 1.0)
    p2p_prev = th[prev].max(axis=0) - th[prev].min(axis=0)
    err = np.abs(th[t >= t_from] - ref_deg[None, :]).max(axis=0)
    contact = [c for c in d.columns if c.startswith("contact")]
    touched = bool(contact) and bool(np.any(d.loc[t > 2.0, contact].to_numpy() != 0))
    ever = bool(contact) and bool(np.any(d[contact].to_numpy() != 0))
    lim = [c for c in d.columns if c.startswith("ref_limited")]
    limited = bool(lim) and bool(np.any(d[lim].to_numpy() > 0.5))
    pw = [c for c in d.columns if c.startswith("p_in") or c == "p_bus_W" or c == "power_W"]
    power = float(d.loc[t >= t[-1] - 2.0, pw].sum(axis=1).mean()) if pw else np.nan
    return {"max_err_deg": float(err.max()), "worst_joint": int(np.argmax(err)) + 1,
            "p2p_last_s_deg": float(p2p.max()), "growing": bool(np.any(p2p > 1.2 * p2p_prev
                                                                       + 1e-3)),
            "contact_after_2s": touched, "contact_ever": ever, "power_W": power,
            "power_limit_W": power_limit,
            "limited": limited}


def main():
    names = sys.argv[1:] or ["pid-torque-sched", "pid-current-sched", "pi-torque-sched",
                             "pi-current-sched"]
    par = load_params()
    model = Spine(par)
    n = par.n
    for name in names:
        for ang in (0.0, 1.0, 2.0, 3.0, 3.5, 4.0):
            sc = scenarios.table3(n, angle_deg=ang, load_kg=0.458)
            ctrl = make(name, par, 0.458)
            res = controllers.run(model, sc, ctrl)
            lim = 1.5 * PAPER_W.get(int(ang), np.nan) + 0.3 if ang == int(ang) else None
            env = getattr(ctrl, "governor", None)
            ref = np.full(n, ang)
            if env is not None:
                ref = np.minimum(ref, np.rad2deg(np.asarray(env.envelope_rad)))
            print(name, f"table3 {ang:g} deg", judge(res, n, ref, 6.0, lim), flush=True)
        for step in (1.0, 2.0, 3.0, 4.0):
            sc = scenarios.fig16(n, step_deg=step)
            ctrl = make(name, par, 0.0)
            res = controllers.run(model, sc, ctrl)
            ref = np.zeros(n)
            ref[4] = step
            env = getattr(ctrl, "governor", None)
            if env is not None:
                ref[4] = min(step, np.rad2deg(env.envelope_rad[4]))
            print(name, f"fig16 {step:g} deg", judge(res, n, ref, 2.7), flush=True)


if __name__ == "__main__":
    main()
