"""Uncertainty of a least-squares fit: covariance s^2 (J^T W J)^-1 at the optimum, standard
errors and 95 % confidence intervals (Student t)."""

from __future__ import annotations

import numpy as np
from scipy import stats as sps

from spinectl.errors import SolverError


def confidence(gn: np.ndarray, cost: float, p: np.ndarray, dof: int, degree: int,
               source: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Covariance, standard errors and 95 % confidence intervals of fitted coefficients.

    The Gauss-Newton matrix is scaled to unit diagonal before it is inverted (its
    condition number is that of the scaled matrix).

    Parameters
    ----------
    gn : numpy.ndarray
        Gauss-Newton matrix J^T W J at the optimum, ``[alpha, beta]`` order.
    cost : float
        Half the weighted residual sum of squares at the optimum.
    p : numpy.ndarray
        The fitted ``[alpha..., beta...]``.
    dof : int
        Degrees of freedom n - p (points that carry current, less the coefficients).
    degree : int
        Polynomial degree of alpha and beta (names the coefficients in errors).
    source : str
        The data's name, for errors.

    Returns
    -------
    covariance : numpy.ndarray
        s^2 (J^T W J)^-1.
    se : numpy.ndarray
        Standard errors.
    ci95 : numpy.ndarray, shape (len(p), 2)
        95 % confidence intervals (Student t on ``dof`` degrees of freedom).
    s2 : float
        Residual variance estimate 2 cost / dof (weighted units).
    condition : float
        Condition number of the scaled Gauss-Newton matrix.

    Raises
    ------
    SolverError
        A coefficient the data do not depend on, or a rank-deficient Jacobian.
    """
    npar = p.size
    d = np.sqrt(np.clip(np.diag(gn), 0, None))
    if np.any(d == 0):
        k = int(np.argmax(d == 0))
        raise SolverError(f"{source}: the data do not depend on coefficient {_name(k, degree)}"
                          " (all currents 0?)")
    a_s = gn / np.outer(d, d)
    cond = float(np.linalg.cond(a_s))
    if not np.isfinite(cond) or cond > 1e14:
        raise SolverError(
            f"{source}: the Jacobian at the optimum is rank-deficient (condition number "
            f"{cond:.2g}): the data do not determine all {npar} coefficients; add angles or "
            "currents, or lower the degree")
    s2 = 2 * cost / dof
    cov = s2 * np.linalg.inv(a_s) / np.outer(d, d)
    se = np.sqrt(np.diag(cov))
    tq = sps.t.ppf(0.975, dof)
    ci = np.column_stack([p - tq * se, p + tq * se])
    return cov, se, ci, s2, cond


def _name(k: int, degree: int) -> str:
    return f"alpha{k + 1}" if k <= degree else f"beta{k - degree}"
