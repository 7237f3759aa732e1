"""The optimal control problem: multiple shooting, cost, QP blocks and the RTI's compiled
phases (preparation, feedback) as CasADi Functions."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..codegen import compile_enabled, compiled, parallel_map
from ..model import Spine
from ._settings import _EPS_H, _N_WTS, _QP_SCALE, DEG, MPCSettings


@dataclass(frozen=True)
class _Symbols:
    """The OCP's symbols, shared by the Functions :meth:`_OCP._assemble` builds: the
    decision vector ``W`` and parameter vector ``PRM``, the parts of ``PRM`` (the duty
    applied, model numbers, sample time, weights, reference rows, current limit,
    linearisation current), the plan's inputs ``U`` and states ``X`` (columns: stages)
    and ``XS``, each shooting interval's start (x_0, then ``X`` but its last)."""

    W: ca.MX
    PRM: ca.MX
    UPREV: ca.MX
    P: ca.MX
    DT: ca.MX
    WTS: ca.MX
    REF: ca.MX
    IMAX: ca.MX
    ILIN: ca.MX
    U: ca.MX
    X: ca.MX
    XS: ca.MX


def _on_nonzeros(sp: ca.Sparsity, value) -> ca.DM:
    """A constant with the sparsity ``sp``: ``value(rows, cols)`` at its nonzeros."""
    return ca.DM(sp, value(np.array(sp.row()), np.array(sp.get_col())))


def _integrators(ode, ode_s, nx, nu, npar, substeps, method):
    """``(x, u, p, dt) -> x_next`` and ``-> (x_next, A, B)`` by an explicit Runge-Kutta
    scheme with forward sensitivities: ``ode_s(x, u, p, S) -> (xdot, dS)`` propagates
    S = d x / d (x_0, u) = [A B] through the stages."""
    x = ca.MX.sym("x", nx)
    u = ca.MX.sym("u", nu)
    p = ca.MX.sym("p", npar)
    dt = ca.MX.sym("dt")
    h = dt / substeps
    if method == "rk4":
        a_rows, b_w = ([], [0.5], [0, 0.5], [0, 0, 1]), (1 / 6, 1 / 3, 1 / 3, 1 / 6)
    else:  # heun: explicit trapezoidal rule
        a_rows, b_w = ([], [1.0]), (0.5, 0.5)
    xk = x
    for _ in range(substeps):
        ks = []
        for row in a_rows:
            xi = xk
            for c, k in zip(row, ks, strict=False):
                if c:
                    xi = xi + h * c * k
            ks.append(ode(xi, u, p))
        for b, k in zip(b_w, ks, strict=True):
            xk = xk + h * b * k
    f_val = ca.Function("mpc_F", [x, u, p, dt], [xk], ["x", "u", "p", "dt"], ["x_next"])
    xk = x
    sk = ca.MX(ca.DM(np.hstack([np.eye(nx), np.zeros((nx, nu))])))
    for _ in range(substeps):
        ks, dks = [], []
        for row in a_rows:
            xi, si = xk, sk
            for c, k, dk in zip(row, ks, dks, strict=False):
                if c:
                    xi = xi + h * c * k
                    si = si + h * c * dk
            fk, dk = ode_s(xi, u, p, si)
            ks.append(fk)
            dks.append(dk)
        for b, k, dk in zip(b_w, ks, dks, strict=True):
            xk = xk + h * b * k
            sk = sk + h * b * dk
    f_sens = ca.Function("mpc_F_sens", [x, u, p, dt], [xk, sk[:, :nx], sk[:, nx:]],
                         ["x", "u", "p", "dt"], ["x_next", "A", "B"])
    return f_val, f_sens


