"""Sweep plans: a spec expanded into controller requests and tasks, each task with a
stable key (a hash of everything that defines its result)."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import itertools
import json
import math
from dataclasses import dataclass, field

import numpy as np

from .. import controllers
from .. import scenarios as scn
from ..errors import ConfigError, SpinectlError
from ..fingerprint import code_fingerprint
from ..io import file_stem
from ..params import SpineParams, load_coeffs, load_params
from ..scenario_limits import check_scenario
from ..scenarios import Scenario
from ._spec import Perturbation, ScenarioEntry, SweepSpec

_SCALE_FIELD = {"coil_resistance": "coil_resistance_ohm", "springs": "springs_Nm_per_rad",
                "supply_voltage": "bus_voltage_V"}


#: Per kind: the option that sets when its step (ramp, disturbance) starts [s], and the
#: one that sets its angle (what makes the references).
_STEP_TIME = {"fig16": "t_step_s", "table3": "t_start_s", "tip-torque": "t_on_s"}
_AMPLITUDE = {"fig16": "step_deg", "table3": "angle_deg", "tip-torque": "angle_deg",
              "csv": "file"}
_TEXT_OPTIONS = ("file", "name")


def _field(entry: ScenarioEntry, opt: str) -> str:
    return f"scenarios[{entry.index}].{'vary.' if opt in entry.vary else ''}{opt}"


def _check_options(entry: ScenarioEntry, where: str) -> None:
    """Every numeric option of an entry (fixed or under ``vary``) a finite number."""
    pairs = list(entry.options.items()) + [(k, x) for k, v in entry.vary.items() for x in v]
    for k, x in pairs:
        bad = (isinstance(x, float) and not math.isfinite(x)) or \
            (isinstance(x, str | list | dict) and k not in _TEXT_OPTIONS)
        if bad:
            raise ConfigError(f"{where}: field '{_field(entry, k)}': expected a finite number, "
                              f"got {x!r}")


def _check_scenario(sc: Scenario, entry: ScenarioEntry, kw: dict, params: SpineParams,
                    where: str) -> None:
    """Refuse a built scenario the plant cannot meaningfully run
    (:func:`spinectl.scenario_limits.check_scenario`), or whose step starts outside the
    run."""

    def field(opt):
        return f"{where}: field '{_field(entry, opt)}'"

    check_scenario(sc, params, field, _AMPLITUDE.get(entry.kind, "file"))
    opt = _STEP_TIME.get(entry.kind)
    if opt is not None:
        d = float(sc.duration_s)
        default = inspect.signature(scn.CLOSED_LOOP[entry.kind]).parameters[opt].default
        t = float(kw.get(opt, default))
        if not 0 <= t < d:
            raise ConfigError(f"{field(opt)}: the step at {t:g} s is outside the run "
                              f"(0 <= t < duration_s = {d:g} s)")


def _build_scenarios(entry: ScenarioEntry, params: SpineParams, where: str
                     ) -> list[tuple[Scenario, dict]]:
    """All (Scenario, labels) of one entry (Cartesian product over ``vary``), each checked
    (:func:`_check_scenario`)."""
    _check_options(entry, where)
    keys = list(entry.vary)
    out = []
    for combo in itertools.product(*(entry.vary[k] for k in keys)):
        kw = {**entry.options, **dict(zip(keys, combo, strict=True))}
        try:
            scs = scn.build(entry.kind, params.n, **kw)
        except SpinectlError as e:
            raise ConfigError(f"{where}: scenarios[{entry.index}] ({entry.kind}): {e}") from None
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{where}: scenarios[{entry.index}] ({entry.kind}): "
                              f"{str(e).splitlines()[0]}") from None
        for sc in scs:
            _check_scenario(sc, entry, kw, params, where)
            labels = {"group": entry.group, "kind": entry.kind,
                      **dict(zip(keys, combo, strict=True))}
            out.append((sc, labels))
    return out


@dataclass(frozen=True)
class ControllerRequest:
    """A controller to build: name, keyword options, the parameters it is designed on.

    Parameters
    ----------
    name : str
        A registered controller name or ``module:Class``.
    options : tuple
        Sorted ``(key, value)`` pairs of keyword options.
    design : SpineParams
        The (nominal) parameters the controller is designed on.
    native : bool
        Compile to C (False: CasADi VM).
    """

    name: str
    options: tuple  # sorted (key, value) pairs
    design: SpineParams
    native: bool = True

    def kwargs(self) -> dict:
        """The keyword options of :func:`spinectl.controllers.make`.

        Returns
        -------
        dict
        """
        return dict(self.options)


def _for_load(req: ControllerRequest, scenario: Scenario) -> ControllerRequest:
    """The request of a load-scheduled controller (``controllers.takes_load``) for the
    scenario's tip load: its ``load_kg`` option, unless the spec sets one."""
    opts = dict(req.options)
    if not controllers.takes_load(req.name) or "load_kg" in opts:
        return req
    opts["load_kg"] = float(scenario.load_kg)
    return dataclasses.replace(req, options=tuple(sorted(opts.items())))


