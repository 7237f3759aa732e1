"""Section II sizing analysis: the gearless normal-stress actuator against geared motors.

The paper's first argument (Section II, eq 1-11, Table I, Figs 5-7): a conventional
motor works on the air-gap *shear* stress (eq 1), the actuator on the *normal* stress
(eq 2), which grows as the gap, and so the angular flexibility theta_f, shrinks. This
module holds those sizing equations and the three comparisons:

* Fig 5, torque capability vs theta_f for the actuator against each motor at equal
  volume and equal B J, and the crossover theta_f below which the actuator wins
  (:func:`find_crossover`);
* Fig 6, copper loss vs torque at equal volume (:func:`copper_loss_curves`);
* Fig 7, acceleration vs copper loss with each motor geared to the reference design's
  torque at 0 deg (P5, gear inertia and efficiency ignored; :func:`acceleration_curves`).

"Equal volume" is built in two ways (``basis``):

``envelope`` (default)
    the actuator takes the motor's outer diameter as its length and the stack length as
    its depth, L = D_os, D = l_s, with height H = pi D_os / 4 so that L H D equals the
    stator volume pi D_os^2 l_s / 4; its limb ratio is the G_a optimum a/L = 0.136. Then
    eq 3 and eq 9 share the sizing term, D L^3 = D_os^3 l_s, and with equal k_cu B J the
    comparison is G_a(theta_f) against G_m: the crossover does not depend on the size.
``scaled``
    the reference design of Table I (P5) scaled uniformly to the stator volume.

The actuator of an equal-volume comparison takes the motor's fill factor k_cu (equal
k_cu B J); Table I and Fig 7 use the fill factor of ``data/design.toml`` (assumed).

Shipped data: ``data/table1.csv`` (Table I, sourced), ``data/motors.csv`` (typical
brushless robot-joint motor classes: *typical values, not datasheet values*) and
``data/design.toml`` (assumptions). SI units and radians throughout; degrees appear only
in printed summaries and plot axes, and say so.

Result with the shipped data. With the typical motors of ``data/motors.csv`` (G_m =
0.039-0.041) the crossover in the envelope basis is theta_f = 41.5-43.8 deg, three times the
paper's 14 deg; at 14 deg the actuator still gives 3.0-3.2 times the motor's torque, and at
P1's 9 deg 4.7-4.9 times, so the paper's claim (the actuator wins below 14 deg) holds, but
our crossover is higher. In this basis the crossover depends only on G_m,
tan(theta_f/4) = 0.0601 / (8 G_m), and 14 deg needs G_m = 0.123. Eq 3 cannot reach that
with our slot-area reading of a_r, b_r: even without teeth or yoke and with eta cos phi = 1,
G_m <= 0.107 (crossover >= 16 deg). The paper prints neither its motor inputs (D_is/D_os,
a_r, b_r, k_cu, B_g1 J_s) nor how it equated the volumes, so the difference is in those
inputs. Two cautions: near the crossover the gap is wider than the limb (g_nom/a = 1.4;
g_nom = a at 30.9 deg), where eq 4 ignores fringing and overstates the actuator, so the true
crossover is lower than eq 9 says. The ``scaled`` basis (P5 proportions at the motor's
volume) gives 144-158 deg, and no crossover for the servo, because P5's long, flat shape has
the larger moment arm; at those angles eq 4 means nothing.

Two relations are reconstructions, not printed in the paper, and say so where used:
the slot area implied by eq 3's bracket (:func:`slot_constants`) and the mean turn length
of the actuator coil (:attr:`Actuator.mean_turn_m`).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import ConfigError, DataError
from .io import read_toml
from .params import data_path

#: Vacuum permeability [H/m] (CODATA 2018).
MU0 = 1.25663706212e-6

DEFAULT_DESIGNS = "table1.csv"
DEFAULT_MOTORS = "motors.csv"
DEFAULT_SETTINGS = "design.toml"
BASES = ("envelope", "scaled")


# ---------------------------------------------------------------------------------------
# validation helpers (one-line errors naming the field)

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


# ---------------------------------------------------------------------------------------
# stresses (eq 1-2)

def shear_stress(b_normal_T, b_tangential_T):
    """Maxwell shear stress f_t = B_n B_t / mu0 (eq 1).

    Parameters
    ----------
    b_normal_T, b_tangential_T : array_like
        Normal and tangential air-gap flux density [T].

    Returns
    -------
    ndarray or float
        Shear stress [Pa].
    """
    return np.asarray(b_normal_T) * np.asarray(b_tangential_T) / MU0


def normal_stress(b_normal_T, b_tangential_T=0.0):
    """Maxwell normal stress f_n = (B_n^2 - B_t^2) / (2 mu0) [Pa] (eq 2); with B_t = 0
    this is the actuator's stress B_g^2 / (2 mu0) (left side of eq 7)."""
    bn = np.asarray(b_normal_T, dtype=float)
    bt = np.asarray(b_tangential_T, dtype=float)
    return (bn**2 - bt**2) / (2 * MU0)


def flux_density_for_stress(stress_Pa):
    """Gap flux density [T] that gives the normal stress ``stress_Pa`` with B_t = 0
    (eq 2 / eq 7 solved for B_g)."""
    return np.sqrt(2 * MU0 * np.asarray(stress_Pa, dtype=float))


# ---------------------------------------------------------------------------------------
# conventional motor (eq 3)

