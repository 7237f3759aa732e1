"""Closed-loop simulation speed: both cascaded PI architectures, 5 joints, 10 kHz inner loop.

Runs the Fig 16 step (joint 5 to 2 deg) for 10 s of simulated time with the plant,
contacts and controller rolled as one compiled CasADi Function
(:func:`spinectl.simulate.run`) and prints, per architecture:

* wall time of the rolled run (best of ``--repeat``; compilation excluded, reported
  separately) and the real-time factor, target >= 50 on 2 cores;
* the ratio against a Python loop stepping the *same* controller Function and the
  *same* plant step Function once per plant sample, target >= 10. Two such
  baselines are timed on a shorter horizon and scaled per sample: (a) the
  controller Function and ``Spine.step`` called separately (CasADi VM, the
  straightforward Python implementation), (b) the fused, compiled ``loop_step``
  Function called from Python (the strongest per-sample baseline).

The Python loops are checked against the rolled run over their horizon. The machine
may be shared: timings are noisy, the load average is printed.

Usage: ``python benchmarks/bench_closed_loop.py [--duration 10] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from spinectl import controllers, scenarios, simulate
from spinectl.codegen import compile_enabled, compiled
from spinectl.model import Spine
from spinectl.params import load_params


def python_loop_separate(model, ctrl, sc, steps, dt):
    """Baseline (a): controller Function + Spine.step from Python, per plant sample."""
    f = ctrl.build(model)
    pc = ctrl.pvec()
    p = model.pvec(model.params, sc.load_kg)
    t = np.arange(steps) * dt
    ref = sc.reference.sample(t)
    n = model.n
    x = model.x0(sc.theta0)
    s = np.zeros(n)
    xc = ctrl.xc0(model, x)
    w = np.zeros(n)
    u0 = np.zeros(2 * n)
    th = np.empty((steps, n))
    t0 = time.perf_counter()
    for k in range(steps):
        th[k] = x[:n]
        i_l, i_r, *_ = model.outputs(x, u0, p)
        meas = np.concatenate([x[:n], np.asarray(i_l).ravel(), np.asarray(i_r).ravel()])
        xc, u, _ = f(xc, meas, ref[k], pc)
        xn, sn, _ = model.step(x, s, u, w, p, dt)
        x, s = np.asarray(xn).ravel(), np.asarray(sn).ravel()
    return time.perf_counter() - t0, th


def python_loop_fused(model, ctrl, sc, steps, dt, native):
    """Baseline (b): the compiled one-sample loop_step Function from Python."""
    g = simulate.loop_step(model, ctrl)
    g = compiled(g) if native else g
    pc = ctrl.pvec()
    p = model.pvec(model.params, sc.load_kg)
    t = np.arange(steps) * dt
    ref = sc.reference.sample(t)
    n = model.n
    z = np.concatenate([model.x0(sc.theta0), np.zeros(n), ctrl.xc0(model, None)])
    w = np.zeros(n)
    noise = np.zeros(2 * n)
    th = np.empty((steps, n))
    g(z, ref[0], w, noise, p, pc, [0.0], dt)  # warm
    t0 = time.perf_counter()
    for k in range(steps):
        th[k] = z[:n]
        zn, _ = g(z, ref[k], w, noise, p, pc, [0.0], dt)
        z = np.asarray(zn).ravel()
    return time.perf_counter() - t0, th


def chunk_times(model, ctrl, sc, dt, native):
    """Per-chunk wall times [s] of the compiled rollout alone (no result assembly): the
    median says what a busy machine gives, the fastest what an idle core gives."""
    f = simulate.chunk_function(model, ctrl, simulate.CHUNK, native)
    steps = int(round(sc.duration_s / dt))
    t = np.arange(steps) * dt
    cmd = sc.reference.sample(t)
    w = np.zeros((steps, model.n))
    noise = np.zeros((steps, 2 * model.n))
    p = model.pvec(model.params, sc.load_kg)
    pc = ctrl.pvec()
    z = np.concatenate([model.x0(sc.theta0), np.zeros(model.n), ctrl.xc0(model, None)])
    per = []
    for k0 in range(0, steps - simulate.CHUNK + 1, simulate.CHUNK):
        sl = slice(k0, k0 + simulate.CHUNK)
        t0 = time.perf_counter()
        zk, _ = f(z, cmd[sl], w[sl], noise[sl], p, pc, [0.0], dt)
        per.append(time.perf_counter() - t0)
        z = zk[-1]
    return np.array(per) / simulate.CHUNK


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated time [s]")
    ap.add_argument("--repeat", type=int, default=3, help="timed repeats of the rolled run")
    ap.add_argument("--baseline-s", type=float, default=0.5,
                    help="simulated time of the Python-loop baselines [s] (scaled per sample)")
    a = ap.parse_args(argv)
    par = load_params()
    model = Spine(par)
    dt = par.timing.plant_dt_s
    native = compile_enabled()
    print(f"closed loop, {par.n} joints, plant and inner loop at {1 / dt:.0f} Hz, outer loop "
          f"at {1 / par.timing.outer_dt_s:.0f} Hz, {a.duration:g} s simulated, "
          f"{'compiled C' if native else 'CasADi VM (no compiler)'}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    sc = scenarios.fig16(par.n, 2.0, duration_s=a.duration)
    steps = int(round(a.duration / dt))
    nb = int(round(a.baseline_s / dt))
    short = scenarios.fig16(par.n, 2.0, duration_s=a.baseline_s)
    rows = []
    for arch in ("current", "torque"):
        ctrl = controllers.make(f"pi-{arch}", par)
        t0 = time.perf_counter()
        simulate.run(model, scenarios.fig16(par.n, 2.0, duration_s=0.2), ctrl, native=native)
        t_compile = time.perf_counter() - t0
        walls, totals = [], []
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            res = simulate.run(model, sc, ctrl, native=native)
            totals.append(time.perf_counter() - t0)
            walls.append(res.wall_s)
        wall, total = min(walls), min(totals)
        ref_th = simulate.run(model, short, ctrl, native=native).data[
            [f"theta{j + 1}_rad" for j in range(par.n)]].to_numpy()
        t_sep, th_sep = python_loop_separate(model, ctrl, short, nb, dt)
        t_fus, th_fus = python_loop_fused(model, ctrl, short, nb, dt, native)
        for name, th in (("separate", th_sep), ("fused", th_fus)):
            err = np.abs(th - ref_th[:nb]).max()
            if err > 1e-9:
                raise SystemExit(f"{name} Python loop differs from the rolled run by {err:.3g} rad")
        us = wall / steps * 1e6
        per = chunk_times(model, ctrl, sc, dt, native) * 1e6
        us_sep, us_fus = t_sep / nb * 1e6, t_fus / nb * 1e6
        instr = simulate.loop_step(model, ctrl).n_instructions()
        cinstr = ctrl.build(model).n_instructions()
        rows.append((arch, wall, total, us, us_sep, us_fus))
        print(f"\npi-{arch}: controller step {cinstr} SX instructions, whole sample {instr}; "
              f"first build + compile {t_compile:.2f} s")
        print(f"  rolled run:   {wall:.3f} s for {a.duration:g} s ({us:.2f} us/sample), "
              f"real-time factor {a.duration / wall:.1f} (target >= 50); end to end with the "
              f"DataFrame {total:.3f} s, RTF {a.duration / total:.1f}")
        print(f"  compiled chunks alone: median {np.median(per):.2f} us/sample (RTF "
              f"{1e6 * dt / np.median(per):.0f}), fastest {per.min():.2f} us/sample (RTF "
              f"{1e6 * dt / per.min():.0f})")
        print(f"  Python loop (a) controller + Spine.step, VM: {us_sep:.1f} us/sample -> "
              f"ratio {us_sep / us:.0f}x")
        print(f"  Python loop (b) fused loop_step, {'compiled' if native else 'VM'}: "
              f"{us_fus:.1f} us/sample -> ratio {us_fus / us:.1f}x (target >= 10)")
    print("\nsummary (arch, rolled wall s, end-to-end s, us/sample, python (a) us, python (b) us)")
    for r in rows:
        print("  " + ", ".join(f"{v:.4g}" if isinstance(v, float) else v for v in r))


if __name__ == "__main__":
    main()
