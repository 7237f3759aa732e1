"""The sizing equations of Section II (eq 1-11), one function per quantity, the equation
number in each docstring: Maxwell stresses (eq 1, 2), the conventional motor's torque
(eq 3), the gearless actuator's gap, flux density, current density, stress and torque
(eq 4-9), the accelerations (eq 10, 11) and the copper loss."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from ._inputs import _flex_array, _number, _positive

#: Vacuum permeability [H/m] (CODATA 2018).
MU0 = 1.25663706212e-6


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
    """Maxwell normal stress f_n = (B_n^2 - B_t^2) / (2 mu0) (eq 2).

    With B_t = 0 this is the actuator's stress B_g^2 / (2 mu0) (left side of eq 7).

    Parameters
    ----------
    b_normal_T : array_like
        Normal air-gap flux density B_n [T].
    b_tangential_T : array_like
        Tangential air-gap flux density B_t [T] (default 0).

    Returns
    -------
    ndarray or float
        Normal stress [Pa].
    """
    bn = np.asarray(b_normal_T, dtype=float)
    bt = np.asarray(b_tangential_T, dtype=float)
    return (bn**2 - bt**2) / (2 * MU0)


def flux_density_for_stress(stress_Pa):
    """Gap flux density that gives a normal stress with B_t = 0 (eq 2 / eq 7 solved for B_g).

    Parameters
    ----------
    stress_Pa : array_like
        Normal stress [Pa], >= 0.

    Returns
    -------
    ndarray or float
        Gap flux density B_g [T].
    """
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
    """Bracket of G_m in eq 3: a_r x^3 - 2 b_r x^2 + x with x = D_is / D_os.

    Parameters
    ----------
    diameter_ratio : array_like
        x = D_is / D_os [1].
    a_r, b_r : float
        Slot constants of eq 3 [1] (:func:`slot_constants`).

    Returns
    -------
    ndarray or float
        The bracket [1].
    """
    x = np.asarray(diameter_ratio, dtype=float)
    return a_r * x**3 - 2 * b_r * x**2 + x


def motor_torque_coefficient(diameter_ratio, efficiency, power_factor, a_r, b_r):
    """Motor torque coefficient G_m of eq 3, sqrt(2) pi / 16 eta cos(phi) bracket.

    Parameters
    ----------
    diameter_ratio : array_like
        x = D_is / D_os [1].
    efficiency, power_factor : float
        eta and cos phi [1].
    a_r, b_r : float
        Slot constants of eq 3 [1].

    Returns
    -------
    ndarray or float
        G_m [1].
    """
    return (math.sqrt(2) * math.pi / 16 * efficiency * power_factor
            * motor_bracket(diameter_ratio, a_r, b_r))


def motor_torque(G_m, fill_factor, outer_diameter_m, stack_length_m, B_g1_T, J_s_A_per_m2):
    """Torque capability of a conventional motor, tau_m = G_m k_cu (D_os^3 l_s) (B_g1 J_s) (eq 3).

    Parameters
    ----------
    G_m : float
        Motor torque coefficient [1] (:func:`motor_torque_coefficient`).
    fill_factor : float
        Slot copper fill factor k_cu [1].
    outer_diameter_m, stack_length_m : float
        Stator outer diameter D_os and stack length l_s [m].
    B_g1_T : float
        Peak fundamental air-gap flux density [T].
    J_s_A_per_m2 : array_like
        RMS slot current density [A/m^2].

    Returns
    -------
    ndarray or float
        Torque [N m].
    """
    return (G_m * fill_factor * outer_diameter_m**3 * stack_length_m
            * B_g1_T * np.asarray(J_s_A_per_m2, dtype=float))


# ---------------------------------------------------------------------------------------
# gearless actuator (eq 4-9)

def gap_flux_density(ampere_turns_A, gap_m):
    """Air-gap flux density B_g = mu0 N I / g_nom, core reluctance neglected (eq 4).

    Parameters
    ----------
    ampere_turns_A : array_like
        Coil ampere-turns N I [A].
    gap_m : array_like
        Nominal gap g_nom [m].

    Returns
    -------
    ndarray or float
        B_g [T].
    """
    return MU0 * np.asarray(ampere_turns_A, dtype=float) / gap_m


def nominal_gap(length_m, flexibility_rad):
    """Nominal air gap g_nom = L tan(theta_f / 4) (eq 5).

    Parameters
    ----------
    length_m : array_like
        Module length L [m].
    flexibility_rad : array_like
        Angular flexibility theta_f [rad] in (0, pi).

    Returns
    -------
    ndarray or float
        g_nom [m].
    """
    return length_m * np.tan(_flex_array(flexibility_rad) / 4)


def coil_current_density(ampere_turns_A, length_m, limb_m, fill_factor):
    """Effective coil current density J_coil = 2 N I / (k_cu (L - 3a)(L - a)) (eq 6).

    Parameters
    ----------
    ampere_turns_A : array_like
        Coil ampere-turns N I [A].
    length_m, limb_m : float
        Module length L and limb width a [m].
    fill_factor : float
        Coil copper fill factor k_cu [1].

    Returns
    -------
    ndarray or float
        J_coil [A/m^2].
    """
    return (2 * np.asarray(ampere_turns_A, dtype=float)
            / (fill_factor * (length_m - 3 * limb_m) * (length_m - limb_m)))


def actuator_stress_bj(length_m, limb_m, flexibility_rad, fill_factor, bj_N_per_m3):
    """Normal stress of the actuator in terms of B_g J_coil (right side of eq 7).

    k_cu (L - 3a)(L - a) / (4 L tan(theta_f/4)) B_g J_coil.

    Parameters
    ----------
    length_m, limb_m : float
        Module length L and limb width a [m].
    flexibility_rad : array_like
        Angular flexibility theta_f [rad].
    fill_factor : float
        Coil copper fill factor k_cu [1].
    bj_N_per_m3 : array_like
        Product B_g J_coil [T A/m^2 = N/m^3].

    Returns
    -------
    ndarray or float
        Normal stress [Pa].
    """
    return (fill_factor * (length_m - 3 * limb_m) * (length_m - limb_m)
            / (4 * nominal_gap(length_m, flexibility_rad)) * bj_N_per_m3)


def moment_arm(length_m, limb_m):
    """Moment arm of the pole force r = (L - a) / 2 (eq 8).

    Parameters
    ----------
    length_m, limb_m : float
        Module length L and limb width a [m].

    Returns
    -------
    float
        r [m].
    """
    return (length_m - limb_m) / 2


def limb_bracket(limb_ratio):
    """Bracket of G_a in eq 9: (a/L)(1 - 3a/L)(1 - a/L)^2.

    Parameters
    ----------
    limb_ratio : array_like
        a / L [1].

    Returns
    -------
    ndarray or float
        The bracket [1].
    """
    x = np.asarray(limb_ratio, dtype=float)
    return x * (1 - 3 * x) * (1 - x) ** 2


def optimal_limb_ratio() -> float:
    """a/L that maximises the G_a bracket of eq 9.

    The root (9 - sqrt 33)/24 = 0.1356 of its derivative
    1 - 10x + 21x^2 - 12x^3 = (x - 1)(1 - 9x + 12x^2) inside (0, 1/3).

    Returns
    -------
    float
        a / L [1].
    """
    return (9 - math.sqrt(33)) / 24


def actuator_torque_coefficient(limb_ratio, flexibility_rad):
    """Actuator torque coefficient G_a = bracket / (8 tan(theta_f / 4)) of eq 9.

    Parameters
    ----------
    limb_ratio : array_like
        a / L [1].
    flexibility_rad : array_like
        Angular flexibility theta_f [rad] in (0, pi).

    Returns
    -------
    ndarray or float
        G_a [1].
    """
    return limb_bracket(limb_ratio) / (8 * np.tan(_flex_array(flexibility_rad) / 4))


def actuator_torque(length_m, depth_m, limb_m, flexibility_rad, fill_factor, bj_N_per_m3):
    """Torque capability of the actuator, tau_a = G_a k_cu (D L^3) (B_g J_coil) (eq 9).

    Parameters
    ----------
    length_m, depth_m, limb_m : float
        Module length L, depth D and limb width a [m].
    flexibility_rad : array_like
        Angular flexibility theta_f [rad] in (0, pi).
    fill_factor : float
        Coil copper fill factor k_cu [1].
    bj_N_per_m3 : array_like
        Product B_g J_coil [N/m^3].

    Returns
    -------
    ndarray or float
        Torque [N m].
    """
    G_a = actuator_torque_coefficient(limb_m / length_m, flexibility_rad)
    return G_a * fill_factor * depth_m * length_m**3 * np.asarray(bj_N_per_m3, dtype=float)


def limb_from_torque(length_m, depth_m, torque_Nm, stress_Pa) -> float:
    """Limb width for which the pole carries a torque at a normal stress (eq 7-9).

    A pole of area a D at the arm (L - a)/2 gives tau = f a D (L - a) / 2; the smaller root.

    Parameters
    ----------
    length_m, depth_m : float
        Module length L and depth D [m].
    torque_Nm : float
        Torque [N m].
    stress_Pa : float
        Normal stress f [Pa].

    Returns
    -------
    float
        Limb width a [m].
    """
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
    """Joint acceleration of a geared motor from tau = G^2 J_motor theta_dd (eq 10).

    The rotor inertia reflected through the gear, G^2 J_motor, is the only inertia (gear
    inertia, friction and efficiency ignored as in the paper).

    Parameters
    ----------
    torque_Nm : array_like
        Joint-side torque [N m].
    gear_ratio : float
        Gear ratio G [1].
    rotor_inertia_kgm2 : float
        Rotor inertia J_motor [kg m^2].

    Returns
    -------
    ndarray or float
        Joint acceleration [rad/s^2].
    """
    return np.asarray(torque_Nm, dtype=float) / (gear_ratio**2 * rotor_inertia_kgm2)


def direct_acceleration(torque_Nm, inertia_kgm2):
    """Joint acceleration of the gearless actuator, tau = J theta_dd (eq 11).

    Parameters
    ----------
    torque_Nm : array_like
        Joint torque [N m].
    inertia_kgm2 : float
        Module inertia about the joint J [kg m^2].

    Returns
    -------
    ndarray or float
        Joint acceleration [rad/s^2].
    """
    return np.asarray(torque_Nm, dtype=float) / inertia_kgm2


def copper_loss(current_density_A_per_m2, copper_volume_m3, resistivity_ohm_m):
    """Copper loss P = rho J^2 V_cu of a winding.

    Parameters
    ----------
    current_density_A_per_m2 : array_like
        RMS current density J in the conductors [A/m^2].
    copper_volume_m3 : float
        Copper volume V_cu [m^3].
    resistivity_ohm_m : float
        Copper resistivity rho [ohm m].

    Returns
    -------
    ndarray or float
        Loss [W].
    """
    return resistivity_ohm_m * np.asarray(current_density_A_per_m2, dtype=float) ** 2 \
        * copper_volume_m3
