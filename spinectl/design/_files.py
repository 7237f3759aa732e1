"""Reading the analysis inputs: the settings TOML (``data/design.toml``), the motor table
(``data/motors.csv``) and the actuator designs (Table I, ``data/table1.csv``), with
one-line errors naming the file, row (its line in the file), design and column."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..config import check, check_keys, parse, setting
from ..errors import ConfigError, DataError
from ..io import cell_problem, read_table, read_toml
from ..params import data_path
from ._machines import Actuator, Motor

DEFAULT_DESIGNS = "table1.csv"
DEFAULT_MOTORS = "motors.csv"
DEFAULT_SETTINGS = "design.toml"


@dataclass(frozen=True)
class DesignSettings:
    """Assumptions and sweep settings of the analysis (``data/design.toml``).

    Parameters
    ----------
    fill_factor : float
        Coil copper fill factor k_cu of the actuator designs [1] (``[actuator]``).
    saturation_T : float
        Flux density above which the linear eq 4 overstates the actuator [T].
    resistivity_ohm_m : float
        Copper resistivity [ohm m] (``[copper]``).
    reference_design : str
        Design of the table that Fig 7 and the scaled basis use (``[comparison]``).
    paper_crossover_rad : float
        The paper's crossover theta_f [rad].
    flexibility_min_rad, flexibility_max_rad : float
        theta_f range of Fig 5 and of the crossover search [rad].
    flexibility_points : int
        theta_f grid points (>= 2).
    torque_points : int
        Torque points of the Fig 6 and Fig 7 curves (>= 2).
    source : str
        The file read.
    """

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


@dataclass(frozen=True)
class _Actuator:
    """``[actuator]`` of the settings file."""

    fill_factor: float = setting(gt=0, le=1)
    saturation_flux_density_T: float = setting(unit="T", gt=0)

    def __post_init__(self):
        check(self, "actuator")


@dataclass(frozen=True)
class _Copper:
    """``[copper]`` of the settings file."""

    resistivity_ohm_m: float = setting(unit="ohm m", gt=0)

    def __post_init__(self):
        check(self, "copper")


@dataclass(frozen=True)
class _Comparison:
    """``[comparison]`` of the settings file (angular flexibilities in (0, pi) rad)."""

    reference_design: str = setting()
    paper_crossover_rad: float = setting(unit="rad", gt=0, lt=math.pi)
    flexibility_min_rad: float = setting(unit="rad", gt=0, lt=math.pi)
    flexibility_max_rad: float = setting(unit="rad", gt=0, lt=math.pi)
    flexibility_points: int = setting(ge=2)
    torque_points: int = setting(ge=2)

    def __post_init__(self):
        check(self, "comparison")


_TABLES = {"actuator": _Actuator, "copper": _Copper, "comparison": _Comparison}


def load_settings(path: str | Path | None = None) -> DesignSettings:
    """Read the analysis settings.

    Parameters
    ----------
    path : path, optional
        Settings TOML (default: the shipped ``design.toml``).

    Returns
    -------
    DesignSettings
        The settings; errors name the file, table and key.
    """
    path = Path(path) if path is not None else data_path(DEFAULT_SETTINGS)
    doc = read_toml(path)
    where = str(path)
    check_keys(doc, _TABLES, where)
    tabs = {}
    for name, cls in _TABLES.items():
        if not isinstance(doc.get(name), dict):
            raise ConfigError(f"{where}: missing table [{name}]")
        tabs[name] = parse(cls, doc[name], where, name)
    act, cu, cmp_ = tabs["actuator"], tabs["copper"], tabs["comparison"]
    s = DesignSettings(
        fill_factor=act.fill_factor, saturation_T=act.saturation_flux_density_T,
        resistivity_ohm_m=cu.resistivity_ohm_m, reference_design=cmp_.reference_design,
        paper_crossover_rad=cmp_.paper_crossover_rad,
        flexibility_min_rad=cmp_.flexibility_min_rad,
        flexibility_max_rad=cmp_.flexibility_max_rad,
        flexibility_points=cmp_.flexibility_points, torque_points=cmp_.torque_points,
        source=where)
    if s.flexibility_min_rad >= s.flexibility_max_rad:
        raise ConfigError(f"{path}: field 'comparison.flexibility_min_rad': expected less than "
                          f"flexibility_max_rad = {s.flexibility_max_rad:g}, got "
                          f"{s.flexibility_min_rad:g}")
    return s


def _read_csv(path: Path, required: Sequence[str], key: str):
    """Read a CSV as text (:func:`spinectl.io.read_table`); return (frame, file line of
    each data row), refusing an empty or duplicate ``key``."""
    t = read_table(path, text=required, rest=True)
    df = t.frame()
    lines = [int(v) for v in t.lines]
    names = df[key]
    for i, n in enumerate(names):
        if not n:
            t.fail(f"empty {key!r}", i, key)
    dup = names[names.duplicated()]
    if len(dup):
        i = int(dup.index[0])
        t.fail(f"duplicate {key} {dup.iloc[0]!r}", i, key)
    return df, lines


def _cell(path, line, name, col, raw, optional=False):
    s = str(raw).strip()
    if s == "" and optional:
        return None
    bad = cell_problem(s)
    if bad:
        raise DataError(f"{path}: row {line} ({name}), column '{col}': {bad}")
    return float(s)


MOTOR_COLUMNS = ("outer_diameter_m", "inner_diameter_m", "stack_length_m", "B_g1_T",
                 "J_s_A_per_m2", "fill_factor", "efficiency", "power_factor", "a_r", "b_r",
                 "rotor_inertia_kgm2", "end_turn_factor")


def load_motors(path: str | Path | None = None) -> tuple[Motor, ...]:
    """Read a motor table.

    Columns: ``name``, the numeric fields of :class:`Motor` (``end_turn_factor``
    optional, default 1), optional ``typical_columns`` (space-separated column names
    whose values are typical rather than datasheet, or ``all``) and ``note``. Bad cells
    raise :class:`DataError` naming the file, line, motor and column.

    Parameters
    ----------
    path : path, optional
        Motor CSV (default: the shipped ``motors.csv``, typical values).

    Returns
    -------
    tuple of Motor
        One per row.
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
            raise DataError(f"{path}: row {ln} ({name}): {e}") from None
    return tuple(out)