class _OCP:
    """Multiple-shooting structure for one (joints, flux degree, horizon, integrator).

    Plan vector ``w = [u_0, x_1, u_1, ..., x_N-1, u_N-1, x_N]`` (x_0 is a parameter).
    Parameter vector ``prm = [x_0, u_prev, p, dt, weights, ref (N+1 rows), i_max, i_lin]``.
    Every numeric value (model parameters, weights, sample time, limits) is an input,
    so one compiled set serves every perturbation and tuning.
    """

    def __init__(self, model: Spine, horizon: int, substeps: int, method: str,
                 threads: int = 1):
        lay = model.layout
        self.n, self.nx, self.nu, self.N = n, nx, nu, _ = model.n, lay.nx, lay.nu, horizon
        # the intervals' sensitivities on several threads (compiled code only: CasADi's VM
        # has no OpenMP)
        self.threads = threads if compile_enabled() else 1
        self.npar = npar = lay.np
        pn = lay.p_names()
        self.i_res = pn.index("coil_resistance_ohm")
        self.i_lim = pn.index("joint_limit_rad")
        self.i_load = pn.index("load_kg")
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", nu)
        p = ca.SX.sym("p", npar)
        dt = ca.SX.sym("dt")
        th = x[:n]
        # the plant's flux guard lam <= FLUX_CAP alpha(theta) (inactive in normal operation)
        cap_l, cap_r = model.flux_cap(th, p)
        xg = ca.vertcat(x[:2 * n], ca.fmin(x[2 * n:3 * n], cap_l), ca.fmin(x[3 * n:], cap_r))
        # the model's free dynamics (no contact), common subexpressions shared
        xdot = ca.cse(model.ode(xg, u, ca.DM.zeros(n), p))
        ode = ca.Function("mpc_ode", [x, u, p], [xdot])
        jx, ju = ca.jacobian(xdot, x), ca.jacobian(xdot, u)
        self.ode_j = ca.Function("mpc_ode_jac", [x, u, p], ca.cse([xdot, jx, ju]))
        # a stage's sensitivity: d xdot / d (x_0, u) = J_x S + [0 J_u] for S = d x / d (x_0, u),
        # with the product written out on the Jacobian's nonzeros (a third faster than a
        # sparse product at run time)
        sens = ca.SX.sym("S", nx, nx + nu)
        ode_s = ca.Function("mpc_ode_sens", [x, u, p, sens],
                            ca.cse([xdot, ca.mtimes(jx, sens) + ca.horzcat(ca.SX(nx, nx), ju)]))
        self.substeps = substeps
        self.F, self.F_sens = _integrators(ode, ode_s, nx, nu, npar, substeps, method)
        i_l, i_r, *_ = model.outputs(x, u, p)
        cur = ca.vertcat(i_l, i_r)
        self.node_cur = ca.Function("mpc_cur", [x, p], [cur, ca.jacobian(cur, x)])
        ref = ca.SX.sym("ref", n)
        wts = ca.SX.sym("wts", _N_WTS)
        mult = ca.SX.sym("mult")
        res = ca.vertcat(ca.sqrt(dt * wts[0] * mult) * (th - ref) / DEG,
                         ca.sqrt(dt * wts[2]) * x[n:2 * n],
                         ca.sqrt(dt * wts[3] * p[self.i_res]) * cur)
        jr = ca.jacobian(res, x)
        grad_node = 2 * ca.mtimes(jr.T, res)
        self.node_cost = ca.Function(
            "mpc_node_cost", [x, ref, p, dt, wts, mult],
            [ca.sumsqr(res), grad_node, 2 * ca.mtimes(jr.T, jr)])
        # how the node's Gauss-Newton gradient moves with its reference (linear in it: a
        # change dref is exact)
        dref = ca.SX.sym("dref", n)
        self.node_grad_ref = ca.Function(
            "mpc_grad_ref", [x, ref, p, dt, wts, mult, dref],
            [ca.jtimes(grad_node, ref, dref)])
        # coil flux at a given current and the node's angle (eq 16; right coil mirrored)
        icur = ca.SX.sym("i")
        ones = ca.DM.ones(n)
        lam_at = ca.vertcat(*model.flux_of_current(th, icur * ones, icur * ones, p))
        self.node_flux_at = ca.Function("mpc_flux_at", [x, p, icur], [lam_at])
        self.node_lift = ca.Function("mpc_lift", [x, p, icur],
                                     [ca.vertcat(x[:2 * n], ca.fmax(x[2 * n:], lam_at))])
        self._indices()
        self._assemble()
        self._estimator(model)
        self._feedback()
        self._compiled = {}

    def _indices(self):
        nx, nu, N = self.nx, self.nu, self.N
        self.nw = N * (nx + nu)
        self.iu = np.array([np.arange(nu) if k == 0 else nu + (k - 1) * (nx + nu) + nx
                            + np.arange(nu) for k in range(N)])
        self.ix = np.array([nu + (k - 1) * (nx + nu) + np.arange(nx) for k in range(1, N + 1)])
        self.prm_sizes = [nx, nu, self.npar, 1, _N_WTS, self.n * (N + 1), 1, 1]
        self.nprm = int(sum(self.prm_sizes))
        self.ng = N * nx + N * 2 * self.n
        # QP variable scaling dw = S dz: typical sizes of the steps (fewer HPIPM iterations)
        n = self.n
        self.scale = np.empty(self.nw)
        self.scale[self.iu] = _QP_SCALE[3]
        for j, sl in enumerate((slice(0, n), slice(n, 2 * n), slice(2 * n, nx))):
            self.scale[self.ix[:, sl]] = _QP_SCALE[j]

    def _assemble(self):
        """The problem's Functions: ``fg``, ``grad_f``, ``hess_l`` and ``jac_g`` (IPOPT,
        the SQP's merit), ``warm`` (the shifted plan) and ``prepare`` (the RTI's QP)."""
        sy = self._symbols()
        f, grad, h_qp = self._objective(sy)
        a_dyn, gaps_s, a0 = self._constraints(sy)
        self._warm_start(sy)
        self._preparation(sy, [h_qp, grad, a_dyn, gaps_s, a0, f])

    def _symbols(self) -> _Symbols:
        """The decision vector and the parameter vector, split into their parts."""
        n, N, nw = self.n, self.N, self.nw
        W = ca.MX.sym("w", nw)
        PRM = ca.MX.sym("prm", self.nprm)
        X0, UPREV, P, DT, WTS, REF, IMAX, ILIN = ca.vertsplit(
            PRM, np.cumsum([0] + self.prm_sizes).tolist())
        U = ca.horzcat(*[W[self.iu[k].tolist()] for k in range(N)])
        X = ca.horzcat(*[W[self.ix[k].tolist()] for k in range(N)])
        return _Symbols(W=W, PRM=PRM, UPREV=UPREV, P=P, DT=DT, WTS=WTS,
                        REF=ca.reshape(REF, n, N + 1), IMAX=IMAX, ILIN=ILIN, U=U, X=X,
                        XS=ca.horzcat(X0, X[:, :N - 1]))  # XS: shooting start of 0..N-1

    def _objective(self, sy: _Symbols):
        """The cost, its exact gradient and its Gauss-Newton Hessian (stage-wise blocks
        for the QP, with the input coupling for IPOPT); sets ``fg``, ``grad_f`` and
        ``hess_l``. Returns ``(f, grad, h_qp)``."""
        nx, nu, N, nw = self.nx, self.nu, self.N, self.nw
        W, PRM, U, X, WTS = sy.W, sy.PRM, sy.U, sy.X, sy.WTS
        mult = (ca.MX(ca.DM(np.r_[np.ones(N - 1), 0.0]).T)
                + ca.MX(ca.DM(np.r_[np.zeros(N - 1), 1.0]).T) * WTS[1])
        # objective and constraints: gaps F(x_k, u_k) - x_k+1 = 0, node currents <= i_max
        gaps = self.F.map(N)(sy.XS, U, sy.P, sy.DT) - X
        cur, _ = self.node_cur.map(N)(X, sy.P)
        lc, gc, hc = self.node_cost.map(N)(X, sy.REF[:, 1:], sy.P, sy.DT, WTS, mult)
        rate = ca.horzcat(U[:, 0] - sy.UPREV, U[:, 1:] - U[:, :N - 1])
        f = ca.sum2(lc) + WTS[4] * ca.sumsqr(rate)
        self.fg = ca.Function("mpc_fg", [W, PRM], [f, ca.vertcat(ca.vec(gaps), ca.vec(cur))],
                              ["x", "p"], ["f", "g"])
        # exact gradient (d rate^2 / d u_k = 2 (r_k - r_k+1))
        du = ca.horzcat(rate[:, :N - 1] - rate[:, 1:], rate[:, N - 1]) * (2 * WTS[4])
        parts = [du[:, 0]]
        for k in range(1, N):
            parts += [gc[:, k - 1], du[:, k]]
        parts.append(gc[:, N - 1])
        grad = ca.vertcat(*parts)
        self.grad_f = ca.Function("mpc_grad_f", [W, PRM], [f, grad], ["x", "p"], ["f", "grad"])
        # Gauss-Newton Hessian: stage-wise blocks (QP) + the input coupling (IPOPT)
        hb = ca.horzsplit(hc, nx)
        eye_u = ca.MX(ca.DM.eye(nu))
        eye_x = ca.MX(ca.DM.eye(nx))
        blocks = [2 * WTS[4] * 2 * eye_u]
        for k in range(1, N):
            blocks += [hb[k - 1] + _EPS_H * eye_x, 2 * WTS[4] * (2 if k < N - 1 else 1) * eye_u]
        blocks.append(hb[N - 1] + _EPS_H * eye_x)
        h_qp = ca.diagcat(*blocks)
        coup = np.zeros((nw, nw))
        for k in range(N - 1):
            coup[self.iu[k], self.iu[k + 1]] = -1.0
            coup[self.iu[k + 1], self.iu[k]] = -1.0
        h_full = h_qp + 2 * WTS[4] * ca.MX(ca.sparsify(ca.DM(coup)))
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", self.ng)
        self.hess_l = ca.Function("mpc_hess_l", [W, PRM, lam_f, lam_g],
                                  [lam_f * ca.triu(h_full)],
                                  ["x", "p", "lam_f", "lam_g"], ["hess"])
        return f, grad, h_qp

    def _constraints(self, sy: _Symbols):
        """The constraints' Jacobian, the dynamics rows in HPIPM's order (x_0
        eliminated), and the node currents'; sets ``jac_g``. Returns ``(a_dyn, gaps,
        A_0)``: the dynamics rows, the shooting gaps and the first interval's A."""
        n, nx, nu, N, nw = self.n, self.nx, self.nu, self.N, self.nw
        X = sy.X
        xn, a_s, b_s = parallel_map(self.F_sens, N, self.threads)(sy.XS, sy.U, sy.P, sy.DT)
        ab, bb = ca.horzsplit(a_s, nx), ca.horzsplit(b_s, nu)
        minus_i = ca.MX(-ca.DM.eye(nx))
        rows = [ca.horzcat(bb[0], minus_i, ca.MX(nx, nw - nu - nx))]
        for k in range(1, N):
            c0 = nu + (k - 1) * (nx + nu)
            rows.append(ca.horzcat(ca.MX(nx, c0), ab[k], bb[k], minus_i,
                                   ca.MX(nx, nw - c0 - 2 * nx - nu)))
        a_dyn = ca.vertcat(*rows)
        gaps_s = ca.vec(xn - X)
        cur, cjac = self.node_cur.map(N)(X, sy.P)
        cb = ca.horzsplit(cjac, nx)
        crows = []
        for k in range(1, N + 1):
            c0 = nu + (k - 1) * (nx + nu)
            crows.append(ca.horzcat(ca.MX(2 * n, c0), cb[k - 1], ca.MX(2 * n, nw - c0 - nx)))
        self.jac_g = ca.Function("mpc_jac_g", [sy.W, sy.PRM],
                                 [ca.vertcat(gaps_s, ca.vec(cur)),
                                  ca.vertcat(a_dyn, ca.vertcat(*crows))],
                                 ["x", "p"], ["g", "jac"])
        return a_dyn, gaps_s, ab[0]

    def _warm_start(self, sy: _Symbols) -> None:
        """``warm``: the plan shifted by one sample (the new last node integrated), the
        coil flux lifted to that of the linearisation current."""
        N, U, X = self.N, sy.U, sy.X
        SHIFT = ca.MX.sym("shift")
        x_end = self.F(X[:, N - 1], U[:, N - 1], sy.P, sy.DT)
        Us = ca.if_else(SHIFT, ca.horzcat(U[:, 1:], U[:, N - 1]), U)
        Xs = ca.if_else(SHIFT, ca.horzcat(X[:, 1:], x_end), X)
        Xl = self.node_lift.map(N)(Xs, sy.P, sy.ILIN)
        wl = [Us[:, 0]]
        for k in range(1, N):
            wl += [Xl[:, k - 1], Us[:, k]]
        wl.append(Xl[:, N - 1])
        self.warm = ca.Function("mpc_warm", [sy.W, sy.PRM, SHIFT], [ca.vertcat(*wl)],
                                ["w", "p", "shift"], ["w0"])

    def _preparation(self, sy: _Symbols, qp: list) -> None:
        """``prepare``, the RTI's preparation: the plan after the last QP step (w_lin + S
        dz), x0 = the prediction of the next state, the shifted and lifted plan and the
        QP there in scaled variables. ``qp``: the QP's data as expressions of the plan,
        ``[H, grad, A, gaps, A_0, f]``. The numeric inputs come as one vector [prm,
        shift] with u_prev = the duty applied now."""
        nx, nu, N, nw = self.nx, self.nu, self.N, self.nw
        sc = ca.DM(self.scale)
        WLIN = ca.MX.sym("w_lin", nw)
        DZ = ca.MX.sym("dz", nw)
        XHAT = ca.MX.sym("x_hat", nx)
        NUM = ca.MX.sym("num", self.nprm + 1)
        prm, shift = NUM[:self.nprm], NUM[self.nprm]
        _, unow, *rest = ca.vertsplit(prm, np.cumsum([0] + self.prm_sizes).tolist())
        x0n = ca.if_else(shift, self.F(XHAT, unow, rest[0], rest[1]), XHAT)
        prm_n = ca.vertcat(x0n, unow, *rest)
        wlin = self.warm(WLIN + sc * DZ, prm_n, shift)
        h_qp, grad, a_dyn, gaps_s, a_first, f = qp
        flux_max = self.node_flux_at.map(N)(sy.X, sy.P, sy.IMAX)
        hq, gq, aq, bq, a0, lmax, fq = ca.Function(
            "mpc_qp_at", [sy.W, sy.PRM],
            [h_qp, grad, a_dyn, gaps_s, a_first, flux_max, f])(wlin, prm_n)
        # the QP in scaled variables: S H S and A S, elementwise on the nonzeros
        hq = hq * _on_nonzeros(hq.sparsity(), lambda r, c: self.scale[r] * self.scale[c])
        gq = gq * sc
        aq = aq * _on_nonzeros(aq.sparsity(), lambda r, c: self.scale[c])
        self.prepare = ca.Function(
            "mpc_prepare", [WLIN, DZ, XHAT, NUM],
            [x0n, wlin, hq, gq, aq, bq, a0, lmax, fq],
            ["w", "dz", "x_hat", "num"],
            ["x0", "w_lin", "H", "grad", "A", "gaps", "A0", "flux_max", "f"])
        self.H_sp = hq.sparsity()
        self.A_sp = aq.sparsity()
        self.hpipm_struct = {"N": N, "nx": [0] + [nx] * N, "nu": [nu] * N + [0],
                             "ng": [0] * (N + 1)}

    def _estimator(self, model: Spine):
        """``estimate``: ``(meas, x_prev, u_prev, p, dt, gain, first) -> (x_hat, x_pred)``,
        the state estimate from the measurement and the prediction ``x_pred`` of the state
        now from the last estimate and duty (the last estimate itself at the first
        sample). ``affine``, the advanced-step feedback: ``(meas, x_pred, p, dt, gain, u0,
        gain_u) -> (u, x_hat)``, the same estimate from a prediction already made (the
        preparation's ``x0``), and the duty u = u0 + gain_u (x_hat - x_pred) within its
        bounds [0, 1]."""
        n, nx, nu = self.n, self.nx, self.nu
        meas = ca.MX.sym("meas", 3 * n)
        xp = ca.MX.sym("x_prev", nx)
        up = ca.MX.sym("u_prev", nu)
        p = ca.MX.sym("p", self.npar)
        dt = ca.MX.sym("dt")
        gain = ca.MX.sym("gain")
        first = ca.MX.sym("first")
        x_pred = ca.MX.sym("x_pred", nx)
        th = meas[:n]
        i_l = ca.fmax(meas[n:2 * n], 0)
        i_r = ca.fmax(meas[2 * n:], 0)
        # coil flux from the measured currents (eq 16, the model's own Function)
        lam_l, lam_r = model.flux_of_current(th, i_l, i_r, p)
        # a predicted angle past a stop is at the stop, at rest (the plant's inelastic contact)
        lim = p[self.i_lim]
        th_p = x_pred[:n]
        past = ca.fabs(th_p) >= lim
        th_p = ca.fmin(ca.fmax(th_p, -lim), lim)
        om_p = ca.if_else(past, 0, x_pred[n:2 * n])
        om = om_p + gain * (th - th_p) / dt
        x_hat = ca.vertcat(th, om, lam_l, lam_r)
        at = ca.Function("mpc_estimate_at", [meas, x_pred, p, dt, gain], [x_hat])
        pred = ca.if_else(first, xp, self.F(xp, up, p, dt))
        self.estimate = ca.Function("mpc_estimate", [meas, xp, up, p, dt, gain, first],
                                    [at(meas, pred, p, dt, gain), pred],
                                    ["meas", "x_prev", "u_prev", "p", "dt", "gain", "first"],
                                    ["x_hat", "x_pred"])
        # the advanced-step feedback (feedback = "sensitivity"): the first duty of the QP
        # solved ahead at the prediction, moved by its gain on the estimate's departure
        u0 = ca.MX.sym("u0", nu)
        k = ca.MX.sym("gain_u", nu, nx)
        u = ca.fmin(ca.fmax(u0 + ca.mtimes(k, x_hat - x_pred), 0), 1)
        self.affine = ca.Function("mpc_affine", [meas, x_pred, p, dt, gain, u0, k], [u, x_hat],
                                  ["meas", "x_pred", "p", "dt", "gain", "u0", "gain_u"],
                                  ["u", "x_hat"])

    def _feedback(self):
        """The RTI's feedback phase up to the QP: the state estimate (from the measurement,
        or a given state), the first-order correction of the prepared QP for the actual
        initial state and reference, and the scaled bounds with the current limit.

        Inputs: ``num`` = [meas, u_prev, first, use_given, x_given, ref, prep_ref] (the
        references as N+1 rows of joint angles, row after row; ``prep_ref`` is the one the
        preparation was built for), ``x_prev``, the prepared ``x0, w_lin, grad, gaps, A0,
        flux_max``, and ``const`` = [lbw, ubw, theta_relaxed, p, dt, gain, weights]
        (the plan's bounds, the relaxed angle bound and the model's numbers). Outputs:
        ``x_hat``, the QP's ``g``, ``ba`` (its equality bounds), ``lbx, ubx`` and the same
        with the angle bounds relaxed.
        """
        n, N, nx, nu, nw = self.n, self.N, self.nx, self.nu, self.nw
        sc = ca.DM(self.scale)
        nref = n * (N + 1)
        num = ca.MX.sym("num", 3 * n + nu + 2 + nx + 2 * nref)
        meas, u_prev, first, use_given, x_given, ref, ref_q = ca.vertsplit(
            num, np.cumsum([0, 3 * n, nu, 1, 1, nx, nref, nref]).tolist())
        x_prev = ca.MX.sym("x_prev", nx)
        x0q = ca.MX.sym("x0", nx)
        wq = ca.MX.sym("w_lin", nw)
        gq = ca.MX.sym("grad", nw)
        bq = ca.MX.sym("gaps", N * nx)
        a0 = ca.MX.sym("A0", nx, nx)
        fmax = ca.MX.sym("flux_max", 2 * n, N)
        const = ca.MX.sym("const", 2 * nw + 1 + self.npar + 2 + _N_WTS)
        lbw, ubw, relaxed, p, dt, gain, wts = ca.vertsplit(
            const, np.cumsum([0, nw, nw, 1, self.npar, 1, 1, _N_WTS]).tolist())
        est, _ = self.estimate(meas, x_prev, u_prev, p, dt, gain, first)
        x_hat = ca.if_else(use_given, x_given, est)
        # initial state: the gaps of the first interval move with A0 (x0 is eliminated)
        ba = -ca.vertcat(bq[:nx] + ca.mtimes(a0, x_hat - x0q), bq[nx:])
        # reference: the nodes' gradients move with it (node_grad_ref), in scaled variables
        mult = ca.horzcat(ca.DM.ones(1, N - 1), wts[1])  # the terminal weight, as in the cost
        refs = ca.reshape(ref_q, n, N + 1)[:, 1:]
        dref = ca.reshape(ref - ref_q, n, N + 1)[:, 1:]
        xs = ca.horzcat(*[wq[self.ix[k].tolist()] for k in range(N)])
        dgrad = self.node_grad_ref.map(N)(xs, refs, p, dt, wts, mult, dref)  # (nx, N)
        rows = self.ix  # (N, nx): node k, state i; vec(dgrad) holds it at k nx + i
        sel = ca.DM.triplet(rows.ravel().tolist(), np.arange(N * nx).tolist(),
                            self.scale[rows].ravel().tolist(), nw, N * nx)
        g = gq + ca.mtimes(sel, ca.vec(dgrad))
        # current limit: the node flux at most that of the limit current at the planned angle
        rows = self.ix[:, 2 * n:]  # (N, 2n); vec of the (2n, N) flux_max holds it at k 2n + i
        sel = ca.DM.triplet(rows.ravel().tolist(), np.arange(2 * n * N).tolist(),
                            [1.0] * rows.size, nw, 2 * n * N)
        ub_f = ca.mtimes(sel.T, ubw)
        ub = ubw + ca.mtimes(sel, ca.fmin(ub_f, ca.vec(fmax)) - ub_f)
        # the angle bounds relaxed (infeasible QPs)
        th = np.zeros(nw)
        th[self.ix[:, :n]] = 1.0
        th = ca.DM(th)
        lb_r = lbw * (1 - th) - relaxed * th
        ub_r = ubw * (1 - th) + relaxed * th  # and the current limit dropped (flux cap only)
        self.feedback = ca.Function(
            "mpc_feedback", [num, x_prev, x0q, wq, gq, bq, a0, fmax, const],
            [x_hat, g, ba, (lbw - wq) / sc, (ub - wq) / sc, (lb_r - wq) / sc, (ub_r - wq) / sc],
            ["num", "x_prev", "x0", "w_lin", "grad", "gaps", "A0", "flux_max", "const"],
            ["x_hat", "g", "ba", "lbx", "ubx", "lbx_relaxed", "ubx_relaxed"])

    def function(self, name: str, native: bool) -> ca.Function:
        """One of the Functions, compiled (cached) when ``native``."""
        key = (name, native)
        if key not in self._compiled:
            f = getattr(self, name)
            self._compiled[key] = compiled(f, threads=self.threads) if native else f
        return self._compiled[key]

    # ------------------------------------------------------------------ layout helpers
    def split(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Plan vector -> (U of shape (N, 2N_joints), X of nodes 1..N, shape (N, 4N_joints))."""
        w = np.asarray(w, dtype=float).ravel()
        return w[self.iu], w[self.ix]

    def join(self, u, x) -> np.ndarray:
        w = np.empty(self.nw)
        w[self.iu] = u
        w[self.ix] = x
        return w


_OCPS: dict = {}


def _ocp(model: Spine, s: MPCSettings) -> _OCP:
    # the model's Functions depend on its structure only (parameters are symbolic inputs),
    # and on its flux map (built into them)
    key = (type(model), model.n, model.layout.degree, model.params.flux_map, s.horizon,
           s.substeps, s.integrator, s.threads, compile_enabled())
    if key not in _OCPS:
        _OCPS[key] = _OCP(model, s.horizon, s.substeps, s.integrator, s.threads)
    return _OCPS[key]

