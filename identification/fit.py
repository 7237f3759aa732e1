"""Least-squares fit of the flux-linkage coefficients alpha(theta), beta(theta) (eq 16).

The model is spinectl's own: the residual of every point is built from
:func:`spinectl.flux.coil_symbolic` with *symbolic* coefficient vectors, and
CasADi differentiates it exactly. Per point the CasADi Function returns the
weighted cost, gradient and Gauss-Newton matrix; a map with reduced outputs sums
them over all points, compiled to C in chunks (:func:`spinectl.codegen.compiled`,
cached on disk; the CasADi VM when no compiler is present). Python only sees
6x6 matrices.

Steps of :func:`fit_flux`:

1. a per-angle Fröhlich fit (alpha, beta constants at each distinct angle, the
   same model with degree 0) gives starting values; polynomials of the requested
   degree through them start the joint fit;
2. one joint Levenberg-Marquardt fit over all points (Marquardt scaling,
   Nielsen's damping update), optionally with a robust loss (Huber or Cauchy by
   iteratively reweighted least squares);
3. the covariance s^2 (J^T W J)^-1 at the optimum gives standard errors and 95 %
   confidence intervals (Student t).

A fit that does not converge, or whose Jacobian does not determine every
coefficient, raises :class:`spinectl.errors.SolverError` with the diagnosis.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
import pandas as pd
from scipy import stats as sps

from spinectl import flux as fx
from spinectl.codegen import compiled
from spinectl.errors import DataError, SolverError

from .data import FluxData, check_fit_size, read_flux_csv

#: Points per compiled chunk of the least-squares sums (data are padded with weight 0).
CHUNK = 256
LOSSES = ("linear", "huber", "cauchy")
WEIGHTINGS = ("uniform", "relative")
#: Tuning constants (in units of the robust residual scale) of the robust losses.
_LOSS_K = {"huber": 1.345, "cauchy": 2.385}


# --------------------------------------------------------------------------- objective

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

    Outputs ``cost`` (w r^2 / 2), ``gm`` (2 (d+1): w r g_a theta^k, then w r g_b
    theta^k, k = 0..d) and ``hm`` (3 (2d+1): w g_a^2, w g_a g_b, w g_b^2 times theta^k).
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
    """Gradient J^T W r and Gauss-Newton matrix J^T W J from the moment sums of
    :func:`point_moments` (coefficients highest power first)."""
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
        self._sums.set_column(3, np.asarray(weight, dtype=float))

    def __call__(self, p):
        self.evaluations += 1
        c, gm, hm = self._sums(p)
        g, a = assemble(gm, hm, self.degree)
        return float(c[0]), g, a

    def flux(self, p) -> np.ndarray:
        """Model flux linkage [Wb] at the points (eq 16)."""
        return self._flux(p)[0][: self.n].copy()


# --------------------------------------------------------------------------- solver

@dataclass
class LMResult:
    """Outcome of :func:`levenberg_marquardt`."""

    p: np.ndarray
    cost: float
    grad: np.ndarray
    gn: np.ndarray
    iterations: int
    converged: bool
    message: str


def levenberg_marquardt(obj, p0, max_iter: int = 200, ftol: float = 1e-10, xtol: float = 1e-10,
                        gtol: float = 1e-10, valid=None, mu0: float = 1e-6) -> LMResult:
    """Minimise ``obj(p) -> (cost, grad, gn)`` by Levenberg-Marquardt.

    Marquardt's diagonal scaling of the Gauss-Newton matrix and Nielsen's update
    of the damping. ``valid(p)`` may reject a trial point (e.g. a pole of the
    model inside the data). Converged when the undamped Gauss-Newton step promises
    less than ``ftol`` relative decrease of the cost (checked before evaluating it),
    when an accepted step lowers the cost by less than ``ftol`` (relative), when the
    scaled step is below ``xtol``, or when the scaled gradient is below ``gtol``
    (relative to sqrt(2 cost)).
    """
    p = np.asarray(p0, dtype=float).copy()
    cost, g, a = obj(p)
    if not (np.isfinite(cost) and np.all(np.isfinite(g)) and np.all(np.isfinite(a))):
        raise SolverError("the model is not finite at the starting values (a pole "
                          "beta(theta) + i = 0 inside the data?)")
    mu, nu = mu0, 2.0
    npar = p.size
    for it in range(1, max_iter + 1):
        d = np.sqrt(np.clip(np.diag(a), 0, None))
        d[d == 0] = 1.0
        a_s = a / np.outer(d, d)
        g_s = g / d
        if np.max(np.abs(g_s)) <= gtol * np.sqrt(max(2 * cost, 1e-300)) or cost == 0:
            return LMResult(p, cost, g, a, it - 1, True, "gradient below tolerance")
        try:  # the decrease the undamped Gauss-Newton model still promises
            gn_gain = -0.5 * g_s @ np.linalg.solve(a_s, -g_s)
        except np.linalg.LinAlgError:
            gn_gain = np.inf
        if 0 <= gn_gain <= ftol * cost:
            return LMResult(p, cost, g, a, it - 1, True, "Gauss-Newton decrease below ftol")
        try:
            step = np.linalg.solve(a_s + mu * np.eye(npar), -g_s)
        except np.linalg.LinAlgError:
            step = np.full(npar, np.nan)
        dp = step / d
        p_new = p + dp
        ok = np.all(np.isfinite(p_new)) and (valid is None or valid(p_new))
        c_new = np.inf
        if ok:
            c_new, g_new, a_new = obj(p_new)
        if np.isfinite(c_new) and c_new < cost:
            predicted = -(g_s @ step + 0.5 * step @ a_s @ step)
            rho = (cost - c_new) / predicted if predicted > 0 else 0.0
            drop = cost - c_new
            small_step = np.linalg.norm(step) <= xtol * (np.linalg.norm(d * p) + xtol)
            p, cost, g, a = p_new, c_new, g_new, a_new
            mu *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
            nu = 2.0
            if drop <= ftol * cost:
                return LMResult(p, cost, g, a, it, True, "relative cost decrease below ftol")
            if small_step:
                return LMResult(p, cost, g, a, it, True, "step below xtol")
        else:
            mu *= nu
            nu *= 2.0
            if mu > 1e20:
                return LMResult(p, cost, g, a, it, False,
                                f"no step lowers the cost (damping {mu:.1e}); scaled gradient "
                                f"{np.max(np.abs(g_s)):.3g}")
    return LMResult(p, cost, g, a, max_iter, False,
                    f"no convergence in {max_iter} iterations (cost {cost:.6g}, damping {mu:.2g})")


# --------------------------------------------------------------------------- results

@dataclass(frozen=True)
class Worst:
    """The largest absolute residual of a fit."""

    residual_Wb: float
    line: int
    theta_rad: float
    current_A: float


@dataclass
class FitResult:
    """A fitted flux model (eq 16) with its uncertainty and statistics.

    Attributes
    ----------
    coeffs : spinectl.flux.FluxCoeffs
        alpha, beta (highest power first) with their standard errors, the data
        ranges and the source; what :func:`spinectl.params.load_coeffs` reads back.
    alpha_ci95, beta_ci95 : ndarray, shape (degree + 1, 2)
        95 % confidence intervals (Student t on n - p degrees of freedom).
    covariance : ndarray
        Covariance of ``[alpha, beta]``: s^2 (J^T W J)^-1 at the optimum.
    rmse_Wb, r2 : float
        Root-mean-square residual [Wb] and coefficient of determination (unweighted).
    worst : Worst
    sigma : float
        Residual standard deviation estimate s (in the weighted units).
    positive : bool
        alpha > 0 and beta > 0 on the data's angle range (the model's domain).
    positive_both_coils : bool
        The same on +-max |theta| (the range both coils see on a symmetric joint).
    per_angle : pandas.DataFrame or None
        The per-angle Fröhlich fits that started the joint fit (see
        :func:`per_angle_start`); None when starting values were given.
    residuals_Wb : ndarray
        Model minus data per point.
    """

    coeffs: fx.FluxCoeffs
    alpha_ci95: np.ndarray
    beta_ci95: np.ndarray
    covariance: np.ndarray
    rmse_Wb: float
    r2: float
    worst: Worst
    sigma: float
    dof: int
    n_points: int
    n_angles: int
    positive: bool
    positive_both_coils: bool
    loss: str
    f_scale: float | None
    weighting: str
    iterations: int
    evaluations: int
    cost: float
    message: str
    condition: float
    per_angle: pd.DataFrame | None
    residuals_Wb: np.ndarray
    data: FluxData = field(repr=False)
    wall_s: float = 0.0

    @property
    def degree(self) -> int:
        return self.coeffs.degree

    @property
    def theta_range_rad(self) -> tuple[float, float]:
        return self.coeffs.theta_range_rad

    @property
    def current_range_A(self) -> tuple[float, float]:
        return self.coeffs.current_range_A

    def stats(self) -> dict:
        """Fit statistics as plain values (what the coefficient file's [flux.stats] holds)."""
        return {
            "n_points": self.n_points, "n_angles": self.n_angles, "dof": self.dof,
            "rmse_Wb": self.rmse_Wb, "r2": self.r2, "sigma": self.sigma,
            "worst_residual_Wb": self.worst.residual_Wb, "worst_row": self.worst.line,
            "worst_theta_rad": self.worst.theta_rad, "worst_current_A": self.worst.current_A,
            "positive_on_data_range": self.positive,
            "positive_both_coils": self.positive_both_coils,
            "loss": self.loss, "f_scale": self.f_scale if self.f_scale is not None else 0.0,
            "weighting": self.weighting, "iterations": self.iterations,
            "cost": self.cost, "condition_number": self.condition, "solver": self.message,
            "csv": self.data.source, "csv_sha256": self.data.sha256,
        }

    def __str__(self) -> str:
        c = self.coeffs
        d = self.degree
        lines = [f"flux-linkage fit (eq 16), degree {d}, {self.n_points} points at "
                 f"{self.n_angles} angles from {self.data.source}"]
        lines.append(f"  {'coefficient':<18}{'value':>12}{'std err':>11}   95 % interval")
        for name, vals, ses, cis in (("alpha", c.alpha, c.alpha_se, self.alpha_ci95),
                                     ("beta", c.beta, c.beta_se, self.beta_ci95)):
            unit = "Wb" if name == "alpha" else "A"
            for k in range(d + 1):
                power = d - k
                per = {0: "", 1: "/rad"}.get(power, f"/rad^{power}")
                lab = f"{name}{k + 1} [{unit}{per}]"
                lines.append(f"  {lab:<18}{vals[k]:>12.6g}{ses[k]:>11.3g}   "
                             f"[{cis[k, 0]:.6g}, {cis[k, 1]:.6g}]")
        t0, t1 = c.theta_range_rad
        i0, i1 = c.current_range_A
        w = self.worst
        lines += [
            f"  RMSE {self.rmse_Wb:.4g} Wb, R^2 {self.r2:.6f}, worst residual "
            f"{w.residual_Wb:+.4g} Wb (row {w.line}: theta {w.theta_rad:.4g} rad, "
            f"i {w.current_A:.4g} A)",
            f"  data range: theta {t0:.4g} .. {t1:.4g} rad ({np.rad2deg(t0):.3g} .. "
            f"{np.rad2deg(t1):.3g} deg), current {i0:.4g} .. {i1:.4g} A",
            f"  alpha > 0 and beta > 0 on the data range: {'yes' if self.positive else 'NO'}; "
            f"on +-max|theta| (both coils): {'yes' if self.positive_both_coils else 'NO'}",
            f"  loss {self.loss}" + (f" (scale {self.f_scale:.3g})" if self.f_scale else "")
            + f", weighting {self.weighting}, {self.iterations} iterations ({self.message}), "
            f"{self.wall_s * 1e3:.0f} ms",
        ]
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"FitResult(degree={self.degree}, alpha={self.coeffs.alpha}, "
                f"beta={self.coeffs.beta}, rmse_Wb={self.rmse_Wb:.3g}, r2={self.r2:.6f})")


