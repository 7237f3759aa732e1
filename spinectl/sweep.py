"""Scenario sweeps: controllers x scenarios x parameter perturbations x seeds.

A sweep is described by a TOML spec (the shipped default is
``data/compare_default.toml``; see it for every key). :func:`load_spec` parses and
validates it (a bad key is a one-line :class:`~spinectl.errors.ConfigError` naming
the key), :func:`expand` turns it into independent :class:`Task` objects, each with
a stable key (a hash of everything that defines its result: controller and its
options, scenario, plant and design parameters, sensors, seed and the model code),
and :func:`run_sweep` runs them.

Execution
---------
* Results are cached on disk, one file per task key, written as each task
  finishes: an interrupted sweep restarts and computes only the missing tasks.
* Before the tasks fan out, every controller is built once (the builds run in
  parallel, one per worker): this designs it (a gain schedule takes seconds) and
  compiles its rolled closed-loop chunk to C (:mod:`spinectl.codegen`, cached by
  source hash). The built controller travels pickled with its tasks, so the
  workers neither design it again nor compile the same code twice: they load the
  shared libraries. Built controllers are cached with the results.
* Default executor: local worker processes (``spawn`` start method, all cores);
  ``workers=1`` runs in this process. With ``scheduler="tcp://HOST:PORT"`` (or a
  ``distributed.Client``) the tasks run on a Dask distributed cluster (the
  ``dask`` extra); a task whose worker is lost is rescheduled by Dask and one
  that raises is retried.
* The plant runs with the (perturbed) parameters of the task; the controller is
  always designed on the nominal parameters, as it would be before touching the
  hardware: the perturbations measure robustness to model error.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import heapq
import importlib
import inspect
import itertools
import json
import math
import os
import pickle
import platform
import re
import sys
import tempfile
import time
import tomllib
import warnings
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError, SpinectlError
from .fingerprint import code_fingerprint, fingerprint_files, hash_files  # noqa: F401

DEFAULT_SPEC = "compare_default.toml"

#: Keys of a ``[[scenarios]]`` entry that the sweep itself interprets; every other key
#: is passed to the scenario builder.
_ENTRY_KEYS = {"kind", "group", "vary", "controllers", "exclude_controllers", "perturb",
               "rank_by", "label", "sensors", "seeds"}
_PERTURBATION_KINDS = ("coil_resistance", "springs", "supply_voltage", "flux", "param")
_SCALE_FIELD = {"coil_resistance": "coil_resistance_ohm", "springs": "springs_Nm_per_rad",
                "supply_voltage": "bus_voltage_V"}


# ============================================================================ spec


@dataclass(frozen=True)
class ScenarioEntry:
    """One ``[[scenarios]]`` entry: a builder (``kind``) with fixed options and options
    varied over a Cartesian product (``vary``)."""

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

    ``kind`` is coil_resistance, springs or supply_voltage (``values`` are scale
    factors of the nominal value), flux (``values`` are shifts ``z`` in standard
    errors: alpha + z se_alpha and beta - z se_beta, so z > 0 is a stronger actuator;
    z = +-1.96 are the 95 % confidence bounds) or param (``field`` of
    :meth:`SpineParams.with_`, scaled).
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
        return "z [standard errors]" if self.kind == "flux" else "scale [-]"


@dataclass(frozen=True)
class SweepSpec:
    """A parsed and validated sweep spec (see ``data/compare_default.toml``)."""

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


def _data_path(name: str) -> Path:
    from .params import data_path
    return data_path(name)


def load_spec(path: str | Path | None = None) -> SweepSpec:
    """Read and validate a sweep spec (TOML); ``None`` loads the shipped default.

    Raises
    ------
    ConfigError
        One line naming the file and the key that is wrong.
    """
    path = Path(path) if path is not None else _data_path(DEFAULT_SPEC)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such sweep spec") from None
    except (IsADirectoryError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not a readable text file ({e})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    return parse_spec(doc, str(path), path.parent, text)


class _Where:
    """Builds 'file: key' messages."""

    def __init__(self, where: str):
        self.where = where

    def err(self, key: str, msg: str) -> ConfigError:
        return ConfigError(f"{self.where}: key '{key}': {msg}")


def _check_keys(w: _Where, prefix: str, table: dict, allowed: Iterable[str]):
    allowed = set(allowed)
    for k in table:
        if k not in allowed:
            raise w.err(f"{prefix}{k}",
                        f"unknown key (expected one of {', '.join(sorted(allowed))})")


def _get(w, table, key, prefix, kind, default=None, required=False):
    if key not in table:
        if required:
            raise w.err(prefix + key, "missing")
        return default
    v = table[key]
    name = prefix + key
    if kind is bool:
        if not isinstance(v, bool):
            raise w.err(name, f"expected true or false, got {v!r}")
    elif kind is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise w.err(name, f"expected an integer, got {v!r}")
    elif kind is float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise w.err(name, f"expected a finite number, got {v!r}")
        v = float(v)
    elif kind is str:
        if not isinstance(v, str):
            raise w.err(name, f"expected a string, got {v!r}")
    elif kind is dict:
        if not isinstance(v, dict):
            raise w.err(name, f"expected a table, got {v!r}")
    elif kind == "strs":
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
            raise w.err(name, f"expected a list of strings, got {v!r}")
        v = tuple(v)
    elif kind == "floats":
        if not isinstance(v, list) or not v or not all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                for x in v):
            raise w.err(name, f"expected a non-empty list of numbers, got {v!r}")
        v = tuple(float(x) for x in v)
    elif kind == "ints":
        if not isinstance(v, list) or not v or not all(
                isinstance(x, int) and not isinstance(x, bool) for x in v):
            raise w.err(name, f"expected a non-empty list of integers, got {v!r}")
        v = tuple(v)
    return v


def parse_spec(doc: dict, where: str = "spec", base: Path | None = None,
               text: str = "") -> SweepSpec:
    """Validate a spec already read from TOML (``base``: folder for relative paths)."""
    w = _Where(where)
    base = Path(base) if base is not None else Path.cwd()
    _check_keys(w, "", doc, ("sweep", "sensors", "controllers", "scenarios", "perturbations",
                             "report"))
    sw = _get(w, doc, "sweep", "", dict, {})
    _check_keys(w, "sweep.", sw, ("name", "description", "params", "seeds", "native",
                                  "max_points", "run_time_limit_s", "max_estimated_run_s",
                                  "max_estimated_controller_s"))
    max_est = _get(w, sw, "max_estimated_run_s", "sweep.", float)
    max_ctrl = _get(w, sw, "max_estimated_controller_s", "sweep.", float)
    for k, v in (("max_estimated_run_s", max_est), ("max_estimated_controller_s", max_ctrl)):
        if v is not None and v <= 0:
            raise w.err(f"sweep.{k}", f"expected a positive number, got {v}")
    limit = _get(w, sw, "run_time_limit_s", "sweep.", float)
    if limit is not None and limit <= 0:
        raise w.err("sweep.run_time_limit_s", f"expected a positive number, got {limit}")
    params_path = _get(w, sw, "params", "sweep.", str)
    if params_path is not None:
        pp = (base / params_path) if not Path(params_path).is_absolute() else Path(params_path)
        if not pp.is_file():
            raise w.err("sweep.params", f"no such parameter file {str(pp)!r}")
        params_path = str(pp.resolve())
    seeds = _get(w, sw, "seeds", "sweep.", "ints", (0,))
    max_points = _get(w, sw, "max_points", "sweep.", int, 500)
    if max_points < 10:
        raise w.err("sweep.max_points", f"expected an integer >= 10, got {max_points}")

    sensors = _parse_sensors(w, _get(w, doc, "sensors", "", dict, {}), "sensors.")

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

    raw = doc.get("scenarios", [])
    if not isinstance(raw, list) or not raw or not all(isinstance(e, dict) for e in raw):
        raise w.err("scenarios", "expected at least one [[scenarios]] table")
    entries = tuple(_parse_entry(w, i, e, base) for i, e in enumerate(raw))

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

    rep = _get(w, doc, "report", "", dict, {})
    _check_keys(w, "report.", rep, ("title", "table3_measured_W", "table3_measured_source",
                                    "sensitivity_metrics", "tolerance_deg"))
    if "tolerance_deg" in rep and _get(w, rep, "tolerance_deg", "report.", float) <= 0:
        raise w.err("report.tolerance_deg", f"expected a positive number, got "
                    f"{rep['tolerance_deg']}")
    if "table3_measured_W" in rep:
        _get(w, rep, "table3_measured_W", "report.", "floats")
    if "sensitivity_metrics" in rep:
        _get(w, rep, "sensitivity_metrics", "report.", "strs")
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
        v = _get(w, sens, k, prefix, float)
        if v is not None and v < 0:
            raise w.err(f"{prefix}{k}", f"expected a number >= 0, got {v}")
        if v is not None:
            sensors[k] = v
    return sensors


#: Scenario kinds of a [[scenarios]] entry -> builder in spinectl.scenarios.
_KINDS = {"fig16": "fig16", "table3": "table3", "tip-torque": "tip_disturbance"}
#: Options any kind accepts; applied to the built scenario when the builder lacks them.
_GENERIC = ("load_kg", "duration_s")


def _scenario_builders() -> dict[str, Callable]:
    from . import scenarios as scn
    out = {k: getattr(scn, f) for k, f in _KINDS.items() if hasattr(scn, f)}
    if hasattr(scn, "reference_from_csv"):
        out["csv"] = _csv_scenario
    return out


def _parse_entry(w: _Where, i: int, e: dict, base: Path) -> ScenarioEntry:
    pre = f"scenarios[{i}]."
    kind = _get(w, e, "kind", pre, str, required=True)
    builders = _scenario_builders()
    if kind not in builders:
        known = ", ".join(sorted(set(builders) | set(_KINDS) | {"csv"}))
        extra = (" (not available in this version of spinectl.scenarios)"
                 if kind in _KINDS else f" (expected one of {known})")
        raise w.err(pre + "kind", f"unknown scenario kind {kind!r}{extra}")
    vary = _get(w, e, "vary", pre, dict, {})
    for k, v in vary.items():
        if not isinstance(v, list) or not v:
            raise w.err(f"{pre}vary.{k}", f"expected a non-empty list of values, got {v!r}")
    opts = {k: v for k, v in e.items() if k not in _ENTRY_KEYS}
    both = set(opts) & set(vary)
    if both:
        k = sorted(both)[0]
        raise w.err(pre + k, "given both as a fixed option and under vary")
    sig = inspect.signature(builders[kind])
    params = sig.parameters
    var_kw = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    allowed = [n for n, p in params.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
               and n not in ("n", "params")] + [g for g in _GENERIC if g not in params]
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
        seeds=_get(w, e, "seeds", pre, "ints") if "seeds" in e else None)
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


# ====================================================================== scenarios


def _csv_scenario(file: str, name: str | None = None, load_kg: float = 0.0,
                  duration_s: float | None = None, *, n: int = 5):
    """Closed-loop references (and disturbances) from a CSV file, with a tip load."""
    from .scenarios import reference_from_csv
    sc = reference_from_csv(file, n, name)
    ch = {"load_kg": float(load_kg), "meta": {**sc.meta, "load_kg": float(load_kg)}}
    if duration_s is not None:
        ch["duration_s"] = float(duration_s)
    return dataclasses.replace(sc, **ch)


def _build_scenarios(entry: ScenarioEntry, n: int, where: str) -> list[tuple[Any, dict]]:
    """All (Scenario, labels) of one entry (Cartesian product over ``vary``)."""
    fn = _scenario_builders()[entry.kind]
    sig = inspect.signature(fn).parameters
    keys = list(entry.vary)
    out = []
    for combo in itertools.product(*(entry.vary[k] for k in keys)):
        kw = {**entry.options, **dict(zip(keys, combo, strict=True))}
        generic = {k: kw.pop(k) for k in _GENERIC if k in kw and k not in sig}
        if "n" in sig:
            kw["n"] = n
        try:
            res = fn(**kw)
            scs = list(res) if isinstance(res, list | tuple) else [res]
            if generic:
                scs = [_override(sc, generic) for sc in scs]
        except SpinectlError as e:
            raise ConfigError(f"{where}: scenarios[{entry.index}] ({entry.kind}): {e}") from None
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{where}: scenarios[{entry.index}] ({entry.kind}): "
                              f"{str(e).splitlines()[0]}") from None
        for sc in scs:
            labels = {"group": entry.group, "kind": entry.kind,
                      **dict(zip(keys, combo, strict=True))}
            out.append((sc, labels))
    return out


def _override(sc, generic: dict):
    """A scenario with the tip load / duration replaced (named accordingly)."""
    ch, name = {}, sc.name
    if "load_kg" in generic:
        ch["load_kg"] = float(generic["load_kg"])
        ch["meta"] = {**sc.meta, "load_kg": float(generic["load_kg"])}
        name += f"-{float(generic['load_kg']):g}kg"
    if "duration_s" in generic:
        ch["duration_s"] = float(generic["duration_s"])
        name += f"-{float(generic['duration_s']):g}s"
    return dataclasses.replace(sc, name=name, **ch)


# ========================================================================== tasks


@dataclass(frozen=True)
class ControllerRequest:
    """A controller to build: name, keyword options, the parameters it is designed on."""

    name: str
    options: tuple  # sorted (key, value) pairs
    design: Any  # SpineParams
    native: bool = True

    def kwargs(self) -> dict:
        return dict(self.options)


def _for_load(req: ControllerRequest, scenario) -> ControllerRequest:
    """The request of a load-scheduled controller (``controllers.takes_load``) for the
    scenario's tip load: its ``load_kg`` option, unless the spec sets one."""
    from . import controllers
    opts = dict(req.options)
    if not controllers.takes_load(req.name) or "load_kg" in opts:
        return req
    opts["load_kg"] = float(scenario.load_kg)
    return dataclasses.replace(req, options=tuple(sorted(opts.items())))


