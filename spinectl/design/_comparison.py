"""The comparisons of Section II: Fig 5 (torque capability vs angular flexibility and the
crossover), Fig 6 (copper loss vs torque), Fig 7 (acceleration vs copper loss) and the
derived Table I and motor tables."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..errors import ConfigError
from ._equations import (
    actuator_torque,
    coil_current_density,
    direct_acceleration,
    gap_flux_density,
    geared_acceleration,
    nominal_gap,
)
from ._inputs import _flex_array, _flexibility
from ._machines import Actuator, Motor, equal_volume_actuator

# ---------------------------------------------------------------------------------------
# Fig 5: torque capability vs angular flexibility, crossover

def _torque_curve(motor: Motor, basis: str, reference: Actuator | None) -> Callable:
    """theta_f [rad] -> actuator torque [N m] at equal volume and equal k_cu B J."""
    # theta_f is the curve's variable; any valid value builds the core
    act = equal_volume_actuator(motor, math.pi / 2, basis, reference)

    def curve(theta_f):
        return actuator_torque(act.length_m, act.depth_m, act.limb_m, theta_f,
                               act.fill_factor, motor.bj_N_per_m3)
    return curve


def torque_curves(motors: Sequence[Motor], flexibility_rad, basis: str = "envelope",
                  reference: Actuator | None = None,
                  saturation_T: float = math.inf) -> pd.DataFrame:
    """Fig 5 data: the equal-volume actuator's torque capability against the motor's.

    Per motor and theta_f, the actuator at the motor's k_cu B_g1 J_s (eq 9) and the motor
    at its own (eq 3).

    Parameters
    ----------
    motors : sequence of Motor
        The motors.
    flexibility_rad : array_like
        Angular flexibilities theta_f [rad] in (0, pi).
    basis : {"envelope", "scaled"}
        How the equal volume is built (:func:`equal_volume_actuator`).
    reference : Actuator, optional
        Reference design (the scaled basis needs it).
    saturation_T : float
        Flux density [T] above which a point is flagged ``saturated``.

    Returns
    -------
    DataFrame
        Columns ``basis, motor, flexibility_rad, actuator_torque_Nm, motor_torque_Nm,
        torque_ratio, actuator_B_g_T`` (the gap flux density eq 4 gives at that B J: above
        ``saturation_T`` the linear eq 4 overstates it), ``gap_to_limb`` (g_nom / a: near 1
        and above, fringing makes eq 4 optimistic) and ``saturated``.
    """
    th = _flex_array(np.atleast_1d(flexibility_rad))
    parts = []
    for m in motors:
        tau_a = _torque_curve(m, basis, reference)(th)
        act = equal_volume_actuator(m, float(th[0]), basis, reference)
        gap = nominal_gap(act.length_m, th)
        b = np.array([float(gap_flux_density(act.with_flexibility(t).ampere_turns_for_bj(
            m.bj_N_per_m3), g)) for t, g in zip(th, gap, strict=True)])
        parts.append(pd.DataFrame({
            "basis": basis, "motor": m.name, "flexibility_rad": th,
            "actuator_torque_Nm": tau_a, "motor_torque_Nm": m.torque_capability_Nm,
            "torque_ratio": tau_a / m.torque_capability_Nm, "actuator_B_g_T": b,
            "gap_to_limb": gap / act.limb_m, "saturated": b > saturation_T}))
    return pd.concat(parts, ignore_index=True)


@dataclass(frozen=True)
class CrossoverPoint:
    """Where one motor's torque capability meets the equal-volume actuator's.

    Parameters
    ----------
    motor : str
        Motor name.
    flexibility_rad : float
        Crossover angular flexibility theta_f [rad]; NaN when the curves do not cross in
        the searched range.
    motor_torque_Nm : float
        The motor's torque capability [N m].
    G_m : float
        The motor's torque coefficient (eq 3) [1].
    actuator_B_g_T : float
        The actuator's gap flux density at the crossover [T].
    gap_to_limb : float
        g_nom / a of the actuator at the crossover [1].
    crossings : int
        Sign changes of actuator - motor torque on the search grid.
    """

    motor: str
    flexibility_rad: float
    motor_torque_Nm: float
    G_m: float
    actuator_B_g_T: float
    gap_to_limb: float
    crossings: int

    @property
    def flexibility_deg(self) -> float:
        """The crossover theta_f [deg]."""
        return math.degrees(self.flexibility_rad)

    def __str__(self):
        if not math.isfinite(self.flexibility_rad):
            return f"{self.motor}: no crossover in the searched range"
        more = f", {self.crossings} crossings" if self.crossings > 1 else ""
        return (f"{self.motor}: theta_f = {self.flexibility_deg:.1f} deg "
                f"(motor {self.motor_torque_Nm:.3g} N m, G_m {self.G_m:.4f}; actuator B_g "
                f"{self.actuator_B_g_T:.2f} T, g_nom/a {self.gap_to_limb:.2f}{more})")


@dataclass(frozen=True)
class Crossover:
    """Crossover angular flexibility per motor (Fig 5).

    Below it the gearless actuator of the same volume has the higher torque capability at
    equal k_cu B J. Angles are radians inside; :meth:`__str__` and :meth:`to_frame` add
    degrees.

    Parameters
    ----------
    basis : str
        ``envelope`` or ``scaled`` (:func:`equal_volume_actuator`).
    points : tuple of CrossoverPoint
        One per motor.
    search_rad : tuple of float
        (min, max) theta_f searched [rad].
    paper_rad : float
        The paper's crossover [rad] (NaN: not given).
    """

    basis: str
    points: tuple[CrossoverPoint, ...]
    search_rad: tuple[float, float]
    paper_rad: float = math.nan

    def __getitem__(self, motor: str) -> CrossoverPoint:
        """The point of one motor.

        Parameters
        ----------
        motor : str
            Motor name.

        Returns
        -------
        CrossoverPoint
            Its crossover (KeyError when the motor is not compared).
        """
        for p in self.points:
            if p.motor == motor:
                return p
        raise KeyError(motor)

    @property
    def flexibility_rad(self) -> dict[str, float]:
        """Crossover theta_f [rad] by motor name."""
        return {p.motor: p.flexibility_rad for p in self.points}

    def to_frame(self) -> pd.DataFrame:
        """One row per motor.

        Returns
        -------
        DataFrame
            Columns ``basis, motor, crossover_rad, crossover_deg, motor_torque_Nm, G_m,
            actuator_B_g_T, gap_to_limb, crossings``.
        """
        df = pd.DataFrame([{
            "basis": self.basis, "motor": p.motor, "crossover_rad": p.flexibility_rad,
            "crossover_deg": p.flexibility_deg, "motor_torque_Nm": p.motor_torque_Nm,
            "G_m": p.G_m, "actuator_B_g_T": p.actuator_B_g_T, "gap_to_limb": p.gap_to_limb,
            "crossings": p.crossings} for p in self.points])
        return df

    def __str__(self):
        lo, hi = (math.degrees(v) for v in self.search_rad)
        head = (f"Crossover ({self.basis} basis: equal volume, equal k_cu B J; searched "
                f"{lo:.1f}-{hi:.1f} deg)")
        if math.isfinite(self.paper_rad):
            head += f"; paper: {math.degrees(self.paper_rad):.0f} deg"
        return "\n".join([head] + [f"  {p}" for p in self.points])

    __repr__ = __str__


def _bisect(f: Callable[[float], float], lo: float, hi: float, flo: float) -> float:
    """Root of f in [lo, hi] where f(lo) = flo and f(hi) have opposite signs."""
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        if fm == 0:
            return mid
        if (fm > 0) == (flo > 0):
            lo, flo = mid, fm
        else:
            hi = mid
        if hi - lo <= 1e-14 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def find_crossover(motors: Sequence[Motor], basis: str = "envelope",
                   reference: Actuator | None = None, search_rad=(0.00872664626, 3.1241393611),
                   points: int = 400, paper_rad: float = math.nan) -> Crossover:
    """Crossover theta_f of each motor on the Fig 5 curves.

    The difference actuator torque - motor torque is sampled on a log-spaced theta_f grid
    over ``search_rad``; the first sign change brackets the root, which bisection refines
    on the same curve. ``crossings`` counts the sign changes on the grid.

    Parameters
    ----------
    motors : sequence of Motor
        The motors.
    basis : {"envelope", "scaled"}
        How the equal volume is built.
    reference : Actuator, optional
        Reference design (the scaled basis needs it).
    search_rad : tuple of float
        (min, max) theta_f searched [rad].
    points : int
        Grid points, >= 2.
    paper_rad : float
        The paper's crossover [rad], for the report (NaN: none).

    Returns
    -------
    Crossover
        One point per motor.
    """
    lo, hi = (_flexibility("flexibility range", v) for v in search_rad)
    if not lo < hi:
        raise ConfigError(f"flexibility range: need min < max, got {lo:g} >= {hi:g} rad")
    if int(points) < 2:
        raise ConfigError(f"flexibility_points: need at least 2, got {points}")
    grid = np.geomspace(lo, hi, int(points))
    out = []
    for m in motors:
        curve = _torque_curve(m, basis, reference)
        tau_m = m.torque_capability_Nm

        def diff(t, curve=curve, tau_m=tau_m):
            return float(curve(t)) - tau_m
        d = curve(grid) - tau_m
        s = np.sign(d)
        change = np.flatnonzero((s[:-1] * s[1:] < 0) | ((s[:-1] != 0) & (s[1:] == 0)))
        if change.size == 0:
            out.append(CrossoverPoint(m.name, math.nan, tau_m, m.G_m, math.nan, math.nan, 0))
            continue
        i = int(change[0])
        root = float(grid[i + 1]) if d[i + 1] == 0 else _bisect(diff, float(grid[i]),
                                                                float(grid[i + 1]), float(d[i]))
        act = equal_volume_actuator(m, root, basis, reference)
        b = float(gap_flux_density(act.ampere_turns_for_bj(m.bj_N_per_m3), act.gap_m))
        out.append(CrossoverPoint(m.name, root, tau_m, m.G_m, b, act.gap_m / act.limb_m,
                                  int(change.size)))
    return Crossover(basis, tuple(out), (lo, hi), paper_rad)


# ---------------------------------------------------------------------------------------
# Fig 6: copper loss vs torque at equal volume; Fig 7: acceleration vs copper loss

def copper_loss_curves(motors: Sequence[Motor], flexibilities_rad: Sequence[float],
                       resistivity_ohm_m: float, points: int = 60,
                       saturation_T: float = math.inf) -> pd.DataFrame:
    """Fig 6 data: copper loss vs torque at equal volume (envelope basis).

    Up to each motor's torque capability, for the motor and for the equal-volume actuator
    at each theta_f.

    Parameters
    ----------
    motors : sequence of Motor
        The motors.
    flexibilities_rad : sequence of float
        Angular flexibilities theta_f [rad] of the actuators.
    resistivity_ohm_m : float
        Copper resistivity [ohm m].
    points : int
        Torque points per curve.
    saturation_T : float
        Flux density [T] above which an actuator point is flagged ``saturated``.

    Returns
    -------
    DataFrame
        Columns ``motor, machine`` (motor | actuator), ``flexibility_rad`` (NaN for the
        motor), ``torque_Nm, current_density_A_per_m2, B_g_T, copper_loss_W, saturated``.
    """
    parts = []
    for m in motors:
        tau = np.linspace(m.torque_capability_Nm / points, m.torque_capability_Nm, points)
        parts.append(pd.DataFrame({
            "motor": m.name, "machine": "motor", "flexibility_rad": math.nan, "torque_Nm": tau,
            "current_density_A_per_m2": m.current_density_for_torque(tau), "B_g_T": m.B_g1_T,
            "copper_loss_W": m.copper_loss(tau, resistivity_ohm_m), "saturated": False}))
        for th in flexibilities_rad:
            act = equal_volume_actuator(m, th)
            b = act.flux_density_for_torque(tau)
            parts.append(pd.DataFrame({
                "motor": m.name, "machine": "actuator", "flexibility_rad": act.flexibility_rad,
                "torque_Nm": tau, "current_density_A_per_m2": act.current_density_for_torque(tau),
                "B_g_T": b, "copper_loss_W": act.copper_loss(tau, resistivity_ohm_m),
                "saturated": b > saturation_T}))
    return pd.concat(parts, ignore_index=True)


def gear_ratio_to_match(motor: Motor, torque_Nm: float) -> float:
    """Gear ratio that gives ``motor`` a joint torque at its torque capability (ideal gear).

    Parameters
    ----------
    motor : Motor
        The motor.
    torque_Nm : float
        Joint torque to reach [N m].

    Returns
    -------
    float
        Gear ratio G [1].
    """
    return torque_Nm / motor.torque_capability_Nm


def acceleration_curves(motors: Sequence[Motor], reference: Actuator, resistivity_ohm_m: float,
                        points: int = 60) -> pd.DataFrame:
    """Fig 7 data: joint acceleration vs copper loss.

    Up to the reference design's torque at 0 deg, each motor geared to match it (eq 10),
    the actuator direct (eq 11).

    Parameters
    ----------
    motors : sequence of Motor
        The motors.
    reference : Actuator
        Reference design (needs ``torque_at_0_Nm`` and ``inertia_kgm2``).
    resistivity_ohm_m : float
        Copper resistivity [ohm m].
    points : int
        Torque points per curve.

    Returns
    -------
    DataFrame
        Columns ``machine, name, gear_ratio, torque_Nm`` (joint side), ``shaft_torque_Nm,
        copper_loss_W, acceleration_rad_per_s2``.
    """
    if reference.torque_at_0_Nm is None or reference.inertia_kgm2 is None:
        raise ConfigError(f"reference_design: {reference.name} needs torque_at_0_Nm and "
                          "inertia_kgm2")
    t_ref = reference.torque_at_0_Nm
    tau = np.linspace(t_ref / points, t_ref, points)
    parts = [pd.DataFrame({
        "machine": "actuator", "name": reference.name, "gear_ratio": 1.0, "torque_Nm": tau,
        "shaft_torque_Nm": tau, "copper_loss_W": reference.copper_loss(tau, resistivity_ohm_m),
        "acceleration_rad_per_s2": direct_acceleration(tau, reference.inertia_kgm2)})]
    for m in motors:
        G = gear_ratio_to_match(m, t_ref)
        parts.append(pd.DataFrame({
            "machine": "motor", "name": m.name, "gear_ratio": G, "torque_Nm": tau,
            "shaft_torque_Nm": tau / G, "copper_loss_W": m.copper_loss(tau / G, resistivity_ohm_m),
            "acceleration_rad_per_s2": geared_acceleration(tau, G, m.rotor_inertia_kgm2)}))
    return pd.concat(parts, ignore_index=True)


def design_table(designs: Sequence[Actuator], resistivity_ohm_m: float,
                 saturation_T: float = math.inf) -> pd.DataFrame:
    """Table I with derived columns.

    Limb width a (from the torque and the normal stress), g_nom (eq 5), G_a (eq 9), the gap
    flux density the stress needs (eq 7), ampere-turns (eq 4), the coil current density
    (eq 6), eq 9's torque at that B_g J_coil (equals the row's torque), the copper loss at
    that torque and the specific torque.

    Parameters
    ----------
    designs : sequence of Actuator
        The designs.
    resistivity_ohm_m : float
        Copper resistivity [ohm m].
    saturation_T : float
        Flux density [T] above which a row is flagged ``above_saturation``.

    Returns
    -------
    DataFrame
        One row per design, SI units in the column names.
    """
    rows = []
    for d in designs:
        tau = d.torque_at_0_Nm
        row = {"design": d.name, "flexibility_rad": d.flexibility_rad, "length_m": d.length_m,
               "depth_m": d.depth_m, "torque_at_0_Nm": tau,
               "normal_stress_at_0_Pa": d.normal_stress_at_0_Pa, "limb_m": d.limb_m,
               "limb_ratio": d.limb_ratio, "gap_m": d.gap_m, "moment_arm_m": d.moment_arm_m,
               "G_a": d.G_a}
        if tau is not None:
            ni = float(d.ampere_turns_for_torque(tau))
            b = float(gap_flux_density(ni, d.gap_m))
            j = float(coil_current_density(ni, d.length_m, d.limb_m, d.fill_factor))
            row |= {"B_g_T": b, "ampere_turns_A": ni, "current_density_A_per_m2": j,
                    "torque_eq9_Nm": float(d.torque(b * j)),
                    "copper_loss_W": float(d.copper_loss(tau, resistivity_ohm_m)),
                    "specific_torque_Nm_per_kg": tau / d.mass_kg if d.mass_kg else math.nan,
                    "above_saturation": b > saturation_T}
        rows.append(row)
    return pd.DataFrame(rows)


def motor_table(motors: Sequence[Motor], reference: Actuator | None,
                resistivity_ohm_m: float) -> pd.DataFrame:
    """Derived motor columns.

    D_is/D_os, G_m, torque capability (eq 3 at J_s), average air-gap shear stress, volume,
    copper loss at the capability, gear ratio to the reference design's torque at 0 deg and
    the typical (not datasheet) columns.

    Parameters
    ----------
    motors : sequence of Motor
        The motors.
    reference : Actuator or None
        Reference design (for the gear ratio; NaN without it).
    resistivity_ohm_m : float
        Copper resistivity [ohm m].

    Returns
    -------
    DataFrame
        One row per motor, SI units in the column names.
    """
    rows = []
    for m in motors:
        rows.append({
            "motor": m.name, "diameter_ratio": m.diameter_ratio, "G_m": m.G_m,
            "sizing_m4": m.sizing_m4, "volume_m3": m.volume_m3,
            "torque_capability_Nm": m.torque_capability_Nm, "shear_stress_Pa": m.shear_stress_Pa,
            "copper_loss_at_capability_W": float(m.copper_loss(m.torque_capability_Nm,
                                                               resistivity_ohm_m)),
            "gear_ratio_to_reference": (gear_ratio_to_match(m, reference.torque_at_0_Nm)
                                        if reference and reference.torque_at_0_Nm else math.nan),
            "typical_columns": " ".join(m.typical)})
    return pd.DataFrame(rows)
