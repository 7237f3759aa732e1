"""The RTI on numpy buffers: compiled feedback and preparation called through ctypes and
the QP solved by HPIPM's OCP-QP interface (``qp_solver = "hpipm-ocp"``).

Same algorithm and numbers as the CasADi path of :mod:`spinectl.mpc._rti` (the same
compiled Functions, the same QP); what changes is the glue: the preparation's outputs
are the feedback's inputs in place (no copies, no CasADi matrices), the QP's data are
scattered into HPIPM's stage-wise blocks in C, and a sample is three C calls
(feedback, QP, preparation) and a few numpy operations.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..codegen import CCall
from . import _hpipm

# the preparation's outputs read by the feedback: (prepare output, feedback input)
_LINKS = ((0, 2), (1, 3), (3, 4), (5, 5), (6, 6), (7, 7))


def _projector(out_sp, in_sp):
    """Indices ``j`` such that ``dense_in[j] = out_nz`` maps an output's nonzeros onto an
    input's (None when the patterns are equal: the buffer is shared)."""
    if out_sp == in_sp:
        return None
    rows, cols = out_sp.get_triplet()
    lin = in_sp.get_nz(list(rows), list(cols))
    lin = np.asarray(lin, dtype=int)
    if np.any(lin < 0):
        raise ValueError("a prepared output has entries outside the feedback's input")
    return lin


