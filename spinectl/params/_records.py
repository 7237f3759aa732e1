"""Records of the spine parameter file's tables: ``[mechanics]``, ``[load]``,
``[electrical]``, ``[geometry]``, ``[timing]`` and ``[control]``, with each field's
type, unit and physical range: checked when a record is built (:func:`spinectl.config.check`,
from ``__post_init__``) and when a file is read (:func:`spinectl.config.parse`)."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import check, setting
from ..errors import ConfigError


@dataclass(frozen=True)
class Mechanics:
    """Chain of identical modules (section III.A, eq 12-14). SI units.

    Attributes
    ----------
    joints : int
        Number of joints N (modules - 1).
    module_mass_kg : float
        Mass of one module [kg].
    link_length_m : float
        Joint-to-joint length of a module [m].
    com_distance_m : float
        Distance of a module's centre of mass from its joint [m].
    module_inertia_kgm2 : float
        Rotational inertia of a module about its joint [kg m^2] (Table I).
    gravity_mps2 : float
        Gravitational acceleration [m/s^2].
    joint_limit_rad : float
        Hard end-stop of every joint, +-this [rad].
    springs_Nm_per_rad : tuple of float
        Parallel spring stiffness per joint [N m/rad].
    damping_ratio : float
        Joint damping as a ratio of each joint's critical damping.
    damping_Nms_per_rad : tuple of float or None
        Explicit joint damping [N m s/rad]; overrides ``damping_ratio``.
    """

    joints: int = setting(ge=1)
    module_mass_kg: float = setting(unit="kg", gt=0)
    link_length_m: float = setting(unit="m", gt=0)
    com_distance_m: float = setting(unit="m", gt=0)
    module_inertia_kgm2: float = setting(unit="kg m^2", gt=0)  # about the joint (Table I)
    gravity_mps2: float = setting(unit="m/s^2", ge=0)
    joint_limit_rad: float = setting(unit="rad", gt=0)
    springs_Nm_per_rad: tuple[float, ...] = setting(unit="N m/rad", ge=0, per_joint=True)
    damping_ratio: float = setting(ge=0)
    damping_Nms_per_rad: tuple[float, ...] | None = setting(None, unit="N m s/rad", ge=0,
                                                            per_joint=True)

    def __post_init__(self):
        check(self, "mechanics")  # the schema's types and ranges, as the file loader's

    @property
    def inertia_com_kgm2(self) -> float:
        """Rotational inertia about the centre of mass, I_c = I_joint - m l_c^2."""
        return self.module_inertia_kgm2 - self.module_mass_kg * self.com_distance_m**2


@dataclass(frozen=True)
class Load:
    """Tip load: a point mass on the top module (section IV.E).

    Attributes
    ----------
    mass_kg : float
        Tip mass [kg] (used when a scenario adds it).
    arm_m : float
        Distance of the point mass from the top joint [m].
    """

    mass_kg: float = setting(unit="kg", ge=0)
    arm_m: float = setting(unit="m", gt=0)

    def __post_init__(self):
        check(self, "load")  # the schema's types and ranges, as the file loader's


@dataclass(frozen=True)
class Electrical:
    """Coil and buck converter.

    Attributes
    ----------
    coil_resistance_ohm : float
        Resistance of one coil [ohm].
    bus_voltage_V : float
        Buck converter input voltage [V].
    current_limit_A : float
        Coil current limit [A].
    """

    coil_resistance_ohm: float = setting(unit="ohm", gt=0)
    bus_voltage_V: float = setting(unit="V", gt=0)
    current_limit_A: float = setting(unit="A", gt=0)

    def __post_init__(self):
        check(self, "electrical")  # the schema's types and ranges, as the file loader's


@dataclass(frozen=True)
class Geometry:
    """Module core geometry (Table I).

    Attributes
    ----------
    length_m, height_m, depth_m : float
        Core length L, height H and stack depth D [m].
    flexibility_rad : float
        Flexibility theta_f: the full joint range [rad].
    """

    length_m: float = setting(unit="m", gt=0)
    height_m: float = setting(unit="m", gt=0)
    depth_m: float = setting(unit="m", gt=0)
    flexibility_rad: float = setting(unit="rad", gt=0)

    def __post_init__(self):
        check(self, "geometry")  # the schema's types and ranges, as the file loader's


@dataclass(frozen=True)
class Timing:
    """Sample times [s].

    Attributes
    ----------
    plant_dt_s : float
        Integration step of the plant [s].
    inner_dt_s : float
        Current / torque loop sample time [s], a whole multiple of ``plant_dt_s``.
    outer_dt_s : float
        Position loop sample time [s], a whole multiple of ``plant_dt_s``.
    """

    plant_dt_s: float = setting(unit="s", gt=0)
    inner_dt_s: float = setting(unit="s", gt=0)
    outer_dt_s: float = setting(unit="s", gt=0)

    def __post_init__(self):
        check(self, "timing")  # the schema's types and ranges, as the file loader's


@dataclass(frozen=True)
class ControlSettings:
    """The ``[control]`` table: fixed gains of the cascaded PI controllers and the sensor
    models of closed-loop runs. A gain is one number for every joint or one per joint.

    Attributes
    ----------
    position_kp_Nm_per_rad, position_ki_Nm_per_rads : tuple of float or None
        Outer position PI: torque demand [N m] per angle error [rad] and per [rad s].
    current_kp_per_A, current_ki_per_As : tuple of float or None
        Architecture 1 inner current PI: duty per current error [A] and per [A s].
    torque_kp_per_Nm, torque_ki_per_Nms : tuple of float or None
        Architecture 2 inner torque PI: duty per torque error [N m] and per [N m s].
    encoder_resolution_rad : float
        Angle sensor quantisation step [rad] (0: ideal).
    current_noise_A : float
        Standard deviation of the current sensor's white noise per sample [A] (0: ideal).
    sensor_seed : int
        Seed of the current-sensor noise.
    """

    position_kp_Nm_per_rad: tuple[float, ...] | None = setting(
        None, unit="N m/rad", ge=0, per_joint=True, scalar_ok=True)
    position_ki_Nm_per_rads: tuple[float, ...] | None = setting(
        None, unit="N m/(rad s)", ge=0, per_joint=True, scalar_ok=True)
    current_kp_per_A: tuple[float, ...] | None = setting(
        None, unit="1/A", ge=0, per_joint=True, scalar_ok=True)
    current_ki_per_As: tuple[float, ...] | None = setting(
        None, unit="1/(A s)", ge=0, per_joint=True, scalar_ok=True)
    torque_kp_per_Nm: tuple[float, ...] | None = setting(
        None, unit="1/(N m)", ge=0, per_joint=True, scalar_ok=True)
    torque_ki_per_Nms: tuple[float, ...] | None = setting(
        None, unit="1/(N m s)", ge=0, per_joint=True, scalar_ok=True)
    encoder_resolution_rad: float = setting(0.0, unit="rad", ge=0)
    current_noise_A: float = setting(0.0, unit="A", ge=0)
    sensor_seed: int = setting(0, ge=0)

    def __post_init__(self):
        check(self, "control")  # the schema's types and ranges, as the file loader's

    def gain(self, key: str, where: str) -> tuple[float, ...]:
        """A gain field that must be present (one value per joint).

        Parameters
        ----------
        key : str
            Field name, e.g. ``"current_kp_per_A"``.
        where : str
            The parameter file (named in the error).

        Returns
        -------
        tuple of float

        Raises
        ------
        ConfigError
            The field is absent from the file.
        """
        v = getattr(self, key)
        if v is None:
            raise ConfigError(f"{where}: missing field 'control.{key}'")
        return v