def slot_constants(gap_to_tooth: float, gap_to_yoke: float, pole_pairs: float):
    """Constants a_r, b_r of eq 3 from the flux-density ratios (reconstruction).

    Eq 3's prefactor sqrt(2) pi / 16 is what the air-gap shear of a sinusoidal machine,
    sigma = B_g1 A_rms / sqrt(2) with electric loading A_rms = J_s k_cu A_slot / (pi D_is),
    gives when the slot area is the stator annulus inside the yoke less parallel teeth:

        A_slot = pi/4 [(D_os - 2 h_y)^2 - D_is^2] - k_t pi D_is h_s,
        h_y = B_g1 D_is / (2 p B_y) (the yoke carries half the pole flux),
        h_s = (D_os - 2 h_y - D_is) / 2,  k_t = B_g1 / B_t (tooth share of the bore).

    Then the bracket of eq 3 is x A_slot / (pi D_os^2 / 4) with x = D_is / D_os and

        b_r = c + k_t,  a_r = c^2 - 1 + 2 k_t (1 + c),  c = B_g1 / (p B_y).

    Parameters
    ----------
    gap_to_tooth : float
        B_g1 / B_tooth, peak tooth flux density ratio (0, 1).
    gap_to_yoke : float
        B_g1 / B_yoke (> 0).
    pole_pairs : float
        Number of pole pairs p (> 0).

    Returns
    -------
    (a_r, b_r) : tuple of float
    """
    k = _number("gap_to_tooth", gap_to_tooth)
    if not 0 <= k < 1:
        raise ConfigError(f"gap_to_tooth: must lie in [0, 1), got {k:g}")
    c = _positive("gap_to_yoke", gap_to_yoke) / _positive("pole_pairs", pole_pairs)
    return c * c - 1 + 2 * k * (1 + c), c + k


def motor_bracket(diameter_ratio, a_r, b_r):
    """Bracket of G_m in eq 3: a_r x^3 - 2 b_r x^2 + x with x = D_is / D_os."""
    x = np.asarray(diameter_ratio, dtype=float)
    return a_r * x**3 - 2 * b_r * x**2 + x


def motor_torque_coefficient(diameter_ratio, efficiency, power_factor, a_r, b_r):
    """Motor torque coefficient G_m of eq 3 (dimensionless)."""
    return (math.sqrt(2) * math.pi / 16 * efficiency * power_factor
            * motor_bracket(diameter_ratio, a_r, b_r))


def motor_torque(G_m, fill_factor, outer_diameter_m, stack_length_m, B_g1_T, J_s_A_per_m2):
    """Torque capability of a conventional motor [N m] (eq 3):
    tau_m = G_m k_cu (D_os^3 l_s) (B_g1 J_s)."""
    return (G_m * fill_factor * outer_diameter_m**3 * stack_length_m
            * B_g1_T * np.asarray(J_s_A_per_m2, dtype=float))


# ---------------------------------------------------------------------------------------
# gearless actuator (eq 4-9)

def gap_flux_density(ampere_turns_A, gap_m):
    """Air-gap flux density B_g = mu0 N I / g_nom [T], core reluctance neglected (eq 4)."""
    return MU0 * np.asarray(ampere_turns_A, dtype=float) / gap_m


def nominal_gap(length_m, flexibility_rad):
    """Nominal air gap g_nom = L tan(theta_f / 4) [m] (eq 5)."""
    return length_m * np.tan(_flex_array(flexibility_rad) / 4)


def coil_current_density(ampere_turns_A, length_m, limb_m, fill_factor):
    """Effective coil current density J_coil = 2 N I / (k_cu (L - 3a)(L - a)) [A/m^2]
    (eq 6)."""
    return (2 * np.asarray(ampere_turns_A, dtype=float)
            / (fill_factor * (length_m - 3 * limb_m) * (length_m - limb_m)))


def actuator_stress_bj(length_m, limb_m, flexibility_rad, fill_factor, bj_N_per_m3):
    """Normal stress of the actuator in terms of B_g J_coil [Pa] (right side of eq 7):
    k_cu (L - 3a)(L - a) / (4 L tan(theta_f/4)) B_g J_coil."""
    return (fill_factor * (length_m - 3 * limb_m) * (length_m - limb_m)
            / (4 * nominal_gap(length_m, flexibility_rad)) * bj_N_per_m3)


def moment_arm(length_m, limb_m):
    """Moment arm of the pole force r = (L - a) / 2 [m] (eq 8)."""
    return (length_m - limb_m) / 2


def limb_bracket(limb_ratio):
    """Bracket of G_a in eq 9: (a/L)(1 - 3a/L)(1 - a/L)^2."""
    x = np.asarray(limb_ratio, dtype=float)
    return x * (1 - 3 * x) * (1 - x) ** 2


def optimal_limb_ratio() -> float:
    """a/L that maximises the G_a bracket: the root (9 - sqrt 33)/24 = 0.1356 of its
    derivative 1 - 10x + 21x^2 - 12x^3 = (x - 1)(1 - 9x + 12x^2) inside (0, 1/3)."""
    return (9 - math.sqrt(33)) / 24


def actuator_torque_coefficient(limb_ratio, flexibility_rad):
    """Actuator torque coefficient G_a of eq 9 (dimensionless)."""
    return limb_bracket(limb_ratio) / (8 * np.tan(_flex_array(flexibility_rad) / 4))


def actuator_torque(length_m, depth_m, limb_m, flexibility_rad, fill_factor, bj_N_per_m3):
    """Torque capability of the actuator [N m] (eq 9):
    tau_a = G_a k_cu (D L^3) (B_g J_coil)."""
    G_a = actuator_torque_coefficient(limb_m / length_m, flexibility_rad)
    return G_a * fill_factor * depth_m * length_m**3 * np.asarray(bj_N_per_m3, dtype=float)


def limb_from_torque(length_m, depth_m, torque_Nm, stress_Pa) -> float:
    """Limb width a [m] for which a pole of area a D at the arm (L - a)/2 carries the
    torque at the normal stress, tau = f a D (L - a) / 2 (eq 7-9); smaller root."""
    disc = length_m**2 - 8 * torque_Nm / (stress_Pa * depth_m)
    if disc < 0:
        raise ConfigError(
            f"torque_at_0_Nm / normal_stress_at_0_Pa: {torque_Nm:g} N m at {stress_Pa:g} Pa "
            f"needs a D (L - a)/2 = {torque_Nm / stress_Pa:g} m^3, more than the "
            f"L^2 D / 8 = {length_m**2 * depth_m / 8:g} m^3 any limb width gives")
    return (length_m - math.sqrt(disc)) / 2


# ---------------------------------------------------------------------------------------
# acceleration (eq 10-11) and copper loss

