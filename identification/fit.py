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

Modules: :mod:`._objective` (the least-squares sums), :mod:`._lm` (the solver),
:mod:`._confidence` (covariance and intervals), :mod:`._result` (:class:`FitResult`);
this module holds the fit itself and re-exports their public names.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from spinectl import flux as fx
from spinectl.errors import DataError, SolverError

from ._confidence import confidence
from ._lm import LMResult, levenberg_marquardt
from ._objective import CHUNK, Objective, assemble, point_moments, point_terms
from ._result import FitResult, Worst
from .data import FluxData, check_fit_size, read_flux_csv

__all__ = ["CHUNK", "LOSSES", "WEIGHTINGS", "FitResult", "LMResult", "Objective", "Worst",
           "assemble", "confidence", "fit_flux", "levenberg_marquardt", "per_angle_start",
           "point_moments", "point_terms", "start_values"]

LOSSES = ("linear", "huber", "cauchy")
WEIGHTINGS = ("uniform", "relative")
#: Tuning constants (in units of the robust residual scale) of the robust losses.
_LOSS_K = {"huber": 1.345, "cauchy": 2.385}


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

    Parameters
    ----------
    data : FluxData
        The points.
    refine : bool
        Refit each angle by nonlinear least squares.
    native : bool
        Compiled C for the refit's sums (else the CasADi VM).

    Returns
    -------
    pandas.DataFrame
        One row per angle: theta_rad, alpha_Wb, beta_A, alpha_se, beta_se, points, ok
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
    """The joint fit's starting values: polynomials through the per-angle alpha, beta.

    Parameters
    ----------
    per_angle : pandas.DataFrame
        From :func:`per_angle_start` (the fits are weighted by their standard errors).
    degree : int
        Polynomial degree.
    source : str
        The data's name, for errors.

    Returns
    -------
    numpy.ndarray
        ``[alpha..., beta...]``, highest power first.

    Raises
    ------
    SolverError
        Too few angles where the per-angle fit succeeded.
    """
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

    Examples
    --------
    >>> from identification import fit_flux
    >>> from spinectl.io import data_path
    >>> fit = fit_flux(data_path("sample_flux_fea.csv"))   # synthetic: eq 16 with 1 % noise
    >>> fit.n_points, fit.n_angles
    (760, 19)
    >>> [round(a, 3) for a in fit.coeffs.alpha]            # the paper's 2.5242, -1.1867, 0.1599
    [2.641, -1.183, 0.159]
    >>> round(fit.r2, 4), fit.positive
    (0.9994, True)
    """
    t_start = time.perf_counter()
    if not isinstance(data, FluxData):
        data = read_flux_csv(data)
    _check_options(data, degree, loss, weighting)
    per_angle, p0 = _start(data, degree, start, native)
    w = _weights(data, weighting)
    obj = Objective(data.theta_rad, data.current_A, data.flux_Wb, w, degree, native)
    solve = _solver(obj, data, degree, max_iter)
    res = _first_fit(solve, p0, per_angle, degree, retry=start is None)
    iters = res.iterations
    if weighting == "relative":  # weights from the model, not the noisy data
        obj.set_weights(w := _weights(data, weighting, obj.flux(res.p)))
        res = solve(res.p)
        iters += res.iterations
    scale = None
    if loss != "linear":
        res, w, scale, more = _reweighted(obj, solve, res, w, data.flux_Wb, loss, f_scale)
        iters += more
    result = _result(data, degree, obj, res, w, per_angle,
                     dict(loss=loss, f_scale=scale, weighting=weighting, iterations=iters))
    result.coeffs.stats.update(result.stats())
    result.wall_s = time.perf_counter() - t_start
    return result


def _check_options(data: FluxData, degree: int, loss: str, weighting: str) -> None:
    """The fit's options and the data's size for ``degree`` (a DataError naming them)."""
    if loss not in LOSSES:
        raise DataError(f"loss: expected one of {LOSSES}, got {loss!r}")
    if weighting not in WEIGHTINGS:
        raise DataError(f"weighting: expected one of {WEIGHTINGS}, got {weighting!r}")
    check_fit_size(data, degree)


def _solver(obj, data: FluxData, degree: int, max_iter: int):
    """``solve(p_init)``: Levenberg-Marquardt on ``obj`` from ``p_init`` within the
    pole-free region, a SolverError naming the data when it does not converge."""
    valid = _pole_free(data.groups(), data.current_A, degree)

    def solve(p_init):
        r = levenberg_marquardt(obj, p_init, max_iter=max_iter, valid=valid)
        if not r.converged:
            raise SolverError(f"{data.source}: flux fit (degree {degree}) failed: {r.message}")
        return r
    return solve


def _first_fit(solve, p0, per_angle, degree: int, retry: bool):
    """The fit from ``p0``; with ``retry`` (``p0`` from the per-angle fits), should it
    fail, from the constant (degree 0) fit of all points: the per-angle start can be
    poor for nearly linear data."""
    try:
        return solve(p0)
    except SolverError:
        if not retry:
            raise
    return solve(np.concatenate([np.zeros(degree), [per_angle["alpha_Wb"].median()],
                                 np.zeros(degree), [per_angle["beta_A"].median()]]))


def _start(data: FluxData, degree: int, start, native: bool):
    """The per-angle Fröhlich fits (None when ``start`` is given) and the starting
    ``[alpha..., beta...]``."""
    if start is None:
        per_angle = per_angle_start(data, native=native)
        p0 = start_values(per_angle, degree, data.source)
    else:  # given starting values: no per-angle fits
        per_angle = None
        p0 = np.asarray(start, dtype=float).ravel()
    if p0.size != 2 * (degree + 1):
        raise DataError(f"start: expected {2 * (degree + 1)} values, got {p0.size}")
    return per_angle, p0


def _reweighted(obj, solve, res, w, lam, loss: str, f_scale: float | None):
    """Iteratively reweighted least squares for a robust ``loss`` from the fit ``res``:
    ``(fit, weights, residual scale, LM iterations)``."""
    z = np.sqrt(w) * (obj.flux(res.p) - lam)
    scale = f_scale if f_scale is not None else (
        _LOSS_K[loss] * 1.4826 * float(np.median(np.abs(z[w > 0]))))
    if not scale > 0:
        raise DataError(f"f_scale: expected a positive residual scale, got {scale!r}")
    omega = np.ones_like(w)
    iters = 0
    for _ in range(100):
        u = np.abs(z) / scale
        new = (np.minimum(1.0, 1.0 / np.maximum(u, 1e-300)) if loss == "huber"
               else 1.0 / (1.0 + u**2))
        if np.max(np.abs(new - omega)) < 1e-8:
            break
        omega = new
        obj.set_weights(w * omega)
        res = solve(res.p)
        iters += res.iterations
        z = np.sqrt(w) * (obj.flux(res.p) - lam)
    return res, w * omega, scale, iters


def _result(data: FluxData, degree: int, obj, res, w, per_angle, how: dict) -> FitResult:
    """The :class:`FitResult` of the converged fit ``res`` (weights ``w``): the
    coefficients with their confidence, the residuals and the fit's options ``how``."""
    th, cur, lam = data.theta_rad, data.current_A, data.flux_Wb
    p = res.p
    dof = int(np.count_nonzero((w > 0) & (cur > 0))) - 2 * (degree + 1)
    cov, se, ci, s2, cond = confidence(res.gn, res.cost, p, dof, degree, data.source)
    r = obj.flux(p) - lam
    k = int(np.argmax(np.abs(r)))
    r2 = 1.0 - float(np.sum(r**2)) / float(np.sum((lam - np.mean(lam)) ** 2))
    t0, t1 = float(th.min()), float(th.max())
    i0, i1 = float(cur.min()), float(cur.max())
    coeffs = fx.FluxCoeffs(
        alpha=tuple(p[:degree + 1]), beta=tuple(p[degree + 1:]),
        current_valid_A=i1, alpha_se=tuple(se[:degree + 1]), beta_se=tuple(se[degree + 1:]),
        theta_range_rad=(t0, t1), current_range_A=(i0, i1),
        source=f"fit of {data.source}" + (f" (sha256 {data.sha256[:12]})" if data.sha256 else ""))
    m = max(abs(t0), abs(t1))
    angles, _ = data.groups()
    return FitResult(
        coeffs=coeffs, alpha_ci95=ci[:degree + 1], beta_ci95=ci[degree + 1:], covariance=cov,
        rmse_Wb=float(np.sqrt(np.mean(r**2))), r2=r2,
        worst=Worst(float(r[k]), int(data.lines[k]), float(th[k]), float(cur[k])),
        sigma=float(np.sqrt(s2)), dof=dof, n_points=data.n, n_angles=int(angles.size),
        positive=coeffs.positive_range(t0, t1) if t1 > t0 else bool(
            coeffs.alpha_at(t0) > 0 and coeffs.beta_at(t0) > 0),
        positive_both_coils=coeffs.positive_range(-m, m) if m > 0 else bool(
            coeffs.alpha_at(0.0) > 0 and coeffs.beta_at(0.0) > 0),
        evaluations=obj.evaluations, cost=res.cost, message=res.message, condition=cond,
        per_angle=per_angle, residuals_Wb=r, data=data, **how)

