"""The RTI's QP through HPIPM's own OCP-QP interface (``qp_solver = "hpipm-ocp"``).

CasADi's ``conic`` HPIPM rebuilds HPIPM's stage-wise data from the sparse H and A
and creates its workspace on every call. Here the workspace is created once; each
sample scatters the nonzeros that the preparation already computes straight into
the stage-wise blocks (index maps built once from the sparsity patterns) and calls
``d_ocp_qp_ipm_solve``. The QP and its solution are the same as ``conic``'s (same
mode, tolerances and barrier start; the tests check them against each other on
recorded QPs); the data come and go as numpy arrays through ctypes, never through
Python lists.

Needs a C compiler and HPIPM/BLASFEO headers and libraries: the CasADi wheel's, or a
faster build (:mod:`spinectl.mpc._hpipm_lib`, ``SPINECTL_HPIPM``, ``spinectl hpipm
--fetch``); :func:`available` says whether they are there (the controller falls back
to ``conic`` HPIPM otherwise).
"""

from __future__ import annotations

import ctypes
import functools

import casadi as ca
import numpy as np

from ..codegen import build_library, compile_enabled
from . import _hpipm_lib
from ._hpipm_c import SOURCE

#: HPIPM's return codes (``d_ocp_qp_ipm_get_status``).
HPIPM_STATUS = {0: "success", 1: "max_iter", 2: "min_step", 3: "nan", 4: "inconsistent"}
_MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
_PTR = ctypes.c_void_p
_I = ctypes.c_int
_D = ctypes.c_double


@functools.cache
def _library():
    """The compiled QP glue (built once, cached on disk) on the HPIPM build
    ``SPINECTL_HPIPM`` chooses (:mod:`spinectl.mpc._hpipm_lib`), or None."""
    if not compile_enabled():
        return None
    build = _hpipm_lib.chosen_build()
    if build is None:
        return None
    path = build_library("spinectl_hpipm_ocp", SOURCE, None, build.compile_args())
    if path is None:
        return None
    lib = _hpipm_lib.load(path, build)
    for name, (restype, argtypes) in _SIGNATURES.items():
        _hpipm_lib.bind(lib, name, restype, argtypes)
    lib.build = build
    return lib


#: The glue's functions: (return type, argument types).
_SIGNATURES = {
    "spc_qp_new": (_PTR, [_I, _I, _I, _I, _I, _PTR, _PTR, _PTR, _PTR, _I, _I,
                          _D, _D, _D, _D, _D, _I, _I, _I, _PTR, _PTR, _I]),
    "spc_qp_gain": (None, [_PTR, _PTR]),
    "spc_qp_pi": (None, [_PTR, _PTR]),
    "spc_qp_predict": (None, [_PTR] * 6),
    "spc_qp_free": (None, [_PTR]),
    "spc_qp_solve": (_I, [_PTR] * 10),
}


def build_name() -> str | None:
    """The HPIPM build the glue is on (None: no glue here)."""
    lib = _library()
    return None if lib is None else lib.build.name


def available() -> bool:
    """True when the HPIPM OCP-QP path can be built here."""
    return _library() is not None