def geared_acceleration(torque_Nm, gear_ratio, rotor_inertia_kgm2):
    """Joint acceleration of a geared motor [rad/s^2] from tau = G^2 J_motor theta_dd
    (eq 10): the rotor inertia reflected through the gear, G^2 J_motor, is the only
    inertia (gear inertia, friction and efficiency ignored as in the paper); ``torque_Nm``
    is the joint-side torque."""
    return np.asarray(torque_Nm, dtype=float) / (gear_ratio**2 * rotor_inertia_kgm2)


def direct_acceleration(torque_Nm, inertia_kgm2):
    """Joint acceleration of the gearless actuator [rad/s^2], tau = J theta_dd (eq 11)."""
    return np.asarray(torque_Nm, dtype=float) / inertia_kgm2


def copper_loss(current_density_A_per_m2, copper_volume_m3, resistivity_ohm_m):
    """Copper loss P = rho J^2 V_cu [W] of a winding of copper volume V_cu carrying the
    (RMS) current density J in its conductors."""
    return resistivity_ohm_m * np.asarray(current_density_A_per_m2, dtype=float) ** 2 \
        * copper_volume_m3


# ---------------------------------------------------------------------------------------
# machines

@dataclass(frozen=True)
class Motor:
    """A conventional (inner-rotor, slotted) brushless motor, the inputs of eq 3 and eq 10.

    Parameters
    ----------
    name : str
    outer_diameter_m, inner_diameter_m, stack_length_m : float
        Stator outer and inner (bore) diameter D_os, D_is and stack length l_s [m].
    B_g1_T : float
        Peak fundamental air-gap flux density [T].
    J_s_A_per_m2 : float
        Continuous (RMS) slot current density [A/m^2].
    fill_factor, efficiency, power_factor : float
        k_cu, eta, cos phi, each in (0, 1].
    a_r, b_r : float
        Slot constants of eq 3 (see :func:`slot_constants`).
    rotor_inertia_kgm2 : float
        Rotor inertia [kg m^2] (eq 10).
    end_turn_factor : float
        Mean turn length / (2 l_s) >= 1: conductor length including end turns over the
        active length (copper volume for the loss).
    typical : tuple of str
        Names of the fields whose values are typical rather than datasheet values.
    note : str
    """

    name: str
    outer_diameter_m: float
    inner_diameter_m: float
    stack_length_m: float
    B_g1_T: float
    J_s_A_per_m2: float
    fill_factor: float
    efficiency: float
    power_factor: float
    a_r: float
    b_r: float
    rotor_inertia_kgm2: float
    end_turn_factor: float = 1.0
    typical: tuple[str, ...] = ()
    note: str = ""

    def __post_init__(self):
        for f in ("outer_diameter_m", "inner_diameter_m", "stack_length_m", "B_g1_T",
                  "J_s_A_per_m2", "rotor_inertia_kgm2"):
            object.__setattr__(self, f, _positive(f, getattr(self, f)))
        for f in ("fill_factor", "efficiency", "power_factor"):
            object.__setattr__(self, f, _fraction(f, getattr(self, f)))
        for f in ("a_r", "b_r"):
            object.__setattr__(self, f, _number(f, getattr(self, f)))
        object.__setattr__(self, "end_turn_factor",
                           _number("end_turn_factor", self.end_turn_factor))
        if self.end_turn_factor < 1:
            raise ConfigError(f"end_turn_factor: must be >= 1, got {self.end_turn_factor:g}")
        if self.inner_diameter_m >= self.outer_diameter_m:
            raise ConfigError(f"inner_diameter_m: D_is = {self.inner_diameter_m:g} m must be "
                              f"< outer_diameter_m = {self.outer_diameter_m:g} m")
        if self.bracket <= 0:
            raise ConfigError(f"a_r, b_r: eq 3 bracket a_r x^3 - 2 b_r x^2 + x = "
                              f"{self.bracket:.3g} <= 0 at x = D_is/D_os = "
                              f"{self.diameter_ratio:.3g} (no slot area)")
        names = {f.name for f in fields(self)}
        bad = [t for t in self.typical if t not in names]
        if bad:
            raise ConfigError(f"typical_columns: unknown column {bad[0]!r}")

    @property
    def diameter_ratio(self) -> float:
        """x = D_is / D_os."""
        return self.inner_diameter_m / self.outer_diameter_m

    @property
    def bracket(self) -> float:
        return float(motor_bracket(self.diameter_ratio, self.a_r, self.b_r))

    @property
    def G_m(self) -> float:
        """Motor torque coefficient of eq 3."""
        return float(motor_torque_coefficient(self.diameter_ratio, self.efficiency,
                                              self.power_factor, self.a_r, self.b_r))

    @property
    def sizing_m4(self) -> float:
        """Sizing term D_os^3 l_s of eq 3 [m^4]."""
        return self.outer_diameter_m**3 * self.stack_length_m

    @property
    def volume_m3(self) -> float:
        """Stator volume pi D_os^2 l_s / 4 [m^3]."""
        return math.pi / 4 * self.outer_diameter_m**2 * self.stack_length_m

    @property
    def bj_N_per_m3(self) -> float:
        """B_g1 J_s [T A/m^2 = N/m^3]."""
        return self.B_g1_T * self.J_s_A_per_m2

    @property
    def slot_area_m2(self) -> float:
        """Total slot area implied by eq 3's bracket (reconstruction, :func:`slot_constants`):
        A_slot = (pi D_os^2 / 4) bracket / x."""
        return math.pi / 4 * self.outer_diameter_m**2 * self.bracket / self.diameter_ratio

    @property
    def copper_volume_m3(self) -> float:
        """k_cu A_slot l_s (end-turn factor included) [m^3]."""
        return (self.fill_factor * self.slot_area_m2 * self.stack_length_m
                * self.end_turn_factor)

    def torque(self, current_density_A_per_m2):
        """Torque [N m] at a slot current density (eq 3)."""
        return motor_torque(self.G_m, self.fill_factor, self.outer_diameter_m,
                            self.stack_length_m, self.B_g1_T, current_density_A_per_m2)

    @property
    def torque_capability_Nm(self) -> float:
        """Continuous torque capability: eq 3 at J_s."""
        return float(self.torque(self.J_s_A_per_m2))

    def current_density_for_torque(self, torque_Nm):
        """Slot current density [A/m^2] for a shaft torque (eq 3 solved for J_s)."""
        return np.asarray(torque_Nm, dtype=float) / float(self.torque(1.0))

    def copper_loss(self, torque_Nm, resistivity_ohm_m):
        """Copper loss [W] at a shaft torque."""
        return copper_loss(self.current_density_for_torque(torque_Nm), self.copper_volume_m3,
                           resistivity_ohm_m)

    @property
    def shear_stress_Pa(self) -> float:
        """Average air-gap shear stress at the torque capability,
        tau / (pi D_is l_s D_is / 2) [Pa]."""
        return 2 * self.torque_capability_Nm / (math.pi * self.inner_diameter_m**2
                                                * self.stack_length_m)

    def __str__(self):
        src = "typical values" if self.typical else "datasheet values"
        return (f"Motor {self.name}: D_os {self.outer_diameter_m * 1e3:.1f} mm x l_s "
                f"{self.stack_length_m * 1e3:.1f} mm, G_m {self.G_m:.4f}, "
                f"{self.torque_capability_Nm:.3g} N m at {self.J_s_A_per_m2 / 1e6:.3g} A/mm^2 "
                f"({src})")


