"""Converged NMPC: IPOPT to its tolerance every sample, warm started from the shifted plan."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ._prepared import Attempt, solve_or_relax
from ._settings import _IPOPT_STATUS, _OK, Status


class _Converged:
    """IPOPT's part of :class:`NMPC` (``mode="converged"``)."""

    def _setup_ipopt(self, native: bool, obj_scale: float = 1.0):
        """IPOPT on the NLP, its objective scaled by ``obj_scale`` (IPOPT's tolerances are
        absolute, and the cost is of order 1e-3: scaled by 1e3 its solution is near the
        optimum, at 1e-6 it is 1-4 % dearer)."""
        ocp, s = self._ocp, self.settings
        w = ca.MX.sym("w", ocp.nw)
        prm = ca.MX.sym("prm", ocp.nprm)
        f, g = ocp.function("fg", native)(w, prm)
        nlp = ca.Function("nlp", [w, prm], [f, g], ["x", "p"], ["f", "g"])
        opts = {"ipopt": {"print_level": 0, "sb": "yes", "max_iter": s.ipopt_max_iter,
                          "tol": s.ipopt_tol, "mu_init": s.ipopt_mu_init,
                          "warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
                          "warm_start_mult_bound_push": 1e-6,
                          "acceptable_tol": s.ipopt_acceptable_tol, "acceptable_iter": 5,
                          "obj_scaling_factor": float(obj_scale)},
                "print_time": False, "error_on_fail": False, "calc_lam_p": False,
                "no_nlp_grad": True, "grad_f": ocp.function("grad_f", native),
                "jac_g": ocp.function("jac_g", native), "hess_lag": ocp.function("hess_l", native)}
        self._solver = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)
        n = ocp.n  # the angle bounds at the soft bounds inside the stops
        self._lbw[ocp.ix[:, :n]], self._ubw[ocp.ix[:, :n]] = -self.theta_soft, self.theta_soft
        self._lbg = np.zeros(ocp.ng)
        self._ubg = np.zeros(ocp.ng)
        self._lbg[ocp.N * ocp.nx:] = -np.inf
        self._ubg[ocp.N * ocp.nx:] = self.i_max
        self._lam_g = np.zeros(ocp.ng)
        self._lam_x = np.zeros(ocp.nw)
        self.qp_path = self.feedback_path = "ipopt"


    # converged: IPOPT --------------------------------------------------
    def _feedback_ipopt(self, x_hat, ref):
        ocp = self._ocp
        prm = self._prm(x_hat, self.u_prev, ref)
        shift = 0.0 if self._first else 1.0
        w0 = np.asarray(self._warm(self.w, prm, shift)).ravel()
        lam_g0, lam_x0 = self._lam_g, self._lam_x
        if shift:
            N, nx = ocp.N, ocp.nx
            gp = lam_g0[:N * nx].reshape(N, nx)
            cu = lam_g0[N * nx:].reshape(N, -1)
            lam_g0 = np.concatenate([np.vstack([gp[1:], gp[-1:]]).ravel(),
                                     np.vstack([cu[1:], cu[-1:]]).ravel()])
            lu, lx = ocp.split(lam_x0)
            lam_x0 = ocp.join(np.vstack([lu[1:], lu[-1:]]), np.vstack([lx[1:], lx[-1:]]))
        args = dict(x0=w0, p=prm, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg,
                    lam_g0=lam_g0, lam_x0=lam_x0)
        # infeasible bounds (e.g. heading into a stop too fast): the angle bounds and the
        # current limit relaxed
        n = ocp.n
        lbw, ubw = self._lbw.copy(), self._ubw.copy()
        lbw[ocp.ix[:, :n]], ubw[ocp.ix[:, :n]] = -self.theta_relaxed, self.theta_relaxed
        ubg = self._ubg.copy()
        ubg[ocp.N * ocp.nx:] = np.inf
        made = solve_or_relax([lambda: self._ipopt(args),
                               lambda: self._ipopt(dict(args, lbx=lbw, ubx=ubw, ubg=ubg))])
        first, last = made[0], made[-1]
        sol = last.result if last.ok else first.result
        st_first = first.status
        info = {"iterations": sum(a.iterations for a in made),
                "status": _IPOPT_STATUS.get(st_first, Status.FAILURE),
                "solver_status": st_first, "cost": float(sol["f"])}
        if len(made) > 1 and last.ok:
            info.update(status=Status.RELAXED, message=f"IPOPT: {st_first}; solved with the "
                        "angle bounds and the current limit relaxed")
        w = np.asarray(sol["x"]).ravel()
        if info["status"] in _OK and np.all(np.isfinite(w)):
            self.w = w
            self._lam_g = np.asarray(sol["lam_g"]).ravel()
            self._lam_x = np.asarray(sol["lam_x"]).ravel()
            self._plan_w = w
            self.cost = info["cost"]
            return w[ocp.iu[0]].copy(), info
        self.w = w0  # keep the (shifted) warm start for the next sample
        info["message"] = f"IPOPT: {st_first or 'failed'}"
        return None, info

    def _ipopt(self, args) -> Attempt:
        """IPOPT once: its solution, success (solved or acceptable), return status and
        iterations."""
        sol = self._solver(**args)
        st = self._solver.stats()
        rs = st.get("return_status", "")
        return Attempt(sol, _IPOPT_STATUS.get(rs, Status.FAILURE) in (Status.SOLVED,
                                                                      Status.ACCEPTABLE),
                       rs, st.get("iter_count", 0))

