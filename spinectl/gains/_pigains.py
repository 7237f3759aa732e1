"""The value type gain design produces: PI gains for N joints, fixed or scheduled."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError


@dataclass(frozen=True, eq=False)
class PIGains:
    """Gains of one PI loop for N joints, fixed or scheduled over the measured angle.

    Parameters
    ----------
    kp, ki : array_like
        Shape (N,) for fixed gains, or (N, m) scheduled over ``theta_grid_rad``
        (linear interpolation in the measured joint angle, clamped at the ends).
        Units: outer position loop kp [N m/rad], ki [N m/(rad s)]; inner current
        loop kp [1/A], ki [1/(A s)]; inner torque loop kp [1/(N m)], ki [1/(N m s)]
        (the inner loops output a duty cycle).
    theta_grid_rad : array_like, optional
        Increasing joint-angle grid [rad] of a schedule (m >= 2 points).
    """

    kp: np.ndarray
    ki: np.ndarray
    theta_grid_rad: np.ndarray | None = None

    def __post_init__(self):
        kp = np.array(self.kp, dtype=float)
        ki = np.array(self.ki, dtype=float)
        if kp.shape != ki.shape or kp.ndim not in (1, 2) or kp.size == 0:
            raise ConfigError(f"PI gains: kp and ki must have the same shape (N,) or (N, m), "
                              f"got {kp.shape} and {ki.shape}")
        if not (np.all(np.isfinite(kp)) and np.all(np.isfinite(ki))):
            raise ConfigError("PI gains: kp and ki must be finite")
        if np.any(kp < 0) or np.any(ki < 0):
            raise ConfigError(f"PI gains: kp and ki must be >= 0, got kp min {kp.min():g}, "
                              f"ki min {ki.min():g}")
        grid = None
        if kp.ndim == 2:
            if self.theta_grid_rad is None:
                raise ConfigError("PI gains: scheduled gains (N, m) need theta_grid_rad (m,)")
            grid = np.array(self.theta_grid_rad, dtype=float).ravel()
            if grid.size != kp.shape[1] or grid.size < 2 or np.any(np.diff(grid) <= 0):
                raise ConfigError(f"PI gains: theta_grid_rad must increase strictly and have "
                                  f"m = {kp.shape[1]} >= 2 points, got {grid.tolist()}")
            grid.setflags(write=False)
        elif self.theta_grid_rad is not None:
            raise ConfigError("PI gains: theta_grid_rad given for fixed gains of shape (N,)")
        kp.setflags(write=False)
        ki.setflags(write=False)
        object.__setattr__(self, "kp", kp)
        object.__setattr__(self, "ki", ki)
        object.__setattr__(self, "theta_grid_rad", grid)

    @classmethod
    def fixed(cls, kp, ki, n: int) -> PIGains:
        """Fixed gains; scalars broadcast to ``n`` joints.

        Parameters
        ----------
        kp, ki : float or array_like
            Proportional and integral gains (units as in the class docstring), a number
            or ``n`` values.
        n : int
            Number of joints.

        Returns
        -------
        PIGains
        """
        try:
            kp_n = np.broadcast_to(np.asarray(kp, float), (n,))
            ki_n = np.broadcast_to(np.asarray(ki, float), (n,))
        except ValueError:
            raise ConfigError(f"PI gains: expected a number or {n} values, got kp={kp!r}, "
                              f"ki={ki!r}") from None
        return cls(kp_n, ki_n)

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.kp.shape[0]

    @property
    def scheduled(self) -> bool:
        """Whether the gains are scheduled over the measured angle."""
        return self.kp.ndim == 2

    def at(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """The gains per joint at given joint angles (numpy).

        Parameters
        ----------
        theta : float or array_like
            Joint angles [rad], one or N.

        Returns
        -------
        kp, ki : numpy.ndarray
            Shape (N,): fixed gains, or the schedule interpolated linearly in ``theta``
            (clamped at the grid's ends).
        """
        if not self.scheduled:
            return self.kp.copy(), self.ki.copy()
        th = np.broadcast_to(np.asarray(theta, float), (self.n,))
        g = self.theta_grid_rad
        return (np.array([np.interp(th[j], g, self.kp[j]) for j in range(self.n)]),
                np.array([np.interp(th[j], g, self.ki[j]) for j in range(self.n)]))

    def structure(self) -> str:
        """What the compiled controller depends on (not the gain values).

        Returns
        -------
        str
            ``"fixed"``, or ``"schedM-HASH"`` for a schedule over M angles (hash of the
            grid).
        """
        if not self.scheduled:
            return "fixed"
        h = hashlib.sha256(self.theta_grid_rad.tobytes()).hexdigest()[:12]
        return f"sched{self.theta_grid_rad.size}-{h}"

    def vector(self) -> np.ndarray:
        """The gains as the controller's numeric parameters.

        Returns
        -------
        numpy.ndarray
            Fixed gains: ``[kp (N), ki (N)]``; scheduled, per joint the interleaved
            values ``[kp(g_0), ki(g_0), kp(g_1), ki(g_1), ...]`` (N * 2m).
        """
        if not self.scheduled:
            return np.concatenate([self.kp, self.ki])
        return np.stack([self.kp, self.ki], axis=2).reshape(-1)

    def __eq__(self, other):
        if not isinstance(other, PIGains):
            return NotImplemented
        same_grid = (self.theta_grid_rad is None and other.theta_grid_rad is None) or (
            self.theta_grid_rad is not None and other.theta_grid_rad is not None
            and np.array_equal(self.theta_grid_rad, other.theta_grid_rad))
        return same_grid and np.array_equal(self.kp, other.kp) and np.array_equal(self.ki,
                                                                                  other.ki)

    def __hash__(self):
        g = b"" if self.theta_grid_rad is None else self.theta_grid_rad.tobytes()
        return hash((self.kp.tobytes(), self.ki.tobytes(), g))

    def __repr__(self):
        def fmt(a):
            return np.array2string(a, precision=4, separator=", ")
        if not self.scheduled:
            return f"PIGains(kp={fmt(self.kp)}, ki={fmt(self.ki)})"
        g = self.theta_grid_rad
        return (f"PIGains(scheduled over {g.size} angles in [{np.rad2deg(g[0]):.2f}, "
                f"{np.rad2deg(g[-1]):.2f}] deg, kp {self.kp.min():.4g}..{self.kp.max():.4g}, "
                f"ki {self.ki.min():.4g}..{self.ki.max():.4g})")