@dataclass(frozen=True)
class Task:
    """One simulation: a controller on a scenario with (perturbed) plant parameters."""

    controller: ControllerRequest
    scenario: Any  # Scenario
    plant: Any  # SpineParams
    seed: int
    sensors: tuple  # (encoder_rad, current_noise_A)
    max_points: int
    labels: dict = field(default_factory=dict, compare=False)
    perturbation: str = "nominal"  # perturbation name
    pert_kind: str = ""
    pert_value: float | None = None
    time_limit_s: float | None = None  # Python-side controllers: wall-time limit (not in key)

    @functools.cached_property
    def key(self) -> str:
        return task_key(self)

    @functools.cached_property
    def run_id(self) -> str:
        """Readable, unique file stem for this run."""
        pert = "" if self.perturbation == "nominal" else f"_{self.perturbation}{self.pert_value:g}"
        return _slug(f"{self.controller.name}_{self.scenario.name}{pert}_s{self.seed}"
                     ) + "_" + self.key[:8]


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", s).strip("-")


def _strip(obj):
    """A JSON-able view of a dataclass tree without provenance strings."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _strip(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if f.name not in ("source", "stats")}
    if isinstance(obj, dict):
        return {str(k): _strip(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_strip(v) for v in obj]
    return obj


def request_key(req: ControllerRequest) -> str:
    """Stable hash of a controller request."""
    doc = {"controller": req.name, "options": _strip(list(req.options)),
           "design": _strip(req.design), "native": req.native, "code": code_fingerprint()}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=repr).encode()).hexdigest()[:24]


def task_key(t: Task) -> str:
    """Stable hash of a task's inputs (not of its labels)."""
    doc = {"controller": t.controller.name, "options": _strip(list(t.controller.options)),
           "design": _strip(t.controller.design), "native": t.controller.native,
           "scenario": t.scenario.key(), "plant": _strip(t.plant), "seed": t.seed,
           "sensors": list(t.sensors), "max_points": t.max_points, "code": code_fingerprint()}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=repr).encode()).hexdigest()[:24]


