"""Converged NMPC on the RTI's machinery: Gauss-Newton SQP with HPIPM to convergence
(``mode = "converged"``, ``converged_solver = "sqp"``, the default).

Every sample starts from the previous plan shifted by one sample (and lifted, as the
RTI's preparation does) and iterates, from the measured state: the RTI's compiled
preparation linearises the plan (no shift, no lift), its feedback builds the QP's
vectors and bounds, HPIPM solves the QP (:class:`spinectl.mpc._rti_direct.DirectRTI`:
the angle bounds hard, then soft, then the current limit dropped), and the step is
globalised on the exact L1 merit function

    phi(w) = f(w) + P(w) + mu sum_i |c_i(w)| / s_i

(``f`` the least-squares cost, ``P`` the soft angle bounds' penalty, ``c`` the
shooting gaps, ``s`` their scales; ``mu`` above the largest of the QP's scaled
multipliers of the gaps): a full step the merit accepts (Armijo) is taken, and so are
up to ``sqp_watchdog`` it rejects in a row; when the merit is still above that before
them, a backtracking line search starts from there. The default never backtracks
within a sample (a full-step SQP, IPOPT its safeguard): near the optimum a full step
raises the merit where the gaps are strongly nonlinear (the Maratos effect) and the
merit has no term for the current limit, and there the line search's steps are too
short to converge. It stops when the NLP's KKT residual is below ``sqp_tol`` and the
scaled gaps of the plan after the full step (the plan it returns) below
``sqp_gap_tol``: the Gauss-Newton QP's KKT conditions at a zero step are the
NLP's (the Hessian approximation only changes the path), so the residual at the
iterate is the QP's stationarity residual at zero, ``H dz`` at the QP's solution (in
the QP's scaled variables; the step itself is no measure: the duties, weighted by the
rate weight alone, are ill-determined to the QP's tolerance). The fixed point is the
NLP's optimum where the current limit is inactive; where it is active the QP bounds
the flux at the current limit and the planned angle, which drops the limit's angle
dependence from its multiplier.

A sample that has not converged in ``sqp_max_iter`` iterations (or whose QP failed) is
solved by IPOPT from the same warm start (``sqp_fallback_ipopt``, default): the
Gauss-Newton QP linearises the torque at the plan's flux, and where a coil must come on
from none (the onset of a step) its tail converges linearly (the Hessian lacks the
torque's flux^2 curvature). IPOPT's objective is scaled there
(``sqp_fallback_obj_scale``): its tolerances are absolute and the cost is of order
1e-3, so unscaled its plan is 1-4 % dearer than the optimum, and the next sample's SQP,
warm started from it, does not converge either. The figures
(samples IPOPT solves, the sample median, the cost against IPOPT's) are on the
benchmarks page (``benchmarks/bench_mpc.py``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csc_matrix

from ._calls import NamedCall
from ._settings import Status


@dataclass
class _Point:
    """An SQP iterate with its QP step (scaled), cost, shooting gaps and cost gradient
    (scaled); as the watchdog's anchor, the full steps taken past it."""

    w: np.ndarray
    dz: np.ndarray
    f: float
    gaps: np.ndarray
    grad: np.ndarray
    trials: int = 1


