"""Torque lookup table at 1 A (eq 20): |tau_e| = tau_lookup(theta, 1 A) i^2.

The table is 1-D over the joint angle of the *left* coil (coil 1) with linear
interpolation; the right coil reads it mirrored, tau_lookup_R(theta) =
tau_lookup(-theta). It comes from FEA or bench torque data (see
``identification``) or from the flux model (eq 19, :meth:`TorqueTable.from_coeffs`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import pandas as pd

from . import flux as fx
from .errors import DataError
from .io import open_table

#: Least normalised torque of a table made from a flux map, as a fraction of its largest:
#: where the coil gives less (or pulls the other way), eq 20 asks for the current limit.
TABLE_FLOOR = 0.005


@dataclass(frozen=True)
class TorqueTable:
    """Normalised torque of the left coil at 1 A over angle.

    Parameters
    ----------
    theta_rad : tuple of float
        Increasing grid of joint angles [rad].
    torque_Nm_per_A2 : tuple of float
        tau(theta, 1 A) / (1 A)^2 [N m / A^2], positive.
    source : str

    Examples
    --------
    >>> import numpy as np
    >>> from spinectl import load_params
    >>> from spinectl.lookup import TorqueTable
    >>> table = TorqueTable.for_params(load_params())   # eq 19 at 1 A over the joint range
    >>> len(table.theta_rad), table.source
    (37, 'eq 19 at 1 A')
    >>> round(float(table(0.0)), 4), round(float(table(np.radians(4.0))), 3)   # N m/A^2
    (0.0581, 0.537)
    """

    theta_rad: tuple[float, ...]
    torque_Nm_per_A2: tuple[float, ...]
    source: str = ""

    def __post_init__(self):
        th = np.asarray(self.theta_rad, dtype=float)
        tv = np.asarray(self.torque_Nm_per_A2, dtype=float)
        if th.ndim != 1 or th.shape != tv.shape or th.size < 2:
            raise DataError(f"torque table {self.source}: expected two equal-length 1-D arrays "
                            f"of at least 2 points, got {th.shape} and {tv.shape}")
        if np.any(np.diff(th) <= 0):
            raise DataError(f"torque table {self.source}: angles must increase strictly")
        if not (np.all(np.isfinite(tv)) and np.all(tv > 0)):
            raise DataError(f"torque table {self.source}: normalised torques must be positive "
                            "and finite")
        object.__setattr__(self, "theta_rad", tuple(map(float, th)))
        object.__setattr__(self, "torque_Nm_per_A2", tuple(map(float, tv)))

    @classmethod
    def from_coeffs(cls, coeffs: fx.FluxCoeffs, theta_max_rad: float, points: int = 37,
                    current_A: float = 1.0) -> TorqueTable:
        """Table from the flux model (eq 19) at ``current_A`` over [-theta_max, theta_max].

        Parameters
        ----------
        coeffs : FluxCoeffs
            Flux coefficients of the left coil (eq 16).
        theta_max_rad : float
            Half-width of the angle grid [rad].
        points : int
            Number of equally spaced angles.
        current_A : float
            Current [A] at which the torque is evaluated and normalised by ``current_A**2``.

        Returns
        -------
        TorqueTable
            tau(theta, current_A) / current_A^2 [N m/A^2] over the grid.
        """
        th = np.linspace(-theta_max_rad, theta_max_rad, points)
        tau = fx.torque(th, current_A, coeffs) / current_A**2
        return cls(tuple(th), tuple(tau), source=f"eq 19 at {current_A:g} A")

    @classmethod
    def for_params(cls, params, points: int = 37, current_A: float = 1.0) -> TorqueTable:
        """The controllers' default eq-20 table of a spine: its coil model's torque (the
        flux map's when it has one, else eq 19 of its coefficients) at ``current_A`` over
        its joint range; a flux map's torque held at least :data:`TABLE_FLOOR` of its
        largest (the source says where).

        Parameters
        ----------
        params : SpineParams
            The spine (its coil model and ``mechanics.joint_limit_rad``).
        points : int
            Number of equally spaced angles.
        current_A : float
            Current [A] at which the torque is evaluated and normalised by ``current_A**2``.

        Returns
        -------
        TorqueTable
        """
        lim = params.mechanics.joint_limit_rad
        if params.flux_map is None:
            return cls.from_coeffs(params.flux, lim, points, current_A)
        th = np.linspace(-lim, lim, points)
        tau = params.coil_torque(th, current_A) / current_A**2
        floor = TABLE_FLOOR * float(np.max(tau))
        note = ""
        if np.any(tau < floor):  # e.g. an FEA map whose coil pulls back at the far side
            lo = np.rad2deg(th[tau < floor])
            note = (f"; held at {floor:.3g} N m/A^2 from {lo.min():.3g} to {lo.max():.3g} deg, "
                    "where the coil's torque is below it")
            tau = np.maximum(tau, floor)
        return cls(tuple(th), tuple(tau), source=f"flux map at {current_A:g} A "
                   f"({params.flux_map.source}){note}")

    @classmethod
    def from_csv(cls, path: str | Path) -> TorqueTable:
        """Read a table CSV with columns ``theta_rad`` (or ``theta_deg``) and
        ``torque_Nm_per_A2``.

        Parameters
        ----------
        path : str or pathlib.Path
            The CSV file.

        Returns
        -------
        TorqueTable

        Raises
        ------
        DataError
            When a column is missing or not numeric, or the table is not valid.
        """
        path = Path(path)
        t = open_table(path)
        tcol = next((c for c in ("theta_rad", "theta_deg") if c in t.columns), None)
        if tcol is None:
            t.fail("missing column 'theta_rad' (or 'theta_deg')")
        if "torque_Nm_per_A2" not in t.columns:
            t.fail("missing column 'torque_Nm_per_A2'")
        t.load([tcol, "torque_Nm_per_A2"], finite=True)
        th = t.numbers[tcol] if tcol == "theta_rad" else np.deg2rad(t.numbers[tcol])
        return cls(tuple(th), tuple(t.numbers["torque_Nm_per_A2"]), source=str(path))

    def to_csv(self, path: str | Path) -> None:
        """Write the table as a CSV with columns ``theta_rad`` and ``torque_Nm_per_A2``.

        Parameters
        ----------
        path : str or pathlib.Path
            The CSV file to write (overwritten).
        """
        pd.DataFrame({"theta_rad": self.theta_rad,
                      "torque_Nm_per_A2": self.torque_Nm_per_A2}).to_csv(path, index=False)

    def __call__(self, theta, coil: str = "left"):
        """Normalised torque [N m/A^2] at ``theta`` (clamped to the table's ends)."""
        return np.interp(fx.mirror(coil) * np.asarray(theta, dtype=float),
                         self.theta_rad, self.torque_Nm_per_A2)

    def casadi(self) -> ca.Function:
        """CasADi linear interpolant ``theta -> tau_lookup`` (left coil, clamped at the ends)."""
        th = list(self.theta_rad)
        d = np.diff(th)
        mode = "exact" if np.allclose(d, d[0], rtol=2e-13, atol=0) else "linear"  # as CasADi
        interp = ca.interpolant("tau_lookup_grid", "linear", [th], list(self.torque_Nm_per_A2),
                                {"lookup_mode": [mode]})
        x = ca.SX.sym("theta")
        return ca.Function("tau_lookup", [x], [interp(ca.fmin(ca.fmax(x, th[0]), th[-1]))],
                           ["theta"], ["tau_Nm_per_A2"])
