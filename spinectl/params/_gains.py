"""The ``[gains]`` table: design targets and certificate requirements of the PI gain
schedules (:mod:`spinectl.gains`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..config import check, setting, show
from ..errors import ConfigError
from ._records import Mechanics


class _Spine(Protocol):
    """What the targets read of a spine (:class:`~spinectl.params.SpineParams` has it):
    typed by its shape, so that this module does not import the one that builds spines."""

    @property
    def source(self) -> str: ...

    @property
    def gains(self) -> GainTargets | None: ...

    @property
    def mechanics(self) -> Mechanics: ...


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
    grid_span : tuple of float
        Fraction of the joint limit the grid spans: one value for every load, or one per
        load of ``loads_kg`` (a load between two is given the span interpolated linearly).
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
        fails its certificate, before it is designed again (the per-joint design).
    cert_min_decay_per_s : float
        Certificate of a PI schedule: least decay rate -Re of the slowest closed-loop
        pole [1/s] (a design cannot buy margins by switching its integrators off).
    pid_cert_min_decay_per_s : float
        The same for a PIDF schedule [1/s].
    max_position_kp_Nm_per_rad, max_position_ki_Nm_per_rads, max_position_kd_Nms_per_rad
        Gain ceilings of the position loops [N m/rad, N m/(rad s), N m s/rad]: the joint
        tuning stays below them and the certificate fails a point above them.
    derivative_filter_s : float
        Time constant of a PIDF position loop's derivative filter [s].
    tune_decay_goal_per_s, pid_tune_decay_goal_per_s : float
        Decay rate of the slowest closed-loop pole the joint tuning of a PI / PIDF
        schedule aims for beyond the floor [1/s] (speed bought with the room the other
        requirements leave).
    check_refine : int
        The certificate's check grid has this many intervals per design-grid interval.
    check_load_factor : float
        The certificate also checks this multiple of the largest design load.
    governor_ramp_s : float
        The scheduled controllers shape every reference change into a ramp this long
        [s] (at least one period of the loaded chain's sway mode).

    Examples
    --------
    >>> from spinectl import load_params
    >>> from spinectl.gains import GainTargets
    >>> t = GainTargets.from_params(load_params())   # the [gains] table
    >>> t.loads_kg, t.grid_points, t.cert_disk_margin
    ((0.0, 0.458), 21, 0.3)
    """

    inner_bandwidth_radps: float = setting(unit="rad/s", gt=0)
    inner_phase_margin_deg: float = setting(unit="deg", gt=0, lt=90)
    outer_crossover_radps: tuple[float, ...] = setting(unit="rad/s", gt=0, per_joint=True,
                                                       scalar_ok=True)
    outer_phase_margin_deg: float = setting(unit="deg", gt=0, lt=90)
    outer_gain_margin_db: float = setting(unit="dB", ge=0)
    max_integral_lag_deg: float = setting(unit="deg", gt=0, lt=90)
    grid_points: int = setting(ge=3)
    grid_span: tuple[float, ...] = setting(gt=0, lt=1, scalar_ok=True)
    loads_kg: tuple[float, ...] = setting(unit="kg", ge=0, scalar_ok=True)
    schedule_load_kg: float = setting(unit="kg", ge=0)
    min_current_A: float = setting(unit="A", gt=0)
    torque_loop_min_current_A: float = setting(unit="A", gt=0)
    delay_samples: float = setting(ge=0)
    spec_settling_s: float = setting(unit="s", gt=0)
    spec_overshoot_pct: float = setting(unit="%", ge=0)
    cert_min_damping: float = setting(ge=0, lt=1)
    cert_phase_margin_deg: float = setting(unit="deg", ge=0, lt=90)
    cert_gain_margin_db: float = setting(unit="dB", ge=0)
    cert_disk_margin: float = setting(ge=0, lt=2)
    backoff: float = setting(gt=0, lt=1)
    cert_min_decay_per_s: float = setting(0.1, unit="1/s", ge=0)
    pid_cert_min_decay_per_s: float = setting(0.5, unit="1/s", ge=0)
    max_position_kp_Nm_per_rad: float = setting(50.0, unit="N m/rad", gt=0)
    max_position_ki_Nm_per_rads: float = setting(100.0, unit="N m/(rad s)", gt=0)
    max_position_kd_Nms_per_rad: float = setting(1.0, unit="N m s/rad", gt=0)
    derivative_filter_s: float = setting(5e-3, unit="s", gt=0, le=1)
    tune_decay_goal_per_s: float = setting(1.0, unit="1/s", gt=0)
    pid_tune_decay_goal_per_s: float = setting(2.0, unit="1/s", gt=0)
    check_refine: int = setting(2, ge=1, le=8)
    check_load_factor: float = setting(1.2, ge=1, le=3)
    governor_ramp_s: float = setting(0.75, unit="s", gt=0, le=10)

    def __post_init__(self):
        check(self, "gains")  # the schema's types and ranges, as the file loader's
        spans, loads = np.size(self.grid_span), np.size(self.loads_kg)
        if spans not in (1, loads):
            raise ConfigError(f"field 'gains.grid_span': expected one number or {loads} (one "
                              f"per load of loads_kg), got {show(self.grid_span)}")

    @classmethod
    def from_params(cls, params: _Spine) -> GainTargets:
        """The ``[gains]`` table of ``params`` (validated when the file was loaded).

        Parameters
        ----------
        params : SpineParams
            The spine parameters.

        Returns
        -------
        GainTargets

        Raises
        ------
        ConfigError
            The parameter file has no ``[gains]`` table.
        """
        if params.gains is None:
            raise ConfigError(f"{params.source or 'parameters'}: missing table [gains] (design "
                              "targets of the PI gain schedules; see the shipped "
                              "data/spine_p1.toml)")
        return params.gains

    def with_(self, **kw) -> GainTargets:
        """Copy with fields replaced (``outer_crossover_radps`` may be a scalar), checked as
        the constructor and the file loader check them.

        Parameters
        ----------
        **kw
            Fields of :class:`GainTargets` and their new values; a scalar
            ``outer_crossover_radps`` [rad/s] is repeated for every entry.

        Returns
        -------
        GainTargets

        Raises
        ------
        ConfigError
            A value outside its field's range, naming the field (``'gains.<field>'``).
        """
        if "outer_crossover_radps" in kw:
            v = np.atleast_1d(np.asarray(kw["outer_crossover_radps"], dtype=float))
            if v.size == 1:
                v = np.repeat(v, len(self.outer_crossover_radps))
            kw["outer_crossover_radps"] = tuple(float(x) for x in v)
        return dataclasses.replace(self, **kw)

    def span(self, load_kg: float | None = None) -> float:
        """Fraction of the joint limit the grid spans at a tip load [kg] (default: the
        first of ``loads_kg``).

        Parameters
        ----------
        load_kg : float, optional
            Tip load [kg].

        Returns
        -------
        float
        """
        if len(self.grid_span) == 1:
            return self.grid_span[0]
        order = np.argsort(self.loads_kg)
        loads = np.asarray(self.loads_kg)[order]
        load = loads[0] if load_kg is None else float(load_kg)
        return float(np.interp(load, loads, np.asarray(self.grid_span)[order]))

    def grid(self, params: _Spine, load_kg: float | None = None) -> np.ndarray:
        """Schedule grid of joint angles [rad] (symmetric, increasing) at a tip load.

        Parameters
        ----------
        params : SpineParams
            The spine (its joint limit).
        load_kg : float, optional
            Tip load [kg] (default: the first of ``loads_kg``): selects the span.

        Returns
        -------
        ndarray (grid_points,)
        """
        lim = self.span(load_kg) * params.mechanics.joint_limit_rad
        return np.linspace(-lim, lim, self.grid_points)
