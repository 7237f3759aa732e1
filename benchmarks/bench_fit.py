"""Benchmark: a 10,000-point flux-linkage fit with confidence intervals.

Compares :func:`identification.fit_flux` (per-angle Fröhlich starts, joint
Levenberg-Marquardt on exact CasADi derivatives, covariance and 95 % intervals)
with ``scipy.optimize.curve_fit`` (MINPACK Levenberg-Marquardt with a
forward-difference Jacobian, and its covariance) on the same data, from the same
starting values, evaluating the same model (spinectl's eq 16, compiled the same
way), to the same cost.

Contenders (run interleaved, round after round, so that the load of a shared
machine hits all of them alike; medians and the median of the per-round ratios):

* ``fit_flux``: the whole fit, starting values included;
* ``fit_flux(start=p0)``: the same starting values curve_fit gets;
* ``curve_fit``: the model called as a CasADi Function (numpy in, numpy out);
* ``curve_fit, zero-copy``: the model called through CasADi's buffer interface,
  the fastest evaluation we could give the baseline.

Targets: fit with intervals <= 1 s; >= 5x faster than curve_fit.

    /work/venv/bin/python benchmarks/bench_fit.py [--repeats 25]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import casadi as ca
import numpy as np
from scipy.optimize import curve_fit

from identification.data import FluxData
from identification.fit import CHUNK, fit_flux, per_angle_start, start_values
from identification.synthetic import flux_sweep, paper_coeffs
from spinectl import flux as fx
from spinectl.codegen import compile_enabled, compiled


def flux_model(n: int, degree: int):
    """lambda(theta, i; p) at n points: spinectl's eq 16, compiled in chunks (the same
    evaluation path the fit uses, without the derivatives)."""
    th, i = ca.SX.sym("theta"), ca.SX.sym("i")
    p = ca.SX.sym("p", 2 * (degree + 1))
    lam = fx.coil_symbolic(th, i, p[:degree + 1], p[degree + 1:], "left")[0]
    f = ca.Function(f"flux_eval{degree}", [th, i, p], [lam])
    m = -(-n // CHUNK)
    chunk = compiled(f.map(f"flux_eval{degree}_x{CHUNK}", "serial", CHUNK, [2], []))
    return chunk.map("all", "serial", m, [2], []), m * CHUNK


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=25, help="rounds (default 25)")
    a = ap.parse_args(argv)

    angles = np.linspace(-4.5, 4.5, 50)
    currents = np.linspace(0.025, 5.0, 200)
    df = flux_sweep(angles_deg=angles, currents_A=currents, noise=0.01, seed=0)
    data = FluxData.from_arrays(np.deg2rad(df["theta_deg"]), df["current_A"], df["flux_Wb"],
                                source="bench: 50 angles x 200 currents, 1 % noise")
    n = data.n
    y = data.flux_Wb
    print(f"data: {n} points (50 angles x 200 currents), eq 16 with the paper's coefficients, "
          "1 % noise")
    print(f"compiled C: {compile_enabled()}; cores: {os.cpu_count()}; "
          f"load average at start {os.getloadavg()[0]:.2f}")

    t0 = time.perf_counter()
    fit = fit_flux(data)  # first call: loads (or compiles, once per machine) the C library
    print(f"first call (library load / compile): {(time.perf_counter() - t0) * 1e3:.0f} ms")
    p0 = start_values(per_angle_start(data), 2)

    model, n_pad = flux_model(n, 2)
    th_pad = np.ascontiguousarray(np.concatenate([data.theta_rad, np.zeros(n_pad - n)]))
    i_pad = np.ascontiguousarray(np.concatenate([data.current_A, np.zeros(n_pad - n)]))
    th_dm, i_dm = ca.DM(th_pad.reshape(1, -1)), ca.DM(i_pad.reshape(1, -1))

    def f_call(_x, *p):
        return np.asarray(model(th_dm, i_dm, ca.DM(p))).ravel()[:n]

    p_buf, out = np.zeros(p0.size), np.zeros(n_pad)
    buf, run = model.buffer()
    for k, arr in enumerate((th_pad, i_pad, p_buf)):
        buf.set_arg(k, memoryview(arr))
    buf.set_res(0, memoryview(out))

    def f_buf(_x, *p):
        p_buf[:] = p
        run()
        return out[:n].copy()

    def cost_of(p):
        return 0.5 * float(np.sum((f_buf(None, *p) - y) ** 2))

    tol = {}
    popt = curve_fit(f_call, None, y, p0=p0)[0]
    if cost_of(popt) > fit.cost * (1 + 1e-9):  # make the baseline reach our cost
        tol = {"ftol": 1e-14, "xtol": 1e-14, "gtol": 1e-14}

    contenders = {
        "fit_flux (whole fit)": lambda: fit_flux(data),
        "fit_flux(start=p0)": lambda: fit_flux(data, start=p0),
        "curve_fit": lambda: curve_fit(f_call, None, y, p0=p0, full_output=True, **tol),
        "curve_fit, zero-copy": lambda: curve_fit(f_buf, None, y, p0=p0, full_output=True,
                                                  **tol),
    }
    times = {k: [] for k in contenders}
    results = {}
    for _ in range(a.repeats):
        for k, fn in contenders.items():
            t0 = time.perf_counter()
            results[k] = fn()
            times[k].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    best = {k: min(v) for k, v in times.items()}

    def ratio(num, den):
        return statistics.median(np.array(times[num]) / np.array(times[den]))

    fit, fit_s = results["fit_flux (whole fit)"], results["fit_flux(start=p0)"]
    print(f"\n{a.repeats} interleaved rounds; load average at end {os.getloadavg()[0]:.2f}")
    print(f"  {'contender':<24}{'median ms':>10}{'best ms':>9}{'evaluations':>13}  final cost")
    for k in contenders:
        if k.startswith("fit_flux"):
            r = results[k]
            ev, cost = r.evaluations, r.cost
        else:
            pk, _, info, _, _ = results[k]
            ev, cost = info["nfev"], cost_of(pk)
        print(f"  {k:<24}{med[k] * 1e3:>10.2f}{best[k] * 1e3:>9.2f}{ev:>13}  {cost:.12g}")
    popt, pcov = results["curve_fit"][:2]
    se_o = np.concatenate([fit.coeffs.alpha_se, fit.coeffs.beta_se])
    print(f"  curve_fit {'default tolerances' if not tol else 'ftol = xtol = gtol = 1e-14'}; "
          f"cost (curve_fit - ours) / ours = {(cost_of(popt) - fit.cost) / fit.cost:+.1e}; "
          f"coefficients differ by <= {np.max(np.abs(popt / fit.coeffs.vector - 1)):.1e}, "
          f"standard errors by <= {np.max(np.abs(np.sqrt(np.diag(pcov)) / se_o - 1)):.1e} "
          "(relative)")
    print(f"  fit_flux: {fit.iterations} LM iterations; fit_flux(start=p0): {fit_s.iterations}")

    print("\nsummary (median of the per-round ratios)")
    print(f"  10,000-point fit with intervals: {med['fit_flux (whole fit)'] * 1e3:.1f} ms "
          f"(target <= 1 s): {'met' if med['fit_flux (whole fit)'] <= 1 else 'NOT met'}")
    for base in ("curve_fit", "curve_fit, zero-copy"):
        r_all = ratio(base, "fit_flux (whole fit)")
        r_same = ratio(base, "fit_flux(start=p0)")
        print(f"  {base} / fit_flux: {r_all:.1f}x for the whole fit (curve_fit given the "
              f"start for free), {r_same:.1f}x from the same start (target >= 5x: "
              f"{'met' if r_same >= 5 else 'NOT met'})")
    vm = []
    for _ in range(max(3, a.repeats // 5)):
        t0 = time.perf_counter()
        fit_flux(data, native=False)
        vm.append(time.perf_counter() - t0)
    print(f"  fit_flux with the CasADi VM instead of compiled C: {statistics.median(vm) * 1e3:.1f}"
          " ms median")
    c = paper_coeffs()
    print(f"  recovered vs the paper's coefficients (max relative error): "
          f"{np.max(np.abs(fit.coeffs.vector / c.vector - 1)):.2%} (1 % noise)")


if __name__ == "__main__":
    main()