def block_maps(N: int, nx: int, nu: int, iu: np.ndarray, ix: np.ndarray, scale: np.ndarray,
               h_sp: ca.Sparsity, a_sp: ca.Sparsity):
    """Where each nonzero of the QP's H and A goes in the stage-wise block buffer.

    Returns ``(h_dst, a_dst, a_mul, b_mul)``: buffer index of every nonzero of H
    (its blocks R_k, Q_k; a coupling between stages is an error), of A (A_k, B_k;
    -1 for the -S of the next state), the factor of A's nonzeros and of the gaps
    (1 / scale of the next state: HPIPM's dynamics are x_k+1 = A x_k + B u_k + b).

    Parameters
    ----------
    N : int
        Number of stages of the horizon.
    nx, nu : int
        Numbers of states and inputs per stage.
    iu, ix : numpy.ndarray
        Per stage k, the indices in the decision vector of the input u_k and of the
        next state x_k+1, shape (N, nu) and (N, nx).
    scale : numpy.ndarray
        Scaling of every decision variable (the QP's variables are the scaled ones).
    h_sp, a_sp : casadi.Sparsity
        Sparsity patterns of the QP's Hessian H and of its equality constraint matrix A
        (nx rows per stage).

    Returns
    -------
    tuple of numpy.ndarray
        ``h_dst`` (int32), ``a_dst`` (int32), ``a_mul`` and ``b_mul`` (float64).

    Raises
    ------
    ValueError
        When H or A does not have the stage-wise structure.
    """
    off = {}
    p = 0
    for k in range(N + 1):
        xk, uk = (0 if k == 0 else nx), (0 if k == N else nu)
        if k < N:
            off["A", k], p = p, p + nx * xk
            off["B", k], p = p, p + nx * uk
        off["Q", k], p = p, p + xk * xk
        off["S", k], p = p, p + uk * xk
        off["R", k], p = p, p + uk * uk
    nw = N * (nx + nu)
    stage = np.full(nw, -1)
    kind = np.empty(nw, dtype="<U1")
    pos = np.empty(nw, dtype=int)
    for k in range(N):
        stage[iu[k]], kind[iu[k]], pos[iu[k]] = k, "u", np.arange(nu)
        stage[ix[k]], kind[ix[k]], pos[ix[k]] = k + 1, "x", np.arange(nx)
    rows, cols = (np.array(v) for v in h_sp.get_triplet())
    h_dst = np.empty(rows.size, dtype=np.int32)
    for i, (r, c) in enumerate(zip(rows, cols, strict=True)):
        if stage[r] != stage[c] or kind[r] != kind[c]:
            raise ValueError(f"H couples variables {r} and {c} across stages or kinds")
        k = stage[r]
        if kind[r] == "u":
            h_dst[i] = off["R", k] + pos[c] * nu + pos[r]
        else:
            h_dst[i] = off["Q", k] + pos[c] * nx + pos[r]
    rows, cols = (np.array(v) for v in a_sp.get_triplet())
    a_dst = np.empty(rows.size, dtype=np.int32)
    a_mul = np.empty(rows.size)
    for i, (r, c) in enumerate(zip(rows, cols, strict=True)):
        k, ii = divmod(int(r), nx)
        a_mul[i] = 1.0 / scale[ix[k][ii]]
        if stage[c] == k + 1 and kind[c] == "x":
            if pos[c] != ii:
                raise ValueError(f"A row {r}: the next state enters off the diagonal")
            a_dst[i] = -1
        elif stage[c] == k and kind[c] == "u":
            a_dst[i] = off["B", k] + pos[c] * nx + ii
        elif stage[c] == k and kind[c] == "x":
            a_dst[i] = off["A", k] + pos[c] * nx + ii
        else:
            raise ValueError(f"A row {r} couples stage {k} with variable {c}")
    b_mul = np.array([1.0 / scale[ix[k][i]] for k in range(N) for i in range(nx)])
    return h_dst, a_dst, a_mul, b_mul