def _perturbed(params, pert: Perturbation, value: float, where: str):
    """``params`` with one perturbation applied."""
    import numpy as np

    from .params import load_coeffs

    try:
        if pert.kind in _SCALE_FIELD or pert.kind == "param":
            fld = _SCALE_FIELD.get(pert.kind, pert.field)
            cur = _find_field(params, fld)
            if cur is None:
                raise ConfigError(f"unknown parameter {fld!r}")
            new = (tuple(float(c) * value for c in cur) if isinstance(cur, tuple)
                   else float(cur) * value)
            return params.with_(**{fld: new})
        c = params.flux
        a_se, b_se = c.alpha_se, c.beta_se
        if pert.se_file:
            src = load_coeffs(pert.se_file)
            a_se, b_se = src.alpha_se, src.beta_se
            if a_se is None or b_se is None:
                raise ConfigError(f"{pert.se_file} has no alpha_se / beta_se")
            if len(a_se) != len(c.alpha):
                raise ConfigError(f"{pert.se_file}: degree differs from the spine's flux model")
        if a_se is None or b_se is None:
            if pert.rel_se is None:
                raise ConfigError("the flux coefficients carry no standard errors: give rel_se "
                                  "or se_file")
            m = len(c.alpha)
            rel = pert.rel_se * 2 * m if len(pert.rel_se) == 1 else pert.rel_se
            if len(rel) != 2 * m:
                raise ConfigError(f"rel_se: expected 1 or {2 * m} values (alpha then beta), "
                                  f"got {len(rel)}")
            a_se = tuple(abs(a) * r for a, r in zip(c.alpha, rel[:m], strict=True))
            b_se = tuple(abs(b) * r for b, r in zip(c.beta, rel[m:], strict=True))
        alpha = np.asarray(c.alpha) + value * np.asarray(a_se)
        beta = np.asarray(c.beta) - value * np.asarray(b_se)
        new = dataclasses.replace(c, alpha=tuple(alpha), beta=tuple(beta),
                                  source=f"{c.source} shifted by z = {value:g} se")
        return params.with_(flux=new)
    except SpinectlError as e:
        raise ConfigError(f"{where}: perturbations[{pert.index}] ({pert.name} = {value:g}): "
                          f"{e}") from None


def _find_field(params, name):
    for sub in ("mechanics", "load", "electrical", "geometry", "timing"):
        rec = getattr(params, sub)
        if name in {f.name for f in dataclasses.fields(rec)}:
            return getattr(rec, name)
    return None


def _available_controllers() -> tuple[list[str], list[str], str]:
    """(buildable names, every registered name, a note when the registry is unusable)."""
    try:
        from . import controllers
    except ImportError as e:
        return [], [], f"spinectl.controllers could not be imported ({e})"
    try:
        avail = list(controllers.available())
    except Exception as e:  # noqa: BLE001 - reported in the page
        return [], [], f"controllers.available() failed: {type(e).__name__}: {e}"
    names = list(controllers.names()) if hasattr(controllers, "names") else list(avail)
    return avail, names, ""


def _sensors(spec: SweepSpec, params, entry: ScenarioEntry | None = None
             ) -> tuple[float, float]:
    """(encoder resolution [rad], current noise std [A]): the entry's ``sensors``, else
    the spec's [sensors], else the parameter file's [control] sensor fields, else ideal."""
    enc = params.control.encoder_resolution_rad
    noise = params.control.current_noise_A
    own = entry.sensors if entry is not None else {}
    return (own.get("encoder_rad", spec.sensors.get("encoder_rad", enc)),
            own.get("current_noise_A", spec.sensors.get("current_noise_A", noise)))


def _is_import_path(name: str) -> bool:
    return ":" in name


@dataclass
class Plan:
    """What a spec expands to: controller requests, tasks and notes for the report."""

    spec: SweepSpec
    params: Any
    requests: list[ControllerRequest]
    tasks: list[Task]
    notes: list[str]


