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

Large CSV (the second part): a synthetic flux CSV of ``--rows`` rows (default 1 M:
``theta_rad``, ``current_A``, ``flux_Wb``; eq 16, 1 % noise; written to a temporary
folder) is read with :func:`identification.read_flux_csv` (streamed, float columns
parsed directly) and with the former reader (the whole text in a string, then pandas
with ``dtype=str`` and ``pandas.to_numeric``; copied below as the baseline), and fitted
with :func:`identification.fit_flux`. Time: the two readers interleaved in this
process (median of ``--csv-repeats`` rounds). Memory, two measures:

* ``tracemalloc`` peak in this process: Python and numpy allocations only (pandas' C
  tokenizer allocates outside it, so this is a lower bound);
* RSS: each step in a fresh process (``multiprocessing`` spawn, Linux): the peak
  resident set during the step (``VmHWM`` of /proc/self/status, reset through
  /proc/self/clear_refs just before it) minus the resident set before it (modules
  imported, both readers and the fit run once on a small file; for the fit, the data
  already read).

Target: reading peak <= 3x the file.

    .venv/bin/python benchmarks/bench_fit.py [--repeats 25] [--part fit|csv|all]
        [--rows 1000000] [--csv-repeats 3]
"""

from __future__ import annotations

import argparse
import hashlib
import io
import multiprocessing
import os
import queue
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

import casadi as ca
import numpy as np
import pandas as pd
from scipy.optimize import curve_fit

from identification.data import FluxData, read_flux_csv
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
    ap.add_argument("--part", choices=("fit", "csv", "all"), default="all",
                    help="the 10,000-point fit against curve_fit, the large CSV, or both")
    ap.add_argument("--rows", type=int, default=1_000_000, help="rows of the large CSV")
    ap.add_argument("--csv-repeats", type=int, default=3, help="rounds of the CSV readers")
    a = ap.parse_args(argv)
    if a.part in ("fit", "all"):
        bench_small_fit(a.repeats)
    if a.part in ("csv", "all"):
        bench_large_csv(a.rows, a.csv_repeats)


def bench_small_fit(repeats: int):
    """The 10,000-point fit with intervals against curve_fit (the first part)."""
    a = argparse.Namespace(repeats=repeats)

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



# --------------------------------------------------------------------------- large CSV

def baseline_read_flux_csv(path):
    """The former reader (identification/data.py before the streamed one), as the
    baseline: the file's text in a string, every cell a Python str (pandas dtype=str),
    then pandas.to_numeric per column. Returns (theta, current, flux, weight, coil, lines)
    like FluxData (a file without coil or weight columns, as the benchmark writes)."""
    path = Path(path)
    raw = path.read_bytes()
    text = raw.decode("utf-8-sig")
    content = [k + 1 for k, ln in enumerate(text.splitlines())
               if ln.strip() and not ln.lstrip().startswith("#")]
    df = pd.read_csv(io.StringIO(text), comment="#", dtype=str, keep_default_na=False,
                     skipinitialspace=True)
    df.columns = [str(c).strip() for c in df.columns]
    lines = np.asarray(content[1:], dtype=int)
    sha = hashlib.sha256(raw).hexdigest()
    del raw, text, content

    def numbers(col):
        s = df[col].astype(str).str.strip()
        v = pd.to_numeric(s, errors="coerce").to_numpy(dtype=float)
        assert np.all(np.isfinite(v))
        return v

    theta, cur, lam = (numbers(c) for c in ("theta_rad", "current_A", "flux_Wb"))
    n = len(df)
    coil = np.full(n, "left", dtype=object)
    sign = np.ones(n)
    return sign * theta, cur, lam, np.ones(n), coil, lines, sha


def write_large_csv(path, rows: int) -> int:
    """A flux sweep of ``rows`` points (eq 16, paper's coefficients, 1 % noise, seed 0)."""
    n_angles = 200
    df = flux_sweep(angles_deg=np.linspace(-4.5, 4.5, n_angles),
                    currents_A=np.linspace(0.025, 5.0, -(-rows // n_angles)), noise=0.01,
                    seed=0).iloc[:rows]
    df = pd.DataFrame({"theta_rad": np.deg2rad(df["theta_deg"]),
                       "current_A": df["current_A"], "flux_Wb": df["flux_Wb"]})
    with open(path, "w") as fh:
        fh.write("# synthetic: eq 16 with the paper's coefficients, 1 % noise, seed 0\n")
        df.to_csv(fh, index=False, float_format="%.10g")
    return os.path.getsize(path)


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    raise KeyError(key)


def _step(what: str, path: str, results) -> None:
    """In a fresh process: the peak resident memory a step adds (bytes) and its time."""
    warm = Path(path).with_name(f"warm_{what}.csv")
    write_large_csv(warm, 2000)  # 200 angles x 10 currents
    read_flux_csv(warm)  # load pandas' parser and the readers' code paths
    baseline_read_flux_csv(warm)
    data = read_flux_csv(path) if what == "fit" else None
    if what == "fit":
        fit_flux(read_flux_csv(warm))  # load the compiled library
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")  # reset the peak (VmHWM) to the current resident set
    before = _status_kb("VmRSS")
    t0 = time.perf_counter()
    if what == "read":
        out = read_flux_csv(path)
    elif what == "baseline":
        out = baseline_read_flux_csv(path)
    else:
        out = fit_flux(data)
    dt = time.perf_counter() - t0
    results.put((_status_kb("VmHWM") - before, dt))
    del out


def _rss_of(what: str, path: str) -> tuple[int, float]:
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_step, args=(what, path, q))
    p.start()
    while True:
        try:
            out = q.get(timeout=1.0)
            break
        except queue.Empty:
            if not p.is_alive():
                raise RuntimeError(f"the {what} step failed (exit code {p.exitcode})") from None
    p.join()
    return out


def _tracemalloc_peak(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def bench_large_csv(rows: int, repeats: int):
    """Time and peak memory of reading and fitting a ``rows``-row flux CSV."""
    mb = 1e6
    with tempfile.TemporaryDirectory(prefix="bench_fit_") as tmp:
        path = str(Path(tmp) / "flux_large.csv")
        t0 = time.perf_counter()
        size = write_large_csv(path, rows)
        print(f"\nlarge CSV: {rows:,} rows, {size / mb:.1f} MB (written in "
              f"{time.perf_counter() - t0:.1f} s); cores {os.cpu_count()}, load average "
              f"{os.getloadavg()[0]:.2f}")
        new = read_flux_csv(path)  # the readers agree
        old = baseline_read_flux_csv(path)
        for a, b in zip((new.theta_rad, new.current_A, new.flux_Wb, new.weight, new.lines),
                        old[:4] + (old[5],), strict=True):
            assert np.array_equal(a, b)
        assert new.sha256 == old[6] and new.n == rows
        del new, old
        times = {"read_flux_csv": [], "baseline reader": []}
        for _ in range(repeats):
            for k, fn in (("read_flux_csv", read_flux_csv),
                          ("baseline reader", baseline_read_flux_csv)):
                t0 = time.perf_counter()
                fn(path)
                times[k].append(time.perf_counter() - t0)
        data = read_flux_csv(path)
        t0 = time.perf_counter()
        fit = fit_flux(data)
        fit_first = time.perf_counter() - t0
        fit_times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fit_flux(data)
            fit_times.append(time.perf_counter() - t0)
        trace = {"read_flux_csv": _tracemalloc_peak(lambda: read_flux_csv(path)),
                 "baseline reader": _tracemalloc_peak(lambda: baseline_read_flux_csv(path)),
                 "fit_flux": _tracemalloc_peak(lambda: fit_flux(data))}
        rss = {"read_flux_csv": _rss_of("read", path),
               "baseline reader": _rss_of("baseline", path),
               "fit_flux": _rss_of("fit", path)}
        print(f"  {'step':<17}{'median s':>9}{'tracemalloc peak':>18}{'RSS peak (fresh)':>18}"
              f"{'RSS / file':>11}")
        med = {k: statistics.median(v) for k, v in times.items()}
        med["fit_flux"] = statistics.median(fit_times)
        for k in ("read_flux_csv", "baseline reader", "fit_flux"):
            print(f"  {k:<17}{med[k]:>9.2f}{trace[k] / mb:>15.0f} MB{rss[k][0] / mb:>15.0f} MB"
                  f"{rss[k][0] / size:>10.2f}x")
        print(f"  fit_flux: first call {fit_first:.2f} s (library load), {fit.iterations} LM "
              f"iterations, {data.n:,} points; the fit's RSS is measured with the data read")
        r_t = statistics.median(np.array(times["baseline reader"]) / np.array(
            times["read_flux_csv"]))
        print("summary")
        print(f"  reading {rows:,} rows: {med['read_flux_csv']:.2f} s, {r_t:.1f}x faster than "
              f"the baseline; peak RSS {rss['read_flux_csv'][0] / size:.2f}x the file "
              f"(baseline {rss['baseline reader'][0] / size:.1f}x; target <= 3x: "
              f"{'met' if rss['read_flux_csv'][0] <= 3 * size else 'NOT met'})")
        print(f"  reading + fitting: {med['read_flux_csv'] + med['fit_flux']:.2f} s")


if __name__ == "__main__":
    main()
