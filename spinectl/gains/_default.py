"""The default gain schedules of the controllers ``pi-current-sched`` and
``pi-torque-sched``: shipped, cached or designed once per parameter set."""

from __future__ import annotations

from ..params import SpineParams
from ._files import _cache_folder, _load_cached, design_key, shipped_folder, write_schedule_files
from ._pigains import PIGains
from ._schedule import GainSchedule, schedule
from ._targets import GainTargets

_SCHEDULES: dict = {}
_GAINS: dict = {}


def default_gain_schedule(params: SpineParams, arch: str = "current") -> GainSchedule:
    """The default schedule of an architecture: the one shipped in ``data/schedules`` when
    its key matches (the shipped spine with this code), else designed once per parameter
    set and kept in memory and in the cache folder (a design takes minutes).

    Parameters
    ----------
    params : SpineParams
        The spine parameters (their ``[gains]`` targets).
    arch : str
        ``"current"`` or ``"torque"`` (``"pi-current-sched"`` etc. accepted).

    Returns
    -------
    GainSchedule
    """
    if arch.startswith("pi-"):
        arch = arch[3:].removesuffix("-sched")
    targets = GainTargets.from_params(params)
    key = (params, arch, targets)
    if key not in _SCHEDULES:
        dkey = design_key(params, arch, targets)
        sch = _load_cached(shipped_folder(arch), arch, targets, dkey)
        folder = _cache_folder(params, arch, targets)
        if sch is None:
            sch = _load_cached(folder, arch, targets, dkey)
        if sch is None:
            sch = schedule(params, arch, targets)
            try:
                write_schedule_files(sch, folder, dkey)
            except OSError:  # a read-only cache: designed again next time
                pass
        _SCHEDULES[key] = sch
    return _SCHEDULES[key]


def default_schedule(params: SpineParams, arch: str = "current",
                     load_kg: float | None = None) -> tuple[PIGains, PIGains]:
    """(outer, inner) gains scheduled over the measured angle for the controllers
    ``pi-current-sched`` / ``pi-torque-sched`` at a tip load [kg].

    The schedule is designed and certified on the coupled spine (:func:`schedule`) at the
    ``[gains]`` targets and loads ``loads_kg``, once per parameter set and architecture
    (cached); the gains are interpolated linearly in the load (default:
    ``schedule_load_kg``).

    Parameters
    ----------
    params : SpineParams
        The spine parameters.
    arch : str
        ``"current"`` or ``"torque"`` (``"pi-current-sched"`` etc. accepted).
    load_kg : float, optional
        Tip load [kg] (default ``schedule_load_kg``).

    Returns
    -------
    (PIGains, PIGains)
        Outer and inner gains scheduled over the joint angle [rad].
    """
    targets = GainTargets.from_params(params)
    load = targets.schedule_load_kg if load_kg is None else float(load_kg)
    key = (params, arch.removeprefix("pi-").removesuffix("-sched"), targets, load)
    if key not in _GAINS:
        _GAINS[key] = default_gain_schedule(params, arch).gains(load)
    return _GAINS[key]


def default_schedule_info(params: SpineParams, arch: str = "current",
                          load_kg: float | None = None) -> dict:
    """What the report says of a default schedule: the loads it was designed for and the
    load it is used at [kg], whether every point of its certificate passed, and a
    one-line summary of the certificate.

    Parameters
    ----------
    params : SpineParams
        The spine parameters.
    arch : str
        ``"current"`` or ``"torque"``.
    load_kg : float, optional
        Tip load the schedule is used at [kg] (default ``schedule_load_kg``).

    Returns
    -------
    dict
        ``loads_kg``, ``load_kg``, ``certified`` and ``certificate`` (text).
    """
    sch = default_gain_schedule(params, arch)
    targets = GainTargets.from_params(params)
    c = sch.certificate
    bad = sch.failing()
    return {"loads_kg": sch.loads_kg,
            "load_kg": targets.schedule_load_kg if load_kg is None else float(load_kg),
            "certified": sch.certified,
            "certificate": (f"{len(c) - len(bad)}/{len(c)} points pass on the coupled spine "
                            f"(least damping {c.min_damping.min():.3f}, disk margin >= "
                            f"{c.disk_margin.min():.3f})") if c is not None else "none"}