# --------------------------------------------------------------------------- the fit

def _weights(data: FluxData, weighting: str, model_flux=None) -> np.ndarray:
    if weighting == "uniform":
        return data.weight.copy()
    lam = np.abs(data.flux_Wb if model_flux is None else model_flux)
    floor = 0.01 * max(float(np.max(np.abs(data.flux_Wb))), 1e-300)
    return data.weight / np.maximum(lam, floor) ** 2


def _pole_free(groups, current, degree):
    """valid(p): beta(theta) + i > 0 at every point (no pole of eq 16 inside the data)."""
    angles, gid = groups
    imin = np.full(angles.size, np.inf)
    np.minimum.at(imin, gid, current)

    def valid(p):
        return bool(np.all(np.polyval(p[degree + 1:], angles) + imin > 0))
    return valid


def per_angle_start(data: FluxData, refine: bool = False, native: bool = True) -> pd.DataFrame:
    """Per-angle Fröhlich fits lambda = a i / (b + i): eq 16 with alpha, beta constant.

    Fröhlich's law is linear once multiplied out, a i - b lambda = lambda i, so at
    each distinct angle a weighted linear least-squares fit gives a and b in closed
    form; it is repeated once with the weights divided by (b + i)^2, which makes the
    equation error proportional to the flux error (Sanathanan-Koerner iteration).
    The standard errors of a and b weight the polynomials that start the joint fit
    (:func:`start_values`). With ``refine`` each angle is then refitted by nonlinear
    least squares (the same CasADi objective at degree 0).

    Returns a DataFrame: theta_rad, alpha_Wb, beta_A, alpha_se, beta_se, points, ok
    (False where an angle has fewer than 3 usable points or a, b are not positive).
    """
    th, cur, lam, w = data.theta_rad, data.current_A, data.flux_Wb, data.weight
    angles, gid = data.groups()
    G = angles.size
    use = (w > 0) & (cur > 0)
    sw = np.where(use, w, 0.0)
    order = np.argsort(gid, kind="stable")
    starts = np.searchsorted(gid[order], np.arange(G))
    count = np.add.reduceat(use[order].astype(float), starts)
    # products of the normal equations of [i, -lambda] [a, b]^T = lambda i
    prods = np.column_stack([cur * cur, -cur * lam, lam * lam, cur * lam * cur,
                             -lam * lam * cur])[order]
    c_sorted, gid_sorted = cur[order], gid[order]
    b_prev = None
    for _ in range(2):
        ww = sw[order] if b_prev is None else sw[order] / (b_prev[gid_sorted] + c_sorted) ** 2
        n11, n12, n22, r1, r2 = np.add.reduceat(prods * ww[:, None], starts, axis=0).T
        det = n11 * n22 - n12**2
        with np.errstate(divide="ignore", invalid="ignore"):
            a = (n22 * r1 - n12 * r2) / det
            b = (n11 * r2 - n12 * r1) / det
        ok = (count >= 3) & (det > 0) & np.isfinite(a) & np.isfinite(b) & (a > 0) & (b > 0)
        if not ok.any():
            break
        b_prev = np.where(ok, b, np.nanmedian(np.where(ok, b, np.nan)))
    lam_s = lam[order]
    with np.errstate(divide="ignore", invalid="ignore"):
        res = np.where(use[order], a[gid_sorted] * c_sorted - b[gid_sorted] * lam_s
                       - lam_s * c_sorted, 0.0)
        s2 = np.add.reduceat(ww * res**2, starts) / np.maximum(count - 2, 1)
        se_a, se_b = np.sqrt(s2 * n22 / det), np.sqrt(s2 * n11 / det)
    if refine:
        for g in np.flatnonzero(ok):
            sel = (gid == g) & (w > 0)
            obj = Objective(th[sel], cur[sel], lam[sel], w[sel], 0, native)
            imin = float(cur[sel].min())
            try:
                r = levenberg_marquardt(obj, [a[g], b[g]], max_iter=100,
                                        valid=lambda q: q[1] + imin > 0)  # noqa: B023
            except SolverError:
                continue
            if r.converged and r.p[0] > 0 and r.p[1] > 0:
                a[g], b[g] = r.p
    return pd.DataFrame({"theta_rad": angles, "alpha_Wb": a, "beta_A": b, "alpha_se": se_a,
                         "beta_se": se_b, "points": np.bincount(gid, minlength=G), "ok": ok})