class DirectRTI:
    """The compiled calls and the QP of one controller (created at :meth:`NMPC.reset`)."""

    def __init__(self, ocp, settings, const: np.ndarray):
        s = settings
        self.ocp = ocp
        self.prep = CCall(ocp.prepare, threads=ocp.threads)
        self.fb = CCall(ocp.feedback)
        self._copies = []
        for o, i in _LINKS:
            proj = _projector(ocp.prepare.sparsity_out(o), ocp.feedback.sparsity_in(i))
            if proj is None:
                self.fb.bind(i, self.prep.outputs[o])
            else:
                self._copies.append((self.prep.outputs[o], self.fb.inputs[i], proj))
        self.fb.inputs[8][:] = const
        # the QP's data as HPIPM reads them: dense g, ba and bounds, H and A nonzeros
        self._dense = []
        for k in range(1, 7):
            sp = ocp.feedback.sparsity_out(k)
            if not sp.is_dense():
                dense = ca.Sparsity.dense(sp.size1(), sp.size2())
                self._dense.append((k, np.zeros(sp.numel()), _projector(sp, dense)))
        maps = _hpipm.block_maps(ocp.N, ocp.nx, ocp.nu, ocp.iu, ocp.ix, ocp.scale,
                                 ocp.prepare.sparsity_out(2), ocp.prepare.sparsity_out(4))
        ahead = s.feedback == "sensitivity"
        self.qp = _hpipm.OcpQP(ocp.N, ocp.nx, ocp.nu, maps, mode=s.qp_mode,
                               iter_max=s.qp_max_iter, mu0=s.qp_mu0, tol_comp=s.qp_comp_tol,
                               gain=ahead)
        self.nu = ocp.nu
        self.scale_u = ocp.scale[:ocp.nu]
        self._b_mul0 = maps[3][:ocp.nx]
        self.ahead = False  # a QP solved ahead at the predicted state (see solve_ahead)
        if ahead:  # the state estimate and the duty, for the sensitivity feedback
            n_p = ocp.npar
            self.aff = CCall(ocp.affine)
            p, dt, gain = np.split(const[2 * ocp.nw + 1:2 * ocp.nw + 1 + n_p + 2], [n_p, n_p + 1])
            self.aff.inputs[2][:], self.aff.inputs[3][:], self.aff.inputs[4][:] = p, dt, gain
            # the prediction is the preparation's x0: F(last estimate, duty applied since)
            self.aff.bind(1, self.prep.outputs[0])

    def prepare(self, w, dz, x_hat, num) -> None:
        """The preparation: ``w`` the linearisation point, ``dz`` the scaled step (or
        None), ``x_hat`` the state now, ``num`` its numeric vector.

        Parameters
        ----------
        w : numpy.ndarray
            The plan (decision vector) around which the QP is built, unscaled (SI units).
        dz : numpy.ndarray or None
            Scaled step added to ``w`` before the preparation; None for no step.
        x_hat : numpy.ndarray
            The state estimate now (angles [rad], velocities [rad/s], flux linkages [Wb]).
        num : numpy.ndarray
            The preparation's numeric input: the stage parameters (present input, reference,
            ...) followed by the shift flag (1.0 to shift the plan by one sample).
        """
        self.ahead = False
        ins = self.prep.inputs
        ins[0][:] = w
        if dz is None:
            ins[1].fill(0.0)
        else:
            ins[1][:] = dz
        ins[2][:] = x_hat
        ins[3][:] = num
        self.prep()
        for src, dst, proj in self._copies:
            dst.fill(0.0)
            dst[proj] = src

    def feedback(self, num, x_prev) -> None:
        """The feedback's compiled part (state estimate, QP corrections, bounds).

        Parameters
        ----------
        num : numpy.ndarray
            The feedback's numeric input [meas, u_prev, first, use_given, x_given, ref,
            prep_ref] (see the feedback Function of
            :mod:`spinectl.mpc._ocp`).
        x_prev : numpy.ndarray
            The previous state estimate.
        """
        self.fb.inputs[0][:] = num
        self.fb.inputs[1][:] = x_prev
        self.fb()

    def _out(self, k):
        for kk, buf, proj in self._dense:
            if kk == k:
                buf.fill(0.0)
                buf[proj] = self.fb.outputs[k]
                return buf
        return self.fb.outputs[k]

    def solve(self, relaxed: bool = False) -> tuple[np.ndarray, int, int]:
        """The QP on the prepared and fed-back data: (dz, HPIPM status, iterations).

        Parameters
        ----------
        relaxed : bool
            Use the bounds with the joint-angle bounds relaxed (after an infeasible QP).

        Returns
        -------
        tuple of (numpy.ndarray, int, int)
            The scaled step ``dz``, HPIPM's status and its number of iterations.
        """
        lo, hi = (5, 6) if relaxed else (3, 4)
        po = self.prep.outputs
        return self.qp.solve(po[2], self._out(1), po[4], self._out(2), self._out(lo),
                             self._out(hi))

    def solve_or_relax(self) -> tuple[np.ndarray | None, dict]:
        """:meth:`solve`, and where it fails (infeasible angle bounds, e.g. heading into a
        stop too fast) again with the angle bounds relaxed.

        Returns
        -------
        tuple of (numpy.ndarray or None, dict)
            The scaled step ``dz`` (a copy; None when both QPs failed) and the QP's
            statistics: ``iterations`` (both solves), ``qp_status`` and ``solver_status``
            (the first solve's), ``qp_retry`` (1: solved again relaxed), ``qp_time_s``
            [s], ``status`` (0 solved, 6 solved relaxed, 2 out of iterations, 4 failed)
            and, unless solved at once, ``message``.
        """
        t0 = time.perf_counter()
        dz, rs, iters = self.solve()
        ok = rs == 0 and bool(np.isfinite(dz).all())
        st = _hpipm.HPIPM_STATUS.get(rs, str(rs))
        info = {"iterations": iters, "status": 0 if ok else (2 if rs == 1 else 4),
                "solver_status": st, "qp_status": rs, "qp_retry": 0}
        if not ok:
            dz, rs2, it2 = self.solve(relaxed=True)
            info["iterations"] += it2
            info["qp_retry"] = 1
            ok = rs2 == 0 and bool(np.isfinite(dz).all())
            info["message"] = f"hpipm-ocp: return status {st}" + (
                " with the angle bounds; solved with them relaxed" if ok else "")
            if ok:
                info["status"] = 6
        info["qp_time_s"] = time.perf_counter() - t0
        return (dz.copy() if ok else None), info

    def solve_ahead(self, num) -> tuple[dict, np.ndarray | None]:
        """The prepared QP solved at the state it was built for (the prediction of the next
        state, ``x0``), before the measurement: the advanced-step feedback
        (``feedback = "sensitivity"``). On success, :attr:`ahead` is True and the inputs of
        :meth:`feedback_ahead` hold the solution's first duty and its gain on the state
        estimate.

        Parameters
        ----------
        num : numpy.ndarray
            The feedback Function's numeric input with ``use_given`` = 1 and ``x_given`` =
            the prediction (see :meth:`feedback`).

        Returns
        -------
        tuple of (dict, numpy.ndarray or None)
            The QP's statistics and its scaled step ``dz``, as :meth:`solve_or_relax`
            gives them (the step last).
        """
        self.feedback(num, self.prep.outputs[0])
        dz, info = self.solve_or_relax()
        if dz is not None:
            nx, nu = self.ocp.nx, self.nu
            a0 = self.fb.inputs[6].reshape(nx, nx, order="F")
            gain = (self.scale_u[:, None] * self.qp.gain() * self._b_mul0) @ a0
            ins = self.aff.inputs
            ins[5][:] = self.w_lin[:nu] + self.scale_u * dz[:nu]
            ins[6][:] = gain.ravel(order="F")
        self.ahead = dz is not None
        return info, dz

    def feedback_ahead(self, meas) -> tuple[np.ndarray, np.ndarray]:
        """The advanced-step feedback: the state estimate from the measurement and the
        prediction the preparation made, then the first duty of the QP solved ahead moved
        by its gain on the estimate's departure from that prediction, within [0, 1] (one
        compiled call).

        Parameters
        ----------
        meas : numpy.ndarray
            Measured joint angles [rad] and coil currents [A].

        Returns
        -------
        tuple of numpy.ndarray
            The duty cycles and the state estimate (new arrays).
        """
        self.aff.inputs[0][:] = meas
        self.aff()
        return self.aff.outputs[0].copy(), self.aff.outputs[1].copy()

    @property
    def x_hat(self) -> np.ndarray:
        return self.fb.outputs[0]

    @property
    def w_lin(self) -> np.ndarray:
        return self.prep.outputs[1]

    @property
    def cost(self) -> float:
        return float(self.prep.outputs[8][0])