@dataclass(frozen=True)
class Actuator:
    """A gearless normal-stress actuator module (Table I geometry, eq 4-9).

    Parameters
    ----------
    name : str
    length_m, height_m, depth_m : float
        Module length L, height H and depth D [m].
    limb_m : float
        Core limb width a [m], 0 < a < L/3.
    flexibility_rad : float
        Angular flexibility theta_f [rad] in (0, pi); the joint range is +-theta_f/2.
    fill_factor : float
        Copper fill factor k_cu of the coil window.
    mass_kg, inertia_kgm2 : float or None
        Module mass and inertia about the joint (eq 11).
    torque_at_0_Nm, normal_stress_at_0_Pa : float or None
        The design's torque and normal stress at 0 deg (Table I), if known.
    """

    name: str
    length_m: float
    height_m: float
    depth_m: float
    limb_m: float
    flexibility_rad: float
    fill_factor: float
    mass_kg: float | None = None
    inertia_kgm2: float | None = None
    torque_at_0_Nm: float | None = None
    normal_stress_at_0_Pa: float | None = None

    def __post_init__(self):
        for f in ("length_m", "height_m", "depth_m"):
            object.__setattr__(self, f, _positive(f, getattr(self, f)))
        object.__setattr__(self, "limb_m", _limb(self.length_m, self.limb_m))
        object.__setattr__(self, "flexibility_rad",
                           _flexibility("flexibility_rad", self.flexibility_rad))
        object.__setattr__(self, "fill_factor", _fraction("fill_factor", self.fill_factor))
        for f in ("mass_kg", "inertia_kgm2", "torque_at_0_Nm", "normal_stress_at_0_Pa"):
            if getattr(self, f) is not None:
                object.__setattr__(self, f, _positive(f, getattr(self, f)))

    @classmethod
    def from_table(cls, name: str, length_m, height_m, depth_m, flexibility_rad,
                   torque_at_0_Nm, normal_stress_at_0_Pa, fill_factor, mass_kg=None,
                   inertia_kgm2=None, limb_m=None) -> Actuator:
        """A Table I row; the limb width comes from the torque and the normal stress
        (:func:`limb_from_torque`) unless ``limb_m`` is given."""
        L, D = _positive("length_m", length_m), _positive("depth_m", depth_m)
        tau = _positive("torque_at_0_Nm", torque_at_0_Nm)
        if limb_m is None:
            f = _positive("normal_stress_at_0_Pa", normal_stress_at_0_Pa)
            limb_m = limb_from_torque(L, D, tau, f)
        return cls(name, L, height_m, D, limb_m, flexibility_rad, fill_factor, mass_kg,
                   inertia_kgm2, tau, normal_stress_at_0_Pa)

    def with_flexibility(self, flexibility_rad: float) -> Actuator:
        """The same core with another angular flexibility (gap, eq 5)."""
        return replace(self, flexibility_rad=flexibility_rad)

    @property
    def limb_ratio(self) -> float:
        """a / L."""
        return self.limb_m / self.length_m

    @property
    def gap_m(self) -> float:
        """Nominal gap g_nom (eq 5)."""
        return float(nominal_gap(self.length_m, self.flexibility_rad))

    @property
    def moment_arm_m(self) -> float:
        """r = (L - a) / 2 (eq 8)."""
        return moment_arm(self.length_m, self.limb_m)

    @property
    def pole_area_m2(self) -> float:
        """Force-producing area A_c = a D."""
        return self.limb_m * self.depth_m

    @property
    def G_a(self) -> float:
        """Actuator torque coefficient of eq 9."""
        return float(actuator_torque_coefficient(self.limb_ratio, self.flexibility_rad))

    @property
    def sizing_m4(self) -> float:
        """Sizing term D L^3 of eq 9 [m^4]."""
        return self.depth_m * self.length_m**3

    @property
    def volume_m3(self) -> float:
        """L H D [m^3]."""
        return self.length_m * self.height_m * self.depth_m

    @property
    def copper_area_m2(self) -> float:
        """Copper cross-section that carries N I, k_cu (L - 3a)(L - a) / 2 (from eq 6)."""
        return self.fill_factor * (self.length_m - 3 * self.limb_m) \
            * (self.length_m - self.limb_m) / 2

    @property
    def mean_turn_m(self) -> float:
        """Mean turn length of the coil (assumed): wound on a limb of cross-section a x D
        with a build of half the window width (L - 3a)/2, 2 (a + D) + pi (L - 3a) / 2."""
        return 2 * (self.limb_m + self.depth_m) + math.pi * (self.length_m - 3 * self.limb_m) / 2

    @property
    def copper_volume_m3(self) -> float:
        """Copper volume of the active coil, copper area x mean turn length [m^3]."""
        return self.copper_area_m2 * self.mean_turn_m

    def torque(self, bj_N_per_m3):
        """Torque capability [N m] at the product B_g J_coil (eq 9)."""
        return actuator_torque(self.length_m, self.depth_m, self.limb_m, self.flexibility_rad,
                               self.fill_factor, bj_N_per_m3)

    def ampere_turns_for_bj(self, bj_N_per_m3):
        """N I [A] at which B_g J_coil (eq 4 times eq 6) equals ``bj_N_per_m3``."""
        bj = np.asarray(bj_N_per_m3, dtype=float)
        per_ni2 = float(gap_flux_density(1.0, self.gap_m)
                        * coil_current_density(1.0, self.length_m, self.limb_m,
                                               self.fill_factor))
        return np.sqrt(bj / per_ni2)

    def torque_from_ampere_turns(self, ampere_turns_A):
        """Pole force times moment arm [N m] at N I (eq 4, eq 2/7 and eq 8)."""
        b = gap_flux_density(ampere_turns_A, self.gap_m)
        return normal_stress(b) * self.pole_area_m2 * self.moment_arm_m

    def ampere_turns_for_torque(self, torque_Nm):
        """N I [A] for a torque (eq 8, eq 7 and eq 4 solved in turn)."""
        stress = np.asarray(torque_Nm, dtype=float) / (self.pole_area_m2 * self.moment_arm_m)
        return flux_density_for_stress(stress) * self.gap_m / MU0

    def flux_density_for_torque(self, torque_Nm):
        """Gap flux density B_g [T] the torque needs."""
        return gap_flux_density(self.ampere_turns_for_torque(torque_Nm), self.gap_m)

    def current_density_for_torque(self, torque_Nm):
        """Coil current density J_coil [A/m^2] for a torque (eq 6)."""
        return coil_current_density(self.ampere_turns_for_torque(torque_Nm), self.length_m,
                                    self.limb_m, self.fill_factor)

    def copper_loss(self, torque_Nm, resistivity_ohm_m):
        """Copper loss [W] of the active coil at a torque; linear in the torque because
        the reluctance torque goes with the square of the current."""
        return copper_loss(self.current_density_for_torque(torque_Nm), self.copper_volume_m3,
                           resistivity_ohm_m)

    def __str__(self):
        return (f"Actuator {self.name}: L {self.length_m * 1e3:.1f} x D "
                f"{self.depth_m * 1e3:.1f} mm, a {self.limb_m * 1e3:.2f} mm "
                f"(a/L {self.limb_ratio:.3f}), theta_f {math.degrees(self.flexibility_rad):.2f} "
                f"deg, g_nom {self.gap_m * 1e3:.3f} mm, G_a {self.G_a:.4f}")


