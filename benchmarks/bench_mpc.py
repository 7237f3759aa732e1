"""Benchmark: the RTI NMPC's latency per sample, old QP path against new, beside the converged
NMPC and do-mpc.

One model: the default 5-joint spine, full electromechanical (20 states, 10
duty-cycle inputs); the horizon, sample time, cost and bounds of the ``[mpc]`` table;
the same state estimate and closed loop (:func:`spinectl.simulate.run_python`).
Two scenarios: the Fig 16 3 deg step of joint 5, and a loaded Table III hold (every
joint ramped to 2 deg with the paper's tip load, then held).

Controllers, all in one process, the two RTI paths interleaved run by run:

* ``rti-conic``: the RTI with its QP through CasADi's ``conic`` HPIPM, solved after the
  measurement (the old path, ``qp_solver = "hpipm"``, ``feedback = "qp"``);
* ``rti-direct-qp``: HPIPM's OCP-QP interface called directly on numpy buffers, the QP
  still solved after the measurement (``qp_solver = "hpipm-ocp"``, ``feedback = "qp"``);
* ``rti-direct``: the new path, the defaults (``qp_solver = "hpipm-ocp"``,
  ``feedback = "sensitivity"``): the QP solved in the preparation at the predicted
  state, the duty moved by its gain on the state estimate;
* ``converged``: IPOPT to convergence every sample (the same OCP);
* ``do-mpc``: do-mpc's MPC as its users write it: the continuous model (the same ODE
  expression, :attr:`spinectl.model.Spine.ode` with its flux guard), do-mpc's own
  orthogonal collocation (Radau, degree 2, two elements per sample), IPOPT with the
  converged NMPC's options, its own warm start, the joint range and the current limit
  as soft constraints (hard, IPOPT finds the NLP infeasible right after the step when
  the controller has no preview; the NMPC relaxes its angle bounds there).

Latency as a control engineer reads it: ``feedback`` is the time from the measurement
to the duty cycles (what delays the loop), ``prep`` the preparation of the next QP
after the duty is out, ``sample`` both (must fit in the sample time); p50, p95, p99,
max and the share of samples over the sample time. Also the QP time per iteration and
the closed-loop cost (the NMPC's stage cost summed over the run; lower is better).

Whether the controllers preview the reference is said in every line (``--preview``:
``off``, the ``[mpc]`` default: they see the current reference only; ``on``: the
reference over the horizon; ``both``).

Usage::

    python benchmarks/bench_mpc.py [--duration 1.0] [--hold-duration 0.3] [--repeats 2]
        [--preview off|on|both] [--dompc-duration 0.06] [--skip-dompc] [--skip-converged]
        [--skip-fast] [--skip-candidates]

Targets (issue 18), 2 ms sample on 2 cores: sample median <= 1.0 ms, p99 <= 2.0 ms,
feedback p99 <= 0.5 ms; the new path's closed-loop cost within 1 % of the old one's.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from spinectl import scenarios as scn  # noqa: E402
from spinectl.model import Spine  # noqa: E402
from spinectl.mpc import NMPC, closed_loop_cost, latency_summary  # noqa: E402
from spinectl.params import load_params  # noqa: E402
from spinectl.simulate import PyController, run_python  # noqa: E402

PATHS = {"rti-conic": {"qp_solver": "hpipm", "feedback": "qp"},
         "rti-direct-qp": {"qp_solver": "hpipm-ocp", "feedback": "qp"},
         "rti-direct": {"qp_solver": "hpipm-ocp", "feedback": "sensitivity"}}


class DoMPC(PyController):
    """do-mpc's MPC on the NMPC's cost and constraints, with its own model discretisation
    (orthogonal collocation of the continuous model), as a do-mpc user sets it up."""

    name = "do-mpc"

    def __init__(self, params, scenario, preview: bool):
        self.ref_nmpc = NMPC(params, "rti", preview=preview)  # settings, estimator, bounds
        self.params = params
        self.scenario = scenario
        self.dt_s = self.ref_nmpc.dt_s
        self.preview = self.ref_nmpc.preview
        self.events = []

    def reset(self, model, x0, p):
        import do_mpc

        c = self.ref_nmpc
        c.reset(model, x0, p)
        ocp, s, pv, dt = c._ocp, c.settings, c.p, c.dt_s
        n, nx, nu, N = ocp.n, ocp.nx, ocp.nu, ocp.N
        t0 = time.perf_counter()
        m = do_mpc.model.Model("continuous", "SX")
        x = m.set_variable("_x", "x", (nx, 1))
        u = m.set_variable("_u", "u", (nu, 1))
        r = m.set_variable("_tvp", "ref", (n, 1))
        xdot, _, _ = ocp.ode_j(x, u, pv)  # the model's ODE with the plant's flux guard
        m.set_rhs("x", xdot)
        i_l, i_r, *_ = model.outputs(x, u, pv)
        m.set_expression("cur", ca.vertcat(i_l, i_r))
        wts = s.weights()
        m.set_expression("lterm", ocp.node_cost(x, r, pv, dt, wts, 1.0)[0])
        track = np.where(np.arange(wts.size) == 0, wts, 0.0)
        m.set_expression("mterm", ocp.node_cost(x, r, pv, dt, track, s.terminal_weight)[0])
        m.setup()
        mpc = do_mpc.controller.MPC(m)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = dt
        mpc.settings.state_discretization = "collocation"
        mpc.settings.collocation_type = "radau"
        mpc.settings.collocation_deg = 2
        mpc.settings.collocation_ni = 2
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {
            "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0,
            "ipopt.max_iter": s.ipopt_max_iter, "ipopt.tol": s.ipopt_tol,
            "ipopt.acceptable_tol": s.ipopt_acceptable_tol, "ipopt.acceptable_iter": 5}
        mpc.set_objective(lterm=m.aux["lterm"], mterm=m.aux["mterm"])
        mpc.set_rterm(u=s.rate_weight)
        lb, ub = c._lbw[ocp.ix[0]].copy(), c._ubw[ocp.ix[0]].copy()
        lim, ahead = c.theta_max, bool(c.preview)
        # the joint range and the current limit as do-mpc's soft constraints (hard ones make
        # IPOPT report the NLP infeasible right after a step without preview; the NMPC
        # relaxes its angle bounds then)
        lb[:n], ub[:n] = -np.inf, np.inf
        mpc.set_nl_cons("theta_hi", x[:n], ub=lim, soft_constraint=True,
                        penalty_term_cons=1e3)
        mpc.set_nl_cons("theta_lo", -x[:n], ub=lim, soft_constraint=True,
                        penalty_term_cons=1e3)
        mpc.bounds["lower", "_x", "x"] = lb
        mpc.bounds["upper", "_x", "x"] = ub
        mpc.bounds["lower", "_u", "u"] = 0.0
        mpc.bounds["upper", "_u", "u"] = 1.0
        mpc.set_nl_cons("cur", m.aux["cur"], ub=c.i_max, soft_constraint=True,
                        penalty_term_cons=1e3)
        tvp = mpc.get_tvp_template()

        def tvp_fun(t_now):
            times = t_now + (np.arange(N + 1) * dt if ahead else np.zeros(N + 1))
            rows = self.scenario.reference.sample(times)
            for k in range(N + 1):
                tvp["_tvp", k, "ref"] = np.clip(rows[k], -lim, lim)
            return tvp

        mpc.set_tvp_fun(tvp_fun)
        mpc.setup()
        mpc.x0 = x0
        mpc.set_initial_guess()
        self.mpc = mpc
        self.setup_s = time.perf_counter() - t0
        self.x_hat, self.u_prev, self.first = np.asarray(x0, float), np.zeros(nu), True

    def step(self, t, meas, ref):
        c = self.ref_nmpc
        t0, c0 = time.perf_counter(), time.process_time()
        x_hat, _ = c._estimate(meas, self.x_hat, self.u_prev, c.p, c.dt_s,
                               c.settings.observer_gain, float(self.first))
        x_hat = np.asarray(x_hat).ravel()
        u = np.asarray(self.mpc.make_step(x_hat)).ravel()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        st = self.mpc.solver_stats
        ok = bool(st.get("success", False))
        if not ok:
            self.events.append({"t_s": t, "message": st.get("return_status", "")})
        self.x_hat, self.u_prev, self.first = x_hat, u, False
        return u, {"solve_time_s": wall, "feedback_time_s": wall, "prep_time_s": 0.0,
                   "cpu_time_s": cpu, "iterations": st.get("iter_count", 0),
                   "success": int(ok), "fallback": 0}


def scenarios(params, a):
    """(label, scenario, warm-up scenario) for the Fig 16 step and the loaded hold."""
    n = params.n
    fig = scn.fig16(n, a.step_deg, t_step_s=0.02, duration_s=a.duration)
    hold = scn.table3(n, angle_deg=2.0, t_start_s=0.0, ramp_s=0.05, duration_s=a.hold_duration)
    return [("fig16 3deg", fig), ("table3 hold", hold)]


def run(model, ctrl, sc):
    res = run_python(model, sc, ctrl)
    return res, latency_summary(res.stats, ctrl.dt_s, getattr(ctrl, "qp_path", ctrl.name))


def fmt_row(name, prev, st, cost, wall=None):
    ms = 1e3

    def q(phase):
        return (f"{st[phase + '_p50_s'] * ms:6.3f} {st[phase + '_p95_s'] * ms:6.3f} "
                f"{st[phase + '_p99_s'] * ms:6.3f} {st[phase + '_max_s'] * ms:6.2f}")

    it = st["qp_time_per_iteration_s"]
    return (f"{name:<13} {prev:<4} {q('sample')} | {q('feedback')} | "
            f"{st['prep_p50_s'] * ms:6.3f} {st['over_sample_share'] * 100:5.1f}% | "
            f"{st['qp_iterations_mean']:5.1f} {it * ms if np.isfinite(it) else np.nan:6.3f} "
            f"{st.get('qp_in_feedback', st['samples']):4d} "
            f"{st['failures']:4d} {st['fallbacks']:4d} | {cost:9.5f}")


HEADER = (f"{'controller':<13} {'prev':<4} {'sample p50  p95    p99    max':<27} | "
          f"{'feedback p50 p95  p99    max':<27} | {'prep50':>6} {'>dt':>6} | "
          f"{'iter':>5} {'ms/it':>6} {'qpfb':>4} {'fail':>4} {'fb':>4} | {'cost':>9}")
LEGEND = ("qpfb: samples whose QP was solved between the measurement and the duty; fail: "
          "samples without a usable solution; fb: fallbacks; cost: the closed-loop cost")


def qp_candidates(params, model, count: int = 12):
    """The recorded QPs of a closed loop solved by the candidate QP solvers (median time,
    iterations, largest difference from conic HPIPM's duties)."""
    from spinectl.mpc import _hpipm
    from spinectl.mpc._record import record_qps

    ctrl = NMPC(params, "rti", qp_solver="hpipm", preview=True)
    rec = record_qps(ctrl, model, scn.fig16(params.n, 3.0, t_step_s=0.02, duration_s=0.06))
    ocp, s = ctrl._ocp, ctrl.settings
    qps = rec[1:count + 1]
    cands = {"conic piqp": ("piqp", {}), "conic daqp": ("daqp", {}),
             "conic proxqp": ("proxqp", {"proxqp": {"eps_abs": 1e-9}})}
    iu = ocp.iu.ravel()
    print(f"\nQP candidates on {len(qps)} recorded QPs of the Fig 16 step (600 variables, "
          "400 equalities; the RTI's scaled QP); times: median per QP, wall:")
    # the two HPIPM paths interleaved QP by QP (the machine's load changes within seconds)
    conic = ca.conic("cand_hpipm", "hpipm", {"h": ocp.H_sp, "a": ocp.A_sp},
                     dict(ocp.hpipm_struct, error_on_fail=False,
                          hpipm={"mode": s.qp_mode, "iter_max": s.qp_max_iter,
                                 "res_m_max": s.qp_comp_tol, "mu0": s.qp_mu0}))
    maps = _hpipm.block_maps(ocp.N, ocp.nx, ocp.nu, ocp.iu, ocp.ix, ocp.scale, ocp.H_sp,
                             ocp.A_sp)
    direct = _hpipm.OcpQP(ocp.N, ocp.nx, ocp.nu, maps, mode=s.qp_mode, iter_max=s.qp_max_iter,
                          mu0=s.qp_mu0, tol_comp=s.qp_comp_tol)
    out = {"conic hpipm": ([], [], []), "hpipm-ocp": ([], [], [])}
    for _ in range(3):
        for q in qps:
            h, a_ = ca.DM(ocp.H_sp, q["h"]), ca.DM(ocp.A_sp, q["a"])
            t0 = time.perf_counter()
            x = conic(h=h, g=q["g"], a=a_, lba=q["lba"], uba=q["uba"], lbx=q["lbx"],
                      ubx=q["ubx"])["x"]
            t1 = time.perf_counter()
            dz, _, it = direct.solve(q["h"], q["g"], q["a"], q["lba"], q["lbx"], q["ubx"])
            t2 = time.perf_counter()
            for name, dt, its, xx in (("conic hpipm", t1 - t0, conic.stats()["iter_count"],
                                       np.array(x).ravel()), ("hpipm-ocp", t2 - t1, it,
                                                              dz.copy())):
                out[name][0].append(dt)
                out[name][1].append(its)
                out[name][2].append(xx)
    ref = np.array(out["conic hpipm"][2])
    for name, (ts, its, xs) in out.items():
        print(f"  {name:<14} median {np.median(ts) * 1e3:8.3f} ms, iterations "
              f"{np.median(its):4.0f}, {np.sum(ts) / np.sum(its) * 1e3:.3f} ms per iteration, "
              f"duties vs conic hpipm {np.abs(np.array(xs) - ref)[:, iu].max() * 0.1:.1e}")
    ref = ref[:len(qps)]
    for name, (plugin, opts) in cands.items():
        if not ca.has_conic(plugin):
            continue
        solver = ca.conic(name.replace(" ", "_"), plugin, {"h": ocp.H_sp, "a": ocp.A_sp},
                          dict(opts, error_on_fail=False))
        ts, xs = [], []
        for q in qps:
            h, a_ = ca.DM(ocp.H_sp, q["h"]), ca.DM(ocp.A_sp, q["a"])
            t0 = time.perf_counter()
            x = solver(h=h, g=q["g"], a=a_, lba=q["lba"], uba=q["uba"], lbx=q["lbx"],
                       ubx=q["ubx"])["x"]
            ts.append(time.perf_counter() - t0)
            xs.append(np.array(x).ravel())
        print(f"  {name:<14} median {np.median(ts) * 1e3:8.3f} ms, duties vs conic hpipm "
              f"{np.abs(np.array(xs) - ref)[:, iu].max() * 0.1:.1e}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=1.0,
                    help="simulated time of the Fig 16 step run [s] (default 1.0: 500 samples)")
    ap.add_argument("--hold-duration", type=float, default=0.3,
                    help="simulated time of the loaded Table III hold [s] (default 0.3)")
    ap.add_argument("--step-deg", type=float, default=3.0, help="Fig 16 step of joint 5 [deg]")
    ap.add_argument("--repeats", type=int, default=2,
                    help="interleaved runs of each RTI path per scenario (default 2)")
    ap.add_argument("--preview", choices=("off", "on", "both"), default="both",
                    help="reference preview of the controllers (default both)")
    ap.add_argument("--dompc-duration", type=float, default=0.06,
                    help="simulated time of the do-mpc run [s] (default 0.06; Fig 16 step)")
    ap.add_argument("--skip-dompc", action="store_true", help="leave do-mpc out")
    ap.add_argument("--skip-converged", action="store_true", help="leave the converged NMPC out")
    ap.add_argument("--skip-fast", action="store_true",
                    help="leave the 1 ms sample variant out")
    ap.add_argument("--skip-candidates", action="store_true",
                    help="leave the QP candidates on recorded QPs out")
    a = ap.parse_args()

    params = load_params()
    model = Spine(params)
    lim = params.mechanics.joint_limit_rad
    s = NMPC(params, "rti").settings
    previews = {"off": [False], "on": [True], "both": [False, True]}[a.preview]
    print(f"model: {params.n} joints, {4 * params.n} states, {2 * params.n} inputs; horizon "
          f"N = {s.horizon}, dt = {s.dt_s * 1e3:g} ms, {s.integrator} x{s.substeps}, "
          f"{s.threads} thread(s); preview: {a.preview} ([mpc] default: "
          f"{'on' if s.preview else 'off'})")
    # build / compile / load once, outside the timing
    for kw in PATHS.values():
        run_python(model, scn.fig16(params.n, 1.0, t_step_s=0.0, duration_s=0.004),
                   NMPC(params, "rti", **kw))
    results = {}
    for label, sc in scenarios(params, a):
        for prev in previews:
            tag = "on" if prev else "off"
            print(f"\n{label} ({sc.name}, {sc.duration_s:g} s = "
                  f"{int(round(sc.duration_s / s.dt_s))} samples), preview {tag}; times in ms")
            print(HEADER)
            print(LEGEND)
            for rep in range(a.repeats):
                order = list(PATHS.items()) if rep % 2 == 0 else list(PATHS.items())[::-1]
                for name, kw in order:
                    ctrl = NMPC(params, "rti", preview=prev, **kw)
                    res, st = run(model, ctrl, sc)
                    cost = closed_loop_cost(res, s, lim)
                    results.setdefault((label, tag, name), []).append((st, cost))
                    print(fmt_row(name, tag, st, cost))
            if not a.skip_converged:
                ctrl = NMPC(params, "converged", preview=prev)
                res, st = run(model, ctrl, sc)
                cost = closed_loop_cost(res, s, lim)
                results[(label, tag, "converged")] = [(st, cost)]
                print(fmt_row("converged", tag, st, cost))
            if not a.skip_dompc and label.startswith("fig16"):
                try:
                    import do_mpc  # noqa: F401
                except ImportError:
                    print("do-mpc is not installed (pip install -e .[dev]); skipping it")
                else:
                    sc_d = scn.fig16(params.n, a.step_deg, t_step_s=0.02,
                                     duration_s=a.dompc_duration)
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        dm = DoMPC(params, sc_d, prev)
                        res = run_python(model, sc_d, dm)
                    st = latency_summary(res.stats, dm.dt_s, "do-mpc")
                    cost = closed_loop_cost(res, s, lim)
                    results[(label, tag, "do-mpc")] = [(st, cost)]
                    print(fmt_row("do-mpc", tag, st, cost) + f"  ({len(res.stats)} samples, "
                          f"IPOPT iterations {res.stats['iterations'].mean():.0f})")
                    # the RTI and converged NMPC on the same short run, for the cost ratio
                    for name, kw in (("rti-direct", {"mode": "rti"}),
                                     ("converged", {"mode": "converged"})):
                        if name == "converged" and a.skip_converged:
                            continue
                        r2 = run_python(model, sc_d, NMPC(params, preview=prev, **kw))
                        results[(label, tag, name + " short")] = [
                            (latency_summary(r2.stats, s.dt_s), closed_loop_cost(r2, s, lim))]
    summary(results, s.dt_s)
    if not a.skip_fast:
        fast_sample(params, model, a, previews)
    if not a.skip_candidates:
        qp_candidates(params, model)
    print(f"\nload average during the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


def fast_sample(params, model, a, previews):
    """The new path at a 1 ms sample on the Fig 16 step: a 20 ms horizon (N = 20) and the
    2 ms default's 40 ms (N = 40); two Heun steps per interval (0.5 ms, stable)."""
    lim = params.mechanics.joint_limit_rad
    sc = scn.fig16(params.n, a.step_deg, t_step_s=0.02, duration_s=a.duration)
    print(f"\n1 ms sample, the new path, {sc.name} ({sc.duration_s:g} s); times in ms")
    print(HEADER)
    for horizon in (20, 40):
        kw = {"dt_s": 1e-3, "horizon": horizon, "substeps": 2}
        run_python(model, scn.fig16(params.n, 1.0, t_step_s=0.0, duration_s=0.004),
                   NMPC(params, "rti", **kw))  # build outside the timing
        for prev in previews:
            ctrl = NMPC(params, "rti", preview=prev, **kw)
            res, st = run(model, ctrl, sc)
            cost = closed_loop_cost(res, ctrl.settings, lim)
            print(fmt_row(f"N={horizon}", "on" if prev else "off", st, cost)
                  + f"  feedback p99 <= 0.5 ms {ok(st['feedback_p99_s'] <= 0.5e-3)}, "
                  f"sample p99 <= 1 ms {ok(st['sample_p99_s'] <= 1e-3)}")


def summary(results, dt_s):
    print("\nold path (rti-conic) vs new path (rti-direct), ranges over the interleaved runs:")
    for (label, tag, name), runs in results.items():
        if name != "rti-direct":
            continue
        old = results[(label, tag, "rti-conic")]
        new = runs

        def rng(runs, key, scale=1e3):
            v = [st[key] * scale for st, _ in runs]
            return f"{min(v):.3f}-{max(v):.3f}"

        c_old = np.mean([c for _, c in old])
        c_new = np.mean([c for _, c in new])
        print(f"  {label}, preview {tag}: sample median {rng(old, 'sample_p50_s')} -> "
              f"{rng(new, 'sample_p50_s')} ms, p99 {rng(old, 'sample_p99_s')} -> "
              f"{rng(new, 'sample_p99_s')} ms, feedback p99 {rng(old, 'feedback_p99_s')} -> "
              f"{rng(new, 'feedback_p99_s')} ms, QP per iteration "
              f"{rng(old, 'qp_time_per_iteration_s')} -> "
              f"{rng(new, 'qp_time_per_iteration_s')} ms; CPU time per sample median "
              f"{rng(old, 'cpu_p50_s')} -> {rng(new, 'cpu_p50_s')} ms; cost {c_old:.5f} -> "
              f"{c_new:.5f} ({(c_new / c_old - 1) * 100:+.2f} %)")
        med = max(st["sample_p50_s"] for st, _ in new)
        p99 = max(st["sample_p99_s"] for st, _ in new)
        fb99 = max(st["feedback_p99_s"] for st, _ in new)
        print(f"    targets (worst run): median <= 1.0 ms {ok(med <= 1e-3)} ({med * 1e3:.2f}), "
              f"p99 <= 2.0 ms {ok(p99 <= 2e-3)} ({p99 * 1e3:.2f}), feedback p99 <= 0.5 ms "
              f"{ok(fb99 <= 0.5e-3)} ({fb99 * 1e3:.2f}), cost within 1 % "
              f"{ok(abs(c_new / c_old - 1) <= 0.01)}")
        conv = results.get((label, tag, "converged"))
        if conv:
            st_c, c_c = conv[0]
            print(f"    converged NMPC: median {st_c['sample_p50_s'] * 1e3:.1f} ms "
                  f"({st_c['sample_p50_s'] / np.median([st['sample_p50_s'] for st, _ in new]):.0f}"
                  f"x the new RTI), cost {c_c:.5f} (RTI {c_new / c_c:.3f}x)")
        dm = results.get((label, tag, "do-mpc"))
        if dm:
            st_d, c_d = dm[0]
            short = results.get((label, tag, "rti-direct short"))
            st_r, c_r = short[0]
            line = (f"    do-mpc ({st_d['samples']} samples): median "
                    f"{st_d['sample_p50_s'] * 1e3:.1f} ms = "
                    f"{st_d['sample_p50_s'] / st_r['sample_p50_s']:.0f}x the new RTI on the same "
                    f"run; cost {c_d:.5f} vs RTI {c_r:.5f}")
            conv_s = results.get((label, tag, "converged short"))
            if conv_s:
                line += f", converged NMPC {conv_s[0][1]:.5f}"
            print(line + f"; failures {st_d['failures']}")


def ok(flag):
    return "met" if flag else "NOT met"


if __name__ == "__main__":
    main()