class _SQP:
    """The SQP's part of :class:`NMPC` (``mode="converged"``, ``converged_solver="sqp"``)."""

    def _setup_sqp(self, native: bool, fallback: bool):
        """The SQP's workspace (and IPOPT's, with ``fallback``, for the samples it does
        not converge in)."""
        from ._rti_direct import DirectRTI

        ocp, s = self._ocp, self.settings
        n = ocp.n
        self._sqp_fallback = fallback
        if fallback:
            self._setup_ipopt(native, s.sqp_fallback_obj_scale)
            self._ipopt_k = -2
        lbx, ubx = self._lbw.copy(), self._ubw.copy()
        lbx[ocp.ix[:, n:2 * n]], ubx[ocp.ix[:, n:2 * n]] = (-s.omega_bound_radps,
                                                            s.omega_bound_radps)
        lbx[ocp.ix[:, :n]], ubx[ocp.ix[:, :n]] = -self.theta_soft, self.theta_soft
        const = np.concatenate([lbx, ubx, [self.theta_soft], self.p,
                                [self.dt_s, s.observer_gain], self.wts])
        self._sqp = DirectRTI(ocp, s, const, ahead=False, dual=True)
        self._fg = NamedCall(ocp.fg)
        self._gap_scale = ocp.scale[ocp.ix].ravel()
        self._i_theta = ocp.ix[:, :n].ravel()
        sp = ocp.prepare.sparsity_out("H")
        self._hess = csc_matrix((np.zeros(sp.nnz()), np.array(sp.row()), np.array(sp.colind())),
                                shape=sp.shape)

    def _penalty(self, w) -> float:
        """The soft angle bounds' penalty of a plan."""
        s = self.settings
        v = np.maximum(np.abs(w[self._i_theta]) - self.theta_soft, 0.0)
        return float(s.soft_l1_weight * v.sum() + 0.5 * s.soft_l2_weight * (v @ v))

    def _merit(self, f, gaps, w, mu) -> float:
        return f + self._penalty(w) + mu * float(np.abs(gaps / self._gap_scale).sum())

    def _feedback_sqp(self, x_hat, ref):
        """The SQP to convergence from ``x_hat`` for the reference rows ``ref`` (N+1):
        (duty or None, statistics)."""
        ocp, s, d = self._ocp, self.settings, self._sqp
        t_qp, iters, qp_its, retry = 0.0, 0, 0, 0
        prm = self._prm(x_hat, self.u_prev, ref)
        w = np.asarray(self._warm(self.w, prm, 0.0 if self._first else 1.0)).ravel()
        prm[-1] = 0.0  # iterates are not lifted again (the lift only seeds the warm start)
        num = np.concatenate([prm, [0.0]])
        fb = self._feedback_input(np.zeros(3 * ocp.n), self.u_prev, False, x_hat, ref,
                                  ref.ravel())
        self._fg.inp("p")[:] = prm
        mu, converged, info, anchor = 0.0, False, {}, None
        for _ in range(max(1, s.sqp_max_iter)):
            d.prepare(w, None, x_hat, num)
            d.feedback(fb, x_hat)
            t0 = time.perf_counter()
            dz, info = d.solve_or_relax()
            t_qp += time.perf_counter() - t0
            iters += 1
            qp_its += info["iterations"]
            retry |= info["qp_retry"]
            if dz is None:
                break
            w = d.w_lin.copy()
            # the NLP's KKT residual: the QP's stationarity at a zero step (H dz, scaled);
            # the gaps those of the full step's plan, the one returned
            self._hess.data[:] = d.prep.out("H")
            kkt = float(np.abs(self._hess @ dz).max())
            trial = w + ocp.scale * dz
            f_full, gaps_full = self._fg_eval(trial)
            if (kkt <= s.sqp_tol
                    and float(np.abs(gaps_full / self._gap_scale).max()) <= s.sqp_gap_tol):
                converged, w = True, trial
                break
            mu = max(mu, 1.1 * float(np.abs(d.qp.multipliers()).max()))
            pt = _Point(w, dz, d.cost, d.prep.out("gaps"), d.prep.out("grad"))
            w, anchor = self._next_iterate(pt, (f_full, gaps_full), mu, anchor)
        if not converged and self._sqp_fallback:
            return self._fallback_ipopt(x_hat, ref, qp_its, iters, t_qp)
        if dz is None:
            info.update(iterations=qp_its, qp_time_s=t_qp, sqp_iterations=iters)
            return None, info
        self.w = self._plan_w = w
        f = (f_full if converged else self._fg_eval(w)[0]) + self._penalty(w)
        self.cost = f
        status = Status.SOLVED if converged else Status.ACCEPTABLE
        if info["status"] == Status.RELAXED:
            status = Status.RELAXED
        info.update(status=status, iterations=qp_its, qp_time_s=t_qp, sqp_iterations=iters,
                    qp_retry=retry, cost=f, solver_status="converged" if converged else
                    f"not converged in {iters} SQP iterations", qp_in_feedback=iters)
        return w[ocp.iu[0]].copy(), info

    def _fallback_ipopt(self, x_hat, ref, qp_its, iters, t_qp):
        """IPOPT from the sample's warm start (the previous plan, shifted), its multipliers
        those of the last sample when IPOPT solved it, else zero."""
        if self._ipopt_k != self._k - 1:
            self._lam_g.fill(0.0)
            self._lam_x.fill(0.0)
        t0 = time.perf_counter()
        u, info = self._feedback_ipopt(x_hat, ref)
        self._ipopt_k = self._k
        info.update(iterations=info["iterations"] + qp_its, sqp_iterations=iters,
                    qp_time_s=t_qp + time.perf_counter() - t0, ipopt_fallback=1,
                    qp_in_feedback=iters)
        return u, info

    def _fg_eval(self, w) -> tuple[float, np.ndarray]:
        self._fg.inp("x")[:] = w
        self._fg()
        return float(self._fg.out("f")[0]), self._fg.out("g")[:self._gap_scale.size]

    def _slope(self, pt: _Point, mu) -> float:
        """The L1 merit's directional derivative along the QP's step (an upper bound: the
        penalty is convex; the linearised gaps vanish at the full step)."""
        return (float(pt.grad @ pt.dz) + self._penalty(pt.w + self._ocp.scale * pt.dz)
                - self._penalty(pt.w) - mu * float(np.abs(pt.gaps / self._gap_scale).sum()))

    def _next_iterate(self, pt: _Point, full, mu, anchor):
        """The next iterate from ``pt`` (the iterate, its QP step, cost, gaps and gradient),
        ``full`` (the cost and gaps after the full step) and the watchdog's anchor:
        (iterate, anchor or None).

        A full step the merit accepts (Armijo) is taken. One it rejects is taken too, up to
        ``sqp_watchdog`` in a row, the point before them kept as the anchor; when the
        merit has not fallen below the anchor's by then, the line search starts again
        from the anchor along its step (half of it first)."""
        s = self.settings
        if anchor is not None:
            ok = self._armijo(self._merit(pt.f, pt.gaps, pt.w, mu), anchor, mu)
            if not ok and anchor.trials < s.sqp_watchdog:
                anchor.trials += 1
                return pt.w + self._ocp.scale * pt.dz, anchor
            if not ok:
                return self._line_search(anchor, mu, 0.5), None
        trial = pt.w + self._ocp.scale * pt.dz
        if self._armijo(self._merit(*full, trial, mu), pt, mu):
            return trial, None
        if s.sqp_watchdog == 0:
            return self._line_search(pt, mu, 0.5), None
        return trial, _Point(pt.w.copy(), pt.dz.copy(), pt.f, pt.gaps.copy(), pt.grad.copy())

    def _armijo(self, phi: float, pt: _Point, mu, alpha: float = 1.0) -> bool:
        """Whether the merit ``phi`` of the point ``alpha`` along ``pt``'s step decreases
        enough on ``pt``'s own (Armijo, 1e-4 of the slope)."""
        return (phi <= self._merit(pt.f, pt.gaps, pt.w, mu)
                + 1e-4 * alpha * min(self._slope(pt, mu), 0.0))

    def _line_search(self, pt: _Point, mu, alpha: float) -> np.ndarray:
        """Backtracking on the L1 merit along the QP's step from ``alpha`` (Armijo,
        halving)."""
        step = self._ocp.scale * pt.dz
        for _ in range(self.settings.sqp_line_search_steps):
            trial = pt.w + alpha * step
            f, gaps = self._fg_eval(trial)
            if self._armijo(self._merit(f, gaps, trial, mu), pt, mu, alpha):
                return trial
            alpha *= 0.5
        return pt.w + alpha * step