def expand(spec: SweepSpec) -> Plan:
    """Expand a spec into controller requests and tasks (deduplicated by key)."""
    from .params import load_params

    params = load_params(spec.params_path)
    notes = []
    avail, registered, why = _available_controllers()
    if why:
        notes.append(why)
    known = set(avail) | set(registered)

    def check(c, key):
        if c not in known and not _is_import_path(c):
            raise ConfigError(f"{spec.source}: key '{key}': unknown controller {c!r} (known: "
                              f"{', '.join(registered or avail) or 'none'}; or give "
                              "module:Class)")

    for c in spec.exclude:
        check(c, "controllers.exclude")
    if spec.controllers is None:
        names = [c for c in avail if c not in spec.exclude]
        missing = [c for c in registered if c not in avail and c not in spec.exclude]
    else:
        for c in spec.controllers:
            check(c, "controllers.include")
        names = [c for c in spec.controllers if c not in spec.exclude
                 and (c in avail or _is_import_path(c))]
        missing = [c for c in spec.controllers if c not in spec.exclude and c not in names]
    for c in missing:
        notes.append(f"Controller {c} is not available in this installation (its module is "
                     "missing or incomplete): not compared.")
    for k in spec.controller_options:
        check(k, f"controllers.options.{k}")
    for e in spec.scenarios:
        for c in e.controllers or ():
            check(c, f"scenarios[{e.index}].controllers")
        for c in e.exclude_controllers:
            check(c, f"scenarios[{e.index}].exclude_controllers")
    requests = {c: ControllerRequest(c, tuple(sorted(spec.controller_options.get(c, {}).items())),
                                     params, spec.native) for c in names}
    tasks: dict[str, Task] = {}
    perturbed = {}
    for pert in spec.perturbations:
        for v in pert.values:
            perturbed[(pert.name, v)] = _perturbed(params, pert, v, spec.source)
    names_seen: dict[str, str] = {}  # scenario name -> key: a name means one scenario
    for e in spec.scenarios:
        built = []
        for sc, labels in _build_scenarios(e, params.n, spec.source):
            if e.label or e.sensors:  # a labelled entry (own sensors): its own scenarios
                sc = dataclasses.replace(sc, name=f"{sc.name} [{e.label or 'sensors'}]")
            key = sc.key()
            if names_seen.setdefault(sc.name, key) != key:
                renamed = f"{sc.name} [{e.label or f'{e.group} {e.index}'}]"
                sc = dataclasses.replace(sc, name=renamed)
                if names_seen.setdefault(renamed, sc.key()) != sc.key():
                    raise ConfigError(f"{spec.source}: scenarios[{e.index}]: two different "
                                      f"scenarios are named {renamed!r}; give the entry a "
                                      "distinct label")
            built.append((sc, labels))
        ctrls = [c for c in names if (e.controllers is None or c in e.controllers)
                 and c not in e.exclude_controllers]
        ent_sensors = _sensors(spec, params, e)
        for (sc, labels), c, seed in itertools.product(built, ctrls, e.seeds or spec.seeds):
            variants = [("nominal", "", None, params)]
            if e.perturb:
                variants += [(p.name, p.kind, v, perturbed[(p.name, v)])
                             for p in spec.perturbations for v in p.values]
            for pname, pkind, pval, plant in variants:
                lab = dict(labels)
                if e.rank_by:
                    lab["rank_by"] = e.rank_by
                if e.label:
                    lab["label"] = e.label
                if e.perturb:
                    lab["sensitivity"] = True
                t = Task(_for_load(requests[c], sc), sc, plant, seed, ent_sensors,
                         spec.max_points, lab, pname, pkind, pval, spec.run_time_limit_s)
                k = t.key
                if k in tasks:  # same run asked for twice: merge the labels
                    old = tasks[k]
                    merged = {**lab, **old.labels}
                    if e.perturb or old.labels.get("sensitivity"):
                        merged["sensitivity"] = True
                    tasks[k] = dataclasses.replace(old, labels=merged)
                else:
                    tasks[k] = t
    return Plan(spec, params, list(requests.values()), list(tasks.values()), notes)


# ==================================================================== worker side


@dataclass
class ControllerInfo:
    """The outcome of building one controller (in a worker)."""

    name: str
    kind: str = ""  # "rolled" (CasADi, simulate.run) or "python" (simulate.run_python)
    cls: str = ""
    description: str = ""
    error: str | None = None
    wall_s: float = 0.0
    prototype: bytes | None = field(default=None, repr=False)  # the pickled controller
    warnings: list = field(default_factory=list)  # warnings raised while building it
    started: float = 0.0  # epoch time the build started [s]
    dt_s: float = 0.0  # Python-side controllers: sample time [s]
    step_s: float = 0.0  # and the measured time of one call [s] (to schedule the runs)

    def __repr__(self):
        what = f"error: {self.error}" if self.error else f"{self.kind} {self.cls}"
        return f"ControllerInfo({self.name}: {what}, built in {self.wall_s:.2f} s)"


@dataclass
class TaskResult:
    """What a task returns (and what the cache stores)."""

    key: str
    run_id: str
    controller: str
    scenario: str
    metrics: list  # list of dicts (one per joint)
    timeseries: Any  # decimated DataFrame (None on failure)
    timeseries_csv: bytes = b""  # the same as CSV text (formatted in the worker)
    envelope: Any = None  # per bin of the full-rate series: min and max rows (for plots)
    stats: Any = None  # per-call controller statistics (DataFrame) of Python-side controllers
    events: list = field(default_factory=list)
    wall_s: float = 0.0
    sim_wall_s: float = 0.0
    samples: int = 0
    dt_s: float = 0.0
    error: str | None = None
    error_kind: str = ""  # "simulation" (deterministic, cached) or "build"/"internal"
    worker: str = ""
    warnings: list = field(default_factory=list)  # distinct warning messages of the run
    started: float = 0.0  # epoch time the run started [s]

    def __repr__(self):
        what = f"error: {self.error}" if self.error else f"{len(self.metrics)} joints"
        return f"TaskResult({self.controller} on {self.scenario}: {what}, {self.wall_s:.2f} s)"


_MODELS: dict = {}
_CONTROLLERS: dict = {}


def _model(params):
    """One Spine per process and structure (N joints, flux degree): its numeric values
    enter through pvec, and simulate caches the compiled chunks per model object."""
    from .model import Spine
    k = (params.n, params.flux.degree)
    if k not in _MODELS:
        _MODELS[k] = Spine(params)
    return _MODELS[k]


def _make_controller(req: ControllerRequest):
    if _is_import_path(req.name):
        mod, _, cls = req.name.partition(":")
        try:
            factory = getattr(importlib.import_module(mod), cls)
        except (ImportError, AttributeError) as e:
            raise SpinectlError(f"controller {req.name!r}: cannot import ({e})") from None
        return factory(req.design, **req.kwargs())
    from . import controllers
    return controllers.make(req.name, req.design, **req.kwargs())


def _controller(req: ControllerRequest, prototype: bytes | None = None):
    """The controller of a request in this process.

    Rolled controllers are stateless objects (their state lives in the run), so one
    per process serves every task. A Python-side controller (NMPC) carries state, so
    every task gets a fresh copy, unpickled from a prototype (built once; designing a
    controller, e.g. a gain schedule, can take seconds). ``prototype`` is the pickled
    controller the sweep built before fanning out, so that workers skip the design.
    """
    from .simulate import Controller
    k = request_key(req)
    if k in _CONTROLLERS:
        c = _CONTROLLERS[k]
        if isinstance(c, Controller):
            return c
        prototype = c
    c = None
    if prototype is not None:
        try:
            c = pickle.loads(prototype)
        except Exception:  # noqa: BLE001 - e.g. a compiled library missing on this host
            c = None
    if c is None:
        c = _make_controller(req)
    if isinstance(c, Controller):
        _CONTROLLERS[k] = c
    elif k not in _CONTROLLERS:
        _CONTROLLERS[k] = _pickled(c)
        if _CONTROLLERS[k] is None:
            del _CONTROLLERS[k]
    return c


def _pickled(obj) -> bytes | None:
    try:
        return pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # noqa: BLE001 - not every controller pickles; then it is rebuilt
        return None


def _params_key(p) -> str:
    return hashlib.sha256(json.dumps(_strip(p), sort_keys=True, default=repr).encode()
                          ).hexdigest()[:16]


def _one_line(e: BaseException) -> str:
    msg = str(e).strip().splitlines()
    return f"{type(e).__name__}: {msg[0] if msg else ''}"