@dataclass(frozen=True)
class Task:
    """One simulation: a controller on a scenario with (perturbed) plant parameters.

    Parameters
    ----------
    controller : ControllerRequest
    scenario : Scenario
    plant : SpineParams
        The parameters of the simulated plant.
    seed : int
        Seed of the sensor noise.
    sensors : tuple of float
        ``(encoder resolution [rad], current noise std [A])``.
    max_points : int
        Time-series rows kept.
    labels : dict
        Report labels (group, kind, varied options, ...); not part of the key.
    perturbation : str
        Name of the perturbation (``nominal`` when none).
    pert_kind : str
        Its kind.
    pert_value : float, optional
        Its value (scale [-] or z [standard errors]).
    time_limit_s : float, optional
        Wall-time limit of a Python-side controller's run [s] (not part of the key).
    """

    controller: ControllerRequest
    scenario: Scenario
    plant: SpineParams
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
        """Stable hash of the task's inputs (:func:`task_key`)."""
        return task_key(self)

    @functools.cached_property
    def run_id(self) -> str:
        """Readable, unique file stem for this run."""
        pert = "" if self.perturbation == "nominal" else f"_{self.perturbation}{self.pert_value:g}"
        return file_stem(f"{self.controller.name}_{self.scenario.name}{pert}_s{self.seed}"
                         ) + "_" + self.key[:8]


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


def _solver_build(name: str) -> dict:
    """The HPIPM build of a controller that solves QPs with it (its solve times, the
    report's real-time verdict, depend on it: ``spinectl.mpc._hpipm_lib.build_key``);
    nothing for the others, whose keys stay as they were."""
    if not controllers.uses_hpipm(name):
        return {}
    from ..mpc import _hpipm_lib

    return {"hpipm": _hpipm_lib.build_key()}


def request_key(req: ControllerRequest) -> str:
    """Stable hash of a controller request.

    Parameters
    ----------
    req : ControllerRequest

    Returns
    -------
    str
        24 hex digits over the name, options, design parameters, ``native``, the code
        fingerprint and, for a controller that solves QPs with HPIPM, its build.
    """
    doc = {"controller": req.name, "options": _strip(list(req.options)),
           "design": _strip(req.design), "native": req.native, "code": code_fingerprint(),
           **_solver_build(req.name)}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=repr).encode()).hexdigest()[:24]


def task_key(t: Task) -> str:
    """Stable hash of a task's inputs (not of its labels).

    Parameters
    ----------
    t : Task

    Returns
    -------
    str
        24 hex digits over the controller request, scenario, plant parameters, seed,
        sensors, ``max_points``, the code fingerprint and, for a controller that solves
        QPs with HPIPM, its build.
    """
    doc = {"controller": t.controller.name, "options": _strip(list(t.controller.options)),
           "design": _strip(t.controller.design), "native": t.controller.native,
           "scenario": t.scenario.key(), "plant": _strip(t.plant), "seed": t.seed,
           "sensors": list(t.sensors), "max_points": t.max_points, "code": code_fingerprint(),
           **_solver_build(t.controller.name)}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=repr).encode()).hexdigest()[:24]