def equal_volume_actuator(motor: Motor, flexibility_rad: float, basis: str = "envelope",
                          reference: Actuator | None = None) -> Actuator:
    """The actuator of the same volume as ``motor`` (see the module docstring for the two
    bases); it takes the motor's fill factor."""
    if basis == "envelope":
        L = motor.outer_diameter_m
        return Actuator(f"envelope of {motor.name}", L, math.pi / 4 * L, motor.stack_length_m,
                        optimal_limb_ratio() * L, flexibility_rad, motor.fill_factor)
    if basis == "scaled":
        if reference is None:
            raise ConfigError("reference_design: the scaled basis needs a reference design")
        s = (motor.volume_m3 / reference.volume_m3) ** (1 / 3)
        return Actuator(f"{reference.name} scaled to {motor.name}", s * reference.length_m,
                        s * reference.height_m, s * reference.depth_m, s * reference.limb_m,
                        flexibility_rad, motor.fill_factor, None, None)
    raise ConfigError(f"basis: expected one of {', '.join(BASES)}, got {basis!r}")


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
    """Fig 5 data: per motor and theta_f, the equal-volume actuator's torque capability
    at the motor's k_cu B_g1 J_s and the motor's (eq 3).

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

    ``flexibility_rad`` is NaN when the curves do not cross in the searched range."""

    motor: str
    flexibility_rad: float
    motor_torque_Nm: float
    G_m: float
    actuator_B_g_T: float
    gap_to_limb: float
    crossings: int

    @property
    def flexibility_deg(self) -> float:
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
    """Crossover angular flexibility per motor (Fig 5): below it the gearless actuator of
    the same volume has the higher torque capability at equal k_cu B J.

    Angles are radians inside; :meth:`__str__` and :meth:`to_frame` add degrees."""

    basis: str
    points: tuple[CrossoverPoint, ...]
    search_rad: tuple[float, float]
    paper_rad: float = math.nan

    def __getitem__(self, motor: str) -> CrossoverPoint:
        for p in self.points:
            if p.motor == motor:
                return p
        raise KeyError(motor)

    @property
    def flexibility_rad(self) -> dict[str, float]:
        return {p.motor: p.flexibility_rad for p in self.points}

    def to_frame(self) -> pd.DataFrame:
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
    """Fig 6 data: copper loss vs torque up to each motor's torque capability, for the
    motor and for the equal-volume actuator (envelope basis) at each theta_f.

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
    """Gear ratio G that gives ``motor`` the joint torque ``torque_Nm`` at its torque
    capability (ideal gear)."""
    return torque_Nm / motor.torque_capability_Nm


def acceleration_curves(motors: Sequence[Motor], reference: Actuator, resistivity_ohm_m: float,
                        points: int = 60) -> pd.DataFrame:
    """Fig 7 data: joint acceleration vs copper loss up to the reference design's torque
    at 0 deg, each motor geared to match it (eq 10), the actuator direct (eq 11).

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
    """Table I with derived columns: limb width a (from the torque and the normal stress),
    g_nom (eq 5), G_a (eq 9), the gap flux density the stress needs (eq 7), ampere-turns
    (eq 4), the coil current density (eq 6), eq 9's torque at that B_g J_coil (equals
    the row's torque), the copper loss at that torque and the specific torque."""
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
    """Derived motor columns: D_is/D_os, G_m, torque capability (eq 3 at J_s), average
    air-gap shear stress, volume, copper loss at the capability, gear ratio to the
    reference design's torque at 0 deg and the typical (not datasheet) columns."""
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


# ---------------------------------------------------------------------------------------
# files

@dataclass(frozen=True)
class DesignSettings:
    """Assumptions and sweep settings of the analysis (``data/design.toml``)."""

    fill_factor: float
    saturation_T: float
    resistivity_ohm_m: float
    reference_design: str
    paper_crossover_rad: float
    flexibility_min_rad: float
    flexibility_max_rad: float
    flexibility_points: int
    torque_points: int
    source: str = ""


