"""Benchmark: the NMPC on the paper's experiments in one run -- the RTI's latency and
closed-loop cost against the converged NMPC's, and the converged SQP against IPOPT.

One model: the default 5-joint spine, full electromechanical (20 states, 10
duty-cycle inputs); the horizon, sample time, cost and bounds of the ``[mpc]`` table;
the same state estimate and closed loop (:func:`spinectl.simulate.run_python`).
Scenarios: the Fig 16 1, 2, 3 and 4 deg steps of joint 5 (at 20 ms) and the loaded
Table III hold (every joint ramped to 2 deg over 50 ms with the paper's 0.458 kg tip
load, then held), each with and without preview.

Per scenario and preview, one line:

* the RTI (``nmpc-rti``, the defaults) over ``--duration``: sample median and p99,
  feedback p99 (wall time), CPU-time p99 beside them, HPIPM time per iteration, QP
  failures (a QP at its iteration limit, retried or failed), stop contacts;
* over the first ``--converged-duration`` of the same scenario (the converged NMPC is
  slow): the closed-loop cost of the RTI, of the converged NMPC with IPOPT
  (``converged_solver = "ipopt"``) and with the SQP (``"sqp"``), the same reference;
  the SQP's sample median (wall and CPU), its cost against IPOPT's and the share of its
  samples that IPOPT solved (``sqp_fallback_ipopt``: the SQP had not converged).

And the old ``conic`` path's median on the Fig 16 3 deg step with preview as the
machine's yardstick (the conic path is on the CasADi wheel's HPIPM whatever
``SPINECTL_HPIPM`` chooses for the direct one: run once with ``SPINECTL_HPIPM=casadi``
and once after ``spinectl hpipm --fetch`` for HPIPM's time per iteration before and
after); ``os.getloadavg()`` before and after (wall times on a loaded
machine say little: read the CPU times beside them).

Usage::

    python benchmarks/bench_mpc.py [--duration 1.0] [--converged-duration 0.1] [--full]
        [--skip-converged] [--dompc] [--fast] [--candidates]

``--full``: the paper's lengths (4 s per step, 2 s of hold) for the RTI and the
converged NMPC alike (long: IPOPT takes 30-50 ms a sample).

Targets (issue 29), 2 ms sample: RTI sample median <= 1.0 ms, p99 <= 2.0 ms, feedback
p99 <= 0.5 ms, CPU p99 <= 2.0 ms; no QP failure and no contact without preview; the
RTI's cost within 10 % of the converged NMPC's; the converged SQP's median <= 5 ms and
its cost within 0.5 % of IPOPT's.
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
from spinectl.mpc import NMPC, _hpipm, closed_loop_cost, latency_summary  # noqa: E402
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


def contacts(res) -> int:
    """Samples with a joint on a stop."""
    d = res.data
    return int((d[[c for c in d.columns if c.startswith("contact")]].to_numpy() != 0).sum())


def qp_failures(res) -> int:
    """Samples whose QP was not solved at once (iteration limit, retried or failed)."""
    st = res.stats
    return int(((st["qp_status"] != 0) | (st["qp_retry"] != 0) | (st["success"] == 0)).sum())


def suite_scenarios(params, duration: float, hold_duration: float):
    """(label, scenario) for the Fig 16 steps and the loaded Table III hold."""
    n = params.n
    out = [(f"fig16 {d:g}deg", scn.fig16(n, d, t_step_s=0.02, duration_s=duration))
           for d in scn.FIG16_STEPS_DEG]
    out.append(("table3 hold", scn.table3(n, angle_deg=2.0, t_start_s=0.0, ramp_s=0.05,
                                          duration_s=hold_duration)))
    return out


SUITE_HEADER = (f"{'scenario':<12} {'prev':<4} | {'RTI p50':>7} {'p99':>6} {'fb99':>6} "
                f"{'cpu99':>6} {'ms/it':>6} {'qpf':>4} {'cont':>4} | {'RTI cost':>9} "
                f"{'IPOPT':>9} {'ratio':>6} | {'SQP p50':>7} {'cpu50':>6} {'SQP cost':>9} "
                f"{'vs IPOPT':>8} {'ipopt':>5}")


def suite_row(params, model, label, sc, short, prev, a) -> str:
    """One scenario and preview: the RTI's latency over ``sc``, the costs over ``short``."""
    s = NMPC(params, "rti").settings
    lim = params.mechanics.joint_limit_rad
    res = run_python(model, sc, NMPC(params, "rti", preview=prev))
    st = latency_summary(res.stats, s.dt_s)
    ms = 1e3
    line = (f"{label:<12} {'on' if prev else 'off':<4} | {st['sample_p50_s'] * ms:7.3f} "
            f"{st['sample_p99_s'] * ms:6.3f} {st['feedback_p99_s'] * ms:6.3f} "
            f"{st['cpu_p99_s'] * ms:6.3f} {st['qp_time_per_iteration_s'] * ms:6.3f} "
            f"{qp_failures(res):4d} {contacts(res):4d} | ")
    c_rti = closed_loop_cost(run_python(model, short, NMPC(params, "rti", preview=prev)), s,
                             lim)
    if a.skip_converged:
        return line + f"{c_rti:9.5f}"
    costs, sqp = {}, None
    for solver in ("ipopt", "sqp"):
        r = run_python(model, short, NMPC(params, "converged", preview=prev,
                                          converged_solver=solver))
        costs[solver] = closed_loop_cost(r, s, lim)
        if solver == "sqp":
            sqp = latency_summary(r.stats, s.dt_s)
    c_i, c_s = costs["ipopt"], costs["sqp"]
    return line + (f"{c_rti:9.5f} {c_i:9.5f} {c_rti / c_i:6.3f} | "
                   f"{sqp['sample_p50_s'] * ms:7.2f} {sqp['cpu_p50_s'] * ms:6.2f} "
                   f"{c_s:9.5f} {(c_s / c_i - 1) * 100:+7.2f}% "
                   f"{sqp['ipopt_fallbacks'] / max(sqp['samples'], 1):5.0%}")


