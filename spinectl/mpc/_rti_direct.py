"""The RTI on numpy buffers: compiled feedback and preparation called through ctypes and
the QP solved by HPIPM's OCP-QP interface (``qp_solver = "hpipm-ocp"``).

Same algorithm and numbers as the CasADi path of :mod:`spinectl.mpc._rti` (the same
compiled Functions, the same QP); what changes is the glue: the preparation's outputs
are the feedback's inputs in place (linked by name, :mod:`spinectl.mpc._calls`), the
QP's data are scattered into HPIPM's stage-wise blocks in C, and a sample is three C
calls (feedback, QP, preparation) and a few numpy operations.

The angle bounds are soft (an exact L1 penalty): a QP is solved first with them hard,
which is the same QP wherever it is feasible and the penalty exact, and HPIPM's
slacks cost it three to five times the iterations; only where that fails is it solved
with the slacks (:attr:`Bounds.SOFT`), and then with the current limit dropped too
(:attr:`Bounds.RELAXED`).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from . import _hpipm
from ._calls import NamedCall, link, projector
from ._settings import Bounds, Status

#: The preparation's outputs that the feedback reads, by name (output = input).
LINKS = ("x0", "w_lin", "grad", "gaps", "A0", "flux_max")
#: How far past its bounds (in the QP's scaled variables: 0.1 duty, 1 deg, 10 mWb) a
#: predicted step may be and still be taken (clipped to them); farther: solved again.
_PREDICT_BOUND_TOL = 1.0
#: The feedback's outputs that are the QP's bounds, per kind of bounds.
_BOUNDS = {Bounds.HARD: ("lbx", "ubx"), Bounds.SOFT: ("lbx", "ubx"),
           Bounds.RELAXED: ("lbx_relaxed", "ubx_relaxed")}


def soft_weights(ocp, settings) -> tuple[np.ndarray, np.ndarray]:
    """The soft angle bounds' slack weights (quadratic Z, linear z) in the QP's scaled
    variables, one per joint: ``1/2 Z s^2 + z s`` with s in units of the angle's scale.

    Parameters
    ----------
    ocp : _OCP
        The problem (its variable scaling).
    settings : MPCSettings
        ``soft_l1_weight`` [1/rad] and ``soft_l2_weight`` [1/rad^2].

    Returns
    -------
    tuple of numpy.ndarray
    """
    sc = ocp.scale[ocp.ix[0, :ocp.n]]
    return settings.soft_l2_weight * sc**2, settings.soft_l1_weight * sc


class DirectRTI:
    """The compiled calls and the QPs of one controller (created at :meth:`NMPC.reset`).

    Parameters
    ----------
    ocp : _OCP
    settings : MPCSettings
    const : numpy.ndarray
        The feedback's ``const`` input (bounds, model numbers, weights).
    ahead : bool, optional
        Build the advanced-step feedback (the QP's gain, the affine feedback call);
        default: ``settings.feedback == "sensitivity"``.
    dual : bool
        Have HPIPM compute the multipliers of the dynamics (the SQP's merit function).
    """

    def __init__(self, ocp, settings, const: np.ndarray, ahead: bool | None = None,
                 dual: bool = False):
        s = settings
        self.ocp = ocp
        self.prep = NamedCall(ocp.prepare, threads=ocp.threads)
        self.fb = NamedCall(ocp.feedback)
        self._copies = link(self.prep, self.fb, LINKS)
        self.fb.inp("const")[:] = const
        # the QP's data as HPIPM reads them: dense g, ba and bounds, H and A nonzeros
        self._dense = {}
        for name in ("g", "ba", "lbx", "ubx", "lbx_relaxed", "ubx_relaxed"):
            sp = ocp.feedback.sparsity_out(name)
            if not sp.is_dense():
                proj = projector(sp, ca.Sparsity.dense(sp.size1(), sp.size2()))
                self._dense[name] = (np.zeros(sp.numel()), proj)
        maps = _hpipm.block_maps(ocp.N, ocp.nx, ocp.nu, ocp.iu, ocp.ix, ocp.scale,
                                 ocp.prepare.sparsity_out("H"), ocp.prepare.sparsity_out("A"))
        ahead = s.feedback == "sensitivity" if ahead is None else ahead
        opts = dict(mode=s.qp_mode, iter_max=s.qp_max_iter, mu0=s.qp_mu0,
                    tol_comp=s.qp_comp_tol, gain=ahead, dual=dual)
        hard = _hpipm.OcpQP(ocp.N, ocp.nx, ocp.nu, maps, **opts)
        soft = _hpipm.OcpQP(ocp.N, ocp.nx, ocp.nu, maps,
                            **dict(opts, iter_max=s.qp_soft_max_iter),
                            soft=soft_weights(ocp, s))
        self.qps = {Bounds.HARD: hard, Bounds.SOFT: soft, Bounds.RELAXED: soft}
        self.qp, self.bounds = hard, Bounds.HARD  # the solver of the last successful solve
        self.nu = ocp.nu
        self.scale_u = ocp.scale[:ocp.nu]
        self._b_mul0 = maps[3][:ocp.nx]
        self.ahead = False  # a QP solved ahead at the predicted state (see solve_ahead)
        if ahead:  # the state estimate and the duty, for the sensitivity feedback
            n_p = ocp.npar
            self.aff = NamedCall(ocp.affine)
            p, dt, gain = np.split(const[2 * ocp.nw + 1:2 * ocp.nw + 1 + n_p + 2],
                                   [n_p, n_p + 1])
            self.aff.inp("p")[:], self.aff.inp("dt")[:], self.aff.inp("gain")[:] = p, dt, gain
            # the prediction is the preparation's x0: F(last estimate, duty applied since)
            self.aff.bind("x_pred", self.prep.out("x0"))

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
        self.prep.inp("w")[:] = w
        if dz is None:
            self.prep.inp("dz").fill(0.0)
        else:
            self.prep.inp("dz")[:] = dz
        self.prep.inp("x_hat")[:] = x_hat
        self.prep.inp("num")[:] = num
        self.prep()
        for copy in self._copies:
            copy()

    def feedback(self, num, x_prev) -> None:
        """The feedback's compiled part (state estimate, QP corrections, bounds).

        Parameters
        ----------
        num : numpy.ndarray
            The feedback's numeric input [meas, u_prev, first, use_given, x_given, ref,
            prep_ref] (see the feedback Function of :mod:`spinectl.mpc._ocp`).
        x_prev : numpy.ndarray
            The previous state estimate.
        """
        self.fb.inp("num")[:] = num
        self.fb.inp("x_prev")[:] = x_prev
        self.fb()

    def _out(self, name: str) -> np.ndarray:
        """The feedback's output ``name`` as a dense vector."""
        if name in self._dense:
            buf, proj = self._dense[name]
            buf.fill(0.0)
            buf[proj] = self.fb.out(name)
            return buf
        return self.fb.out(name)

    def solve(self, bounds: Bounds = Bounds.HARD) -> tuple[np.ndarray, int, int]:
        """The QP on the prepared and fed-back data: (dz, HPIPM status, iterations).

        Parameters
        ----------
        bounds : Bounds
            Which bounds: hard, the angles soft, or soft with the current limit dropped.

        Returns
        -------
        tuple of (numpy.ndarray, int, int)
            The scaled step ``dz``, HPIPM's status and its number of iterations.
        """
        lo, hi = _BOUNDS[bounds]
        qp = self.qps[bounds]
        out = qp.solve(self.prep.out("H"), self._out("g"), self.prep.out("A"), self._out("ba"),
                       self._out(lo), self._out(hi))
        if out[1] == 0:
            self.qp, self.bounds = qp, bounds
        return out

    def predict(self) -> np.ndarray | None:
        """The QP solved ahead (:meth:`solve_ahead`), for the state and reference of the
        last :meth:`feedback`, by HPIPM's one-step prediction from its solution (the same
        bounds as it had): the scaled step ``dz`` (a copy, within the bounds), or None when
        not finite or past a bound by more than ``_PREDICT_BOUND_TOL`` (the active bounds
        have changed: the QP is to be solved).

        Returns
        -------
        numpy.ndarray or None
        """
        lo, hi = _BOUNDS[self.bounds]
        lbx, ubx = self._out(lo), self._out(hi)
        dz = self.qp.predict(self._out("g"), self._out("ba"), lbx, ubx)
        if not np.isfinite(dz).all():
            return None
        # a step past its bounds (the active set has changed): the prediction does not
        # hold, and a plan past them would be the next linearisation point
        if max(float((lbx - dz).max()), float((dz - ubx).max())) > _PREDICT_BOUND_TOL:
            return None
        return np.minimum(np.maximum(dz, lbx), ubx)

    def solve_or_relax(self) -> tuple[np.ndarray | None, dict]:
        """:meth:`solve` with the bounds of :class:`Bounds` in turn until one is solved.

        Returns
        -------
        tuple of (numpy.ndarray or None, dict)
            The scaled step ``dz`` (a copy; None when every QP failed) and the QP's
            statistics: ``iterations`` (every solve), ``qp_status`` and ``solver_status``
            (the first solve's), ``qp_retry`` (1: solved again, soft or relaxed),
            ``qp_bounds`` (the :class:`Bounds` of the last solve), ``qp_time_s`` [s],
            ``status`` (a :class:`Status`) and, unless solved at once, ``message``.
        """
        t0 = time.perf_counter()
        info = {"iterations": 0, "qp_retry": 0}
        dz = None
        for bounds in Bounds:
            dz, rs, iters = self.solve(bounds)
            info["iterations"] += iters
            if bounds == Bounds.HARD:
                info.update(qp_status=rs, solver_status=_hpipm.HPIPM_STATUS.get(rs, str(rs)))
            ok = rs == 0 and bool(np.isfinite(dz).all())
            info["qp_bounds"] = int(bounds)
            if ok:
                break
            info["qp_retry"] = 1
        if not ok:
            info["status"] = Status.ITERATION_LIMIT if rs == 1 else Status.FAILURE
            info["message"] = f"hpipm-ocp: return status {info['solver_status']}; the QP " \
                "with soft angle bounds and without the current limit failed too"
        elif bounds == Bounds.RELAXED:
            info["status"] = Status.RELAXED
            info["message"] = (f"hpipm-ocp: return status {info['solver_status']}; solved "
                               "with the current limit relaxed")
        else:
            info["status"] = Status.SOLVED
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
        self.feedback(num, self.prep.out("x0"))
        dz, info = self.solve_or_relax()
        if dz is not None:
            nx = self.ocp.nx
            a0 = self.fb.inp("A0").reshape(nx, nx, order="F")
            gain = (self.scale_u[:, None] * self.qp.gain() * self._b_mul0) @ a0
            self.aff.inp("u0")[:] = self.w_lin[:self.nu] + self.scale_u * dz[:self.nu]
            self.aff.inp("gain_u")[:] = gain.ravel(order="F")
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
        self.aff.inp("meas")[:] = meas
        self.aff()
        return self.aff.out("u").copy(), self.aff.out("x_hat").copy()

    @property
    def x_hat(self) -> np.ndarray:
        """The feedback's state estimate."""
        return self.fb.out("x_hat")

    @property
    def x0(self) -> np.ndarray:
        """The preparation's initial state (the prediction of the next state)."""
        return self.prep.out("x0")

    @property
    def w_lin(self) -> np.ndarray:
        """The preparation's linearisation point (the shifted, lifted plan)."""
        return self.prep.out("w_lin")

    @property
    def cost(self) -> float:
        """The objective at the linearisation point."""
        return float(self.prep.out("f")[0])
