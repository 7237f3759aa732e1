"""Typed parameter set of an N-joint spine, loaded from TOML.

The shipped default is ``data/spine_p1.toml``: every value there says whether it
is sourced from the paper, derived or assumed. :func:`load_params` validates a
file and names the field that is wrong in one line.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .flux import FluxCoeffs
from .io import read_toml

DEFAULT_SPINE = "spine_p1.toml"


def data_path(name: str) -> Path:
    """Path of a file shipped in ``data/`` (installed as the package ``spinectl.data``;
    in a source checkout, the ``data/`` folder beside the package)."""
    try:
        base = resources.files("spinectl.data")
    except ModuleNotFoundError:
        base = Path(__file__).resolve().parent.parent / "data"
    return Path(str(base.joinpath(name)))


@dataclass(frozen=True)
class Mechanics:
    """Chain of identical modules (section III.A, eq 12-14). SI units."""

    joints: int
    module_mass_kg: float
    link_length_m: float
    com_distance_m: float
    module_inertia_kgm2: float  # about the joint (Table I)
    gravity_mps2: float
    joint_limit_rad: float
    springs_Nm_per_rad: tuple[float, ...]
    damping_ratio: float
    damping_Nms_per_rad: tuple[float, ...] | None = None  # explicit, overrides the ratio

    @property
    def inertia_com_kgm2(self) -> float:
        """Rotational inertia about the centre of mass, I_c = I_joint - m l_c^2."""
        return self.module_inertia_kgm2 - self.module_mass_kg * self.com_distance_m**2


@dataclass(frozen=True)
class Load:
    """Tip load: a point mass on the top module (section IV.E)."""

    mass_kg: float
    arm_m: float


@dataclass(frozen=True)
class Electrical:
    """Coil and buck converter."""

    coil_resistance_ohm: float
    bus_voltage_V: float
    current_limit_A: float


@dataclass(frozen=True)
class Geometry:
    """Module core geometry (Table I)."""

    length_m: float
    height_m: float
    depth_m: float
    flexibility_rad: float


@dataclass(frozen=True)
class Timing:
    """Sample times [s]."""

    plant_dt_s: float
    inner_dt_s: float
    outer_dt_s: float


@dataclass(frozen=True)
class SpineParams:
    """All parameters of one spine. Use :func:`dataclasses.replace` (or :meth:`with_`)
    to derive perturbed copies; they stay validated."""

    name: str
    mechanics: Mechanics
    load: Load
    electrical: Electrical
    flux: FluxCoeffs
    geometry: Geometry
    timing: Timing
    sections: dict = field(default_factory=dict, compare=False, repr=False)
    source: str = ""

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.mechanics.joints

    def with_(self, **changes) -> SpineParams:
        """Copy with fields of the sub-records replaced, e.g.
        ``p.with_(coil_resistance_ohm=3.0, springs_Nm_per_rad=(...))``; validated."""
        new = self
        for k, v in changes.items():
            for sub in ("mechanics", "load", "electrical", "geometry", "timing"):
                rec = getattr(new, sub)
                if k in {f.name for f in dataclasses.fields(rec)}:
                    new = dataclasses.replace(new, **{sub: dataclasses.replace(rec, **{k: v})})
                    break
            else:
                if k == "flux":
                    new = dataclasses.replace(new, flux=v)
                else:
                    raise ConfigError(f"unknown parameter {k!r}")
        validate(new)
        return new


# --------------------------------------------------------------------------- loading

_SPEC = {
    "mechanics": {
        "joints": int, "module_mass_kg": float, "link_length_m": float,
        "com_distance_m": float, "module_inertia_kgm2": float, "gravity_mps2": float,
        "joint_limit_rad": float, "springs_Nm_per_rad": list, "damping_ratio": float,
    },
    "load": {"mass_kg": float, "arm_m": float},
    "electrical": {"coil_resistance_ohm": float, "bus_voltage_V": float, "current_limit_A": float},
    "geometry": {"length_m": float, "height_m": float, "depth_m": float, "flexibility_rad": float},
    "timing": {"plant_dt_s": float, "inner_dt_s": float, "outer_dt_s": float},
}
_OPTIONAL = {"mechanics": {"damping_Nms_per_rad": list}}
_RECORDS = {"mechanics": Mechanics, "load": Load, "electrical": Electrical,
            "geometry": Geometry, "timing": Timing}


def _typed(where: str, key: str, value, kind):
    name = f"{where}: field '{key}'"
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{name}: expected a number, got {value!r}")
        if not np.isfinite(value):
            raise ConfigError(f"{name}: expected a finite number, got {value!r}")
        return float(value)
    if kind is list:
        if not isinstance(value, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        ):
            raise ConfigError(f"{name}: expected a list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
    raise AssertionError(kind)


def load_coeffs(path: str | Path) -> FluxCoeffs:
    """Read flux coefficients from a TOML file with a ``[flux]`` table (as the fit writes)."""
    path = Path(path)
    doc = read_toml(path, "coefficient file")
    if "flux" not in doc:
        raise ConfigError(f"{path}: missing table [flux]")
    return _flux_from_table(doc["flux"], str(path), path.parent)


def _flux_from_table(tab: dict, where: str, base: Path) -> FluxCoeffs:
    if "file" in tab:
        return load_coeffs(base / tab["file"])
    for key in ("alpha", "beta"):
        if key not in tab:
            raise ConfigError(f"{where}: missing field 'flux.{key}'")
    kw = {}
    alpha = _typed(where, "flux.alpha", tab["alpha"], list)
    beta = _typed(where, "flux.beta", tab["beta"], list)
    if len(alpha) != len(beta) or len(alpha) < 2:
        raise ConfigError(
            f"{where}: fields 'flux.alpha' and 'flux.beta': expected lists of equal "
            f"length >= 2, got {len(alpha)} and {len(beta)}"
        )
    for key in ("alpha_se", "beta_se", "theta_range_rad", "current_range_A"):
        if key in tab:
            kw[key] = _typed(where, f"flux.{key}", tab[key], list)
    if "current_valid_A" in tab:
        kw["current_valid_A"] = _typed(where, "flux.current_valid_A", tab["current_valid_A"], float)
    kw["source"] = str(tab.get("source", where))
    kw["stats"] = dict(tab.get("stats", {}))
    return FluxCoeffs(alpha=alpha, beta=beta, **kw)


def load_params(path: str | Path | None = None) -> SpineParams:
    """Load and validate a spine parameter file (TOML).

    Parameters
    ----------
    path : str or Path, optional
        The file; ``None`` loads the shipped default ``data/spine_p1.toml``.

    Returns
    -------
    SpineParams

    Raises
    ------
    ConfigError
        One line naming the file and the field: missing, wrong type, impossible
        value, or a joint range outside the flux model's domain.
    """
    path = Path(path) if path is not None else data_path(DEFAULT_SPINE)
    where = str(path)
    doc = read_toml(path, "parameter file")
    recs = {}
    for sec, spec in _SPEC.items():
        tab = doc.get(sec)
        if not isinstance(tab, dict):
            raise ConfigError(f"{where}: missing table [{sec}]")
        kw = {}
        for key, kind in spec.items():
            if key not in tab:
                raise ConfigError(f"{where}: missing field '{sec}.{key}'")
            kw[key] = _typed(where, f"{sec}.{key}", tab[key], kind)
        for key, kind in _OPTIONAL.get(sec, {}).items():
            if key in tab:
                kw[key] = _typed(where, f"{sec}.{key}", tab[key], kind)
        recs[sec] = _RECORDS[sec](**kw)
    if not isinstance(doc.get("flux"), dict):
        raise ConfigError(f"{where}: missing table [flux]")
    flux = _flux_from_table(doc["flux"], where, path.parent)
    sections = {k: v for k, v in doc.items() if k not in _SPEC and k != "flux"}
    p = SpineParams(name=str(doc.get("name", path.stem)), flux=flux, sections=sections,
                    source=where, **recs)
    validate(p, where)
    return p


def validate(p: SpineParams, where: str | None = None) -> None:
    """Raise :class:`ConfigError` naming the first impossible field of ``p``."""
    where = where or p.source or "parameters"

    def bad(field_, expected, got):
        raise ConfigError(f"{where}: field '{field_}': expected {expected}, got {got!r}")

    m = p.mechanics
    if m.joints < 1:
        bad("mechanics.joints", "an integer >= 1", m.joints)
    for key in ("module_mass_kg", "link_length_m", "com_distance_m", "module_inertia_kgm2",
                "joint_limit_rad"):
        if getattr(m, key) <= 0:
            bad(f"mechanics.{key}", "a positive number", getattr(m, key))
    if m.gravity_mps2 < 0:
        bad("mechanics.gravity_mps2", "a number >= 0", m.gravity_mps2)
    if m.inertia_com_kgm2 < 0:
        ml2 = m.module_mass_kg * m.com_distance_m**2
        bad("mechanics.module_inertia_kgm2",
            f">= m l_c^2 = {ml2:.4g} kg m^2 (inertia about the joint)", m.module_inertia_kgm2)
    if m.com_distance_m > m.link_length_m:
        bad("mechanics.com_distance_m", f"<= link_length_m = {m.link_length_m}", m.com_distance_m)
    if len(m.springs_Nm_per_rad) != m.joints:
        bad("mechanics.springs_Nm_per_rad", f"{m.joints} values (one per joint)",
            list(m.springs_Nm_per_rad))
    if any(k < 0 for k in m.springs_Nm_per_rad):
        bad("mechanics.springs_Nm_per_rad", "values >= 0", list(m.springs_Nm_per_rad))
    if m.damping_ratio < 0:
        bad("mechanics.damping_ratio", "a number >= 0", m.damping_ratio)
    if m.damping_Nms_per_rad is not None and (
        len(m.damping_Nms_per_rad) != m.joints or any(d < 0 for d in m.damping_Nms_per_rad)
    ):
        bad("mechanics.damping_Nms_per_rad", f"{m.joints} values >= 0", list(m.damping_Nms_per_rad))
    if p.load.mass_kg < 0:
        bad("load.mass_kg", "a number >= 0", p.load.mass_kg)
    if p.load.arm_m <= 0:
        bad("load.arm_m", "a positive number", p.load.arm_m)
    e = p.electrical
    for key in ("coil_resistance_ohm", "bus_voltage_V", "current_limit_A"):
        if getattr(e, key) <= 0:
            bad(f"electrical.{key}", "a positive number", getattr(e, key))
    for key in ("length_m", "height_m", "depth_m", "flexibility_rad"):
        if getattr(p.geometry, key) <= 0:
            bad(f"geometry.{key}", "a positive number", getattr(p.geometry, key))
    t = p.timing
    for key in ("plant_dt_s", "inner_dt_s", "outer_dt_s"):
        if getattr(t, key) <= 0:
            bad(f"timing.{key}", "a positive number", getattr(t, key))
    for key in ("inner_dt_s", "outer_dt_s"):
        ratio = getattr(t, key) / t.plant_dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            bad(f"timing.{key}", f"a whole multiple of plant_dt_s = {t.plant_dt_s}",
                getattr(t, key))
    lim = m.joint_limit_rad
    if not p.flux.positive_range(-lim, lim):
        bad("mechanics.joint_limit_rad",
            "a joint range on which the flux model holds (alpha > 0 and beta > 0 for both "
            f"coils; beta(theta) = {np.polyval(p.flux.beta, lim):.3g} A at +limit)", lim)


def damping(p: SpineParams, mass_diag) -> np.ndarray:
    """Joint damping d_j [N m s/rad]: explicit values, or 2 zeta sqrt(k_j M_jj(0))."""
    m = p.mechanics
    if m.damping_Nms_per_rad is not None:
        return np.array(m.damping_Nms_per_rad)
    k = np.array(m.springs_Nm_per_rad)
    return 2.0 * m.damping_ratio * np.sqrt(k * np.asarray(mass_diag))