@contextmanager
def _collect_warnings(into: list):
    """Record warnings (distinct messages) instead of printing them over the progress bar."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        finally:
            for w in caught:
                msg = f"{w.category.__name__}: {str(w.message).splitlines()[0]}"
                if msg not in into and len(into) < 20:
                    into.append(msg)


def prepare_controller(req: ControllerRequest) -> ControllerInfo:
    """Build a controller and compile what its runs need (the rolled closed-loop chunk;
    for a Python-side controller the plant chunk it steps and, through its ``reset``,
    its own Functions), so that later tasks only load the compiled libraries from the
    shared cache. A Python-side controller is also timed over a few calls (to schedule
    its runs). Never raises: a controller that cannot be built comes back with
    ``error`` set."""
    info = ControllerInfo(req.name, started=time.time())
    with _collect_warnings(info.warnings):
        return _prepare(req, info)


def _prepare(req: ControllerRequest, info: ControllerInfo) -> ControllerInfo:
    from . import simulate as sim
    t0 = time.perf_counter()
    try:
        model = _model(req.design)
        c = _controller(req)
        info.cls = type(c).__name__
        info.description = (inspect.getdoc(c) or "").split("\n\n")[0].replace("\n", " ")
        if isinstance(c, sim.Controller):
            info.kind = "rolled"
            sim.chunk_function(model, c, sim.CHUNK, req.native)
            info.prototype = _pickled(c)
        elif isinstance(c, sim.PyController):
            info.kind = "python"
            ratio = int(round(c.dt_s / req.design.timing.plant_dt_s))
            sim.chunk_function(model, sim.OpenLoop(), max(ratio, 1), req.native)
            info.prototype = _pickled(c)  # before reset: a fresh controller for every task
            # reset builds (and compiles, cached on disk) what the controller's steps call
            x0 = model.x0()
            c.reset(model, x0, model.pvec(req.design))
            info.dt_s, info.step_s = c.dt_s, _time_steps(model, c, req.design, req.native)
        else:
            raise SpinectlError(f"controllers.make returned a {type(c).__name__}, not a "
                                "Controller or PyController")
    except Exception as e:  # noqa: BLE001 - one line in the report
        info.error = _one_line(e)
    info.wall_s = time.perf_counter() - t0
    return info


def _time_steps(model, c, params, native: bool, samples: int = 25) -> float:
    """CPU time per controller sample [s] of a Python-side controller in closed loop:
    a short run (``samples`` controller samples of a 2 deg step of the top joint from
    rest), plant stepping included, as its runs will pay it (to schedule them and to
    estimate their length). CPU time, not wall time: the estimate does not depend on
    what else the machine is doing."""
    from . import scenarios as scn
    from . import simulate as sim
    sc = scn.fig16(model.n, step_deg=2.0, t_step_s=2 * c.dt_s, duration_s=samples * c.dt_s)
    c0 = time.process_time()
    r = sim.run_python(model, sc, c, params, sim.Sensors(), native)
    calls = len(r.stats) if r.stats is not None else 0
    return float((time.process_time() - c0) / max(calls, 1))


def _decimate(df, max_points: int):
    step = max(1, math.ceil(len(df) / max_points))
    out = df.iloc[::step]
    if (len(df) - 1) % step:
        out = df.iloc[list(range(0, len(df), step)) + [len(df) - 1]]
    return out.reset_index(drop=True)


def envelope(df, bins: int):
    """Peak-preserving view of a full-rate time series for plots: per bin of
    consecutive samples, one row of each column's minimum (at the bin's first time)
    and one of its maximum (at its last time); a series shorter than 2 ``bins`` is
    returned as it is."""
    import numpy as np
    import pandas as pd
    if len(df) <= 2 * bins:
        return df.reset_index(drop=True)
    a = df.to_numpy(dtype=float)
    k = math.ceil(len(a) / bins)
    pad = (-len(a)) % k
    if pad:
        a = np.vstack([a, np.repeat(a[-1:], pad, axis=0)])
    b = a.reshape(-1, k, a.shape[1])
    lo, hi = b.min(axis=1), b.max(axis=1)
    ti = df.columns.get_loc("t_s")
    lo[:, ti], hi[:, ti] = b[:, 0, ti], b[:, -1, ti]
    out = np.empty((2 * len(b), a.shape[1]))
    out[0::2], out[1::2] = lo, hi
    return pd.DataFrame(out, columns=df.columns)


def csv_bytes(df) -> bytes:
    """A numeric DataFrame as CSV (7 significant digits), fast (numpy, not pandas)."""
    import io as _io

    import numpy as np
    buf = _io.StringIO()
    np.savetxt(buf, df.to_numpy(dtype=float), fmt="%.7g", delimiter=",",
               header=",".join(df.columns), comments="")
    return buf.getvalue().encode()


def compute_metrics(result, params) -> list[dict]:
    """Per-joint metrics of a run as plain dicts (:func:`spinectl.metrics.compute`)."""
    from . import metrics
    run_p = float(metrics.steady_power(result)) if hasattr(metrics, "steady_power") else None
    rows = []
    for m in metrics.compute(result, params):
        d = dataclasses.asdict(m) if dataclasses.is_dataclass(m) else dict(vars(m))
        row = {k: (v.item() if hasattr(v, "item") else v) for k, v in d.items()
               if k not in ("scenario", "controller")}
        if run_p is not None:
            row["run_steady_power_W"] = run_p
        rows.append(row)
    return rows


def run_task(task: Task, prototype: bytes | None = None) -> TaskResult:
    """Run one task (in a worker process, a Dask worker or in-process). Never raises for
    a failing controller or simulation: the result carries the one-line error.
    ``prototype``: the pickled controller (see :func:`_controller`)."""
    caught: list = []
    started = time.time()
    with _collect_warnings(caught):
        res = _run(task, prototype)
    res.warnings, res.started = caught, started
    return res


def _run(task: Task, prototype: bytes | None) -> TaskResult:
    from . import simulate as sim
    from .errors import SimulationError

    t0 = time.perf_counter()
    res = TaskResult(task.key, task.run_id, task.controller.name, task.scenario.name, [], None,
                     worker=f"{platform.node()}:{os.getpid()}")
    try:
        model = _model(task.controller.design)
        ctrl = _controller(task.controller, prototype)
    except Exception as e:  # noqa: BLE001
        res.error, res.error_kind = _one_line(e), "build"
        res.wall_s = time.perf_counter() - t0
        return res
    sensors = sim.Sensors(encoder_rad=task.sensors[0], current_noise_A=task.sensors[1],
                          seed=task.seed)
    try:
        if isinstance(ctrl, sim.PyController):
            if task.time_limit_s:
                ctrl = _TimeLimited(ctrl, task.time_limit_s)
            r = sim.run_python(model, task.scenario, ctrl, params=task.plant, sensors=sensors,
                               native=task.controller.native)
        else:
            r = sim.run(model, task.scenario, ctrl, params=task.plant, sensors=sensors,
                        native=task.controller.native)
        res.metrics = compute_metrics(r, task.plant)
        res.timeseries = _decimate(r.data, task.max_points)
        res.timeseries_csv = csv_bytes(res.timeseries)
        res.envelope = envelope(r.data, task.max_points)
        if r.stats is not None and len(r.stats):
            res.stats = r.stats.copy()
        res.events = [str(e) for e in r.events][:100]
        res.sim_wall_s, res.samples, res.dt_s = r.wall_s, len(r.data), r.dt_s
    except SimulationError as e:
        res.error, res.error_kind = _one_line(e), "simulation"
    except TimeLimitExceeded as e:
        res.error, res.error_kind = str(e), "time-limit"
    except Exception as e:  # noqa: BLE001
        res.error, res.error_kind = _one_line(e), "internal"
    res.wall_s = time.perf_counter() - t0
    return res


class TimeLimitExceeded(SpinectlError):
    """A run of a Python-side controller went over the sweep's ``run_time_limit_s``."""


