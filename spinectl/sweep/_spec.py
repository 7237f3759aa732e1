"""Sweep specs: reading and validating the TOML that describes a sweep
(``data/compare_default.toml`` lists every key)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from .. import scenarios
from ..config import check_keys, convert, show
from ..errors import ConfigError
from ..io import read_toml
from ..params import data_path

#: The shipped sweep spec (in the data folder) that :func:`load_spec` reads by default.
DEFAULT_SPEC = "compare_default.toml"

#: Keys of a ``[[scenarios]]`` entry that the sweep itself interprets; every other key
#: is passed to the scenario builder.
_ENTRY_KEYS = {"kind", "group", "vary", "controllers", "exclude_controllers", "perturb",
               "rank_by", "label", "sensors", "seeds"}
_PERTURBATION_KINDS = ("coil_resistance", "springs", "supply_voltage", "flux", "param")


# ============================================================================ spec


@dataclass(frozen=True)
class ScenarioEntry:
    """One ``[[scenarios]]`` entry: a builder (``kind``) with fixed options and options
    varied over a Cartesian product (``vary``).

    Parameters
    ----------
    index : int
        Position of the entry in the spec (0-based).
    kind : str
        The builder, a key of :data:`spinectl.scenarios.CLOSED_LOOP`.
    group : str
        Label of the entry's summary table (default: the kind).
    options : dict
        Fixed options of the builder (SI units but where a name says ``_deg``).
    vary : dict
        Option -> list of values: one scenario per combination.
    controllers : tuple of str, optional
        Only these controllers (None: every controller of the sweep).
    exclude_controllers : tuple of str
        Controllers left out of this entry.
    perturb : bool
        Also run every ``[[perturbations]]`` value.
    rank_by : str, optional
        The summary's rank metric of the entry (lower is better).
    label : str
        Added to the entry's scenario names, ``"[label]"``.
    sensors : dict
        Overrides of the sweep's ``[sensors]`` (``encoder_rad`` [rad],
        ``current_noise_A`` [A]).
    seeds : tuple of int, optional
        The entry's own seeds (None: the sweep's).
    """

    index: int
    kind: str
    group: str
    options: dict
    vary: dict
    controllers: tuple[str, ...] | None = None  # None: every controller of the sweep
    exclude_controllers: tuple[str, ...] = ()
    perturb: bool = False
    rank_by: str | None = None
    label: str = ""
    sensors: dict = field(default_factory=dict)  # overrides of the sweep's [sensors]
    seeds: tuple[int, ...] | None = None  # None: the sweep's seeds


@dataclass(frozen=True)
class Perturbation:
    """One ``[[perturbations]]`` entry: a parameter changed over a list of values.

    Parameters
    ----------
    index : int
        Position of the entry in the spec (0-based).
    name : str
        Its name in run names and the report.
    kind : str
        ``coil_resistance``, ``springs`` or ``supply_voltage`` (``values`` are scale
        factors of the nominal value), ``flux`` (``values`` are shifts ``z`` in standard
        errors: alpha + z se_alpha and beta - z se_beta, so z > 0 is a stronger actuator;
        z = +-1.96 are the 95 % confidence bounds) or ``param`` (``field`` of
        :meth:`SpineParams.with_`, scaled).
    values : tuple of float
        Scale factors [-] or shifts z [standard errors].
    field : str
        The scaled field of a ``param`` perturbation.
    rel_se : tuple of float, optional
        Flux: relative standard errors when the parameters carry none, one value for
        every coefficient or one per coefficient (alpha..., beta...).
    se_file : str, optional
        Flux: coefficient TOML whose standard errors to use.
    """

    index: int
    name: str
    kind: str
    values: tuple[float, ...]
    field: str = ""
    rel_se: tuple[float, ...] | None = None  # flux: relative standard errors when params
    # carry none: one value for every coefficient, or one per coefficient [alpha..., beta...]
    se_file: str | None = None  # flux: coefficient TOML whose standard errors to use

    @property
    def nominal(self) -> float:
        """The value that leaves the parameters unchanged (1 for scales, 0 for z)."""
        return 0.0 if self.kind == "flux" else 1.0

    @property
    def unit(self) -> str:
        """The unit of :attr:`values`: ``scale [-]`` or ``z [standard errors]``."""
        return "z [standard errors]" if self.kind == "flux" else "scale [-]"


@dataclass(frozen=True)
class SweepSpec:
    """A parsed and validated sweep spec (see ``data/compare_default.toml``).

    Parameters
    ----------
    name : str
        The sweep's name (default: the file's stem).
    source : str
        The spec file (in error messages).
    text : str
        The spec as written (copied into the report).
    params_path : str, optional
        The spine parameter file (None: the shipped P1).
    seeds : tuple of int
        One run per seed (sensor noise).
    native : bool
        Compile the closed loops to C (False: CasADi VM, same numbers).
    max_points : int
        Time-series rows kept per run.
    sensors : dict
        ``encoder_rad`` [rad] and ``current_noise_A`` [A] of the scenarios without their
        own (absent: the parameter file's ``[control]`` sensor models).
    controllers : tuple of str, optional
        The controllers compared (None: every available one).
    exclude : tuple of str
        Controllers left out.
    controller_options : dict
        Controller name -> keyword options of :func:`spinectl.controllers.make`.
    scenarios : tuple of ScenarioEntry
    perturbations : tuple of Perturbation
    report : dict
        The ``[report]`` table (title, ``tolerance_deg``, Table III data, ...).
    description : str
    run_time_limit_s : float, optional
        Wall-time limit of one Python-side run [s].
    max_estimated_run_s : float, optional
        Python-side runs estimated longer [s] are not run.
    max_estimated_controller_s : float, optional
        Nor the groups of a Python-side controller's runs past this estimated total [s].
    """

    name: str
    source: str
    text: str
    params_path: str | None
    seeds: tuple[int, ...]
    native: bool
    max_points: int
    sensors: dict
    controllers: tuple[str, ...] | None  # None: controllers.available()
    exclude: tuple[str, ...]
    controller_options: dict
    scenarios: tuple[ScenarioEntry, ...]
    perturbations: tuple[Perturbation, ...]
    report: dict = field(default_factory=dict)
    description: str = ""
    run_time_limit_s: float | None = None
    max_estimated_run_s: float | None = None  # Python-side runs estimated longer: not run
    max_estimated_controller_s: float | None = None  # and a Python-side controller's runs
    # (in spec order) past this estimated total: not run

    def __repr__(self):
        return (f"SweepSpec({self.name!r} from {self.source}: {len(self.scenarios)} scenario "
                f"entries, {len(self.perturbations)} perturbations, seeds {list(self.seeds)})")


def load_spec(path: str | Path | None = None) -> SweepSpec:
    """Read and validate a sweep spec (TOML).

    Parameters
    ----------
    path : str or Path, optional
        The spec file; ``None`` loads the shipped default (:data:`DEFAULT_SPEC`).

    Returns
    -------
    SweepSpec

    Raises
    ------
    ConfigError
        One line naming the file and the key that is wrong.
    """
    path = Path(path) if path is not None else data_path(DEFAULT_SPEC)
    if path.is_dir():
        raise ConfigError(f"{path}: not a readable text file (a folder)")
    doc = read_toml(path, "sweep spec")
    return parse_spec(doc, str(path), path.parent, path.read_text(encoding="utf-8-sig"))


class _Where:
    """Builds "file: field 'key'" messages."""

    def __init__(self, where: str):
        self.where = where

    def err(self, key: str, msg: str) -> ConfigError:
        """The error naming ``key`` of this file.

        Parameters
        ----------
        key : str
            Dotted key, e.g. ``"sweep.seeds"``.
        msg : str
            What is wrong.

        Returns
        -------
        ConfigError
        """
        return ConfigError(f"{self.where}: field '{key}': {msg}")


def _check_keys(w: _Where, prefix: str, table: dict, allowed: Iterable[str]):
    """Unknown keys of a table refused, the closest valid name suggested (the schema's)."""
    check_keys(table, sorted(allowed), w.where, prefix.removesuffix(".") or None)


#: Largest seed (numpy's generators take 0 .. 2^32 - 1).
SEED_MAX = 2**32 - 1
#: The schema's types of the spec's value kinds.
_KINDS = {bool: bool, int: int, float: float, str: str, "strs": tuple[str, ...],
          "floats": tuple[float, ...], "ints": tuple[int, ...]}


def _get(w, table, key, prefix, kind, default=None, required=False, **checks):
    """``table[key]`` checked by the configuration schema (``checks``: its bounds), or
    ``default`` when absent (an error if ``required``)."""
    if key not in table:
        if required:
            raise ConfigError(f"{w.where}: missing field '{prefix}{key}'")
        return default
    v = table[key]
    if kind is dict:
        if not isinstance(v, dict):
            raise w.err(prefix + key, f"expected a table, got {show(v)}")
        return v
    return convert(v, _KINDS[kind], f"{w.where}: field '{prefix}{key}'", **checks)


def parse_spec(doc: dict, where: str = "spec", base: Path | None = None,
               text: str = "") -> SweepSpec:
    """Validate a spec already read from TOML.

    Parameters
    ----------
    doc : dict
        The parsed TOML.
    where : str
        The spec's file name (in error messages).
    base : Path, optional
        Folder of relative paths (default: the working directory).
    text : str
        The spec as written.

    Returns
    -------
    SweepSpec

    Raises
    ------
    ConfigError
        One line naming the file and the key that is wrong.
    """
    w = _Where(where)
    base = Path(base) if base is not None else Path.cwd()
    _check_keys(w, "", doc, ("sweep", "sensors", "controllers", "scenarios", "perturbations",
                             "report"))
    sw = _get(w, doc, "sweep", "", dict, {})
    _check_keys(w, "sweep.", sw, ("name", "description", "params", "seeds", "native",
                                  "max_points", "run_time_limit_s", "max_estimated_run_s",
                                  "max_estimated_controller_s"))
    max_est = _get(w, sw, "max_estimated_run_s", "sweep.", float, gt=0)
    max_ctrl = _get(w, sw, "max_estimated_controller_s", "sweep.", float, gt=0)
    limit = _get(w, sw, "run_time_limit_s", "sweep.", float, gt=0)
    params_path = _get(w, sw, "params", "sweep.", str)
    if params_path is not None:
        pp = (base / params_path) if not Path(params_path).is_absolute() else Path(params_path)
        if not pp.is_file():
            raise w.err("sweep.params", f"no such parameter file {str(pp)!r}")
        params_path = str(pp.resolve())
    seeds = _get(w, sw, "seeds", "sweep.", "ints", (0,), ge=0, le=SEED_MAX)
    max_points = _get(w, sw, "max_points", "sweep.", int, 500, ge=10)

    sensors = _parse_sensors(w, _get(w, doc, "sensors", "", dict, {}), "sensors.")

    names, exclude, options = _parse_controllers(w, doc)

    raw = doc.get("scenarios", [])
    if not isinstance(raw, list) or not raw or not all(isinstance(e, dict) for e in raw):
        raise w.err("scenarios", "expected at least one [[scenarios]] table")
    entries = tuple(_parse_entry(w, i, e, base) for i, e in enumerate(raw))

    perts = _parse_perturbations(w, doc, base, entries)

    rep = _parse_report(w, doc)
    return SweepSpec(
        name=_get(w, sw, "name", "sweep.", str, Path(where).stem),
        description=_get(w, sw, "description", "sweep.", str, ""),
        source=where, text=text, params_path=params_path, seeds=seeds,
        native=_get(w, sw, "native", "sweep.", bool, True), max_points=max_points,
        sensors=sensors, controllers=names, exclude=exclude, controller_options=options,
        scenarios=entries, perturbations=perts, report=rep, run_time_limit_s=limit,
        max_estimated_run_s=max_est, max_estimated_controller_s=max_ctrl)


def _parse_sensors(w: _Where, sens: dict, prefix: str) -> dict:
    """A [sensors] table: absent keys use the parameter file's [control] sensor models."""
    _check_keys(w, prefix, sens, ("encoder_rad", "current_noise_A"))
    sensors = {}
    for k in ("encoder_rad", "current_noise_A"):
        v = _get(w, sens, k, prefix, float, ge=0)
        if v is not None:
            sensors[k] = v
    return sensors


def _parse_entry(w: _Where, i: int, e: dict, base: Path) -> ScenarioEntry:
    pre = f"scenarios[{i}]."
    kind = _get(w, e, "kind", pre, str, required=True)
    if kind not in scenarios.CLOSED_LOOP:
        raise w.err(pre + "kind", f"unknown scenario kind {kind!r} (expected one of "
                    f"{', '.join(sorted(scenarios.CLOSED_LOOP))})")
    vary = _get(w, e, "vary", pre, dict, {})
    for k, v in vary.items():
        if not isinstance(v, list) or not v:
            raise w.err(f"{pre}vary.{k}", f"expected a non-empty list of values, got {v!r}")
    opts = {k: v for k, v in e.items() if k not in _ENTRY_KEYS}
    both = set(opts) & set(vary)
    if both:
        k = sorted(both)[0]
        raise w.err(pre + k, "given both as a fixed option and under vary")
    allowed, var_kw = scenarios.options(kind)
    for k in list(opts) + [f"vary.{k}" for k in vary]:
        name = k.removeprefix("vary.")
        if not var_kw and name not in allowed:
            raise w.err(pre + k, f"unknown option of scenario kind {kind!r} (expected one of "
                        f"{', '.join(sorted(_ENTRY_KEYS | set(allowed)))})")
    if kind == "csv":
        f = opts.get("file")
        if not isinstance(f, str):
            raise w.err(pre + "file", "expected the path of a CSV time series")
        fp = base / f if not Path(f).is_absolute() else Path(f)
        if not fp.is_file():
            raise w.err(pre + "file", f"no such file {str(fp)!r}")
        opts["file"] = str(fp.resolve())
    ctrls = _get(w, e, "controllers", pre, "strs") if "controllers" in e else None
    excl = _get(w, e, "exclude_controllers", pre, "strs", ())
    entry = ScenarioEntry(
        index=i, kind=kind, group=_get(w, e, "group", pre, str, kind), options=opts, vary=vary,
        controllers=ctrls, exclude_controllers=excl,
        perturb=_get(w, e, "perturb", pre, bool, False),
        rank_by=_get(w, e, "rank_by", pre, str), label=_get(w, e, "label", pre, str, ""),
        sensors=_parse_sensors(w, _get(w, e, "sensors", pre, dict, {}), pre + "sensors."),
        seeds=_get(w, e, "seeds", pre, "ints", ge=0, le=SEED_MAX) if "seeds" in e else None)
    return entry


def _parse_perturbation(w: _Where, i: int, e: dict, base: Path) -> Perturbation:
    pre = f"perturbations[{i}]."
    kind = _get(w, e, "kind", pre, str, required=True)
    if kind not in _PERTURBATION_KINDS:
        raise w.err(pre + "kind", f"unknown perturbation kind {kind!r} (expected one of "
                    f"{', '.join(_PERTURBATION_KINDS)})")
    allowed = {"kind", "name", "scale"} if kind != "flux" else {"kind", "name", "z", "rel_se",
                                                                  "se_file"}
    if kind == "param":
        allowed = allowed | {"field"}
    _check_keys(w, pre, e, allowed)
    vkey = "z" if kind == "flux" else "scale"
    values = _get(w, e, vkey, pre, "floats", required=True)
    if kind != "flux" and any(v <= 0 for v in values):
        raise w.err(pre + vkey, f"expected positive scale factors, got {list(values)}")
    fld = ""
    if kind == "param":
        fld = _get(w, e, "field", pre, str, required=True)
    rel_se = None
    if "rel_se" in e:
        v = e["rel_se"]
        rel_se = ((_get(w, e, "rel_se", pre, float),) if not isinstance(v, list)
                  else _get(w, e, "rel_se", pre, "floats"))
        if any(r <= 0 for r in rel_se):
            raise w.err(pre + "rel_se", f"expected positive relative errors, got {v}")
    se_file = _get(w, e, "se_file", pre, str)
    if se_file is not None:
        fp = base / se_file if not Path(se_file).is_absolute() else Path(se_file)
        if not fp.is_file():
            raise w.err(pre + "se_file", f"no such coefficient file {str(fp)!r}")
        se_file = str(fp.resolve())
    return Perturbation(index=i, name=_get(w, e, "name", pre, str, fld or kind), kind=kind,
                        values=values, field=fld, rel_se=rel_se, se_file=se_file)


def _parse_controllers(w: _Where, doc: dict) -> tuple:
    """The [controllers] table: (names or None for "all", excluded names, options)."""
    ct = _get(w, doc, "controllers", "", dict, {})
    _check_keys(w, "controllers.", ct, ("include", "exclude", "options"))
    include = ct.get("include", "all")
    if include == "all":
        names = None
    else:
        names = _get(w, ct, "include", "controllers.", "strs")
        if not names:
            raise w.err("controllers.include", "expected \"all\" or a non-empty list of names")
    exclude = _get(w, ct, "exclude", "controllers.", "strs", ())
    options = _get(w, ct, "options", "controllers.", dict, {})
    for k, v in options.items():
        if not isinstance(v, dict):
            raise w.err(f"controllers.options.{k}", f"expected a table of keyword options, "
                        f"got {v!r}")
    return names, exclude, options


def _parse_perturbations(w: _Where, doc: dict, base: Path, entries: tuple) -> tuple:
    """The [[perturbations]] tables (unique names; only where an entry uses them)."""
    rawp = doc.get("perturbations", [])
    if not isinstance(rawp, list) or not all(isinstance(e, dict) for e in rawp):
        raise w.err("perturbations", "expected [[perturbations]] tables")
    perts = tuple(_parse_perturbation(w, i, e, base) for i, e in enumerate(rawp))
    if perts and not any(e.perturb for e in entries):
        raise w.err("perturbations", "no [[scenarios]] entry has perturb = true, so no run "
                    "would use them")
    names_p = [p.name for p in perts]
    if len(set(names_p)) != len(names_p):
        raise w.err("perturbations", f"names must be unique, got {names_p}")
    return perts


def _parse_report(w: _Where, doc: dict) -> dict:
    """The [report] table, its keys checked."""
    rep = _get(w, doc, "report", "", dict, {})
    _check_keys(w, "report.", rep, ("title", "table3_measured_W", "table3_measured_source",
                                    "sensitivity_metrics", "tolerance_deg"))
    _get(w, rep, "tolerance_deg", "report.", float, gt=0)
    if "table3_measured_W" in rep:
        _get(w, rep, "table3_measured_W", "report.", "floats")
    if "sensitivity_metrics" in rep:
        _get(w, rep, "sensitivity_metrics", "report.", "strs")
    return rep
