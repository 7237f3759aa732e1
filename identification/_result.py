"""The result of a flux fit: coefficients, uncertainty, statistics and their text."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from spinectl import flux as fx

from .data import FluxData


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
        """Polynomial degree of alpha and beta."""
        return self.coeffs.degree

    @property
    def theta_range_rad(self) -> tuple[float, float]:
        """Angle range of the data [rad]."""
        return self.coeffs.theta_range_rad

    @property
    def current_range_A(self) -> tuple[float, float]:
        """Current range of the data [A]."""
        return self.coeffs.current_range_A

    def stats(self) -> dict:
        """Fit statistics as plain values.

        Returns
        -------
        dict
            What the coefficient file's ``[flux.stats]`` holds: point counts, RMSE [Wb],
            R^2, the worst residual, solver figures and the data file with its SHA-256.
        """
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
