"""Torque lookup tables at 1 A (eq 20) from torque data or from a fitted flux model.

The controllers convert torque to current with |tau| = tau_lookup(theta, 1 A) i^2
(eq 20), tau_lookup a 1-D table over the left coil's angle with linear
interpolation (:class:`spinectl.lookup.TorqueTable`, whose ``casadi()`` is the
interpolant they consume).

From torque data (FEA or bench), per distinct angle: tau / i^2 at 1 A, linearly
interpolated in i between the two currents that bracket 1 A, or taken at the
current nearest 1 A when that is within ``current_tol_A`` (default 0.25 A).
From a flux model: eq 19 at 1 A (:meth:`TorqueTable.from_coeffs`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from spinectl import flux as fx
from spinectl.errors import DataError
from spinectl.lookup import TorqueTable
from spinectl.params import load_params

from .data import TorqueData, distinct_angles, read_torque_csv

#: Current at which eq 20 normalises the torque [A].
REFERENCE_CURRENT_A = 1.0


@dataclass
class TableResult:
    """A torque table and how it was made.

    Attributes
    ----------
    table : spinectl.lookup.TorqueTable
    per_angle : pandas.DataFrame
        theta_rad, torque_Nm_per_A2, method ("interpolated" / "nearest" / "eq 19"),
        currents used [A], rows used.
    data : TorqueData or None
        The torque points (for the plot: tau / i^2 at every current).
    coeffs : FluxCoeffs or None
        The flux model (for the plot: eq 19 beside the table).
    """

    table: TorqueTable
    per_angle: pd.DataFrame
    data: TorqueData | None = None
    coeffs: fx.FluxCoeffs | None = None

    def __str__(self) -> str:
        th = np.asarray(self.table.theta_rad)
        tv = np.asarray(self.table.torque_Nm_per_A2)
        lines = [f"torque table at 1 A (eq 20): {th.size} angles, theta {th[0]:.4g} .. "
                 f"{th[-1]:.4g} rad ({np.rad2deg(th[0]):.3g} .. {np.rad2deg(th[-1]):.3g} deg), "
                 f"source {self.table.source}",
                 f"  tau/i^2 from {tv.min():.4g} to {tv.max():.4g} N m/A^2"]
        for t_deg in (0.0, 2.0, 4.0):
            t = np.deg2rad(t_deg)
            if th[0] <= t <= th[-1]:
                lines.append(f"  at {t_deg:g} deg: {float(self.table(t)):.4g} N m/A^2")
        methods = self.per_angle["method"].value_counts().to_dict()
        lines.append("  per angle: " + ", ".join(f"{v} {k}" for k, v in methods.items()))
        return "\n".join(lines)


def table_from_torque(data: TorqueData | str | Path, current_tol_A: float = 0.25,
                      ) -> TableResult:
    """Normalised torque at 1 A per angle from torque data (eq 20).

    Per angle, tau / i^2 is interpolated linearly between the currents bracketing 1 A,
    else taken at the current nearest 1 A.

    Parameters
    ----------
    data : TorqueData or str or pathlib.Path
        Torque data of the left coil, or the CSV to read them from.
    current_tol_A : float
        Largest distance [A] from 1 A of the nearest current when 1 A is not bracketed.

    Returns
    -------
    TableResult
        The table [N m/A^2] and how each angle's value was made.

    Raises
    ------
    DataError
        An angle without a usable current near 1 A, a normalised torque <= 0, or
        fewer than 2 angles (one line naming file, row, column).
    """
    if not isinstance(data, TorqueData):
        data = read_torque_csv(data)
    i_ref = REFERENCE_CURRENT_A
    angles, gid = distinct_angles(data.theta_rad)
    if angles.size < 2:
        raise DataError(f"{data.source}: column '{data.theta_column}': {angles.size} distinct "
                        "angle(s); a table needs at least 2")
    rows = []
    for g, th in enumerate(angles):
        sel = np.flatnonzero((gid == g) & (data.current_A > 0))
        if sel.size == 0:
            k = int(np.flatnonzero(gid == g)[0])
            raise DataError(f"{data.source}: row {data.lines[k]}, column 'current_A': angle "
                            f"{th:.5g} rad has no point with current > 0")
        i = data.current_A[sel]
        q = data.torque_Nm[sel] / i**2  # eq 20: tau / i^2
        below, above = sel[i <= i_ref], sel[i >= i_ref]
        if below.size and above.size:
            kb = below[np.argmax(data.current_A[below])]
            ka = above[np.argmin(data.current_A[above])]
            ib, ia = data.current_A[kb], data.current_A[ka]
            qb, qa = data.torque_Nm[kb] / ib**2, data.torque_Nm[ka] / ia**2
            val = qb if ia == ib else qb + (qa - qb) * (i_ref - ib) / (ia - ib)
            used, method, k_row = (ib, ia), "interpolated", kb
        else:
            j = int(np.argmin(np.abs(i - i_ref)))
            if abs(i[j] - i_ref) > current_tol_A:
                raise DataError(
                    f"{data.source}: row {data.lines[sel[j]]}, column 'current_A': at angle "
                    f"{th:.5g} rad the current nearest 1 A is {i[j]:.4g} A, more than "
                    f"{current_tol_A:g} A away (and 1 A is not bracketed)")
            val, used, method, k_row = q[j], (i[j],), "nearest", sel[j]
        if not (np.isfinite(val) and val > 0):
            raise DataError(
                f"{data.source}: row {data.lines[k_row]}, column 'torque_Nm': the normalised "
                f"torque at angle {th:.5g} rad is {val:.4g} N m/A^2; the left coil's torque must "
                "be > 0 (right-coil rows need coil = right)")
        rows.append({"theta_rad": th, "torque_Nm_per_A2": float(val), "method": method,
                     "currents_A": " ".join(f"{c:g}" for c in used), "points": int(sel.size)})
    per = pd.DataFrame(rows)
    table = TorqueTable(tuple(per["theta_rad"]), tuple(per["torque_Nm_per_A2"]),
                        source=f"{data.source} (tau/i^2 at 1 A)")
    return TableResult(table, per, data=data)


def table_from_coeffs(coeffs: fx.FluxCoeffs, theta_max_rad: float | None = None,
                      points: int = 37, current_A: float = REFERENCE_CURRENT_A) -> TableResult:
    """Table from the flux model (eq 19) over [-theta_max, theta_max].

    ``theta_max_rad`` defaults to the largest |angle| of the coefficients' data range,
    else the default spine's joint limit.

    Parameters
    ----------
    coeffs : FluxCoeffs
        Flux coefficients of the left coil (eq 16).
    theta_max_rad : float, optional
        Half-width of the angle grid [rad].
    points : int
        Number of equally spaced angles (at least 2).
    current_A : float
        Current [A] at which tau / i^2 is evaluated (1 A by default).

    Returns
    -------
    TableResult
        The table [N m/A^2].

    Raises
    ------
    DataError
        A non-positive ``theta_max_rad`` or fewer than 2 points; the flux model's
        domain check raises outside its domain.

    Examples
    --------
    >>> from spinectl import load_params
    >>> from identification import table_from_coeffs
    >>> p = load_params()
    >>> res = table_from_coeffs(p.flux, p.mechanics.joint_limit_rad, 5)   # 2.25 deg apart
    >>> [round(t, 4) for t in res.table.torque_Nm_per_A2]                 # N m/A^2
    [0.0182, 0.0301, 0.0581, 0.1513, 0.9701]
    """
    if theta_max_rad is None:
        if coeffs.theta_range_rad:
            theta_max_rad = float(max(abs(v) for v in coeffs.theta_range_rad))
        else:
            theta_max_rad = load_params().mechanics.joint_limit_rad
    if not (np.isfinite(theta_max_rad) and theta_max_rad > 0):
        raise DataError(f"theta_max: expected a positive angle, got {theta_max_rad!r}")
    if points < 2:
        raise DataError(f"points: expected at least 2, got {points}")
    fx.check_domain(np.linspace(-theta_max_rad, theta_max_rad, points), current_A, coeffs,
                    what=f"flux model of {coeffs.source or 'the coefficients'}")
    table = TorqueTable.from_coeffs(coeffs, theta_max_rad, points, current_A)
    per = pd.DataFrame({"theta_rad": table.theta_rad, "torque_Nm_per_A2": table.torque_Nm_per_A2,
                        "method": "eq 19", "currents_A": f"{current_A:g}", "points": 1})
    src = coeffs.source or "coefficients"
    table = TorqueTable(table.theta_rad, table.torque_Nm_per_A2,
                        source=f"eq 19 at {current_A:g} A from {src}")
    return TableResult(table, per, coeffs=coeffs)


def table_from_spine(params, points: int = 37,
                     current_A: float = REFERENCE_CURRENT_A) -> TableResult:
    """The controllers' table of a spine, from its own coil model: the flux map's torque
    where ``[flux]`` names one, else eq 19 of its coefficients, over its joint range (the
    same code as :meth:`spinectl.lookup.TorqueTable.for_params`).

    Parameters
    ----------
    params : SpineParams
        The spine (its coil model and ``mechanics.joint_limit_rad``).
    points : int
        Number of equally spaced angles (at least 2).
    current_A : float
        Current [A] at which tau / i^2 is evaluated (1 A by default).

    Returns
    -------
    TableResult
        The table [N m/A^2]; ``coeffs`` the spine's eq-16 coefficients.

    Examples
    --------
    >>> from spinectl import load_params
    >>> from identification.table import table_from_spine
    >>> res = table_from_spine(load_params(), points=5)
    >>> res.table.source, [round(t, 4) for t in res.table.torque_Nm_per_A2]
    ('eq 19 at 1 A', [0.0182, 0.0301, 0.0581, 0.1513, 0.9701])
    """
    if points < 2:
        raise DataError(f"points: expected at least 2, got {points}")
    table = TorqueTable.for_params(params, points, current_A)
    method = "flux map" if params.flux_map is not None else "eq 19"
    per = pd.DataFrame({"theta_rad": table.theta_rad, "torque_Nm_per_A2": table.torque_Nm_per_A2,
                        "method": method, "currents_A": f"{current_A:g}", "points": 1})
    return TableResult(table, per, coeffs=params.flux)

