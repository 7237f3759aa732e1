"""Benchmark: NMPC solve time per sample, converged (IPOPT) vs RTI (HPIPM) vs do-mpc.

One run, one model: the default 5-joint spine, full electromechanical (20 states,
10 duty-cycle inputs), the same horizon and sample time (the ``[mpc]`` table), the
same discrete prediction model (spinectl's shooting integrator of ``Spine.ode``),
the same cost, bounds and current constraint, the same state estimate, in the same
closed loop (:func:`spinectl.simulate.run_python`) on a Fig 16 step of joint 5.
do-mpc (a dev-only dependency) gets the discrete model as an SX expression and
builds and solves its NLP with its defaults (IPOPT, exact Hessian).

Prints median and p95 solve time per controller call (wall clock and CPU time of
the process), the RTI's feedback and preparation phases separately, the ratios,
and the closed-loop cost of each run (they solve the same problem; the costs
should be close). BLAS threads are set to 1 for every solver; the RTI preparation
and IPOPT's constraint Jacobian share the shooting intervals over the ``threads``
of the ``[mpc]`` table (default 1), written into their compiled code.

Usage::

    python benchmarks/bench_mpc.py [--duration 0.06] [--rti-duration 1.0] [--step-deg 3]

Targets on 2 cores: RTI median <= 2 ms, p95 <= 5 ms, RTI >= 10x faster than do-mpc.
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
from spinectl.mpc import NMPC, closed_loop_cost  # noqa: E402
from spinectl.params import load_params  # noqa: E402
from spinectl.simulate import PyController, run_python  # noqa: E402


class DoMPC(PyController):
    """do-mpc's MPC on the same discrete model, cost and constraints as :class:`NMPC`."""

    name = "do-mpc"

    def __init__(self, params, scenario):
        self.ref_nmpc = NMPC(params, "rti")  # settings, estimator, model vectors
        self.params = params
        self.scenario = scenario
        self.dt_s = self.ref_nmpc.dt_s
        self.preview = self.ref_nmpc.preview
        self.events = []

    def reset(self, model, x0, p):
        import do_mpc

        c = self.ref_nmpc
        c.reset(model, x0, p)  # builds the shared discrete model (and compiles it)
        ocp, s, pv, dt = c._ocp, c.settings, c.p, c.dt_s
        n, nx, nu, N = ocp.n, ocp.nx, ocp.nu, ocp.N
        t0 = time.perf_counter()
        m = do_mpc.model.Model("discrete", "SX")
        x = m.set_variable("_x", "x", (nx, 1))
        u = m.set_variable("_u", "u", (nu, 1))
        r = m.set_variable("_tvp", "ref", (n, 1))
        m.set_rhs("x", ocp.F.expand()(x, u, pv, dt))  # the same discrete model
        i_l, i_r, *_ = model.outputs(x, u, pv)
        m.set_expression("cur", ca.vertcat(i_l, i_r))
        # the NMPC's own stage cost; the terminal node adds its extra tracking weight
        wts = s.weights()
        m.set_expression("lterm", ocp.node_cost(x, r, pv, dt, wts, 1.0)[0])
        track = np.where(np.arange(wts.size) == 0, wts, 0.0)
        m.set_expression("mterm", ocp.node_cost(x, r, pv, dt, track, s.terminal_weight)[0])
        m.setup()
        mpc = do_mpc.controller.MPC(m)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = dt
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0,
                                    "ipopt.max_iter": s.ipopt_max_iter, "ipopt.tol": s.ipopt_tol}
        mpc.set_objective(lterm=m.aux["lterm"], mterm=m.aux["mterm"])
        mpc.set_rterm(u=s.rate_weight)
        lb, ub = c._lbw[ocp.ix[0]], c._ubw[ocp.ix[0]]
        mpc.bounds["lower", "_x", "x"] = lb
        mpc.bounds["upper", "_x", "x"] = ub
        mpc.bounds["lower", "_u", "u"] = 0.0
        mpc.bounds["upper", "_u", "u"] = 1.0
        mpc.set_nl_cons("cur", m.aux["cur"], ub=c.i_max)
        tvp = mpc.get_tvp_template()
        lim = c.theta_max

        def tvp_fun(t_now):
            rows = self.scenario.reference.sample(t_now + np.arange(N + 1) * dt)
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
        x_hat, _ = c._estimate(meas, self.x_hat, self.u_prev, c.p, c.dt_s,
                               c.settings.observer_gain, float(self.first))
        x_hat = np.asarray(x_hat).ravel()
        t0, c0 = time.perf_counter(), time.process_time()
        u = np.asarray(self.mpc.make_step(x_hat)).ravel()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        st = self.mpc.solver_stats
        ok = bool(st.get("success", False))
        if not ok:
            self.events.append({"t_s": t, "message": st.get("return_status", "")})
        self.x_hat, self.u_prev, self.first = x_hat, u, False
        return u, {"solve_time_s": wall, "cpu_time_s": cpu, "iterations": st.get("iter_count", 0),
                   "success": int(ok)}


