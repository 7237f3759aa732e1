"""The two machines compared: a conventional brushless :class:`Motor` (eq 3, 10) and the
gearless normal-stress :class:`Actuator` (Table I, eq 4-9), and the actuator of the same
volume as a motor in either basis (:func:`equal_volume_actuator`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from ..errors import ConfigError
from ._equations import (
    MU0,
    actuator_torque,
    actuator_torque_coefficient,
    coil_current_density,
    copper_loss,
    flux_density_for_stress,
    gap_flux_density,
    limb_from_torque,
    moment_arm,
    motor_bracket,
    motor_torque,
    motor_torque_coefficient,
    nominal_gap,
    normal_stress,
    optimal_limb_ratio,
)
from ._inputs import _flexibility, _fraction, _limb, _number, _positive

#: The two ways to build "equal volume" (see :mod:`spinectl.design`).
BASES = ("envelope", "scaled")


@dataclass(frozen=True)
class Motor:
    """A conventional (inner-rotor, slotted) brushless motor, the inputs of eq 3 and eq 10.

    Parameters
    ----------
    name : str
        Label of the motor (class or product).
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
        Free text (source, assumptions).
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
        """Bracket of G_m in eq 3 at x = D_is / D_os [1] (> 0: there is slot area)."""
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
        """Torque at a slot current density (eq 3).

        Parameters
        ----------
        current_density_A_per_m2 : array_like
            RMS slot current density J_s [A/m^2].

        Returns
        -------
        ndarray or float
            Torque [N m].
        """
        return motor_torque(self.G_m, self.fill_factor, self.outer_diameter_m,
                            self.stack_length_m, self.B_g1_T, current_density_A_per_m2)

    @property
    def torque_capability_Nm(self) -> float:
        """Continuous torque capability: eq 3 at J_s."""
        return float(self.torque(self.J_s_A_per_m2))

    def current_density_for_torque(self, torque_Nm):
        """Slot current density for a shaft torque (eq 3 solved for J_s).

        Parameters
        ----------
        torque_Nm : array_like
            Shaft torque [N m].

        Returns
        -------
        ndarray or float
            RMS slot current density [A/m^2].
        """
        return np.asarray(torque_Nm, dtype=float) / float(self.torque(1.0))

    def copper_loss(self, torque_Nm, resistivity_ohm_m):
        """Copper loss at a shaft torque.

        Parameters
        ----------
        torque_Nm : array_like
            Shaft torque [N m].
        resistivity_ohm_m : float
            Copper resistivity [ohm m].

        Returns
        -------
        ndarray or float
            Loss [W].
        """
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
        Label of the design (e.g. ``P5``).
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
        """A Table I row.

        The limb width comes from the torque and the normal stress (:func:`limb_from_torque`)
        unless ``limb_m`` is given.

        Parameters
        ----------
        name : str
            Label of the design.
        length_m, height_m, depth_m : float
            Module length L, height H and depth D [m].
        flexibility_rad : float
            Angular flexibility theta_f [rad].
        torque_at_0_Nm : float
            Torque at 0 deg [N m].
        normal_stress_at_0_Pa : float or None
            Normal stress at 0 deg [Pa] (needed without ``limb_m``).
        fill_factor : float
            Coil copper fill factor k_cu [1].
        mass_kg, inertia_kgm2 : float, optional
            Module mass [kg] and inertia about the joint [kg m^2].
        limb_m : float, optional
            Limb width a [m].

        Returns
        -------
        Actuator
            The design.
        """
        L, D = _positive("length_m", length_m), _positive("depth_m", depth_m)
        tau = _positive("torque_at_0_Nm", torque_at_0_Nm)
        if limb_m is None:
            f = _positive("normal_stress_at_0_Pa", normal_stress_at_0_Pa)
            limb_m = limb_from_torque(L, D, tau, f)
        return cls(name, L, height_m, D, limb_m, flexibility_rad, fill_factor, mass_kg,
                   inertia_kgm2, tau, normal_stress_at_0_Pa)

    def with_flexibility(self, flexibility_rad: float) -> Actuator:
        """The same core with another angular flexibility (gap, eq 5).

        Parameters
        ----------
        flexibility_rad : float
            Angular flexibility theta_f [rad] in (0, pi).

        Returns
        -------
        Actuator
            A copy with that theta_f.
        """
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
        """Torque capability at the product B_g J_coil (eq 9).

        Parameters
        ----------
        bj_N_per_m3 : array_like
            B_g J_coil [N/m^3].

        Returns
        -------
        ndarray or float
            Torque [N m].
        """
        return actuator_torque(self.length_m, self.depth_m, self.limb_m, self.flexibility_rad,
                               self.fill_factor, bj_N_per_m3)

    def ampere_turns_for_bj(self, bj_N_per_m3):
        """Ampere-turns at which B_g J_coil (eq 4 times eq 6) equals ``bj_N_per_m3``.

        Parameters
        ----------
        bj_N_per_m3 : array_like
            B_g J_coil [N/m^3].

        Returns
        -------
        ndarray or float
            N I [A].
        """
        bj = np.asarray(bj_N_per_m3, dtype=float)
        per_ni2 = float(gap_flux_density(1.0, self.gap_m)
                        * coil_current_density(1.0, self.length_m, self.limb_m,
                                               self.fill_factor))
        return np.sqrt(bj / per_ni2)

    def torque_from_ampere_turns(self, ampere_turns_A):
        """Pole force times moment arm at N I (eq 4, eq 2/7 and eq 8).

        Parameters
        ----------
        ampere_turns_A : array_like
            N I [A].

        Returns
        -------
        ndarray or float
            Torque [N m].
        """
        b = gap_flux_density(ampere_turns_A, self.gap_m)
        return normal_stress(b) * self.pole_area_m2 * self.moment_arm_m

    def ampere_turns_for_torque(self, torque_Nm):
        """Ampere-turns for a torque (eq 8, eq 7 and eq 4 solved in turn).

        Parameters
        ----------
        torque_Nm : array_like
            Torque [N m].

        Returns
        -------
        ndarray or float
            N I [A].
        """
        stress = np.asarray(torque_Nm, dtype=float) / (self.pole_area_m2 * self.moment_arm_m)
        return flux_density_for_stress(stress) * self.gap_m / MU0

    def flux_density_for_torque(self, torque_Nm):
        """Gap flux density the torque needs (eq 8, 7).

        Parameters
        ----------
        torque_Nm : array_like
            Torque [N m].

        Returns
        -------
        ndarray or float
            B_g [T].
        """
        return gap_flux_density(self.ampere_turns_for_torque(torque_Nm), self.gap_m)

    def current_density_for_torque(self, torque_Nm):
        """Coil current density for a torque (eq 6).

        Parameters
        ----------
        torque_Nm : array_like
            Torque [N m].

        Returns
        -------
        ndarray or float
            J_coil [A/m^2].
        """
        return coil_current_density(self.ampere_turns_for_torque(torque_Nm), self.length_m,
                                    self.limb_m, self.fill_factor)

    def copper_loss(self, torque_Nm, resistivity_ohm_m):
        """Copper loss of the active coil at a torque.

        Linear in the torque because the reluctance torque goes with the square of the current.

        Parameters
        ----------
        torque_Nm : array_like
            Torque [N m].
        resistivity_ohm_m : float
            Copper resistivity [ohm m].

        Returns
        -------
        ndarray or float
            Loss [W].
        """
        return copper_loss(self.current_density_for_torque(torque_Nm), self.copper_volume_m3,
                           resistivity_ohm_m)

    def __str__(self):
        return (f"Actuator {self.name}: L {self.length_m * 1e3:.1f} x D "
                f"{self.depth_m * 1e3:.1f} mm, a {self.limb_m * 1e3:.2f} mm "
                f"(a/L {self.limb_ratio:.3f}), theta_f {math.degrees(self.flexibility_rad):.2f} "
                f"deg, g_nom {self.gap_m * 1e3:.3f} mm, G_a {self.G_a:.4f}")


def equal_volume_actuator(motor: Motor, flexibility_rad: float, basis: str = "envelope",
                          reference: Actuator | None = None) -> Actuator:
    """The actuator of the same volume as ``motor``; it takes the motor's fill factor.

    See :mod:`spinectl.design` for the two bases.

    Parameters
    ----------
    motor : Motor
        The motor.
    flexibility_rad : float
        Angular flexibility theta_f [rad] of the actuator.
    basis : {"envelope", "scaled"}
        ``envelope``: L = D_os, D = l_s, H = pi D_os / 4, a/L optimal; ``scaled``: the
        reference design scaled uniformly to the stator volume.
    reference : Actuator, optional
        The reference design (needed by the scaled basis).

    Returns
    -------
    Actuator
        The equal-volume actuator.
    """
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