def load_settings(path: str | Path | None = None) -> DesignSettings:
    """Read the analysis settings (default: the shipped ``design.toml``)."""
    path = Path(path) if path is not None else data_path(DEFAULT_SETTINGS)
    doc = read_toml(path)

    def get(table, key, conv, kind=(int, float)):
        try:
            v = doc[table][key]
        except (KeyError, TypeError):
            raise ConfigError(f"{path}: missing [{table}] {key}") from None
        if isinstance(v, bool) or not isinstance(v, kind):
            raise ConfigError(f"{path}: [{table}] {key}: wrong type {type(v).__name__}")
        try:
            return conv(f"[{table}] {key}", v)
        except ConfigError as e:
            raise ConfigError(f"{path}: {e}") from None

    def count(name, v):
        if int(v) != v or v < 2:
            raise ConfigError(f"{name}: must be an integer >= 2, got {v!r}")
        return int(v)

    s = DesignSettings(
        fill_factor=get("actuator", "fill_factor", _fraction),
        saturation_T=get("actuator", "saturation_flux_density_T", _positive),
        resistivity_ohm_m=get("copper", "resistivity_ohm_m", _positive),
        reference_design=get("comparison", "reference_design", lambda n, v: v, str),
        paper_crossover_rad=get("comparison", "paper_crossover_rad", _flexibility),
        flexibility_min_rad=get("comparison", "flexibility_min_rad", _flexibility),
        flexibility_max_rad=get("comparison", "flexibility_max_rad", _flexibility),
        flexibility_points=get("comparison", "flexibility_points", count),
        torque_points=get("comparison", "torque_points", count),
        source=str(path))
    if s.flexibility_min_rad >= s.flexibility_max_rad:
        raise ConfigError(f"{path}: [comparison] flexibility_min_rad must be < "
                          "flexibility_max_rad")
    return s


