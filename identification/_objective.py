"""The least-squares objective of the flux fit: per-point CasADi terms of eq 16 summed over
all points by compiled, chunked maps (Python only sees the small normal matrices)."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from spinectl import flux as fx
from spinectl.codegen import compiled

#: Points per compiled chunk of the least-squares sums (data are padded with weight 0).
CHUNK = 256


def _symbols(degree: int):
    th, i, lam_d, w = (ca.SX.sym(k) for k in ("theta", "i", "flux", "w"))
    p = ca.SX.sym("p", 2 * (degree + 1))
    return th, i, lam_d, w, p


@functools.cache
def point_terms(degree: int) -> ca.Function:
    """Per-point least-squares terms of the flux fit, written plainly.

    ``(theta, i, flux_data, w, p) -> (cost, grad, gn)`` with ``p = [alpha; beta]``:
    cost = w r^2 / 2, grad = w r J^T and gn = w J^T J, where r = lambda(theta, i; p) -
    flux_data and J = d lambda / d p, exactly (CasADi). :func:`point_moments` computes
    the same sums with fewer operations; this form is their reference.

    Parameters
    ----------
    degree : int
        Polynomial degree of alpha(theta) and beta(theta).

    Returns
    -------
    casadi.Function
    """
    th, i, lam_d, w, p = _symbols(degree)
    lam = fx.coil_symbolic(th, i, p[:degree + 1], p[degree + 1:], "left")[0]  # eq 16
    r = lam - lam_d
    jac = ca.jacobian(lam, p)
    return ca.Function(f"flux_lsq{degree}", [th, i, lam_d, w, p],
                       [0.5 * w * r**2, w * r * jac.T, w * ca.mtimes(jac.T, jac)],
                       ["theta", "i", "flux", "w", "p"], ["cost", "grad", "gn"])


@functools.cache
def point_moments(degree: int) -> ca.Function:
    """Per-point least-squares terms in moment form (what the fit sums).

    The coefficients enter eq 16 only through alpha(theta) and beta(theta), so
    J = [g_a v, g_b v] with g_a = d lambda / d alpha, g_b = d lambda / d beta (CasADi
    derivatives of :func:`spinectl.flux.coil_symbolic`) and v the powers of theta.
    Every entry of J^T W J is then a moment sum w g g' theta^k, k = 0..2 degree, and
    of J^T W r one of w r g theta^k: 3 (2 d + 1) + 2 (d + 1) sums instead of
    (2 d + 2)^2 + 2 d + 2. :func:`assemble` turns them into the gradient and matrix.

    Parameters
    ----------
    degree : int
        Polynomial degree d of alpha(theta) and beta(theta).

    Returns
    -------
    casadi.Function
        ``(theta, i, flux, w, p) -> (cost, gm, hm)``: ``cost`` (w r^2 / 2), ``gm``
        (2 (d+1): w r g_a theta^k, then w r g_b theta^k, k = 0..d) and ``hm``
        (3 (2d+1): w g_a^2, w g_a g_b, w g_b^2 times theta^k).
    """
    th, i, lam_d, w, p = _symbols(degree)
    a_v, b_v = ca.SX.sym("alpha_value"), ca.SX.sym("beta_value")
    lam0 = fx.coil_symbolic(th, i, a_v, b_v, "left")[0]  # eq 16 with alpha, beta values
    local = ca.Function("local", [th, i, a_v, b_v],
                        [lam0, ca.gradient(lam0, a_v), ca.gradient(lam0, b_v)])
    lam, g_a, g_b = local(th, i, fx.polyval([p[k] for k in range(degree + 1)], th),
                          fx.polyval([p[degree + 1 + k] for k in range(degree + 1)], th))
    r = lam - lam_d
    powers = [ca.SX(1)]
    for _ in range(2 * degree):
        powers.append(powers[-1] * th)
    wr = w * r
    gm = [wr * g_a * powers[k] for k in range(degree + 1)] + [
        wr * g_b * powers[k] for k in range(degree + 1)]
    hm = []
    for prod in (w * g_a * g_a, w * g_a * g_b, w * g_b * g_b):
        hm += [prod * powers[k] for k in range(2 * degree + 1)]
    return ca.Function(f"flux_lsqm{degree}", [th, i, lam_d, w, p],
                       [0.5 * wr * r, ca.vertcat(*gm), ca.vertcat(*hm)],
                       ["theta", "i", "flux", "w", "p"], ["cost", "gm", "hm"])


def assemble(gm, hm, degree: int):
    """Gradient and Gauss-Newton matrix from the moment sums of :func:`point_moments`.

    Parameters
    ----------
    gm, hm : array_like
        The summed ``gm`` and ``hm`` outputs of :func:`point_moments`.
    degree : int
        Polynomial degree of alpha and beta.

    Returns
    -------
    grad : numpy.ndarray
        J^T W r, coefficients highest power first.
    gn : numpy.ndarray
        J^T W J, the same order.
    """
    d = degree
    gm = np.asarray(gm, dtype=float).ravel()
    hm = np.asarray(hm, dtype=float).ravel().reshape(3, 2 * d + 1)
    pw = d - np.arange(d + 1)  # power of theta of each coefficient
    hank = pw[:, None] + pw[None, :]
    m = d + 1
    a = np.empty((2 * m, 2 * m))
    a[:m, :m] = hm[0][hank]
    a[:m, m:] = a[m:, :m] = hm[1][hank]  # symmetric: the Hankel block equals its transpose
    a[m:, m:] = hm[2][hank]
    g = np.concatenate([gm[:m][pw], gm[m:][pw]])
    return g, a


def _padded(columns, n_pad):
    """Pad point columns to ``n_pad`` with copies of the first point (finite values)."""
    return [np.ascontiguousarray(np.concatenate([c, np.full(n_pad - c.size, c[0])]))
            for c in columns]


class _Evaluator:
    """A Function over padded point columns, called through CasADi's buffer interface
    (numpy memory in, numpy memory out; no conversions per call)."""

    def __init__(self, f: ca.Function, columns, n_par: int):
        self._f = f
        self._cols = columns  # kept alive: the buffer points into them
        self._p = np.zeros(n_par)
        self._out = [np.zeros(f.numel_out(k)) for k in range(f.n_out())]
        self._buf, self._run = f.buffer()
        for k, c in enumerate(columns):
            self._buf.set_arg(k, memoryview(c))
        self._buf.set_arg(len(columns), memoryview(self._p))
        for k, o in enumerate(self._out):
            self._buf.set_res(k, memoryview(o))

    def set_column(self, k: int, values) -> None:
        self._cols[k][: len(values)] = values

    def __call__(self, p):
        self._p[:] = p
        self._run()
        return self._out


@functools.cache
def _moments_chunk(degree: int, native: bool) -> ca.Function:
    f = point_moments(degree).map(f"flux_lsqm{degree}_x{CHUNK}", "serial", CHUNK, [4], [0, 1, 2])
    return compiled(f) if native else f


@functools.cache
def _flux_chunk(degree: int, native: bool) -> ca.Function:
    th, i, _, _, p = _symbols(degree)
    lam = fx.coil_symbolic(th, i, p[:degree + 1], p[degree + 1:], "left")[0]  # eq 16
    f = ca.Function(f"flux_at{degree}", [th, i, p], [lam])
    f = f.map(f"flux_at{degree}_x{CHUNK}", "serial", CHUNK, [2], [])
    return compiled(f) if native else f


@functools.cache
def _moments_fn(degree: int, native: bool, chunks: int) -> ca.Function:
    return _moments_chunk(degree, native).map("lsq", "serial", chunks, [4], [0, 1, 2])


@functools.cache
def _flux_fn(degree: int, native: bool, chunks: int) -> ca.Function:
    return _flux_chunk(degree, native).map("flux", "serial", chunks, [2], [])


class Objective:
    """Weighted least-squares sums over a data set: ``obj(p) -> (cost, grad, gn)``.

    Parameters
    ----------
    theta, current, flux, weight : ndarray
        The points (left-coil frame).
    degree : int
    native : bool
        Compiled C chunks (cached on disk) or the CasADi VM.
    """

    def __init__(self, theta, current, flux, weight, degree: int, native: bool = True):
        self.degree = degree
        self.n = n = len(theta)
        self.evaluations = 0
        m = -(-n // CHUNK)
        self._n_pad = m * CHUNK
        th, cur, lam, w = _padded([np.asarray(a, dtype=float)
                                   for a in (theta, current, flux, weight)], self._n_pad)
        w[n:] = 0.0  # padding does not count
        npar = 2 * (degree + 1)
        self._sums = _Evaluator(_moments_fn(degree, native, m), [th, cur, lam, w], npar)
        self._flux = _Evaluator(_flux_fn(degree, native, m), [th.copy(), cur.copy()], npar)

    def set_weights(self, weight) -> None:
        """Replace the points' weights (robust loss, relative weighting).

        Parameters
        ----------
        weight : array_like
            One weight per point.
        """
        self._sums.set_column(3, np.asarray(weight, dtype=float))

    def __call__(self, p):
        self.evaluations += 1
        c, gm, hm = self._sums(p)
        g, a = assemble(gm, hm, self.degree)
        return float(c[0]), g, a

    def flux(self, p) -> np.ndarray:
        """Model flux linkage at the points (eq 16).

        Parameters
        ----------
        p : array_like
            Coefficients ``[alpha..., beta...]``, highest power first.

        Returns
        -------
        numpy.ndarray
            Flux linkage [Wb] per point.
        """
        return self._flux(p)[0][: self.n].copy()
