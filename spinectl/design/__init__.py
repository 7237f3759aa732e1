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

Modules: ``_equations`` (eq 1-11, one function per quantity), ``_machines`` (the motor,
the actuator, equal volume), ``_comparison`` (Figs 5-7 data, crossover, derived tables),
``_files`` (settings TOML, motor and design CSVs), ``_plots`` (Figs 5-7), ``_run`` (the
whole analysis), ``_inputs`` (field validation).
"""

from ._comparison import (
    Crossover,
    CrossoverPoint,
    acceleration_curves,
    copper_loss_curves,
    design_table,
    find_crossover,
    gear_ratio_to_match,
    motor_table,
    torque_curves,
)
from ._equations import (
    MU0,
    actuator_stress_bj,
    actuator_torque,
    actuator_torque_coefficient,
    coil_current_density,
    copper_loss,
    direct_acceleration,
    flux_density_for_stress,
    gap_flux_density,
    geared_acceleration,
    limb_bracket,
    limb_from_torque,
    moment_arm,
    motor_bracket,
    motor_torque,
    motor_torque_coefficient,
    nominal_gap,
    normal_stress,
    optimal_limb_ratio,
    shear_stress,
    slot_constants,
)
from ._files import (
    DEFAULT_DESIGNS,
    DEFAULT_MOTORS,
    DEFAULT_SETTINGS,
    DESIGN_COLUMNS,
    MOTOR_COLUMNS,
    DesignSettings,
    load_designs,
    load_motors,
    load_settings,
)
from ._machines import BASES, Actuator, Motor, equal_volume_actuator
from ._plots import plot_fig5, plot_fig6, plot_fig7
from ._run import DesignReport, run_design

__all__ = ["BASES", "DEFAULT_DESIGNS", "DEFAULT_MOTORS", "DEFAULT_SETTINGS", "DESIGN_COLUMNS",
           "MOTOR_COLUMNS", "MU0", "Actuator", "Crossover", "CrossoverPoint", "DesignReport",
           "DesignSettings", "Motor", "acceleration_curves", "actuator_stress_bj",
           "actuator_torque", "actuator_torque_coefficient", "coil_current_density",
           "copper_loss", "copper_loss_curves", "design_table", "direct_acceleration",
           "equal_volume_actuator", "find_crossover", "flux_density_for_stress",
           "gap_flux_density", "gear_ratio_to_match", "geared_acceleration", "limb_bracket",
           "limb_from_torque", "load_designs", "load_motors", "load_settings", "moment_arm",
           "motor_bracket", "motor_table", "motor_torque", "motor_torque_coefficient",
           "nominal_gap", "normal_stress", "optimal_limb_ratio", "plot_fig5", "plot_fig6",
           "plot_fig7", "run_design", "shear_stress", "slot_constants", "torque_curves"]