def yardstick(params, model, duration: float) -> str:
    """The old path (``conic`` HPIPM, the QP after the measurement) on the Fig 16 3 deg
    step with preview: the machine's yardstick (0.9-1.0 ms median where the targets hold)."""
    sc = scn.fig16(params.n, 3.0, t_step_s=0.02, duration_s=duration)
    out = []
    for name, kw in PATHS.items():
        res = run_python(model, sc, NMPC(params, "rti", preview=True, **kw))
        st = latency_summary(res.stats, 2e-3)
        out.append(f"{name} median {st['sample_p50_s'] * 1e3:.3f} ms (CPU "
                   f"{st['cpu_p50_s'] * 1e3:.3f})")
    return "yardstick, Fig 16 3 deg with preview: " + "; ".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=1.0,
                    help="simulated time of each RTI run [s] (default 1.0: 500 samples)")
    ap.add_argument("--converged-duration", type=float, default=0.1,
                    help="simulated time of the cost comparison (RTI, IPOPT, SQP) [s] "
                    "(default 0.1: the step and 80 ms after it)")
    ap.add_argument("--full", action="store_true",
                    help="the paper's lengths (4 s steps, 2 s hold) for every run")
    ap.add_argument("--skip-converged", action="store_true", help="leave the converged NMPC out")
    ap.add_argument("--dompc", action="store_true", help="do-mpc on the Fig 16 3 deg step")
    ap.add_argument("--fast", action="store_true", help="the 1 ms sample variant")
    ap.add_argument("--candidates", action="store_true",
                    help="QP candidates on recorded QPs")
    ap.add_argument("--step-deg", type=float, default=3.0, help="Fig 16 step for --dompc/--fast")
    ap.add_argument("--dompc-duration", type=float, default=0.06)
    a = ap.parse_args()
    if a.full:
        a.duration, a.converged_duration = 4.0, 4.0
    hold = 2.0 if a.full else a.duration
    print(f"load average before: {os.getloadavg()} on {os.cpu_count()} cores")
    params = load_params()
    model = Spine(params)
    s = NMPC(params, "rti").settings
    print(f"model: {params.n} joints, {4 * params.n} states, {2 * params.n} inputs; horizon "
          f"N = {s.horizon}, dt = {s.dt_s * 1e3:g} ms, {s.integrator} x{s.substeps}; "
          f"RTI runs {a.duration:g} s, cost comparison over {a.converged_duration:g} s")
    for kw in ({}, *PATHS.values()):  # build / compile / load once, outside the timing
        run_python(model, scn.fig16(params.n, 1.0, t_step_s=0.0, duration_s=0.004),
                   NMPC(params, "rti", **kw))
    for solver in ("ipopt", "sqp"):
        run_python(model, scn.fig16(params.n, 1.0, t_step_s=0.0, duration_s=0.004),
                   NMPC(params, "converged", converged_solver=solver))
    print(f"HPIPM build of the direct path: {_hpipm.build_name()} (SPINECTL_HPIPM; the "
          "conic path: the CasADi wheel's)")
    print(yardstick(params, model, a.duration))
    print("\ntimes in ms (wall; cpu99/cpu50: CPU time); qpf: QP failures; cont: samples on a "
          "stop; costs: closed-loop cost over the comparison window")
    print(SUITE_HEADER)
    longs = suite_scenarios(params, a.duration, hold)
    shorts = suite_scenarios(params, a.converged_duration,
                             min(hold, max(a.converged_duration, 0.1)))
    for (label, sc), (_, short) in zip(longs, shorts, strict=True):
        for prev in (False, True):
            print(suite_row(params, model, label, sc, short, prev, a), flush=True)
    if a.dompc:
        dompc(params, model, a)
    if a.fast:
        fast_sample(params, model, a, [False, True])
    if a.candidates:
        qp_candidates(params, model)
    print(f"\nload average after: {os.getloadavg()} on {os.cpu_count()} cores")


def dompc(params, model, a):
    """do-mpc on the Fig 16 step beside the RTI and the converged NMPC (the same run)."""
    s = NMPC(params, "rti").settings
    lim = params.mechanics.joint_limit_rad
    try:
        import do_mpc  # noqa: F401
    except ImportError:
        print("do-mpc is not installed (pip install -e .[dev]); skipping it")
        return
    sc = scn.fig16(params.n, a.step_deg, t_step_s=0.02, duration_s=a.dompc_duration)
    print(f"\ndo-mpc, {sc.name} ({sc.duration_s:g} s); times in ms")
    print(HEADER)
    for prev in (False, True):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            dm = DoMPC(params, sc, prev)
            res = run_python(model, sc, dm)
        st = latency_summary(res.stats, dm.dt_s, "do-mpc")
        print(fmt_row("do-mpc", "on" if prev else "off", st, closed_loop_cost(res, s, lim)))
        for name, kw in (("rti-direct", {"mode": "rti"}), ("converged", {"mode": "converged"})):
            r2 = run_python(model, sc, NMPC(params, preview=prev, **kw))
            print(fmt_row(name, "on" if prev else "off", latency_summary(r2.stats, s.dt_s),
                          closed_loop_cost(r2, s, lim)))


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


def ok(flag):
    return "met" if flag else "NOT met"


if __name__ == "__main__":
    main()