class OcpQP:
    """A persistent HPIPM OCP-QP solver for the RTI's QP (see the module docstring).

    Parameters
    ----------
    N, nx, nu : int
        Stages and sizes (stage 0 has no state, stage N no input).
    maps : tuple
        :func:`block_maps` of the QP's sparsity.
    mode : str
        HPIPM mode (``speed_abs``, ``speed``, ``balance``, ``robust``).
    iter_max : int
    mu0, tol_comp : float
        Initial barrier parameter and complementarity tolerance.
    tol_stat, tol_eq, tol_ineq : float
        Stationarity, equality and inequality tolerances (CasADi's defaults).
    warm_start : int
        HPIPM's warm start (0: cold; the RTI's step starts at 0 anyway).
    gain : bool
        Keep HPIPM's factorisation at the solution for :meth:`gain` (it costs one more
        factorisation per solve).
    soft : tuple of (numpy.ndarray, numpy.ndarray), optional
        Soft bounds on the first ``len(Z)`` states of every stage (the joint angles):
        ``(Z, z)``, the slacks' quadratic and linear weights in the QP's (scaled)
        variables, the same on both sides; a bound is then ``lbx - s_l <= z``, ``z <=
        ubx + s_u`` with ``s >= 0`` at the cost ``1/2 Z s^2 + z s``. None: every bound
        hard.
    dual : bool
        Compute the multipliers of the dynamics (:meth:`multipliers`; HPIPM's
        ``speed_abs`` mode skips them otherwise).
    """

    def __init__(self, N: int, nx: int, nu: int, maps, mode: str = "speed_abs",
                 iter_max: int = 30, mu0: float = 5e-7, tol_comp: float = 1e-9,
                 tol_stat: float = 1e-6, tol_eq: float = 1e-8, tol_ineq: float = 1e-8,
                 warm_start: int = 0, gain: bool = False, soft=None, dual: bool = False):
        lib = _library()
        if lib is None:
            raise RuntimeError("the HPIPM OCP-QP library cannot be built here")
        self._lib = lib
        h_dst, a_dst, a_mul, b_mul = (np.ascontiguousarray(m) for m in maps)
        self.nw = N * (nx + nu)
        self.nh, self.na = h_dst.size, a_dst.size
        z_q, z_l = (np.zeros(0), np.zeros(0)) if soft is None else (
            np.ascontiguousarray(soft[0], dtype=float), np.ascontiguousarray(soft[1], dtype=float))
        if z_q.size != z_l.size or z_q.size > nx:
            raise ValueError("OcpQP: soft weights Z and z must have one value per soft state")
        self.soft = None if soft is None else (z_q.copy(), z_l.copy())
        self._h = lib.spc_qp_new(N, nx, nu, self.nh, self.na, h_dst.ctypes.data,
                                 a_dst.ctypes.data, a_mul.ctypes.data, b_mul.ctypes.data,
                                 _MODES[mode], int(iter_max), float(mu0), float(tol_stat),
                                 float(tol_eq), float(tol_ineq), float(tol_comp),
                                 int(warm_start), int(bool(gain)), int(z_q.size),
                                 z_q.ctypes.data, z_l.ctypes.data, int(bool(dual)))
        self.N = N
        self.nx, self.nu = nx, nu
        self._gain = np.zeros((nx, nu)) if gain else None  # column major G: (nu, nx) = G.T
        self.dz = np.zeros(self.nw)
        self.info = np.zeros(2, dtype=np.int32)
        self.res = np.zeros(4)
        self._out = (self.dz.ctypes.data, self.info.ctypes.data, self.res.ctypes.data)

    def solve(self, h, g, a, ba, lbx, ubx) -> tuple[np.ndarray, int, int]:
        """Solve with H, A as their nonzeros (CasADi's order) and dense g, ba, bounds
        (float64 numpy arrays, contiguous): (step dz, HPIPM status, iterations). ``dz``
        is overwritten by the next call.

        Parameters
        ----------
        h : numpy.ndarray
            Nonzeros of the Hessian H in the order of its sparsity pattern.
        g : numpy.ndarray
            Dense gradient of the QP's cost.
        a : numpy.ndarray
            Nonzeros of the dynamics constraint matrix A.
        ba : numpy.ndarray
            Dense right-hand side (the gaps) of the dynamics constraints.
        lbx, ubx : numpy.ndarray
            Lower and upper bounds of the step of every decision variable.

        Returns
        -------
        tuple of (numpy.ndarray, int, int)
            The step ``dz``, HPIPM's status (see :data:`HPIPM_STATUS`) and the number of
            iterations.
        """
        self._lib.spc_qp_solve(self._h, h.ctypes.data, g.ctypes.data, a.ctypes.data,
                               ba.ctypes.data, lbx.ctypes.data, ubx.ctypes.data, *self._out)
        return self.dz, int(self.info[0]), int(self.info[1])

    def predict(self, g, ba, lbx, ubx) -> np.ndarray:
        """After a solve with ``gain=True``: the solution of the same QP with the new
        vectors ``g``, ``ba`` and bounds, predicted by one Newton step from the last
        solution with its factorisation (HPIPM's ``ipm_predict``; the barrier of the bounds
        as it was at that solution): exact for a change that leaves the active bounds as
        they were, first order otherwise. ``dz`` is overwritten by the next call.

        Parameters
        ----------
        g, ba, lbx, ubx : numpy.ndarray
            As for :meth:`solve` (dense, float64, contiguous).

        Returns
        -------
        numpy.ndarray
            The predicted step ``dz``.
        """
        if self._gain is None:
            raise RuntimeError("OcpQP.predict needs the solver created with gain=True")
        self._lib.spc_qp_predict(self._h, g.ctypes.data, ba.ctypes.data, lbx.ctypes.data,
                                 ubx.ctypes.data, self._out[0])
        return self.dz

    def multipliers(self) -> np.ndarray:
        """After a solve: the multipliers of the dynamics rows, stage after stage (N nx),
        in the rows as HPIPM has them (x_k+1 = A x_k + B u_k + b in scaled variables).
        Needs ``dual=True`` (zeros otherwise).

        Returns
        -------
        numpy.ndarray
            A new array of N nx values.
        """
        pi = np.zeros(self.N * self.nx)
        self._lib.spc_qp_pi(self._h, pi.ctypes.data)
        return pi

    def gain(self) -> np.ndarray:
        """After a solve: the sensitivity ``d dz_u0 / d b_0`` of the first input's step to
        the first stage's gap (HPIPM's dynamics x_1 = B_0 u_0 + b_0), shape (nu, nx), from
        the Riccati factorisation at the solution (the barrier of the bounds included, so
        an input at its bound does not move). Needs ``gain=True``.

        Returns
        -------
        numpy.ndarray
            ``-(Lr_0 Lr_0^T)^-1 B_0^T P_1``, overwritten by the next call.
        """
        if self._gain is None:
            raise RuntimeError("OcpQP.gain needs the solver created with gain=True")
        self._lib.spc_qp_gain(self._h, self._gain.ctypes.data)
        return self._gain.T

    def __del__(self):
        h = getattr(self, "_h", None)
        if h:
            self._lib.spc_qp_free(h)
            self._h = None
