"""Levenberg-Marquardt on an objective that returns cost, gradient and Gauss-Newton matrix."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spinectl.errors import SolverError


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

    Parameters
    ----------
    obj : callable
        ``obj(p) -> (cost, grad, gn)`` (e.g. an :class:`identification.fit.Objective`).
    p0 : array_like
        Starting values.
    max_iter : int
        Iteration limit.
    ftol, xtol, gtol : float
        Relative tolerances on the cost decrease, the scaled step and the gradient.
    valid : callable, optional
        ``valid(p) -> bool``; a trial point it rejects counts as a failed step.
    mu0 : float
        Initial damping.

    Returns
    -------
    LMResult
        Not converged (``converged`` False, ``message`` says why) when the limit is hit.

    Raises
    ------
    SolverError
        If the model is not finite at the starting values.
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
