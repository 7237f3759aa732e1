"""Scenarios: what a run applies to the spine over time.

A scenario holds piecewise-constant (zero-order hold) signals sampled onto the
plant's time grid: joint references [rad] for closed-loop runs, duty cycles for
open-loop runs, external joint torques [N m], the tip load [kg] and the initial
angles. Signals are plain arrays, so a scenario hashes and pickles cleanly.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import DataError

#: The constant joint torques of the paper's Fig 9 test [N m] (sourced).
FIG9_TORQUES_NM = (0.5751, 0.4224, 0.2748, 0.1434, 0.0445)


@dataclass(frozen=True)
class Signal:
    """Zero-order-hold signal: ``values[k]`` holds from ``times[k]`` to ``times[k+1]``.

    Parameters
    ----------
    times : tuple of float
        Break times [s], increasing, starting at 0.
    values : tuple of tuple of float
        One row per break time, one column per channel.
    """

    times: tuple[float, ...]
    values: tuple[tuple[float, ...], ...]

    @classmethod
    def constant(cls, value) -> Signal:
        return cls((0.0,), (tuple(float(v) for v in np.atleast_1d(value)),))

    @classmethod
    def from_arrays(cls, times, values) -> Signal:
        t = np.asarray(times, dtype=float).ravel()
        v = np.atleast_2d(np.asarray(values, dtype=float))
        if v.shape[0] != t.size:
            v = v.T
        return cls(tuple(t), tuple(tuple(r) for r in v))

    @property
    def width(self) -> int:
        return len(self.values[0])

    def sample(self, t) -> np.ndarray:
        """Values at times ``t`` [s], shape (len(t), width)."""
        idx = np.searchsorted(np.asarray(self.times), np.asarray(t), side="right") - 1
        return np.asarray(self.values)[np.clip(idx, 0, None)]


@dataclass(frozen=True)
class Scenario:
    """A named run specification.

    Parameters
    ----------
    name : str
    duration_s : float
        Simulated time [s].
    reference : Signal, optional
        Joint angle references [rad] (closed loop), N channels.
    duty : Signal, optional
        Duty cycles (open loop), 2N channels: left coils then right coils.
    torque : Signal, optional
        External joint torques [N m], N channels (disturbances, the fig9 torques).
    load_kg : float
        Tip load mass [kg].
    theta0 : tuple of float, optional
        Initial joint angles [rad] (default upright).
    description : str
    meta : dict
        Free-form labels (step amplitude, joint, ...) carried into reports.
    """

    name: str
    duration_s: float
    reference: Signal | None = None
    duty: Signal | None = None
    torque: Signal | None = None
    load_kg: float = 0.0
    theta0: tuple[float, ...] | None = None
    description: str = ""
    meta: dict = field(default_factory=dict)

    def key(self) -> str:
        """Stable hash of everything that defines the scenario."""
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True, default=str).encode()
                              ).hexdigest()[:16]


def fig9(n: int = 5, duration_s: float = 3.0) -> Scenario:
    """Paper Fig 9: constant joint torques applied directly (no coils)."""
    if n != len(FIG9_TORQUES_NM):
        raise DataError(f"scenario fig9: defined for 5 joints, the spine has {n}")
    return Scenario("fig9", duration_s, torque=Signal.constant(FIG9_TORQUES_NM),
                    description="constant joint torques of Fig 9 applied directly (no coils)")


def constant_torque(n: int, torque_Nm, duration_s: float = 1.0) -> Scenario:
    """Open loop with constant external joint torques [N m] (scalar broadcast), no coils."""
    tau = np.broadcast_to(np.asarray(torque_Nm, dtype=float), (n,))
    if not np.all(np.isfinite(tau)):
        raise DataError(f"joint torques: expected finite values, got {tau.tolist()}")
    return Scenario("torque", duration_s, torque=Signal.constant(tau),
                    description="constant joint torques applied directly (no coils)")


def constant_duty(n: int, duty_left, duty_right=0.0, duration_s: float = 1.0) -> Scenario:
    """Open loop with constant duty cycles per coil (scalars broadcast over joints)."""
    d = np.concatenate([np.broadcast_to(duty_left, (n,)), np.broadcast_to(duty_right, (n,))])
    if np.any(d < 0) or np.any(d > 1):
        raise DataError(f"duty cycles: expected values in [0, 1], got {d.tolist()}")
    return Scenario("duty", duration_s, duty=Signal.constant(d),
                    description="constant duty cycles, open loop")


def from_csv(path: str | Path, n: int, name: str | None = None) -> Scenario:
    """Scenario from a CSV time series (zero-order hold between rows).

    Columns: ``t_s`` and any of ``duty_left{j}``/``duty_right{j}`` (open loop),
    ``tau{j}_Nm`` (external joint torques), ``ref{j}_rad`` or ``ref{j}_deg``
    (references), for j = 1..N; missing channels of a group are 0.
    """
    path = Path(path)
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: not a readable CSV ({str(e).splitlines()[0]})") from None
    if "t_s" not in df.columns:
        raise DataError(f"{path}: missing column 't_s' (time in seconds)")
    for col in df.columns:
        num = pd.to_numeric(df[col], errors="coerce")
        bad = num.isna()
        if bad.any():
            row = int(np.argmax(bad.to_numpy())) + 2  # header is line 1
            raise DataError(f"{path}: row {row}, column '{col}': expected a number, "
                            f"got {df[col].iloc[row - 2]!r}")
        df[col] = num
    t = df["t_s"].to_numpy()
    if t[0] != 0 or np.any(np.diff(t) <= 0):
        raise DataError(f"{path}: column 't_s': expected increasing times starting at 0")

    def group(fmt, scale=1.0, alt=None):
        cols = [fmt.format(j + 1) for j in range(n)]
        alts = [alt.format(j + 1) for j in range(n)] if alt else []
        if not any(c in df.columns for c in cols + alts):
            return None
        out = np.zeros((t.size, n))
        for j in range(n):
            if cols[j] in df.columns:
                out[:, j] = df[cols[j]].to_numpy()
            elif alts and alts[j] in df.columns:
                out[:, j] = np.deg2rad(df[alts[j]].to_numpy())
        return out * scale

    dl, dr = group("duty_left{}"), group("duty_right{}")
    duty = None
    if dl is not None or dr is not None:
        d = np.hstack([dl if dl is not None else np.zeros((t.size, n)),
                       dr if dr is not None else np.zeros((t.size, n))])
        if np.any(d < 0) or np.any(d > 1):
            r, c = np.argwhere((d < 0) | (d > 1))[0]
            raise DataError(f"{path}: row {r + 2}: duty cycles must lie in [0, 1], got {d[r, c]}")
        duty = Signal.from_arrays(t, d)
    tau = group("tau{}_Nm")
    ref = group("ref{}_rad", alt="ref{}_deg")
    if duty is None and tau is None and ref is None:
        raise DataError(f"{path}: no signal columns (expected duty_left1.., tau1_Nm.., "
                        "ref1_rad.. or ref1_deg..)")
    return Scenario(name or path.stem, float(t[-1]) if t.size > 1 else 1.0, duty=duty,
                    torque=None if tau is None else Signal.from_arrays(t, tau),
                    reference=None if ref is None else Signal.from_arrays(t, ref),
                    description=f"time series from {path.name}")