class _TimeLimited:
    """Wraps a Python-side controller: a call after ``limit_s`` of wall time since
    ``reset`` raises :class:`TimeLimitExceeded` (the run is reported, not cached: its
    outcome depends on the machine)."""

    def __init__(self, inner, limit_s: float):
        self.inner, self.limit_s = inner, limit_s
        self.name, self.dt_s, self.preview = inner.name, inner.dt_s, inner.preview
        self._t0 = time.perf_counter()

    @property
    def events(self):
        return getattr(self.inner, "events", [])

    def reset(self, model, x0, p):
        self.inner.reset(model, x0, p)
        self._t0 = time.perf_counter()

    def step(self, t, meas, ref):
        if time.perf_counter() - self._t0 > self.limit_s:
            raise TimeLimitExceeded(f"stopped at t = {t:.4g} s of the scenario: over the "
                                    f"sweep's run_time_limit_s = {self.limit_s:g} s of wall "
                                    "time")
        return self.inner.step(t, meas, ref)


# ====================================================================== executors


class _Executor:
    """Interface: :meth:`submit` work, iterate :meth:`completed` for ``(fn, item, result,
    exception)`` as it finishes (work submitted while iterating is included); :meth:`map`
    is both at once."""

    workers = 1
    description = ""

    def map(self, fn, items):
        for it in items:
            self.submit(fn, it)
        for _, it, r, exc in self.completed():
            yield it, r, exc

    def close(self, wait: bool = True):
        pass


class SerialExecutor(_Executor):
    """Runs everything in this process, in submission order."""

    description = "in-process (1 worker)"

    def __init__(self):
        self._queue: list = []

    def submit(self, fn, item, priority: float = 0.0):
        self._queue.append((fn, item))

    def pending(self) -> int:
        return len(self._queue)

    def completed(self):
        while self._queue:
            fn, item = self._queue.pop(0)
            try:
                r = fn(item)
            except Exception as e:  # noqa: BLE001 - handed to the caller
                yield fn, item, None, e
            else:
                yield fn, item, r, None


def _cost(task: Task, info: ControllerInfo) -> float:
    """Estimated seconds of a run: Python-side controllers pay their measured time per
    call for every sample; rolled ones about 0.1 s per simulated second."""
    d = task.scenario.duration_s
    if info.kind == "python" and info.step_s and info.dt_s:
        return d / info.dt_s * info.step_s
    return 0.1 * d + 0.1


def _too_slow(spec: SweepSpec, tasks: list[Task], info: ControllerInfo | None) -> dict:
    """The runs of one Python-side controller (``tasks``: all of its runs, in plan order)
    left out as too slow: key -> reason. A run estimated (measured CPU time per call x
    samples) over ``max_estimated_run_s``; and whole groups of runs (the entries'
    ``group`` labels, in plan order): once the estimated total of the groups kept so far
    and the next group would pass ``max_estimated_controller_s``, that group and every
    later one (a group runs whole or not at all)."""
    if info is None or info.kind != "python" or info.error:
        return {}
    out, groups = {}, {}
    for t in tasks:
        est = _cost(t, info)
        if spec.max_estimated_run_s and est > spec.max_estimated_run_s:
            out[t.key] = f"not run (too slow: estimated {est:.0f} s)"
        else:
            groups.setdefault(t.labels.get("group", ""), []).append((t, est))
    total, full, cap = 0.0, False, spec.max_estimated_controller_s
    for runs in groups.values():
        g_est = sum(e for _, e in runs)
        full = full or bool(cap and total + g_est > cap)
        if full:
            for t, est in runs:
                out[t.key] = (f"not run (too slow: estimated {est:.0f} s; this group of runs "
                              f"would pass the sweep's {cap:g} s for this controller)")
        else:
            total += g_est
    return out


def _not_run(task: Task, why: str) -> TaskResult:
    """The result of a run left out as too slow (never cached: it depends on the machine)."""
    return TaskResult(task.key, task.run_id, task.controller.name, task.scenario.name, [],
                      None, error=why, error_kind="too-slow")


def _run_item(item) -> TaskResult:
    """Executor entry point: ``item = (task, prototype)``."""
    return run_task(*item)


def _worker_init():
    # keep every worker single-threaded: the parallelism is across processes
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(k, "1")
    # Ctrl-C reaches the whole process group: a worker leaves at once and quietly (the
    # parent reports the interruption; finished results are in its cache already)
    import signal
    signal.signal(signal.SIGINT, lambda *_: os._exit(130))


class ProcessExecutor(_Executor):
    """A local pool of ``spawn``-ed worker processes (works the same on every OS).

    A worker that dies (killed, out of memory) breaks the pool: the pool is started
    again and the unfinished work is submitted again, up to ``retries`` times.
    """

    def __init__(self, workers: int, retries: int = 2):
        self.workers = workers
        self.retries = retries
        self.restarts = 0
        self.description = f"local processes ({workers} workers)"
        self._pending: dict = {}
        self.pool = self._start()

    def _start(self):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        with _single_thread_env():
            return ProcessPoolExecutor(max_workers=self.workers,
                                       mp_context=mp.get_context("spawn"),
                                       initializer=_worker_init)

    def submit(self, fn, item, priority: float = 0.0):
        self._pending[self.pool.submit(fn, item)] = (fn, item)

    def pending(self) -> int:
        return len(self._pending)

    def completed(self):
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool
        while self._pending:
            done, _ = wait(list(self._pending), return_when=FIRST_COMPLETED)
            broken = []
            for f in done:
                fn, item = self._pending.pop(f)
                exc = f.exception()
                if isinstance(exc, BrokenProcessPool):
                    broken.append((fn, item))
                    continue
                yield fn, item, (None if exc else f.result()), exc
            if broken:
                broken += list(self._pending.values())  # every pending future fails too
                self._pending.clear()
                self.pool.shutdown(wait=False, cancel_futures=True)
                self.restarts += 1
                if self.restarts > self.retries:
                    for fn, item in broken:
                        yield fn, item, None, BrokenProcessPool(
                            f"a worker process died {self.restarts} times")
                    return
                self.pool = self._start()
                for fn, item in broken:
                    self.submit(fn, item)

    def close(self, wait: bool = True):
        for f in self._pending:
            f.cancel()
        self.pool.shutdown(wait=wait, cancel_futures=True)


