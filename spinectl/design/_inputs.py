"""Validation of the sizing inputs: one-line :class:`~spinectl.errors.ConfigError` naming
the field (numbers, positive values, fractions, angular flexibilities, limb widths)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError


def _number(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{name}: must be finite, got {value!r}")
    return v


def _positive(name: str, value) -> float:
    v = _number(name, value)
    if v <= 0:
        raise ConfigError(f"{name}: must be > 0, got {v:g}")
    return v


def _fraction(name: str, value) -> float:
    v = _number(name, value)
    if not 0 < v <= 1:
        raise ConfigError(f"{name}: must lie in (0, 1], got {v:g}")
    return v


def _flexibility(name: str, value) -> float:
    v = _number(name, value)
    if not 0 < v < math.pi:
        raise ConfigError(f"{name}: angular flexibility theta_f must lie in (0, pi) rad, "
                          f"got {v:g} rad")
    return v


def _flex_array(theta_f) -> np.ndarray:
    th = np.asarray(theta_f, dtype=float)
    if not np.all(np.isfinite(th)) or np.any(th <= 0) or np.any(th >= np.pi):
        bad = th[~(np.isfinite(th) & (th > 0) & (th < np.pi))].ravel()[0]
        raise ConfigError(f"flexibility_rad: angular flexibility theta_f must lie in (0, pi) "
                          f"rad, got {bad:g} rad")
    return th


def _limb(length_m: float, limb_m) -> float:
    a = _positive("limb_m", limb_m)
    if a >= length_m / 3:
        raise ConfigError(f"limb_m: limb width a = {a:g} m must be < length_m/3 = "
                          f"{length_m / 3:g} m (three limbs and a winding window)")
    return a
