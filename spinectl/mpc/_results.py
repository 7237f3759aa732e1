"""Results of NMPC runs: the closed-loop cost and the per-sample statistics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..simulate import SimResult
from ._settings import DEG, MPCSettings


def closed_loop_cost(result: SimResult, settings: MPCSettings,
                     theta_max_rad: float | None = None) -> float:
    """The NMPC's stage cost summed over a closed-loop run (lower is better).

    Integrated at the plant's sample time: tracking ``w_track ((theta - r) / 1 deg)^2``,
    velocity ``w_vel omega^2`` and copper loss ``w_cu P_cu`` [W], plus ``w_rate`` times
    the squared duty changes (the first one from 0); no terminal weight. With
    ``theta_max_rad`` the references are clipped to the joint range, as the
    controller sees them.
    """
    df = result.data
    n = sum(c.startswith("theta") and c.endswith("_rad") for c in df.columns)
    th = df[[f"theta{j}_rad" for j in range(1, n + 1)]].to_numpy()
    ref = df[[f"ref{j}_rad" for j in range(1, n + 1)]].to_numpy()
    if theta_max_rad is not None:
        ref = np.clip(ref, -theta_max_rad, theta_max_rad)
    om = df[[f"omega{j}_radps" for j in range(1, n + 1)]].to_numpy()
    duty = df[[c for c in df.columns if c.startswith("duty_")]].to_numpy()
    du = np.diff(np.vstack([np.zeros((1, duty.shape[1])), duty]), axis=0)
    s = settings
    return float(result.dt_s * (s.track_weight * np.sum(((th - ref) / DEG) ** 2)
                                + s.velocity_weight * np.sum(om**2)
                                + s.copper_weight * np.sum(df["copper_W"].to_numpy()))
                 + s.rate_weight * np.sum(du**2))


@dataclass(frozen=True)
class SolveStats:
    """Per-call statistics of an NMPC run (times in seconds)."""

    controller: str
    calls: int
    median_s: float
    p95_s: float
    max_s: float
    mean_iterations: float
    failures: int
    fallbacks: int

    @classmethod
    def of(cls, result: SimResult, column: str = "solve_time_s") -> SolveStats:
        st = result.stats
        t = st[column].to_numpy()
        return cls(result.controller, len(st), float(np.median(t)), float(np.percentile(t, 95)),
                   float(t.max()), float(st["iterations"].mean()),
                   int((st["success"] == 0).sum()), int((st["fallback"] > 0).sum()))

    def __str__(self):
        return (f"{self.controller}: {self.calls} calls, median {self.median_s * 1e3:.3g} ms, "
                f"p95 {self.p95_s * 1e3:.3g} ms, max {self.max_s * 1e3:.3g} ms, "
                f"{self.mean_iterations:.1f} iterations, {self.failures} failures, "
                f"{self.fallbacks} fallbacks")
