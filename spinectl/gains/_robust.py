"""A schedule's certificate over the flux fit's confidence set (robust to the fit).

When the flux coefficients come from ``spinectl fit``, their file holds the covariance
``C`` of ``v = [alpha, beta]`` and the fit's degrees of freedom. The joint 95 %
confidence set of the ``p`` coefficients is the ellipsoid

    (v - v_hat)^T C^-1 (v - v_hat) <= p F(p, dof; 0.95)

(chi-square with ``p`` degrees of freedom when ``dof`` is not known). Its ``2p`` axis
points ``v_hat +- r sqrt(lambda_k) u_k`` (eigenpairs of ``C``) are the plants the
schedule is certified on, each with the controllers unchanged: gains and the eq-20
lookup table of the nominal coefficients. Every figure's worst case over them is
reported beside its nominal value.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from ..errors import ConfigError
from ..flux import FluxCoeffs
from ..params import SpineParams
from ._certificate import serial_blas
from ._check import certify_schedule
from ._schedule import GainSchedule

#: Figures of the certificate and which way is worse (the least is the worst but for
#: ``max_real_per_s``).
_WORSE_HIGH = ("max_real_per_s",)
FIGURES = ("max_real_per_s", "min_damping", "outer_pm_deg", "outer_gm_db", "inner_pm_deg",
           "inner_gm_db", "disk_margin")


def confidence_points(flux: FluxCoeffs, level: float = 0.95) -> list[FluxCoeffs]:
    """The ``2p`` axis points of the fit's joint confidence ellipsoid.

    Parameters
    ----------
    flux : FluxCoeffs
        Coefficients with their ``covariance`` (and ``dof``), as ``spinectl fit`` writes.
    level : float
        Confidence level of the set, in (0, 1).

    Returns
    -------
    list of FluxCoeffs
        ``v_hat + r sqrt(lambda_k) u_k`` then ``v_hat - ...`` for each eigenpair of the
        covariance with ``lambda_k > 0``.

    Raises
    ------
    ConfigError
        When the coefficients carry no covariance (field ``flux.covariance``).
    """
    from scipy import stats

    if flux.covariance is None:
        raise ConfigError(f"flux coefficients ({flux.source or 'no source'}): field "
                          "'flux.covariance' is missing; a coefficient file written by "
                          "spinectl fit holds it")
    if not 0 < level < 1:
        raise ConfigError(f"confidence level: expected a number in (0, 1), got {level}")
    c = np.asarray(flux.covariance, dtype=float)
    p = c.shape[0]
    r2 = (p * stats.f.ppf(level, p, flux.dof) if flux.dof else stats.chi2.ppf(level, p))
    lam, u = np.linalg.eigh((c + c.T) / 2)
    v0, k = flux.vector, len(flux.alpha)
    out = []
    for sign in (1.0, -1.0):
        for i in np.flatnonzero(lam > 1e-14 * max(lam.max(), 1e-300)):
            v = v0 + sign * np.sqrt(r2 * lam[i]) * u[:, i]
            out.append(dataclasses.replace(flux, alpha=tuple(v[:k]), beta=tuple(v[k:]),
                                           source=f"{flux.source} ({level:.0%} set, axis "
                                                  f"{i + 1}{'+' if sign > 0 else '-'})"))
    return out


@serial_blas
def robust_certificate(params: SpineParams, sched: GainSchedule, loads=None,
                       level: float = 0.95, progress=None) -> pd.DataFrame:
    """Every certificate figure, nominal and worst over the fit's confidence set.

    Parameters
    ----------
    params : SpineParams
        The spine; its flux coefficients must carry their covariance.
    sched : GainSchedule
    loads : sequence of float, optional
        Tip loads [kg] (default: the schedule's).
    level : float
        Confidence level of the set (default 0.95).
    progress : callable, optional
        Called with no argument after each plant certified.

    Returns
    -------
    pandas.DataFrame
        The nominal certificate's columns, then ``<figure>_worst`` for each of
        :data:`FIGURES`, ``worst_plant`` (the axis point of the least disk margin),
        ``passed_worst`` (the requirements met at every plant of the set) and
        ``failures_worst``.
    """
    loads = list(sched.loads_kg if loads is None else loads)
    if params.flux_map is not None:
        raise ConfigError(f"{params.source or 'parameters'}: field 'flux.map': the confidence "
                          "set is of eq 16's coefficients, and this spine's coils are a flux map")
    plants = confidence_points(params.flux, level)
    nominal = pd.concat([certify_schedule(params, sched, load) for load in loads],
                        ignore_index=True)
    if progress:
        progress()
    per = []
    for f in plants:
        per.append(pd.concat([certify_schedule(params, sched, load, f) for load in loads],
                             ignore_index=True))
        if progress:
            progress()
    out = nominal.copy()
    stack = {k: np.column_stack([d[k].to_numpy(float) for d in per]) for k in FIGURES}
    for k in FIGURES:
        worst = stack[k].max(axis=1) if k in _WORSE_HIGH else stack[k].min(axis=1)
        out[f"{k}_worst"] = np.maximum(worst, out[k]) if k in _WORSE_HIGH else \
            np.minimum(worst, out[k])
    dm = stack["disk_margin"]
    out["worst_plant"] = [plants[i].source.rsplit("(", 1)[-1].rstrip(")")
                          for i in np.argmin(dm, axis=1)]
    passed = np.column_stack([d["passed"].astype(bool).to_numpy() for d in per]).all(axis=1)
    out["passed_worst"] = passed & out["passed"].astype(bool).to_numpy()
    fails = []
    for r in range(len(out)):
        bad = [d["failures"].iloc[r] for d in per if d["failures"].iloc[r]]
        fails.append(bad[0] if bad else "")
    out["failures_worst"] = fails
    return out
