"""Benchmark: the 9 x 10 FEA map of the P1 actuator (`spinectl fea`) on 2 cores.

Runs :func:`spinectl.fea.sweep.run_map` on the shipped geometry (9 angles over +-4.5 deg,
10 currents up to 5 A) with 1 and with 2 worker processes, into a temporary folder, and
prints the wall time of each, their ratio, and the solve time of the rows' diagnostics
(solve_s per point). Baseline: the single-process run in the same process tree. Target:
the 2-core sweep in <= 60 s.

Then the coil model: the flux-map model's coil Function (spinectl.fluxmap, built from
the shipped data/p1_fea_flux.csv) against the Froehlich one (spinectl.flux.coil_function)
on the same 1000 (theta, i) points, each mapped and called alike; what the plant step
evaluates per coil, current and torque at the flux state (the map's one table,
FluxMap.state_function, against eq 16's inverse and eq 19); and a whole closed-loop
simulation (the fixed-gain torque
cascade on a 2 s Fig 16 step, compiled, after a first run that builds it) of the spine
with the FEA map as its coils against the shipped eq-16 spine (target: the flux map no
more than 2x slower).

    .venv/bin/python benchmarks/bench_fea.py [--angles 9] [--currents 10] [--skip-serial]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from spinectl.fea.geometry import load_geometry
from spinectl.fea.sweep import run_map


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--angles", type=int, default=9)
    ap.add_argument("--currents", type=int, default=10)
    ap.add_argument("--skip-serial", action="store_true", help="only the 2-process run")
    ap.add_argument("--coil-only", action="store_true", help="only the coil Function timing")
    a = ap.parse_args(argv)
    bench_coil()
    bench_simulation()
    if a.coil_only:
        return
    g = load_geometry()
    thetas = np.linspace(-g.theta_max_rad, g.theta_max_rad, a.angles)
    currents = np.linspace(5.0 / a.currents, 5.0, a.currents)
    print(f"{a.angles} angles x {a.currents} currents, shipped P1 geometry; cores "
          f"{os.cpu_count()}, load average at start {os.getloadavg()[0]:.2f}")
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        for jobs in ((2,) if a.skip_serial else (1, 2)):
            t0 = time.perf_counter()
            df = run_map(g, thetas, currents, Path(tmp) / f"map{jobs}.csv", jobs=jobs,
                         progress=False)
            times[jobs] = time.perf_counter() - t0
            print(f"jobs {jobs}: {times[jobs]:.1f} s wall; solves {df['solve_s'].sum():.1f} s "
                  f"(median {df['solve_s'].median():.2f} s per point, Newton iterations "
                  f"median {df['newton_iterations'].median():.0f}, max "
                  f"{df['newton_iterations'].max()}); elements {df['elements'].min()}-"
                  f"{df['elements'].max()}")
    if 1 in times:
        print(f"speed-up of 2 processes over 1: {times[1] / times[2]:.2f}x")
    print(f"target: 2-core sweep <= 60 s: {'met' if times[2] <= 60 else 'NOT met'} "
          f"({times[2]:.1f} s)")


def bench_coil(repeats: int = 200) -> None:
    """Flux-map coil Function against the Froehlich one (1000 points per call)."""
    import casadi as ca

    from identification.data import read_flux_csv
    from spinectl import flux as fx
    from spinectl.fluxmap import FluxMap
    from spinectl.params import load_params

    root = Path(__file__).resolve().parents[1]
    csv = root / "data" / "p1_fea_flux.csv"
    import pandas as pd
    tq = pd.read_csv(csv, comment="#")["torque_Nm"].to_numpy()
    fmap = FluxMap.from_data(read_flux_csv(csv), tq)
    c = load_params().flux
    n = 1000
    rng = np.random.default_rng(0)
    th = rng.uniform(-0.078, 0.078, (1, n))
    cur = rng.uniform(0, 5, (1, n))
    f_map = fmap.coil_function().map(n)
    f_fro = fx.coil_function(c.degree).map(n)
    from spinectl.codegen import compiled
    g_map, g_fro = compiled(f_map), compiled(f_fro)  # as the simulation runs them
    # what the plant evaluates per coil and sample: current and torque at the flux state
    lam = np.asarray(f_map(th, cur)[0])
    a_s, b_s = ca.SX.sym("lam"), ca.SX.sym("th")
    i_s = fx.current_function(c.degree)(a_s, b_s, c.alpha, c.beta)
    s_fro = ca.Function("s", [a_s, b_s], [i_s, fx.coil_function(c.degree)(
        b_s, i_s, c.alpha, c.beta)[4]]).map(n)
    s_map = fmap.state_function().map(n)
    h_map, h_fro = compiled(s_map), compiled(s_fro)
    runs = {"fluxmap": lambda: f_map(th, cur),
            "froehlich": lambda: f_fro(th, cur, c.alpha, c.beta),
            "fluxmap C": lambda: g_map(th, cur),
            "froehlich C": lambda: g_fro(th, cur, c.alpha, c.beta),
            "fluxmap plant table C": lambda: h_map(lam, th),
            "froehlich plant inverse C": lambda: h_fro(lam, th)}
    best = {k: np.inf for k in runs}
    for _ in range(repeats):  # interleaved, so machine load hits both alike
        for k, f in runs.items():
            t0 = time.perf_counter()
            f()
            best[k] = min(best[k], time.perf_counter() - t0)
    for k, v in best.items():
        print(f"coil Function, {n} points: {k} {v * 1e6:.0f} us (best of {repeats})")
    for tag in ("", " C"):
        r = best["fluxmap" + tag] / best["froehlich" + tag]
        print(f"coil Function flux map / Froehlich{tag or ' (CasADi VM)'}: {r:.2f}x")
    r = best["fluxmap plant table C"] / best["froehlich plant inverse C"]
    print(f"plant coil (flux, theta) -> (i, torque), flux-map table / eq-16 inverse, C: "
          f"{r:.2f}x")


def bench_simulation(repeats: int = 10) -> None:
    """A 2 s Fig 16 step (pi-torque) on the FEA-map spine against the eq-16 spine."""
    import pandas as pd

    from spinectl import controllers as ct
    from spinectl import linearize as lz
    from spinectl import scenarios as scn
    from spinectl.fluxmap import FluxMap
    from spinectl.params import load_params

    root = Path(__file__).resolve().parents[1]
    d = pd.read_csv(root / "data" / "p1_fea_flux.csv", comment="#")
    grid = {v: d.pivot(index="theta_rad", columns="current_A", values=v).to_numpy()
            for v in ("flux_Wb", "torque_Nm")}
    fmap = FluxMap.from_grid(np.unique(d.theta_rad), np.unique(d.current_A),
                             grid["flux_Wb"], grid["torque_Nm"], source="P1 FEA map")
    p = load_params()
    spines = {"froehlich": p, "fluxmap": p.with_(flux_map=fmap)}
    sc = scn.fig16(p.n, step_deg=2.0, duration_s=2.0)
    runs = {}
    for k, par in spines.items():
        model, ctrl = lz.model_for(par), ct.make("pi-torque", par)
        t0 = time.perf_counter()
        ct.run(model, sc, ctrl)  # builds and compiles
        print(f"simulation, {k}: first run (build, compile) {time.perf_counter() - t0:.1f} s")
        runs[k] = (model, ctrl)
    best = {k: np.inf for k in runs}
    for _ in range(repeats):
        for k, (model, ctrl) in runs.items():
            t0 = time.perf_counter()
            ct.run(model, sc, ctrl)
            best[k] = min(best[k], time.perf_counter() - t0)
    for k, v in best.items():
        print(f"simulation, {k}: 2 s Fig 16 step {v * 1e3:.0f} ms (best of {repeats})")
    r = best["fluxmap"] / best["froehlich"]
    print(f"simulation flux map / Froehlich: {r:.2f}x (target <= 2x: "
          f"{'met' if r <= 2 else 'NOT met'})")


if __name__ == "__main__":
    main()