DESIGN_COLUMNS = ("flexibility_rad", "length_m", "height_m", "depth_m", "mass_kg",
                  "inertia_kgm2", "torque_at_0_Nm")


def load_designs(path: str | Path | None = None, fill_factor: float | None = None
                 ) -> tuple[Actuator, ...]:
    """Read actuator designs.

    Columns: ``design`` and ``flexibility_rad, length_m, height_m, depth_m, mass_kg,
    inertia_kgm2, torque_at_0_Nm`` plus ``normal_stress_at_0_Pa`` (the limb width is then
    derived) or ``limb_m``.

    Parameters
    ----------
    path : path, optional
        Design CSV (default: Table I, ``table1.csv``).
    fill_factor : float, optional
        Coil copper fill factor k_cu [1] (default: the shipped settings').

    Returns
    -------
    tuple of Actuator
        One per row.
    """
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
            raise DataError(f"{path}: row {ln} ({name}): give normal_stress_at_0_Pa or limb_m")
        try:
            out.append(Actuator.from_table(
                name, vals["length_m"], vals["height_m"], vals["depth_m"],
                vals["flexibility_rad"], vals["torque_at_0_Nm"], stress, fill_factor,
                vals["mass_kg"], vals["inertia_kgm2"], limb))
        except ConfigError as e:
            raise DataError(f"{path}: row {ln} ({name}): {e}") from None
    return tuple(out)
