"""Open-loop simulation speed of the full 5-joint electromechanical spine with contacts.

Runs 10 s of simulated time at T_s = 1e-4 s (100,000 samples) and prints the wall
time and real-time factor of the rolled, compiled run, and the ratio against

(a) the same step Function (compiled) called once per sample from a Python loop,
(b) scipy ``solve_ivp`` on the same continuous right-hand side. solve_ivp knows no
    stops, so (b) runs a second scenario whose duties keep every joint inside its
    range; the rolled run is timed on that scenario too.

Usage: ``python benchmarks/bench_sim.py [--seconds 10]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from spinectl import codegen, simulate
from spinectl.model import Spine
from spinectl.params import load_params
from spinectl.scenarios import Scenario, Signal


def scenario(n: int, seconds: float, high: float = 0.08, low: float = 0.02) -> Scenario:
    """Duties that drive joints 1-3 into their upper, then their lower stops (high
    duty), and hold joints 4-5 inside their range (low duty)."""
    d1 = np.zeros(2 * n)
    d1[:3] = high  # left coils of joints 1-3
    d1[3:n] = low
    d2 = np.zeros(2 * n)
    d2[n:n + 3] = high  # then the right coils
    d2[n + 3:] = low
    return Scenario("bench", seconds, duty=Signal.from_arrays([0.0, seconds / 2], [d1, d2]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated time [s]")
    a = ap.parse_args()
    p = load_params()
    model = Spine(p)
    sc = scenario(p.n, a.seconds)
    dt = p.timing.plant_dt_s
    steps = int(round(a.seconds / dt))
    print(f"model: {p.n} joints, {model.layout.nx} states, dt = {dt} s, {steps} samples; "
          f"compiler: {codegen.compiler() or 'none (CasADi VM)'}")

    simulate.run(model, sc)  # compile (cached) and warm up
    t0 = time.perf_counter()
    res = simulate.run(model, sc)
    total = time.perf_counter() - t0
    rolled = res.wall_s
    contacts = int(np.abs(np.diff(res.data[[f"contact{j + 1}" for j in range(p.n)]]
                                  .to_numpy(), axis=0)).sum())
    print(f"rolled, compiled : {rolled:8.3f} s  real-time factor {a.seconds / rolled:7.1f}  "
          f"({contacts} contact transitions; {total:.3f} s with the DataFrame)")

    # (a) the same compiled step Function, one call per sample from Python
    step = codegen.compiled(model.step)
    pv = model.pvec()
    x = model.x0()
    s = np.zeros(p.n)
    w = np.zeros(p.n)
    duty = sc.duty.sample(np.arange(steps) * dt)
    t0 = time.perf_counter()
    for k in range(steps):
        x, s, _ = step(x, s, duty[k], w, pv, dt)
    loop = time.perf_counter() - t0
    x_end = np.asarray(x).ravel()
    z_end = res.data.iloc[-1][[f"theta{j + 1}_rad" for j in range(p.n)]].to_numpy()
    print(f"(a) Python loop  : {loop:8.3f} s  real-time factor {a.seconds / loop:7.1f}  "
          f"ratio {loop / rolled:6.1f}x  (final angles agree to "
          f"{np.abs(x_end[:p.n] - z_end).max():.1e} rad)")

    # (b) scipy solve_ivp on the continuous right-hand side, piecewise-constant duties
    sc = scenario(p.n, a.seconds, high=0.015, low=0.01)
    res = simulate.run(model, sc)
    assert (res.data[[f"contact{j + 1}" for j in range(p.n)]].to_numpy() == 0).all()
    rolled = res.wall_s
    print(f"rolled, interior : {rolled:8.3f} s  real-time factor {a.seconds / rolled:7.1f}")
    ode = codegen.compiled(model.ode)

    def rhs(t, xx):
        d = sc.duty.sample([t])[0]
        return np.asarray(ode(xx, d, w, pv)).ravel()

    last = res.data.iloc[-1][[f"theta{j + 1}_rad" for j in range(p.n)]].to_numpy()
    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0, a.seconds), model.x0(), method="RK45", rtol=1e-6, atol=1e-9,
                    max_step=1e-3)
    ivp = time.perf_counter() - t0
    print(f"(b) solve_ivp    : {ivp:8.3f} s  real-time factor {a.seconds / ivp:7.1f}  "
          f"ratio {ivp / rolled:6.1f}x  ({sol.nfev} rhs evaluations; {sol.message}; final "
          f"angles differ by {np.abs(sol.y[:p.n, -1] - last).max():.1e} rad)")


if __name__ == "__main__":
    main()