@contextmanager
def _single_thread_env():
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in keys}
    for k in keys:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class DaskExecutor(_Executor):
    """Tasks on a Dask distributed cluster (``pip install 'spinectl[dask]'``).

    A task that raises is retried ``retries`` times; a task whose worker dies is
    rescheduled by the scheduler on another worker (up to its ``allowed-failures``).
    """

    def __init__(self, scheduler, retries: int = 2):
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise ConfigError("--scheduler: dask.distributed is not installed "
                              "(pip install 'spinectl[dask]')") from None
        self.retries = retries
        if isinstance(scheduler, str):
            try:
                self.client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as e:
                raise ConfigError(f"--scheduler: cannot connect to {scheduler} ({e})") from None
            self._own = True
        else:
            self.client = scheduler
            self._own = False
        info = self.client.scheduler_info()
        self.workers = max(1, len(info.get("workers", {})))
        self.description = f"Dask cluster {self.client.scheduler.address} ({self.workers} workers)"
        self._ac = as_completed()
        self._pending: dict = {}
        self._futures: list = []

    def submit(self, fn, item, priority: float = 0.0):
        key = f"spinectl-{fn.__name__}-{_item_key(item)}"
        f = self.client.submit(fn, item, key=key, retries=self.retries, pure=False,
                               priority=priority)
        self._pending[f.key] = (fn, item)
        self._futures.append(f)
        self._ac.add(f)

    def pending(self) -> int:
        return len(self._pending)

    def completed(self):
        for f in self._ac:
            fn, item = self._pending.pop(f.key)
            try:
                r = f.result()
            except Exception as e:  # noqa: BLE001 - KilledWorker, lost data, ...
                yield fn, item, None, e
            else:
                yield fn, item, r, None
            f.release()

    def close(self, wait: bool = True):
        if self._futures:
            self.client.cancel(self._futures)
        if self._own:
            self.client.close()


def _item_key(it) -> str:
    if isinstance(it, tuple) and isinstance(it[0], Task):
        return it[0].key
    if isinstance(it, ControllerRequest):
        return request_key(it)
    return hashlib.sha256(pickle.dumps(it)).hexdigest()[:16]


def make_executor(workers: int | None = None, scheduler=None):
    """The executor for ``workers`` local processes (default: all cores) or a Dask
    ``scheduler`` (address ``tcp://HOST:PORT`` or a ``distributed.Client``)."""
    if scheduler is not None:
        return DaskExecutor(scheduler)
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ConfigError(f"--workers: expected an integer >= 1, got {workers}")
    return SerialExecutor() if workers == 1 else ProcessExecutor(workers)


# ========================================================================== cache


class ResultCache:
    """Task results on disk, one pickle per key, written atomically.

    Parameters
    ----------
    root : Path, optional
        Default ``$SPINECTL_CACHE/sweeps`` (``~/.cache/spinectl/sweeps``).
    """

    def __init__(self, root: str | Path | None = None):
        if root is None:
            from .codegen import cache_dir
            root = cache_dir() / "sweeps"
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.pkl"

    def get(self, key: str) -> TaskResult | None:
        p = self._path(key)
        if not p.exists():
            return None
        try:
            with p.open("rb") as fh:
                r = pickle.load(fh)
        except Exception:  # noqa: BLE001 - a damaged entry is recomputed
            return None
        return r if isinstance(r, TaskResult) and r.key == key else None

    def put(self, r: TaskResult) -> None:
        p = self._path(r.key)
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{r.key}.", dir=p.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                pickle.dump(r, fh, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, p)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def get_info(self, req: ControllerRequest) -> ControllerInfo | None:
        """The stored build outcome of a controller request (for cached-only controllers)."""
        p = self.root / "controllers" / f"{request_key(req)}.pkl"
        try:
            with p.open("rb") as fh:
                info = pickle.load(fh)
        except Exception:  # noqa: BLE001
            return None
        return info if isinstance(info, ControllerInfo) else None

    def put_info(self, req: ControllerRequest, info: ControllerInfo) -> None:
        p = self.root / "controllers" / f"{request_key(req)}.pkl"
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".info.", dir=p.parent)
        with os.fdopen(fd, "wb") as fh:
            pickle.dump(info, fh)
        os.replace(tmp, p)

    def __contains__(self, key: str) -> bool:
        return self._path(key).exists()

    def __repr__(self):
        return f"ResultCache({self.root})"


# ========================================================================== sweep


@dataclass
class SweepResult:
    """A finished sweep: the plan, one result per task and how it was obtained."""

    plan: Plan
    results: dict  # key -> TaskResult
    controllers: dict  # name -> ControllerInfo
    computed: list  # keys computed by this call
    cached: list  # keys loaded from the cache
    executor: str
    wall_s: float
    prepare_wall_s: float = 0.0
    started: str = ""

    @property
    def spec(self) -> SweepSpec:
        return self.plan.spec

    def tasks(self) -> list[Task]:
        """Tasks of controllers that could be built, in plan order."""
        return [t for t in self.plan.tasks if t.key in self.results]

    def __repr__(self):
        fails = sum(1 for r in self.results.values() if r.error)
        return (f"SweepResult({self.spec.name}: {len(self.results)} runs ({len(self.computed)} "
                f"computed, {len(self.cached)} cached, {fails} failed), "
                f"{len(self.controllers)} controllers, {self.wall_s:.1f} s on {self.executor})")


def _bar(total, desc, progress, initial=0, position=0, unit="run"):
    from tqdm import tqdm
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=not progress,
                dynamic_ncols=True, leave=True, file=sys.stderr, position=position)