def _perturbed(params: SpineParams, pert: Perturbation, value: float, where: str
               ) -> SpineParams:
    """``params`` with one perturbation applied."""
    try:
        if pert.kind in _SCALE_FIELD or pert.kind == "param":
            fld = _SCALE_FIELD.get(pert.kind, pert.field)
            cur = _find_field(params, fld)
            if cur is None:
                raise ConfigError(f"unknown parameter {fld!r}")
            new = (tuple(float(c) * value for c in cur) if isinstance(cur, tuple)
                   else float(cur) * value)
            return params.with_(**{fld: new})
        if params.flux_map is not None:
            raise ConfigError("it shifts eq 16's coefficients, but the spine's coils are the "
                              f"flux map {params.flux_map.source!r} (field 'flux.map')")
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


def _sensors(spec: SweepSpec, params: SpineParams, entry: ScenarioEntry | None = None
             ) -> tuple[float, float]:
    """(encoder resolution [rad], current noise std [A]): the entry's ``sensors``, else
    the spec's [sensors], else the parameter file's [control] sensor models
    (:func:`spinectl.controllers.default_sensors`: ideal where absent)."""
    base = controllers.default_sensors(params)
    own = entry.sensors if entry is not None else {}
    return (own.get("encoder_rad", spec.sensors.get("encoder_rad", base.encoder_rad)),
            own.get("current_noise_A", spec.sensors.get("current_noise_A",
                                                        base.current_noise_A)))


def _is_import_path(name: str) -> bool:
    return ":" in name


@dataclass
class Plan:
    """What a spec expands to: controller requests, tasks and notes for the report.

    Parameters
    ----------
    spec : SweepSpec
    params : SpineParams
        The nominal parameters.
    requests : list of ControllerRequest
        One per controller (at nominal load).
    tasks : list of Task
        Every run, deduplicated by key, in spec order.
    notes : list of str
        Remarks for the report (e.g. controllers not available here).
    """

    spec: SweepSpec
    params: SpineParams
    requests: list[ControllerRequest]
    tasks: list[Task]
    notes: list[str]


def expand(spec: SweepSpec) -> Plan:
    """Expand a spec into controller requests and tasks (deduplicated by key).

    Parameters
    ----------
    spec : SweepSpec

    Returns
    -------
    Plan

    Raises
    ------
    ConfigError
        An unknown controller, a scenario its builder rejects or a perturbation that
        cannot be applied (naming the spec file and the entry).
    """
    params = load_params(spec.params_path)
    names, notes = _controller_names(spec)
    requests = {c: ControllerRequest(c, tuple(sorted(spec.controller_options.get(c, {}).items())),
                                     params, spec.native) for c in names}
    tasks: dict[str, Task] = {}
    perturbed = {}
    for pert in spec.perturbations:
        for v in pert.values:
            perturbed[(pert.name, v)] = _perturbed(params, pert, v, spec.source)
    names_seen: dict[str, str] = {}  # scenario name -> key: a name means one scenario
    for e in spec.scenarios:
        built = _entry_scenarios(spec, e, params, names_seen)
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
                _add_task(tasks, Task(_for_load(requests[c], sc), sc, plant, seed, ent_sensors,
                                      spec.max_points, lab, pname, pkind, pval,
                                      spec.run_time_limit_s))
    return Plan(spec, params, list(requests.values()), list(tasks.values()), notes)


def _controller_names(spec: SweepSpec) -> tuple[list[str], list[str]]:
    """The controllers the spec compares (in order) and notes on those asked for but
    not available here; every controller the spec names is checked to exist."""
    notes = []
    avail, registered = list(controllers.available()), list(controllers.names())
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
    return names, notes


def _entry_scenarios(spec: SweepSpec, e: ScenarioEntry, params: SpineParams,
                     names_seen: dict[str, str]) -> list:
    """An entry's (scenario, labels), each named uniquely across the spec: a labelled
    entry's get its label, and a name already taken by a different scenario its
    entry's label or group (``names_seen``: name -> scenario key, updated)."""
    built = []
    for sc, labels in _build_scenarios(e, params, spec.source):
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
    return built


def _add_task(tasks: dict, t: Task) -> None:
    """``t`` into ``tasks`` (by key); the same run asked for twice keeps one task with
    both requests' labels."""
    k = t.key
    if k in tasks:
        old = tasks[k]
        merged = {**t.labels, **old.labels}
        if t.labels.get("sensitivity") or old.labels.get("sensitivity"):
            merged["sensitivity"] = True
        tasks[k] = dataclasses.replace(old, labels=merged)
    else:
        tasks[k] = t
