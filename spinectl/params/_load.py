"""Loading and validating a spine parameter file (TOML) into :class:`SpineParams`.

The shipped default is ``data/spine_p1.toml``: every value there says whether it
is sourced from the paper, derived or assumed. :func:`load_params` validates a
file and names the field that is wrong in one line.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import flux as fx
from ..config import check_keys, parse, show
from ..errors import ConfigError
from ..flux import FluxCoeffs
from ..fluxmap import FluxMap
from ..io import data_path, read_toml
from ._gains import GainTargets
from ._mpc import MPCSettings
from ._records import ControlSettings, Electrical, Geometry, Load, Mechanics, Timing

DEFAULT_SPINE = "spine_p1.toml"


@dataclass(frozen=True)
class SpineParams:
    """All parameters of one spine, one typed record per table of the parameter file.
    Use :meth:`with_` to derive perturbed copies: they are validated as a file is. Each
    record checks its own fields' types and ranges when it is built (also by
    :func:`dataclasses.replace`); :func:`validate` adds the checks across records.

    Attributes
    ----------
    name : str
        Name of the spine.
    mechanics, load, electrical, flux, geometry, timing
        The physical tables.
    control : ControlSettings
        ``[control]``: fixed PI gains and sensor models (all defaults if absent).
    gains : GainTargets or None
        ``[gains]``: design targets of the gain schedules (None if absent).
    mpc : MPCSettings
        ``[mpc]``: NMPC settings (all defaults if absent).
    flux_map : FluxMap or None
        ``flux.map``: a flux-map model of the coils (:mod:`spinectl.fluxmap`). When set,
        the plant model, the trim, the linearisation, the eq-20 table, the gain design
        and the NMPC use it instead of eq 16; ``flux`` (the Froehlich coefficients) stays
        the closed-form description the file also gives.
    source : str
        The file the parameters were read from ("" if built in code).

    Examples
    --------
    >>> from spinectl import load_params
    >>> p = load_params()
    >>> hot = p.with_(coil_resistance_ohm=3.0)     # a copy, validated again
    >>> hot.electrical.coil_resistance_ohm, p.electrical.coil_resistance_ohm
    (3.0, 2.5)
    >>> p.with_(coil_resistance_ohm=-1.0)          # doctest: +ELLIPSIS
    Traceback (most recent call last):
        ...
    spinectl.errors.ConfigError: ...coil_resistance_ohm...
    """

    name: str
    mechanics: Mechanics
    load: Load
    electrical: Electrical
    flux: FluxCoeffs
    geometry: Geometry
    timing: Timing
    control: ControlSettings = ControlSettings()
    gains: GainTargets | None = None
    mpc: MPCSettings = MPCSettings()
    flux_map: FluxMap | None = None
    source: str = ""

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.mechanics.joints

    def coil_torque(self, theta, current):
        """Torque of the left coil [N m] (eq 19) from the spine's coil model: the flux map
        when there is one, else eq 16's coefficients.

        Parameters
        ----------
        theta : float or array_like
            Joint angle [rad].
        current : float or array_like
            Coil current [A], broadcast against ``theta``.

        Returns
        -------
        numpy.ndarray
            Torque [N m], of the broadcast shape.
        """
        if self.flux_map is not None:
            th, i = np.broadcast_arrays(np.asarray(theta, float), np.asarray(current, float))
            return self.flux_map.torque(th, i)
        return fx.torque(theta, current, self.flux, check="off")

    def with_(self, **changes) -> SpineParams:
        """Copy with fields of the sub-records replaced, validated.

        Parameters
        ----------
        **changes
            Fields of the physical records by name (``coil_resistance_ohm=3.0``,
            ``springs_Nm_per_rad=(...)``), or whole records: ``flux``, ``flux_map``, ``control``,
            ``gains``, ``mpc`` (e.g. ``joints=2`` with ``control=ControlSettings()``, since
            the per-joint gains of the file no longer fit), ``name``.

        Returns
        -------
        SpineParams
        """
        new = self
        for k, v in changes.items():
            for sub in _RECORDS:
                rec = getattr(new, sub)
                if k in {f.name for f in dataclasses.fields(rec)}:
                    rec = _reparsed(rec, "parameters", sub,
                                    new.n if sub != "mechanics" else None, {k: v})
                    new = dataclasses.replace(new, **{sub: rec})
                    break
            else:
                if k in ("flux", "flux_map", "control", "gains", "mpc", "name"):
                    new = dataclasses.replace(new, **{k: v})
                else:
                    raise ConfigError(f"unknown parameter {k!r}")
        validate(new)
        return new


# --------------------------------------------------------------------------- loading

#: The physical tables of a parameter file and their records (all required).
_RECORDS = {"mechanics": Mechanics, "load": Load, "electrical": Electrical,
            "geometry": Geometry, "timing": Timing}
#: Every top-level key a parameter file may hold.
_TOP = ("name", *_RECORDS, "flux", "control", "gains", "mpc")
#: Most bus voltage / coil resistance, in current limits: at 100, a 1 % duty drives the
#: limit through the coil's resistance.
_MAX_STALL_RATIO = 100.0
_FLUX_KEYS = ("file", "alpha", "beta", "alpha_se", "beta_se", "alpha_ci95", "beta_ci95",
              "degree", "theta_range_rad",
              "current_range_A", "current_valid_A", "source", "stats", "covariance", "dof",
              "map")


def _flux_map(tab: dict, where: str, base: Path) -> FluxMap | None:
    """``flux.map``: the flux-map file (relative to the parameter file), or None."""
    if "map" not in tab:
        return None
    if not isinstance(tab["map"], str) or not tab["map"]:
        raise ConfigError(f"{where}: field 'flux.map': expected the path of a flux-map file "
                          f"(as the flux-map fit writes it), got {show(tab['map'])}")
    path = base / tab["map"]
    if not path.is_file():
        raise ConfigError(f"{where}: field 'flux.map': no such file {path}")
    return FluxMap.from_toml(path)


def _numbers(where: str, key: str, value) -> tuple[float, ...]:
    """A list of finite numbers (a field of ``[flux]``)."""
    ok = isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if not ok:
        raise ConfigError(f"{where}: field '{key}': expected a list of numbers, got "
                          f"{show(value)}")
    if not all(np.isfinite(v) for v in value):
        raise ConfigError(f"{where}: field '{key}': expected finite numbers, got {show(value)}")
    return tuple(float(v) for v in value)


def _covariance(where: str, value, p: int) -> tuple[tuple[float, ...], ...]:
    """``flux.covariance``: a symmetric positive semi-definite p x p matrix of finite
    numbers (the covariance of ``[alpha, beta]``)."""
    if not isinstance(value, list) or len(value) != p or \
            not all(isinstance(r, list) and len(r) == p for r in value):
        raise ConfigError(f"{where}: field 'flux.covariance': expected {p} rows of {p} numbers "
                          "(the covariance of [alpha, beta])")
    c = np.array([_numbers(where, "flux.covariance", r) for r in value])
    scale = max(float(np.max(np.abs(c))), 1e-300)
    if not np.allclose(c, c.T, rtol=1e-6, atol=1e-12 * scale):
        raise ConfigError(f"{where}: field 'flux.covariance': expected a symmetric matrix")
    if np.min(np.linalg.eigvalsh((c + c.T) / 2)) < -1e-9 * scale:
        raise ConfigError(f"{where}: field 'flux.covariance': expected a positive "
                          "semi-definite matrix (a negative eigenvalue)")
    return tuple(tuple(float(v) for v in r) for r in c)


def load_coeffs(path: str | Path) -> FluxCoeffs:
    """Read flux coefficients from a TOML file with a ``[flux]`` table (as the fit writes).

    Parameters
    ----------
    path : str or pathlib.Path
        The coefficient file.

    Returns
    -------
    FluxCoeffs
        The alpha [Wb] and beta [A] coefficients of eq 16.

    Raises
    ------
    ConfigError
        When the file has no ``[flux]`` table or the table is not valid.
    """
    path = Path(path)
    doc = read_toml(path, "coefficient file")
    if "flux" not in doc:
        raise ConfigError(f"{path}: missing table [flux]")
    return _flux_from_table(doc["flux"], str(path), path.parent)


def _flux_from_table(tab: dict, where: str, base: Path) -> FluxCoeffs:
    check_keys(tab, _FLUX_KEYS, where, "flux")
    if "file" in tab:
        return load_coeffs(base / tab["file"])
    for key in ("alpha", "beta"):
        if key not in tab:
            raise ConfigError(f"{where}: missing field 'flux.{key}'")
    kw = {}
    alpha = _numbers(where, "flux.alpha", tab["alpha"])
    beta = _numbers(where, "flux.beta", tab["beta"])
    if len(alpha) != len(beta) or len(alpha) < 2:
        raise ConfigError(
            f"{where}: fields 'flux.alpha' and 'flux.beta': expected lists of equal "
            f"length >= 2, got {len(alpha)} and {len(beta)}"
        )
    for key in ("alpha_se", "beta_se", "theta_range_rad", "current_range_A"):
        if key in tab:
            kw[key] = _numbers(where, f"flux.{key}", tab[key])
    if "current_valid_A" in tab:
        v = tab["current_valid_A"]
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
            raise ConfigError(f"{where}: field 'flux.current_valid_A': expected a positive "
                              f"number, got {show(v)}")
        kw["current_valid_A"] = float(v)
    if "covariance" in tab:
        kw["covariance"] = _covariance(where, tab["covariance"], 2 * len(alpha))
        dof = tab.get("dof")
        if dof is not None and (isinstance(dof, bool) or not isinstance(dof, int) or dof < 1):
            raise ConfigError(f"{where}: field 'flux.dof': expected an integer >= 1, got "
                              f"{show(dof)}")
        kw["dof"] = dof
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

    Examples
    --------
    >>> from spinectl import load_params
    >>> p = load_params()                # the shipped P1 spine, data/spine_p1.toml
    >>> p.n, p.mechanics.module_mass_kg, p.electrical.bus_voltage_V
    (5, 0.31, 47.6)
    >>> p.flux.alpha                     # eq 16, highest power of theta first [Wb]
    (2.5242, -1.1867, 0.1599)
    """
    path = Path(path) if path is not None else data_path(DEFAULT_SPINE)
    where = str(path)
    doc = read_toml(path, "parameter file")
    check_keys(doc, _TOP, where)
    recs = {}
    for sec, cls in _RECORDS.items():
        if not isinstance(doc.get(sec), dict):
            raise ConfigError(f"{where}: missing table [{sec}]")
        joints = recs["mechanics"].joints if "mechanics" in recs else doc[sec].get("joints")
        recs[sec] = parse(cls, doc[sec], where, sec,
                          joints=joints if isinstance(joints, int) else None)
    if not isinstance(doc.get("flux"), dict):
        raise ConfigError(f"{where}: missing table [flux]")
    flux = _flux_from_table(doc["flux"], where, path.parent)
    n = recs["mechanics"].joints
    control = parse(ControlSettings, doc.get("control", {}), where, "control", joints=n)
    gains = (parse(GainTargets, doc["gains"], where, "gains", joints=n)
             if "gains" in doc else None)
    mpc = parse(MPCSettings, doc.get("mpc", {}), where, "mpc")
    mpc.check(where)
    name = doc.get("name", path.stem)
    if not isinstance(name, str):
        raise ConfigError(f"{where}: field 'name': expected a string, got {show(name)}")
    p = SpineParams(name=name, flux=flux, control=control, gains=gains, mpc=mpc,
                    flux_map=_flux_map(doc["flux"], where, path.parent), source=where,
                    **recs)
    validate(p, where)
    return p