def run_sweep(spec: SweepSpec | str | Path | None = None, *, workers: int | None = None,
              scheduler=None, cache: ResultCache | str | Path | None = None,
              progress: bool = True, recompute: bool = False, executor=None) -> SweepResult:
    """Run a sweep, reusing cached task results.

    Parameters
    ----------
    spec : SweepSpec, path or None
        The spec (``None``: the shipped default).
    workers : int, optional
        Local worker processes (default: all cores; 1 runs in this process).
    scheduler : str or distributed.Client, optional
        Run on a Dask cluster instead (``tcp://HOST:PORT``).
    cache : ResultCache or path, optional
        Where results are cached (default ``$SPINECTL_CACHE/sweeps``).
    progress : bool
        Show tqdm progress bars (done/total, ETA) on stderr.
    recompute : bool
        Ignore cached results (they are still written).
    executor : optional
        An executor object (:class:`SerialExecutor`, :class:`ProcessExecutor`,
        :class:`DaskExecutor`) to use instead of ``workers`` / ``scheduler``; the
        caller closes it.

    Returns
    -------
    SweepResult
    """
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    t0 = time.perf_counter()
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    plan = expand(spec)
    cache = cache if isinstance(cache, ResultCache) else ResultCache(cache)
    results: dict[str, TaskResult] = {}
    cached = []
    if not recompute:
        for t in plan.tasks:
            r = cache.get(t.key)
            if r is not None:
                results[t.key] = r
                cached.append(t.key)
    todo = [t for t in plan.tasks if t.key not in results]
    mine = {r.name: [t for t in plan.tasks if t.controller.name == r.name]
            for r in plan.requests}
    if (spec.max_estimated_run_s or spec.max_estimated_controller_s) and not recompute:
        slow = {}  # known too slow from a cached build: no executor needed for them
        for r in plan.requests:
            if any(t.controller.name == r.name for t in todo):
                slow.update(_too_slow(spec, mine[r.name], cache.get_info(r)))
        for t in [t for t in todo if t.key in slow]:
            results[t.key] = _not_run(t, slow[t.key])
            todo.remove(t)
    need = {t.controller.name for t in todo}
    infos: dict[str, ControllerInfo] = {}
    own = executor is None
    if own:
        executor = make_executor(workers, scheduler) if todo else SerialExecutor()
    computed = []
    prep = 0.0
    try:
        reqs = []
        for r in plan.requests:  # controllers built before (same request) come from the cache
            info = cache.get_info(r) if (r.name in need and not recompute) else None
            if info is not None and info.prototype is not None and not info.error:
                infos[r.name] = info
            elif r.name in need:
                reqs.append(r)
        t1 = time.perf_counter()
        # List scheduling: every build first; a controller's runs become ready when it is
        # built; whenever a worker frees up it gets the most expensive ready run (so that
        # no long run starts last). Locally no more runs than workers are handed out at a
        # time (a queued run could not be overtaken); Dask orders its queue by priority.
        ready: list[tuple[float, int, Task]] = []
        waiting = {}  # controller name -> its tasks not yet ready
        for t in todo:
            waiting.setdefault(t.controller.name, []).append(t)
        limit = executor.workers * (2 if isinstance(executor, DaskExecutor) else 1)
        order = itertools.count()
        built_bar = _bar(len(reqs), "build controllers", progress and bool(reqs),
                         unit="controller")

        def release(name) -> int:
            """Make a built controller's runs ready; returns how many were dropped
            (including those estimated too slow for the spec's max_estimated_run_s:
            those get a result marked "not run", never cached)."""
            info = infos[name]
            tasks = waiting.pop(name, [])
            if info.error:
                return len(tasks)
            dropped = 0
            slow = _too_slow(spec, mine.get(name, tasks), info)
            for t in tasks:
                if t.key in slow:
                    results[t.key] = _not_run(t, slow[t.key])
                    dropped += 1
                else:
                    heapq.heappush(ready, (-_cost(t, info), next(order), t))
            return dropped

        def fill():
            while ready and executor.pending() < limit:
                cost, _, t = heapq.heappop(ready)
                executor.submit(_run_item, (t, infos[t.controller.name].prototype),
                                priority=-cost)

        n_built = 0
        for r in reqs:
            executor.submit(prepare_controller, r, priority=1e9)
        for name in list(waiting):
            if name in infos:
                release(name)
        n_runs = sum(len(v) for k, v in waiting.items() if k not in infos) + len(ready)
        run_bar = _bar(n_runs + len(cached), "compare", progress, initial=len(cached),
                       position=1 if reqs else 0)
        fill()
        for fn, item, r, exc in executor.completed():
            if fn is prepare_controller:
                req, info = item, r
                if exc is not None:
                    info = ControllerInfo(req.name, error=f"worker failed: {_one_line(exc)}")
                infos[req.name] = info
                if not info.error:
                    cache.put_info(req, info)
                built_bar.update(1)
                n_built += 1
                if n_built == len(reqs):
                    prep = time.perf_counter() - t1
                n_runs -= release(req.name)
                run_bar.total = n_runs + len(cached)
                run_bar.refresh()
            else:
                task = item[0]
                if exc is not None:
                    r = TaskResult(task.key, task.run_id, task.controller.name,
                                   task.scenario.name, [], None, error=_one_line(exc),
                                   error_kind="internal")
                results[task.key] = r
                if r.error_kind in ("", "simulation") and exc is None:
                    cache.put(r)  # deterministic outcomes only
                computed.append(task.key)
                run_bar.update(1)
            fill()
        built_bar.close()
        run_bar.close()
        for req in plan.requests:  # controllers whose runs all came from the cache
            if req.name not in infos:
                infos[req.name] = cache.get_info(req) or ControllerInfo(req.name, kind="cached")
    except BaseException:
        if own:  # interrupted: do not wait for the runs in progress (their results are lost,
            executor.close(wait=False)  # every finished one is in the cache)
            own = False
        raise
    finally:
        if own:
            executor.close()
    # results in plan order
    ordered = {t.key: results[t.key] for t in plan.tasks if t.key in results}
    return SweepResult(plan, ordered, infos, computed, cached, executor.description,
                       time.perf_counter() - t0, prep, started)


# ============================================================================ CLI

_EPILOG = """\
examples:
  spinectl compare --out report/         the shipped default sweep; open report/index.html
  spinectl compare --spec my.toml --out r2/ --workers 2
  spinectl compare --spec my.toml --out r2/ --scheduler tcp://10.0.0.5:8786
                                         the same runs on a Dask cluster

A sweep spec (TOML) lists controllers, [[scenarios]] entries (kind fig16, table3,
tip-torque or csv; lists under 'vary' expand to one run each), [[perturbations]] of
coil resistance, springs, supply voltage and the flux coefficients (within their
confidence intervals) and seeds; see data/compare_default.toml. Every run is
cached by a hash of its inputs: an interrupted compare picks up where it stopped.
"""


def add_cli(subparsers) -> None:
    """Register ``spinectl compare``."""
    p = subparsers.add_parser(
        "compare", help="compare controllers over a scenario sweep and write an HTML report",
        description="Run every controller on every scenario of a sweep spec (with parameter "
        "perturbations and seeds), locally on all cores or on a Dask cluster, and write a "
        "report folder: index.html (self-contained), metrics.csv, time series and plots.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--spec", type=Path, help="sweep spec TOML (default: the shipped "
                   "compare_default.toml: Fig 16 steps, Table III, small perturbations)")
    p.add_argument("--out", type=Path, required=True, help="report folder to write")
    p.add_argument("--scheduler", metavar="ADDR", help="Dask scheduler address "
                   "tcp://HOST:PORT (default: local processes)")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes "
                   "(default: all cores; 1 = in this process)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out folder")
    p.add_argument("--cache", type=Path, metavar="DIR", help="result cache folder (default "
                   "$SPINECTL_CACHE/sweeps or ~/.cache/spinectl/sweeps)")
    p.add_argument("--recompute", action="store_true", help="ignore cached results")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_compare)


def _cmd_compare(a) -> int:
    from . import io, report

    io.check_writable(a.out, a.force)
    if a.workers is not None and a.workers < 1:
        raise ConfigError(f"--workers: expected an integer >= 1, got {a.workers}")
    t0 = time.perf_counter()
    spec = load_spec(a.spec)
    ex = make_executor(a.workers, a.scheduler)
    try:
        res = run_sweep(spec, cache=a.cache, progress=not a.quiet, recompute=a.recompute,
                        executor=ex)
        # the local workers, once started, also draw the report's figures
        plots = ex if isinstance(ex, ProcessExecutor) and res.computed else None
        rep = report.write(res, a.out, force=a.force, executor=plots)
    except BaseException:
        ex.close(wait=False)
        raise
    else:
        ex.close()
    print(res)
    print(rep)
    print(f"wrote {a.out / 'index.html'} in {time.perf_counter() - t0:.1f} s")
    return 0