def start_values(per_angle: pd.DataFrame, degree: int, source: str = "") -> np.ndarray:
    """Polynomials of ``degree`` through the per-angle alpha, beta (weighted by their
    standard errors): the joint fit's starting values."""
    good = per_angle[per_angle["ok"]]
    if len(good) < degree + 1:
        raise SolverError(
            f"{source}: the per-angle Fröhlich fit succeeded at {len(good)} of "
            f"{len(per_angle)} angles; a degree-{degree} start needs {degree + 1} (each angle "
            "needs >= 3 points with current > 0 that give positive alpha and beta: does the flux "
            "rise with the current and bend towards saturation?)")
    th = good["theta_rad"].to_numpy()
    out = []
    for col in ("alpha", "beta"):
        v = good[f"{col}_{'Wb' if col == 'alpha' else 'A'}"].to_numpy()
        se = good[f"{col}_se"].to_numpy()
        wt = np.where(np.isfinite(se) & (se > 0), 1.0 / np.where(se > 0, se, 1.0), 0.0)
        if np.count_nonzero(wt) < degree + 1:  # exact data: equal weights
            wt = np.ones_like(v)
        out.append(np.polyfit(th, v, degree, w=wt / wt.max()))
    return np.concatenate(out)


def fit_flux(data: FluxData | str | Path, degree: int = 2, loss: str = "linear",
             f_scale: float | None = None, weighting: str = "uniform", max_iter: int = 200,
             native: bool = True, start=None) -> FitResult:
    """Fit alpha(theta), beta(theta) of eq 16 to flux-linkage points.

    Parameters
    ----------
    data : FluxData or path
        Points, or a CSV file (:func:`identification.data.read_flux_csv`).
    degree : int
        Polynomial degree of alpha and beta (default 2, as the paper).
    loss : {"linear", "huber", "cauchy"}
        "linear" is ordinary (weighted) least squares; the robust losses downweight
        outliers by iteratively reweighted least squares.
    f_scale : float, optional
        Residual scale of the robust loss, in the weighted residual's units (Wb for
        uniform weighting, relative for "relative"); default 1.345 (Huber) or
        2.385 (Cauchy) times the MAD-based scale of the least-squares residuals.
    weighting : {"uniform", "relative"}
        "uniform": the data's weights; "relative": also divided by lambda^2 (1 % noise
        on every point), lambda floored at 1 % of the largest |lambda|.
    max_iter : int
        Levenberg-Marquardt iteration limit.
    native : bool
        Compiled C (cached) for the least-squares sums; False: the CasADi VM.
    start : array, optional
        Starting ``[alpha..., beta...]`` (then no per-angle fits are made); default
        from the per-angle Fröhlich fits.

    Returns
    -------
    FitResult

    Raises
    ------
    DataError
        Too few points or distinct angles for the degree (one line naming file and column).
    SolverError
        No convergence, or a Jacobian that does not determine all coefficients.
    """
    t_start = time.perf_counter()
    if not isinstance(data, FluxData):
        data = read_flux_csv(data)
    if loss not in LOSSES:
        raise DataError(f"loss: expected one of {LOSSES}, got {loss!r}")
    if weighting not in WEIGHTINGS:
        raise DataError(f"weighting: expected one of {WEIGHTINGS}, got {weighting!r}")
    check_fit_size(data, degree)
    npar = 2 * (degree + 1)
    th, cur, lam = data.theta_rad, data.current_A, data.flux_Wb
    if start is None:
        per_angle = per_angle_start(data, native=native)
        p0 = start_values(per_angle, degree, data.source)
    else:  # given starting values: no per-angle fits
        per_angle = None
        p0 = np.asarray(start, dtype=float).ravel()
    if p0.size != npar:
        raise DataError(f"start: expected {npar} values, got {p0.size}")
    w = _weights(data, weighting)
    obj = Objective(th, cur, lam, w, degree, native)
    valid = _pole_free(data.groups(), cur, degree)

    def solve(p_init, iters):
        r = levenberg_marquardt(obj, p_init, max_iter=iters, valid=valid)
        if not r.converged:
            raise SolverError(f"{data.source}: flux fit (degree {degree}) failed: {r.message}")
        return r

    try:
        res = solve(p0, max_iter)
    except SolverError:
        if start is not None:
            raise
        # the per-angle start can be poor for nearly linear data: retry from the
        # constant (degree 0) fit of all points
        p00 = np.concatenate([np.zeros(degree), [per_angle["alpha_Wb"].median()],
                              np.zeros(degree), [per_angle["beta_A"].median()]])
        res = solve(p00, max_iter)
    iters = res.iterations
    scale = None
    if weighting == "relative":  # weights from the model, not the noisy data
        obj.set_weights(w := _weights(data, weighting, obj.flux(res.p)))
        res = solve(res.p, max_iter)
        iters += res.iterations
    if loss != "linear":
        z = np.sqrt(w) * (obj.flux(res.p) - lam)
        scale = f_scale if f_scale is not None else (
            _LOSS_K[loss] * 1.4826 * float(np.median(np.abs(z[w > 0]))))
        if not scale > 0:
            raise DataError(f"f_scale: expected a positive residual scale, got {scale!r}")
        omega = np.ones_like(w)
        for _ in range(100):
            u = np.abs(z) / scale
            new = (np.minimum(1.0, 1.0 / np.maximum(u, 1e-300)) if loss == "huber"
                   else 1.0 / (1.0 + u**2))
            if np.max(np.abs(new - omega)) < 1e-8:
                break
            omega = new
            obj.set_weights(w * omega)
            res = solve(res.p, max_iter)
            iters += res.iterations
            z = np.sqrt(w) * (obj.flux(res.p) - lam)
        w = w * omega

    p = res.p
    used = w > 0
    n_used = int(np.count_nonzero(used & (cur > 0)))
    dof = n_used - npar
    d = np.sqrt(np.clip(np.diag(res.gn), 0, None))
    if np.any(d == 0):
        k = int(np.argmax(d == 0))
        raise SolverError(f"{data.source}: the data do not depend on coefficient {_name(k, degree)}"
                          " (all currents 0?)")
    a_s = res.gn / np.outer(d, d)
    cond = float(np.linalg.cond(a_s))
    if not np.isfinite(cond) or cond > 1e14:
        raise SolverError(
            f"{data.source}: the Jacobian at the optimum is rank-deficient (condition number "
            f"{cond:.2g}): the data do not determine all {npar} coefficients; add angles or "
            "currents, or lower the degree")
    s2 = 2 * res.cost / dof
    cov = s2 * np.linalg.inv(a_s) / np.outer(d, d)
    se = np.sqrt(np.diag(cov))
    tq = sps.t.ppf(0.975, dof)
    ci = np.column_stack([p - tq * se, p + tq * se])

    r = obj.flux(p) - lam
    k = int(np.argmax(np.abs(r)))
    lam_mean = np.mean(lam)
    r2 = 1.0 - float(np.sum(r**2)) / float(np.sum((lam - lam_mean) ** 2))
    t0, t1 = float(th.min()), float(th.max())
    i0, i1 = float(cur.min()), float(cur.max())
    coeffs = fx.FluxCoeffs(
        alpha=tuple(p[:degree + 1]), beta=tuple(p[degree + 1:]),
        current_valid_A=i1, alpha_se=tuple(se[:degree + 1]), beta_se=tuple(se[degree + 1:]),
        theta_range_rad=(t0, t1), current_range_A=(i0, i1),
        source=f"fit of {data.source}" + (f" (sha256 {data.sha256[:12]})" if data.sha256 else ""))
    m = max(abs(t0), abs(t1))
    angles, _ = data.groups()
    result = FitResult(
        coeffs=coeffs, alpha_ci95=ci[:degree + 1], beta_ci95=ci[degree + 1:], covariance=cov,
        rmse_Wb=float(np.sqrt(np.mean(r**2))), r2=r2,
        worst=Worst(float(r[k]), int(data.lines[k]), float(th[k]), float(cur[k])),
        sigma=float(np.sqrt(s2)), dof=dof, n_points=data.n, n_angles=int(angles.size),
        positive=coeffs.positive_range(t0, t1) if t1 > t0 else bool(
            coeffs.alpha_at(t0) > 0 and coeffs.beta_at(t0) > 0),
        positive_both_coils=coeffs.positive_range(-m, m) if m > 0 else bool(
            coeffs.alpha_at(0.0) > 0 and coeffs.beta_at(0.0) > 0),
        loss=loss, f_scale=scale, weighting=weighting, iterations=iters,
        evaluations=obj.evaluations, cost=res.cost, message=res.message, condition=cond,
        per_angle=per_angle, residuals_Wb=r, data=data)
    result.coeffs.stats.update(result.stats())
    result.wall_s = time.perf_counter() - t_start
    return result


def _name(k: int, degree: int) -> str:
    return f"alpha{k + 1}" if k <= degree else f"beta{k - degree}"
