"""Real-time iteration: one Gauss-Newton QP per sample, split into feedback and preparation.

Two implementations of the same algorithm: the CasADi one (Functions called with
CasADi matrices, the QP through ``conic``: ``qp_solver`` = ``hpipm``, ``osqp``,
``qrqp``) and the direct one (``hpipm-ocp``, :mod:`spinectl.mpc._rti_direct`).
"""

from __future__ import annotations

import time
import warnings

import casadi as ca
import numpy as np

from . import _hpipm
from ._prepared import AheadStep, Attempt, ConicPrepared, DirectPrepared, solve_or_relax
from ._settings import Status


class _RTI:
    """The RTI's part of :class:`NMPC` (``mode="rti"``)."""

    def _setup_rti(self, native: bool):
        ocp, s = self._ocp, self.settings
        n = ocp.n
        lbx = self._lbw.copy()
        ubx = self._ubw.copy()
        lbx[ocp.ix[:, n:2 * n]] = -s.omega_bound_radps
        ubx[ocp.ix[:, n:2 * n]] = s.omega_bound_radps

        def const(angle, relaxed):
            lbx[ocp.ix[:, :n]], ubx[ocp.ix[:, :n]] = -angle, angle
            return np.concatenate([lbx, ubx, [relaxed], self.p,
                                   [self.dt_s, s.observer_gain], self.wts])

        self._prep = None
        self._direct = None
        self.qp_path = s.qp_solver
        self.feedback_path = "qp"
        if s.qp_solver == "hpipm-ocp":
            if native and _hpipm.available():
                from ._rti_direct import DirectRTI

                # the angle bounds soft, inside the stops (the retry relaxes only the
                # current limit)
                self._direct = DirectRTI(ocp, s, const(self.theta_soft, self.theta_soft))
                self.feedback_path = s.feedback
                return
            warnings.warn("NMPC: qp_solver 'hpipm-ocp' needs a C compiler and the CasADi "
                          "wheel's HPIPM; using 'hpipm' through CasADi's conic"
                          + (" and feedback 'qp'" if s.feedback != "qp" else ""), stacklevel=3)
            self.qp_path = "hpipm"
        self._prepare_fn = ocp.function("prepare", native)
        if self.qp_path == "hpipm":
            opts = dict(ocp.hpipm_struct,
                        hpipm={"mode": s.qp_mode, "iter_max": s.qp_max_iter,
                               "res_m_max": s.qp_comp_tol, "mu0": s.qp_mu0})
        elif s.qp_solver == "osqp":
            opts = {"osqp": {"verbose": False, "max_iter": max(s.qp_max_iter, 1) * 100,
                             "eps_abs": 1e-6, "eps_rel": 1e-6}}
        else:
            opts = {"max_iter": max(s.qp_max_iter, 1), "print_iter": False,
                    "print_header": False, "print_info": False}
        self._qp = ca.conic("nmpc_qp", self.qp_path, {"h": ocp.H_sp, "a": ocp.A_sp},
                            dict(opts, error_on_fail=False))
        # CasADi's conic has no soft bounds: the angle bounds hard, at the stops (the retry
        # relaxes them halfway to the edge of the flux model's domain, and the current limit)
        self._fb_const = ca.DM(const(self.theta_max, self.theta_relaxed))
        self._dz0 = ca.DM.zeros(ocp.nw)
        self._fb = ocp.function("feedback", native)

    def _prepare(self, x_hat, u_now, ref_next, shift: bool, dz=None):
        """Build the next QP around the plan ``self.w`` (+ the scaled step ``dz``)."""
        num = np.concatenate([self._prm(self._zeros_x, u_now, ref_next), [float(shift)]])
        w = self._w_lin if dz is not None else self.w
        d = self._direct
        if d is not None:
            d.prepare(w, dz, np.asarray(x_hat, dtype=float).ravel(), num)
            ref_q = ref_next.ravel()
            ahead = None
            if self.settings.feedback == "sensitivity":  # the QP now, at the prediction
                info, dz = d.solve_ahead(self._feedback_input(
                    np.zeros(3 * self._ocp.n), u_now, False, d.x0, ref_q, ref_q))
                info.update(cost=d.cost, qp_in_feedback=0)
                ahead = AheadStep(info, dz, d.w_lin.copy())
            self._prep = DirectPrepared(ref_q, ahead)
            return
        out = self._prepare_fn(w, self._dz0 if dz is None else dz, x_hat, num)
        # the QP's data stay CasADi matrices
        self._prep = ConicPrepared.from_outputs(self._prepare_fn, out, ref_next.ravel())

    def _start(self, x0, ref) -> None:
        """The start-up (``rti_startup``): the first sample's plan, from rest, iterated by
        the converged SQP (at most ``sqp_max_iter`` iterations, no IPOPT), and the first
        QP prepared around it. A real-time iteration from a plan at rest has the torque
        linearised at no flux and builds up the coils' flux over several samples; a ramp
        that starts at once (the loaded hold with preview) is followed late. Its time is
        logged apart (``startup_time_s``, ``startup_cpu_s``), not in the first sample's:
        it runs before the loop, as a controller started on the actuator would, and the
        first sample's feedback is then that of any other sample."""
        t0, c0 = time.perf_counter(), time.process_time()
        u, info = self._feedback_sqp(x0, ref)
        self._prepare(x0, self.u_prev, ref, shift=False)
        self._startup_info = {"startup_sqp_iterations": info.get("sqp_iterations", 0),
                              "startup_status": int(info.get("status", Status.FAILURE))
                              if u is not None else int(Status.FAILURE),
                              "startup_time_s": time.perf_counter() - t0,
                              "startup_cpu_s": time.process_time() - c0}

    def _feedback_input(self, meas, u_prev, first, given, ref, ref_q) -> np.ndarray:
        """The feedback Function's numeric input: the measurement, the duty applied, the
        first-sample flag, the state to use (``given``; None: the estimate from the
        measurement), this sample's reference and the one the QP was prepared for."""
        x = self._zeros_x if given is None else np.asarray(given, dtype=float).ravel()
        return np.concatenate([meas, u_prev, [float(first), float(given is not None)], x,
                               np.ravel(ref), ref_q])

    def _feedback_rti(self, meas, ref, x_given=None):
        """One feedback phase: duty cycles, statistics and the state estimate."""
        if self._prep is None:  # first sample (or after a failed preparation)
            x0 = self._estimate_from(meas) if x_given is None else x_given
            if self._first and x_given is None and self._startup:
                self._start(np.asarray(x0, dtype=float).ravel(), ref)  # prepares, too
            else:
                self._prepare(x0, self.u_prev, ref, shift=False)
        if self._direct is not None:
            pr = self._prep
            if x_given is None and self._direct.ahead:
                change = np.abs(ref.ravel() - pr.ref).max()
                if change == 0.0:
                    return self._feedback_ahead(meas)
                if change <= self.settings.predict_reference_rad:
                    return self._feedback_predict(meas, ref)
            return self._feedback_direct(meas, ref, x_given)
        pr = self._prep
        wq, hq, aq = pr.w_lin, pr.H, pr.A
        num = self._feedback_input(meas, self.u_prev, self._first, x_given, ref, pr.ref)
        fb = self._fb.call({"num": num, "x_prev": self.x_hat, "x0": pr.x0, "w_lin": wq,
                            "grad": pr.grad, "gaps": pr.gaps, "A0": pr.A0,
                            "flux_max": pr.flux_max, "const": self._fb_const})
        x_hat, g, ba = fb["x_hat"], fb["g"], fb["ba"]
        f = float(pr.f)
        t0 = time.perf_counter()
        # infeasible angle bounds (e.g. heading into a stop too fast): relaxed
        made = solve_or_relax([lambda lo=lo, hi=hi: self._qp_solve(hq, g, aq, ba, fb[lo], fb[hi])
                               for lo, hi in (("lbx", "ubx"), ("lbx_relaxed", "ubx_relaxed"))])
        qp_time = time.perf_counter() - t0
        first, last = made[0], made[-1]
        rs, ok, dz = first.status, last.ok, last.result
        status = (Status.SOLVED if first.ok else Status.RELAXED if ok else
                  Status.ITERATION_LIMIT if rs in (1, "max_iter", "maximum_iterations_reached")
                  else Status.FAILURE)
        info = {"iterations": sum(a.iterations for a in made), "status": status,
                "solver_status": str(rs), "cost": f, "qp_status": 0 if first.ok else 1,
                "qp_retry": int(len(made) > 1), "qp_in_feedback": 1, "qp_time_s": qp_time}
        if status == Status.RELAXED:
            info["message"] = (f"{self.qp_path}: return status {rs} with the angle bounds; "
                               "solved with them relaxed")
        self._w_lin = wq
        if ok:
            self._dz = dz
            self.w = self._plan_w = (wq, dz)  # a numpy vector only when asked for
            self.cost = f
            nu = self._ocp.nu  # u_0 leads the plan vector
            u = np.array(wq[:nu].nonzeros()) + self._ocp.scale[:nu] * np.array(dz[:nu].nonzeros())
            return u, info, x_hat
        self._dz = None
        self.w = np.array(wq.nonzeros())  # keep the shifted plan for the next preparation
        info["message"] = f"{self.qp_path}: return status {rs}"
        return None, info, x_hat

    def _feedback_ahead(self, meas):
        """The advanced-step feedback (``feedback = "sensitivity"``): the QP was solved in
        the preparation at the predicted state, for this sample's reference; its first
        duty moves by its gain on the estimate's departure from that prediction."""
        ahead = self._prep.ahead
        info, dz, wq = ahead.info, ahead.dz, ahead.w_lin
        u, x_hat = self._direct.feedback_ahead(meas)
        self._w_lin = wq
        self._dz = dz
        self.w = self._plan_w = (wq, dz)
        self.cost = info["cost"]
        return u, info, x_hat

    def _feedback_predict(self, meas, ref):
        """The advanced-step feedback for a reference the preparation did not foresee (by
        at most ``predict_reference_rad``): the QP solved ahead, corrected for the
        estimated state and this reference, predicted by HPIPM from its solution (one
        Newton step, :meth:`DirectRTI.predict`) instead of solved again."""
        d = self._direct
        d.feedback(self._feedback_input(meas, self.u_prev, self._first, None, ref,
                                        self._prep.ref),
                   np.asarray(self.x_hat, dtype=float).ravel())
        t0 = time.perf_counter()
        dz = d.predict()
        if dz is None:
            return self._feedback_direct(meas, ref, None)
        ahead = self._prep.ahead
        info = dict(ahead.info, qp_in_feedback=0, qp_time_s=ahead.info["qp_time_s"]
                    + time.perf_counter() - t0)
        wq = ahead.w_lin
        self._w_lin = wq
        self._dz = dz
        self.w = self._plan_w = (wq, dz)
        self.cost = info["cost"]
        nu = d.nu
        return wq[:nu] + d.scale_u * dz[:nu], info, d.x_hat.copy()

    def _feedback_direct(self, meas, ref, x_given):
        """:meth:`_feedback_rti` on numpy buffers (``qp_solver = "hpipm-ocp"``)."""
        d = self._direct
        d.feedback(self._feedback_input(meas, self.u_prev, self._first, x_given, ref,
                                        self._prep.ref),
                   np.asarray(self.x_hat, dtype=float).ravel())
        x_hat = d.x_hat.copy()
        f = d.cost
        dz, info = d.solve_or_relax()
        info.update(cost=f, qp_in_feedback=1)
        wq = d.w_lin.copy()
        self._w_lin = wq
        if dz is not None:
            self._dz = dz
            self.w = self._plan_w = (wq, dz)  # a numpy vector only when asked for
            self.cost = f
            nu = d.nu  # u_0 leads the plan vector
            return wq[:nu] + d.scale_u * dz[:nu], info, x_hat
        self._dz = None
        self.w = wq  # keep the shifted plan for the next preparation
        return None, info, x_hat

    def _qp_solve(self, h, g, a, ba, lbx, ubx) -> Attempt:
        """The QP in scaled variables: its step dz as a DM, success, return status and
        iterations."""
        dz = self._qp(h=h, g=g, a=a, lba=ba, uba=ba, lbx=lbx, ubx=ubx)["x"]
        st = self._qp.stats()
        ok = bool(st.get("success", False))  # HPIPM reports NaN in its computations (status 3)
        return Attempt(dz, ok, st.get("return_status", -1), int(st.get("iter_count", 0)))
