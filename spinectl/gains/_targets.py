"""Design targets of the ``[gains]`` table."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..params import SpineParams

ARCHS = ("current", "torque")



@dataclass(frozen=True)
class GainTargets:
    """Design targets of the ``[gains]`` table (units in the names).

    Attributes
    ----------
    inner_bandwidth_radps : float
        Inner (current / torque) loop crossover = closed-loop bandwidth target [rad/s].
    inner_phase_margin_deg : float
        Least acceptable inner-loop phase margin [deg].
    outer_crossover_radps : tuple of float
        Position-loop crossover target per joint [rad/s].
    outer_phase_margin_deg : float
        Position-loop phase margin target [deg], required at every gain crossing.
    outer_gain_margin_db : float
        Least acceptable position-loop gain margin [dB].
    max_integral_lag_deg : float
        Most phase lag the PI zero may add at the crossover [deg].
    grid_points : int
        Angles of a schedule across the joint range.
    grid_span : float
        Fraction of the joint limit the grid spans (interior points only).
    loads_kg : tuple of float
        Tip loads tabulated by ``spinectl gains``.
    schedule_load_kg : float
        Tip load of :func:`default_schedule`.
    min_current_A : float
        Architecture 1: the small-signal current -> torque gain is taken at no less
        than this current (it vanishes at zero current) [A].
    torque_loop_min_current_A : float
        Architecture 2: the torque estimate is linearised at no less than this current [A].
    delay_samples : float
        Sampling delay of each loop in its own sample periods (Pade approximation).
    spec_settling_s, spec_overshoot_pct : float
        Acceptance spec of a small position step (2 % settling time, overshoot).
    cert_min_damping : float
        Certificate: least damping ratio of every oscillatory pole of the coupled loop.
    cert_phase_margin_deg, cert_gain_margin_db : float
        Certificate: least loop-at-a-time margins of every loop, the others closed.
    cert_disk_margin : float
        Certificate: least multivariable disk margin (skew 0) of the position loops.
    backoff : float
        Factor in (0, 1) a position loop's crossover target is multiplied by when a point
        fails its certificate, before it is designed again.
    """

    inner_bandwidth_radps: float
    inner_phase_margin_deg: float
    outer_crossover_radps: tuple[float, ...]
    outer_phase_margin_deg: float
    outer_gain_margin_db: float
    max_integral_lag_deg: float
    grid_points: int
    grid_span: float
    loads_kg: tuple[float, ...]
    schedule_load_kg: float
    min_current_A: float
    torque_loop_min_current_A: float
    delay_samples: float
    spec_settling_s: float
    spec_overshoot_pct: float
    cert_min_damping: float
    cert_phase_margin_deg: float
    cert_gain_margin_db: float
    cert_disk_margin: float
    backoff: float

    @classmethod
    def from_params(cls, params: SpineParams) -> GainTargets:
        """Read and validate the ``[gains]`` table of ``params``."""
        where = params.source or "parameters"
        tab = params.sections.get("gains")
        if not isinstance(tab, dict):
            raise ConfigError(f"{where}: missing table [gains] (design targets of the PI gain "
                              "schedules; see the shipped data/spine_p1.toml)")
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name not in tab:
                raise ConfigError(f"{where}: missing field 'gains.{f.name}'")
            v = tab[f.name]
            name = f"{where}: field 'gains.{f.name}'"
            if f.name == "grid_points":
                if isinstance(v, bool) or not isinstance(v, int) or v < 3:
                    raise ConfigError(f"{name}: expected an integer >= 3, got {v!r}")
                kw[f.name] = v
                continue
            if f.name in ("outer_crossover_radps", "loads_kg"):
                vals = v if isinstance(v, list) else [v]
                if not vals or not all(isinstance(x, int | float) and not isinstance(x, bool)
                                       for x in vals):
                    raise ConfigError(f"{name}: expected a number or a list of numbers, "
                                      f"got {v!r}")
                if f.name == "outer_crossover_radps":
                    if len(vals) == 1:
                        vals = vals * params.n
                    if len(vals) != params.n or min(vals) <= 0:
                        raise ConfigError(f"{name}: expected one positive number or "
                                          f"{params.n} (one per joint), got {v!r}")
                elif min(vals) < 0:
                    raise ConfigError(f"{name}: loads must be >= 0, got {v!r}")
                kw[f.name] = tuple(float(x) for x in vals)
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"{name}: expected a number, got {v!r}")
            kw[f.name] = float(v)
        t = cls(**kw)
        checks = [("inner_bandwidth_radps", t.inner_bandwidth_radps > 0, "> 0"),
                  ("inner_phase_margin_deg", 0 < t.inner_phase_margin_deg < 90, "in (0, 90)"),
                  ("outer_phase_margin_deg", 0 < t.outer_phase_margin_deg < 90, "in (0, 90)"),
                  ("outer_gain_margin_db", t.outer_gain_margin_db >= 0, ">= 0"),
                  ("max_integral_lag_deg", 0 < t.max_integral_lag_deg < 90, "in (0, 90)"),
                  ("grid_span", 0 < t.grid_span < 1, "in (0, 1)"),
                  ("schedule_load_kg", t.schedule_load_kg >= 0, ">= 0"),
                  ("min_current_A", t.min_current_A > 0, "> 0"),
                  ("torque_loop_min_current_A", t.torque_loop_min_current_A > 0, "> 0"),
                  ("delay_samples", t.delay_samples >= 0, ">= 0"),
                  ("spec_settling_s", t.spec_settling_s > 0, "> 0"),
                  ("spec_overshoot_pct", t.spec_overshoot_pct >= 0, ">= 0"),
                  ("cert_min_damping", 0 <= t.cert_min_damping < 1, "in [0, 1)"),
                  ("cert_phase_margin_deg", 0 <= t.cert_phase_margin_deg < 90, "in [0, 90)"),
                  ("cert_gain_margin_db", t.cert_gain_margin_db >= 0, ">= 0"),
                  ("cert_disk_margin", 0 <= t.cert_disk_margin < 2, "in [0, 2)"),
                  ("backoff", 0 < t.backoff < 1, "in (0, 1)")]
        for key, ok, expect in checks:
            if not ok:
                raise ConfigError(f"{where}: field 'gains.{key}': expected a number {expect}, "
                                  f"got {getattr(t, key)!r}")
        return t

    def with_(self, **kw) -> GainTargets:
        """Copy with fields replaced (``outer_crossover_radps`` may be a scalar)."""
        if "outer_crossover_radps" in kw:
            v = np.atleast_1d(np.asarray(kw["outer_crossover_radps"], dtype=float))
            if v.size == 1:
                v = np.repeat(v, len(self.outer_crossover_radps))
            kw["outer_crossover_radps"] = tuple(float(x) for x in v)
        return dataclasses.replace(self, **kw)

    def grid(self, params: SpineParams) -> np.ndarray:
        """Schedule grid of joint angles [rad] (symmetric, increasing)."""
        lim = self.grid_span * params.mechanics.joint_limit_rad
        return np.linspace(-lim, lim, self.grid_points)