def _read_csv(path: Path, required: Sequence[str], key: str):
    """Read a CSV as strings; return (frame, line number of each data row)."""
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    try:
        text = path.read_text()
        df = pd.read_csv(path, comment="#", skipinitialspace=True, dtype=str,
                         keep_default_na=False)
    except (UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise DataError(f"{path}: not a readable CSV ({str(e).splitlines()[0]})") from None
    df.columns = [c.strip() for c in df.columns]
    for c in required:
        if c not in df.columns:
            raise DataError(f"{path}: missing column {c!r}")
    lines = [i + 1 for i, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")][1:]
    if len(df) == 0:
        raise DataError(f"{path}: no data rows")
    if len(lines) != len(df):  # quoted newlines: fall back to data-row numbers
        lines = list(range(2, len(df) + 2))
    names = df[key].str.strip()
    for i, n in enumerate(names):
        if not n:
            raise DataError(f"{path} line {lines[i]}: empty {key!r}")
    dup = names[names.duplicated()]
    if len(dup):
        i = int(dup.index[0])
        raise DataError(f"{path} line {lines[i]}: duplicate {key} {dup.iloc[0]!r}")
    return df, lines


def _cell(path, line, name, col, raw, optional=False):
    s = str(raw).strip()
    if s == "" and optional:
        return None
    try:
        v = float(s)
    except ValueError:
        raise DataError(f"{path} line {line} ({name}), column {col}: not a number: "
                        f"{s!r}") from None
    if not math.isfinite(v):
        raise DataError(f"{path} line {line} ({name}), column {col}: must be finite, got {s!r}")
    return v


MOTOR_COLUMNS = ("outer_diameter_m", "inner_diameter_m", "stack_length_m", "B_g1_T",
                 "J_s_A_per_m2", "fill_factor", "efficiency", "power_factor", "a_r", "b_r",
                 "rotor_inertia_kgm2", "end_turn_factor")


def load_motors(path: str | Path | None = None) -> tuple[Motor, ...]:
    """Read a motor table (default: the shipped ``motors.csv``, typical values).

    Columns: ``name``, the numeric fields of :class:`Motor` (``end_turn_factor``
    optional, default 1), optional ``typical_columns`` (space-separated column names
    whose values are typical rather than datasheet, or ``all``) and ``note``. Bad cells
    raise :class:`DataError` naming the file, line, motor and column.
    """
    path = Path(path) if path is not None else data_path(DEFAULT_MOTORS)
    req = [c for c in MOTOR_COLUMNS if c != "end_turn_factor"]
    df, lines = _read_csv(path, ["name", *req], "name")
    out = []
    for i, row in df.iterrows():
        name, ln = row["name"].strip(), lines[i]
        vals = {c: _cell(path, ln, name, c, row[c]) for c in req}
        if "end_turn_factor" in df.columns:
            v = _cell(path, ln, name, "end_turn_factor", row["end_turn_factor"], optional=True)
            if v is not None:
                vals["end_turn_factor"] = v
        typ = row.get("typical_columns", "").split()
        if typ == ["all"]:
            typ = list(MOTOR_COLUMNS)
        try:
            out.append(Motor(name, **vals, typical=tuple(typ), note=row.get("note", "").strip()))
        except ConfigError as e:
            raise DataError(f"{path} line {ln} ({name}): {e}") from None
    return tuple(out)


DESIGN_COLUMNS = ("flexibility_rad", "length_m", "height_m", "depth_m", "mass_kg",
                  "inertia_kgm2", "torque_at_0_Nm")


def load_designs(path: str | Path | None = None, fill_factor: float | None = None
                 ) -> tuple[Actuator, ...]:
    """Read actuator designs (default: Table I, ``table1.csv``).

    Columns: ``design`` and ``flexibility_rad, length_m, height_m, depth_m, mass_kg,
    inertia_kgm2, torque_at_0_Nm`` plus ``normal_stress_at_0_Pa`` (the limb width is then
    derived) or ``limb_m``. ``fill_factor``: k_cu of the coils (default: the settings')."""
    path = Path(path) if path is not None else data_path(DEFAULT_DESIGNS)
    if fill_factor is None:
        fill_factor = load_settings().fill_factor
    df, lines = _read_csv(path, ["design", *DESIGN_COLUMNS], "design")
    has_stress, has_limb = "normal_stress_at_0_Pa" in df.columns, "limb_m" in df.columns
    if not (has_stress or has_limb):
        raise DataError(f"{path}: missing column 'normal_stress_at_0_Pa' (or 'limb_m')")
    out = []
    for i, row in df.iterrows():
        name, ln = row["design"].strip(), lines[i]
        vals = {c: _cell(path, ln, name, c, row[c]) for c in DESIGN_COLUMNS}
        stress = (_cell(path, ln, name, "normal_stress_at_0_Pa", row["normal_stress_at_0_Pa"],
                        optional=has_limb) if has_stress else None)
        limb = _cell(path, ln, name, "limb_m", row["limb_m"], optional=True) if has_limb else None
        if stress is None and limb is None:
            raise DataError(f"{path} line {ln} ({name}): give normal_stress_at_0_Pa or limb_m")
        try:
            out.append(Actuator.from_table(
                name, vals["length_m"], vals["height_m"], vals["depth_m"],
                vals["flexibility_rad"], vals["torque_at_0_Nm"], stress, fill_factor,
                vals["mass_kg"], vals["inertia_kgm2"], limb))
        except ConfigError as e:
            raise DataError(f"{path} line {ln} ({name}): {e}") from None
    return tuple(out)


# ---------------------------------------------------------------------------------------
# plots

def _figure(nrows=1, ncols=1, size=(7.0, 4.5)):
    from matplotlib.figure import Figure
    fig = Figure(figsize=size, layout="constrained")
    axs = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axs


def plot_fig5(curves: pd.DataFrame, crossovers: Sequence[Crossover], paper_rad: float,
              path: Path) -> None:
    """Torque capability vs theta_f (envelope basis) and the ratio for both bases."""
    fig, axs = _figure(1, 2, (12.0, 4.8))
    ax, axr = axs[0]
    colors = {}
    env = curves[curves.basis == "envelope"]
    for k, (name, g) in enumerate(env.groupby("motor", sort=False)):
        c = colors.setdefault(name, f"C{k % 10}")
        deg = np.degrees(g.flexibility_rad)
        ax.plot(deg, g.actuator_torque_Nm, color=c, label=f"actuator, envelope of {name}")
        ax.plot(deg, g.motor_torque_Nm, color=c, ls="--", label=f"motor {name}")
        sat = g.saturated.to_numpy()
        if sat.any():
            ax.plot(deg[sat], g.actuator_torque_Nm[sat], color=c, lw=4, alpha=0.25)
    styles = {"envelope": "-", "scaled": ":"}
    for basis, gb in curves.groupby("basis", sort=False):
        for name, g in gb.groupby("motor", sort=False):
            axr.plot(np.degrees(g.flexibility_rad), g.torque_ratio, color=colors.get(name, "k"),
                     ls=styles.get(basis, "-"),
                     label=f"{name} ({basis})" if basis == "envelope" else None)
    for cr in crossovers:
        for p in cr.points:
            if math.isfinite(p.flexibility_rad):
                axr.plot(p.flexibility_deg, 1.0, "o", color=colors.get(p.motor, "k"),
                         mfc="none" if cr.basis == "scaled" else None)
    wide = env.flexibility_rad[env.gap_to_limb >= 1]
    for a in (ax, axr):
        if len(wide):
            a.axvspan(math.degrees(wide.min()), math.degrees(env.flexibility_rad.max()),
                      color="0.9", zorder=0)
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel("angular flexibility theta_f [deg]")
        a.axvline(math.degrees(paper_rad), color="0.5", lw=0.8)
        a.grid(True, which="both", alpha=0.3)
    axr.axhline(1.0, color="k", lw=0.8)
    axr.text(math.degrees(paper_rad), axr.get_ylim()[0], " paper 14 deg", color="0.4",
             va="bottom", fontsize=8)
    ax.set_ylabel("torque capability [N m]")
    axr.set_ylabel("actuator / motor torque")
    ax.set_title("Fig 5: equal volume, equal k_cu B J, envelope basis (thick: B_g above "
                 "saturation; grey: g_nom > a)", fontsize=8)
    axr.set_title("ratio, solid: envelope basis, dotted: scaled reference design; "
                  "markers: crossover", fontsize=8)
    ax.legend(fontsize=6, ncol=2)
    axr.legend(fontsize=7)
    fig.savefig(path, dpi=120)


def plot_fig6(curves: pd.DataFrame, path: Path) -> None:
    """Copper loss vs torque, one panel per motor."""
    names = list(dict.fromkeys(curves.motor))
    ncols = min(3, len(names))
    nrows = -(-len(names) // ncols)
    fig, axs = _figure(nrows, ncols, (4.2 * ncols, 3.4 * nrows))
    for k, name in enumerate(names):
        ax = axs[k // ncols][k % ncols]
        g = curves[curves.motor == name]
        mo = g[g.machine == "motor"]
        ax.plot(mo.torque_Nm, mo.copper_loss_W, "k--", label="motor")
        for j, (th, ga) in enumerate(g[g.machine == "actuator"].groupby("flexibility_rad")):
            ax.plot(ga.torque_Nm, ga.copper_loss_W, color=f"C{j}",
                    label=f"actuator, theta_f {math.degrees(th):.0f} deg")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("torque [N m]")
        ax.set_ylabel("copper loss [W]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    for k in range(len(names), nrows * ncols):
        axs[k // ncols][k % ncols].set_visible(False)
    fig.suptitle("Fig 6: copper loss vs torque at equal volume (envelope basis)", fontsize=10)
    fig.savefig(path, dpi=120)


def plot_fig7(curves: pd.DataFrame, path: Path) -> None:
    """Acceleration vs copper loss for the reference design's torque."""
    fig, axs = _figure(1, 1, (7.0, 4.8))
    ax = axs[0][0]
    for k, (name, g) in enumerate(curves.groupby("name", sort=False)):
        act = g.machine.iloc[0] == "actuator"
        lab = (f"actuator {name} (gearless)" if act
               else f"{name}, gear ratio {g.gear_ratio.iloc[0]:.1f}")
        ax.plot(g.copper_loss_W, g.acceleration_rad_per_s2, color="k" if act else f"C{k}",
                lw=2.5 if act else 1.5, label=lab)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("copper loss [W]")
    ax.set_ylabel("joint acceleration [rad/s^2]")
    ax.set_title("Fig 7: motors geared to the reference torque at 0 deg "
                 "(gear inertia, efficiency ignored)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=120)


# ---------------------------------------------------------------------------------------
# the whole analysis

@dataclass(frozen=True)
class DesignReport:
    """What :func:`run_design` wrote and found."""

    out: Path
    files: tuple[str, ...]
    crossover: Crossover
    crossover_scaled: Crossover
    reference: str
    motors: tuple[str, ...] = field(default=())

    def __str__(self):
        return "\n".join([
            f"Section II sizing analysis: {len(self.motors)} motors against the actuator "
            f"(reference design {self.reference})",
            str(self.crossover), str(self.crossover_scaled),
            f"wrote {len(self.files)} files to {self.out}: {', '.join(self.files)}"])


def run_design(out: str | Path, motors: str | Path | None = None,
               designs: str | Path | None = None, force: bool = False,
               settings: str | Path | None = None) -> DesignReport:
    """Run the Section II analysis and write plots and one CSV per figure to ``out``.

    Files: ``table1_derived.csv``, ``motors_derived.csv``, ``fig5_torque_vs_flexibility
    .csv/.png``, ``crossover.csv``, ``fig6_copper_loss_vs_torque.csv/.png``,
    ``fig7_acceleration_vs_copper_loss.csv/.png`` and ``summary.txt``. The folder is
    written atomically and not overwritten without ``force``.
    """
    from . import io

    out = io.check_writable(out, force)
    cfg = load_settings(settings)
    mots = load_motors(motors)
    des = load_designs(designs, cfg.fill_factor)
    byname = {d.name: d for d in des}
    if cfg.reference_design not in byname:
        raise ConfigError(f"{cfg.source}: [comparison] reference_design "
                          f"{cfg.reference_design!r} is not a design of the table "
                          f"({', '.join(byname)})")
    ref = byname[cfg.reference_design]
    grid = np.geomspace(cfg.flexibility_min_rad, cfg.flexibility_max_rad, cfg.flexibility_points)
    search = (cfg.flexibility_min_rad, cfg.flexibility_max_rad)
    cross = {b: find_crossover(mots, b, ref, search, cfg.flexibility_points,
                               cfg.paper_crossover_rad) for b in BASES}
    fig5 = pd.concat([torque_curves(mots, grid, b, ref, cfg.saturation_T) for b in BASES],
                     ignore_index=True)
    flex = sorted({d.flexibility_rad for d in des})
    fig6 = copper_loss_curves(mots, flex, cfg.resistivity_ohm_m, cfg.torque_points,
                              cfg.saturation_T)
    fig7 = acceleration_curves(mots, ref, cfg.resistivity_ohm_m, cfg.torque_points)
    tables = {
        "table1_derived.csv": design_table(des, cfg.resistivity_ohm_m, cfg.saturation_T),
        "motors_derived.csv": motor_table(mots, ref, cfg.resistivity_ohm_m),
        "fig5_torque_vs_flexibility.csv": fig5,
        "crossover.csv": pd.concat([c.to_frame() for c in cross.values()], ignore_index=True),
        "fig6_copper_loss_vs_torque.csv": fig6,
        "fig7_acceleration_vs_copper_loss.csv": fig7,
    }
    with io.output_dir(out, force) as tmp:
        for name, df in tables.items():
            df.to_csv(tmp / name, index=False, float_format="%.10g")
        plot_fig5(fig5, list(cross.values()), cfg.paper_crossover_rad,
                  tmp / "fig5_torque_vs_flexibility.png")
        plot_fig6(fig6, tmp / "fig6_copper_loss_vs_torque.png")
        plot_fig7(fig7, tmp / "fig7_acceleration_vs_copper_loss.png")
        files = sorted(p.name for p in tmp.iterdir()) + ["summary.txt"]
        report = DesignReport(out, tuple(sorted(files)), cross["envelope"], cross["scaled"],
                              ref.name, tuple(m.name for m in mots))
        (tmp / "summary.txt").write_text(str(report) + "\n")
    return report


# ---------------------------------------------------------------------------------------
# command line

EPILOG = """\
examples:
  spinectl design --out sizing/                      shipped Table I and typical motors
  spinectl design --out sizing/ --motors mine.csv    your motors (columns as data/motors.csv)
  spinectl design --out sizing/ --designs my.csv --force

Outputs: one CSV per figure (fig5_..., fig6_..., fig7_...), crossover.csv, derived tables,
PNG plots and summary.txt. Files use SI units and radians (columns say so); the summary
prints angles in degrees.
"""


def add_cli(subparsers) -> None:
    """Register ``spinectl design``."""
    p = subparsers.add_parser(
        "design", help="Section II sizing: actuator vs geared motors (eq 1-11, Figs 5-7)",
        description="Compare the gearless normal-stress actuator with conventional brushless\n"
        "motors: torque capability vs angular flexibility at equal volume and equal\n"
        "B J (Fig 5) with the crossover angle, copper loss vs torque at equal volume\n"
        "(Fig 6), and acceleration vs copper loss with each motor geared to the\n"
        "reference design's torque at 0 deg (Fig 7).\n\n"
        "The shipped motors hold TYPICAL values of motor classes, not datasheet values:\n"
        "pass your own with --motors.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output folder (written atomically)")
    p.add_argument("--motors", type=Path, metavar="CSV",
                   help="motor CSV (default: the shipped data/motors.csv)")
    p.add_argument("--designs", type=Path, metavar="CSV",
                   help="actuator design CSV (default: the shipped Table I, data/table1.csv)")
    p.add_argument("--settings", type=Path, metavar="TOML",
                   help="assumptions TOML (default: the shipped data/design.toml)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=_cmd_design)


def _cmd_design(a) -> int:
    rep = run_design(a.out, a.motors, a.designs, a.force, a.settings)
    print(rep)
    return 0