def stats(res, col="solve_time_s"):
    t = res.stats[col].to_numpy() * 1e3
    return np.median(t), np.percentile(t, 95), t.max()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=0.06,
                    help="simulated time of the three-way comparison [s] (default 0.06)")
    ap.add_argument("--rti-duration", type=float, default=1.0,
                    help="extra, longer RTI run for its statistics [s] (default 1.0; 0: skip)")
    ap.add_argument("--step-deg", type=float, default=3.0, help="Fig 16 step of joint 5 [deg]")
    ap.add_argument("--skip-dompc", action="store_true", help="leave do-mpc out")
    a = ap.parse_args()

    params = load_params()
    model = Spine(params)
    sc = scn.fig16(params.n, a.step_deg, t_step_s=0.02, duration_s=a.duration)
    s = NMPC(params, "rti").settings
    print(f"model: {params.n} joints, {4 * params.n} states, {2 * params.n} inputs; horizon "
          f"N = {s.horizon}, dt = {s.dt_s * 1e3:g} ms, {s.integrator} x{s.substeps}, "
          f"{s.threads} thread(s); scenario "
          f"{sc.name}, {a.duration:g} s ({int(round(a.duration / s.dt_s))} samples)")
    runs = {}
    for mode in ("rti", "converged"):
        ctrl = NMPC(params, mode)
        t0 = time.perf_counter()
        run_python(model, scn.fig16(params.n, a.step_deg, t_step_s=0.02, duration_s=0.005),
                   ctrl)  # build / compile / load once, outside the timing
        build = time.perf_counter() - t0
        runs[ctrl.name] = (run_python(model, sc, ctrl), build)
    if not a.skip_dompc:
        try:
            import do_mpc  # noqa: F401
        except ImportError:
            print("do-mpc is not installed (pip install -e .[dev]); skipping it")
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                dm = DoMPC(params, sc)
                res = run_python(model, sc, dm)
            runs["do-mpc"] = (res, dm.setup_s)
    print(f"\n{'controller':<10} {'build s':>8} {'median ms':>10} {'p95 ms':>8} {'max ms':>8} "
          f"{'cpu med':>8} {'cpu p95':>8} {'iter':>6} {'fail':>5} {'cost':>10}")
    for name, (res, build) in runs.items():
        med, p95, mx = stats(res)
        cmed, cp95, _ = stats(res, "cpu_time_s")
        fail = int((res.stats["success"] == 0).sum())
        cost = closed_loop_cost(res, s, params.mechanics.joint_limit_rad)
        print(f"{name:<10} {build:8.2f} {med:10.3f} {p95:8.3f} {mx:8.2f} {cmed:8.3f} {cp95:8.3f} "
              f"{res.stats['iterations'].mean():6.1f} {fail:5d} {cost:10.5f}")
    rti = runs["nmpc-rti"][0]
    fb = stats(rti, "feedback_time_s")
    pr = stats(rti, "prep_time_s")
    print(f"\nRTI phases: feedback median {fb[0]:.3f} ms / p95 {fb[1]:.3f} ms; preparation "
          f"median {pr[0]:.3f} ms / p95 {pr[1]:.3f} ms")
    long = None
    if a.rti_duration > 0:
        long = run_python(model, scn.fig16(params.n, a.step_deg, t_step_s=0.02,
                                           duration_s=a.rti_duration), NMPC(params, "rti"))
        m, p, _ = stats(long)
        fm, fp, _ = stats(long, "feedback_time_s")
        cm, cp, _ = stats(long, "cpu_time_s")
        print(f"RTI over {a.rti_duration:g} s ({len(long.stats)} samples): median {m:.3f} ms, "
              f"p95 {p:.3f} ms (cpu {cm:.3f} / {cp:.3f}); feedback median {fm:.3f} ms, "
              f"p95 {fp:.3f} ms; real-time factor {a.rti_duration / long.wall_s:.2f}")
    r_med, r_p95, _ = stats(rti)
    print("\nratios (median, p95) against RTI:")
    for name, (res, _) in runs.items():
        if name != "nmpc-rti":
            med, p95, _ = stats(res)
            print(f"  {name:<10} {med / r_med:8.1f}x {p95 / r_p95:8.1f}x")
    # the targets on the longer RTI run when there is one (more samples for the p95)
    t_med, t_p95, _ = stats(long) if long is not None else (r_med, r_p95, None)
    where = f"{len(long.stats)}-sample run" if long is not None else "comparison run"
    print(f"\ntargets ({where}): RTI median <= 2 ms: {'met' if t_med <= 2 else 'NOT met'} "
          f"({t_med:.2f} ms); p95 <= 5 ms: {'met' if t_p95 <= 5 else 'NOT met'} "
          f"({t_p95:.2f} ms)", end="")
    if "do-mpc" in runs:
        ratio = stats(runs["do-mpc"][0])[0] / r_med
        print(f"; >= 10x faster than do-mpc: {'met' if ratio >= 10 else 'NOT met'} "
              f"({ratio:.0f}x)")
    else:
        print()
    print(f"load average during the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
