"""The value type gain design produces: PI (or PIDF) gains for N joints, fixed or
scheduled."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError


@dataclass(frozen=True, eq=False)
class PIGains:
    """Gains of one PI loop for N joints, fixed or scheduled over the measured angle; a
    position loop may add a filtered derivative on the measured angle (PIDF).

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
    kd : array_like, optional
        Derivative gains of a position loop [N m s/rad], shaped like ``kp``: the loop
        output gains ``- kd s / (filter_s s + 1) theta`` (the derivative of the measured
        angle, not of the error, so a reference step kicks nothing). None: a PI loop.
    filter_s : float
        Time constant of the derivative's first-order filter [s] (with ``kd``).

    Examples
    --------
    >>> g = PIGains.fixed([9.0, 7.0], [2.0, 1.0], 2, kd=0.1)
    >>> g.rate, g.vector().tolist()
    (True, [9.0, 7.0, 2.0, 1.0, 0.1, 0.1])
    >>> g.matrix_at([0.0, 0.0]).shape
    (3, 2)
    """

    kp: np.ndarray
    ki: np.ndarray
    theta_grid_rad: np.ndarray | None = None
    kd: np.ndarray | None = None
    filter_s: float = 5e-3

    def __post_init__(self):
        kp = np.array(self.kp, dtype=float)
        ki = np.array(self.ki, dtype=float)
        if self.kd is not None:
            kd = np.array(self.kd, dtype=float)
            if kd.shape != kp.shape or not np.all(np.isfinite(kd)) or np.any(kd < 0):
                raise ConfigError(f"PIDF gains: kd must be finite, >= 0 and shaped like kp "
                                  f"{kp.shape}, got shape {kd.shape}")
            if not (np.isfinite(self.filter_s) and self.filter_s > 0):
                raise ConfigError(f"PIDF gains: filter_s must be > 0 s, got {self.filter_s!r}")
            kd.setflags(write=False)
            object.__setattr__(self, "kd", kd)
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
    def fixed(cls, kp, ki, n: int, kd=None, filter_s: float = 5e-3) -> PIGains:
        """Fixed gains; scalars broadcast to ``n`` joints.

        Parameters
        ----------
        kp, ki : float or array_like
            Proportional and integral gains (units as in the class docstring), a number
            or ``n`` values.
        n : int
            Number of joints.
        kd : float or array_like, optional
            Derivative gains of a PIDF position loop [N m s/rad].
        filter_s : float
            Derivative filter time constant [s].

        Returns
        -------
        PIGains
        """
        try:
            kp_n = np.broadcast_to(np.asarray(kp, float), (n,))
            ki_n = np.broadcast_to(np.asarray(ki, float), (n,))
            kd_n = None if kd is None else np.broadcast_to(np.asarray(kd, float), (n,))
        except ValueError:
            raise ConfigError(f"PI gains: expected a number or {n} values, got kp={kp!r}, "
                              f"ki={ki!r}, kd={kd!r}") from None
        return cls(kp_n, ki_n, kd=kd_n, filter_s=filter_s)

    @property
    def rate(self) -> bool:
        """Whether the loop has a derivative (rate) term: PIDF."""
        return self.kd is not None

    def matrix_at(self, theta) -> np.ndarray:
        """The gains per joint at given joint angles as one array.

        Parameters
        ----------
        theta : float or array_like
            Joint angles [rad], one or N.

        Returns
        -------
        numpy.ndarray
            (2, N) rows kp, ki, or (3, N) with kd for a PIDF loop (as the certificate
            takes them).
        """
        rows = [self.kp, self.ki] + ([self.kd] if self.rate else [])
        return np.array([self._interp(r, theta) for r in rows])

    def _interp(self, values: np.ndarray, theta) -> np.ndarray:
        """(N,) of fixed ``values``, or the schedule (N, m) interpolated per joint at its
        angle (clamped at the grid's ends)."""
        if not self.scheduled:
            return values.copy()
        th = np.broadcast_to(np.asarray(theta, float), (self.n,))
        return np.array([np.interp(th[j], self.theta_grid_rad, values[j])
                         for j in range(self.n)])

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
        return self._interp(self.kp, theta), self._interp(self.ki, theta)

    def structure(self) -> str:
        """What the compiled controller depends on (not the gain values).

        Returns
        -------
        str
            ``"fixed"``, or ``"schedM-HASH"`` for a schedule over M angles (hash of the
            grid).
        """
        d = "-d" if self.rate else ""
        if not self.scheduled:
            return "fixed" + d
        h = hashlib.sha256(self.theta_grid_rad.tobytes()).hexdigest()[:12]
        return f"sched{self.theta_grid_rad.size}-{h}{d}"

    def vector(self) -> np.ndarray:
        """The gains as the controller's numeric parameters.

        Returns
        -------
        numpy.ndarray
            Fixed gains: ``[kp (N), ki (N)]``; scheduled, per joint the interleaved
            values ``[kp(g_0), ki(g_0), kp(g_1), ki(g_1), ...]`` (N * 2m). A PIDF loop
            adds kd: ``[kp, ki, kd]`` (3N), or three values per grid angle (N * 3m).
        """
        rows = [self.kp, self.ki] + ([self.kd] if self.rate else [])
        if not self.scheduled:
            return np.concatenate(rows)
        return np.stack(rows, axis=2).reshape(-1)

    def __eq__(self, other):
        if not isinstance(other, PIGains):
            return NotImplemented
        same_grid = (self.theta_grid_rad is None and other.theta_grid_rad is None) or (
            self.theta_grid_rad is not None and other.theta_grid_rad is not None
            and np.array_equal(self.theta_grid_rad, other.theta_grid_rad))
        same_d = (self.kd is None and other.kd is None) or (
            self.kd is not None and other.kd is not None and np.array_equal(self.kd, other.kd)
            and self.filter_s == other.filter_s)
        return (same_grid and same_d and np.array_equal(self.kp, other.kp)
                and np.array_equal(self.ki, other.ki))

    def __hash__(self):
        g = b"" if self.theta_grid_rad is None else self.theta_grid_rad.tobytes()
        d = b"" if self.kd is None else self.kd.tobytes()
        return hash((self.kp.tobytes(), self.ki.tobytes(), g, d))

    def __repr__(self):
        def fmt(a):
            return np.array2string(a, precision=4, separator=", ")
        d = "" if not self.rate else f", filter {self.filter_s:g} s"
        if not self.scheduled:
            kd = "" if not self.rate else f", kd={fmt(self.kd)}"
            return f"PIGains(kp={fmt(self.kp)}, ki={fmt(self.ki)}{kd}{d})"
        g = self.theta_grid_rad
        kd = "" if not self.rate else f", kd {self.kd.min():.4g}..{self.kd.max():.4g}"
        return (f"PIGains(scheduled over {g.size} angles in [{np.rad2deg(g[0]):.2f}, "
                f"{np.rad2deg(g[-1]):.2f}] deg, kp {self.kp.min():.4g}..{self.kp.max():.4g}, "
                f"ki {self.ki.min():.4g}..{self.ki.max():.4g}{kd}{d})")