def _plain(value):
    """A record's value as TOML would give it (lists, Python numbers)."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def _reparsed(rec, where: str, section: str, joints: int | None, changes: dict | None = None):
    """``rec`` with ``changes`` checked again by the schema as a file's table (the list
    lengths per joint too) and normalised."""
    values = {f.name: getattr(rec, f.name) for f in dataclasses.fields(rec)} | (changes or {})
    table = {k: _plain(v) for k, v in values.items() if v is not None}
    return parse(type(rec), table, where, section, joints=joints)


def validate(p: SpineParams, where: str | None = None) -> None:
    """Raise :class:`ConfigError` naming the first impossible field of ``p``.

    Every record is checked against its schema (types, ranges, list lengths), then the
    checks that involve several fields.

    Parameters
    ----------
    p : SpineParams
        The parameters.
    where : str, optional
        Named first in the message (default: the file they were read from).
    """
    where = where or p.source or "parameters"

    def bad(field_, expected, got):
        raise ConfigError(f"{where}: field '{field_}': expected {expected}, got {show(got)}")

    n = _reparsed(p.mechanics, where, "mechanics", None).joints
    for sec in (*_RECORDS, "control"):
        _reparsed(getattr(p, sec), where, sec, n)
    if p.gains is not None:
        _reparsed(p.gains, where, "gains", n)
    m = p.mechanics
    if m.inertia_com_kgm2 < 0:
        ml2 = m.module_mass_kg * m.com_distance_m**2
        bad("mechanics.module_inertia_kgm2",
            f">= m l_c^2 = {ml2:.4g} kg m^2 (inertia about the joint)", m.module_inertia_kgm2)
    if m.com_distance_m > m.link_length_m:
        bad("mechanics.com_distance_m", f"<= link_length_m = {m.link_length_m}", m.com_distance_m)
    if 2 * m.joint_limit_rad > p.geometry.flexibility_rad * (1 + 1e-9):
        bad("mechanics.joint_limit_rad", f"at most geometry.flexibility_rad / 2 = "
            f"{p.geometry.flexibility_rad / 2:.6g} rad (the core closes at theta_f / 2)",
            m.joint_limit_rad)
    e = p.electrical
    if e.bus_voltage_V / e.coil_resistance_ohm > _MAX_STALL_RATIO * e.current_limit_A:
        bad("electrical.bus_voltage_V", f"at most {_MAX_STALL_RATIO:g} x coil_resistance_ohm x "
            f"current_limit_A = {_MAX_STALL_RATIO * e.coil_resistance_ohm * e.current_limit_A:g}"
            " V (a 1 % duty must not drive more than the current limit)", e.bus_voltage_V)
    t = p.timing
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
    if p.flux_map is not None:
        lo, hi = p.flux_map.theta_range_rad
        if lo > -lim * (1 - 1e-9) or hi < lim * (1 - 1e-9):
            bad("mechanics.joint_limit_rad", f"a joint range inside the flux map's angles "
                f"[{lo:.6g}, {hi:.6g}] rad ({p.flux_map.source})", lim)


def damping(p: SpineParams, mass_diag) -> np.ndarray:
    """Joint damping d_j [N m s/rad]: explicit values, or 2 zeta sqrt(k_j M_jj(0)).

    Parameters
    ----------
    p : SpineParams
        Parameters: the explicit damping, or the springs [N m/rad] and the damping ratio.
    mass_diag : array_like
        Diagonal of the mass matrix at the upright pose, M_jj(0) [kg m^2], N values.

    Returns
    -------
    numpy.ndarray
        Damping per joint [N m s/rad], N values.
    """
    m = p.mechanics
    if m.damping_Nms_per_rad is not None:
        return np.array(m.damping_Nms_per_rad)
    k = np.array(m.springs_Nm_per_rad)
    return 2.0 * m.damping_ratio * np.sqrt(k * np.asarray(mass_diag))
