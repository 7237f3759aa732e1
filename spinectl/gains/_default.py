"""The default gain schedules of the controllers ``pi-current-sched``,
``pi-torque-sched``, ``pid-current-sched`` and ``pid-torque-sched``: shipped, cached or
designed once per parameter set."""

from __future__ import annotations

import numpy as np

from ..params import SpineParams
from ._files import (
    _cache_folder,
    _load_cached,
    design_key,
    governor_for,
    shipped_folder,
    write_schedule_files,
)
from ._governor import ReferenceGovernor
from ._pigains import PIGains
from ._schedule import GainSchedule, schedule
from ._targets import GainTargets, split_arch


def full_name(arch: str) -> str:
    """``pi-current``, ``pi-torque``, ``pid-current`` or ``pid-torque`` of any spelling
    :func:`split_arch` takes."""
    inner, rate = split_arch(arch)
    return f"{'pid' if rate else 'pi'}-{inner}"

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
        ``"pi-current"``, ``"pi-torque"``, ``"pid-current"`` or ``"pid-torque"``
        (``"pi-current-sched"`` etc., and ``"current"`` / ``"torque"`` for the PIs,
        accepted).

    Returns
    -------
    GainSchedule
    """
    arch = full_name(arch)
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
        An architecture name (see :func:`default_gain_schedule`).
    load_kg : float, optional
        Tip load [kg] (default ``schedule_load_kg``).

    Returns
    -------
    (PIGains, PIGains)
        Outer and inner gains scheduled over the joint angle [rad] (PIDF outer gains for
        the ``pid-*`` architectures).
    """
    targets = GainTargets.from_params(params)
    load = targets.schedule_load_kg if load_kg is None else float(load_kg)
    key = (params, full_name(arch), targets, load)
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
        An architecture name (see :func:`default_gain_schedule`).
    load_kg : float, optional
        Tip load the schedule is used at [kg] (default ``schedule_load_kg``).

    Returns
    -------
    dict
        ``loads_kg``, ``load_kg``, ``certified``, ``certificate`` (text) and
        ``envelope_deg`` (per joint, the reference limit at the load [deg]).
    """
    sch = default_gain_schedule(params, arch)
    targets = GainTargets.from_params(params)
    c = sch.certificate
    bad = sch.failing()
    load = targets.schedule_load_kg if load_kg is None else float(load_kg)
    gov = default_governor(params, arch, load)
    env = [] if gov is None else [float(np.rad2deg(v)) for v in gov.envelope_rad]
    return {"loads_kg": sch.loads_kg, "load_kg": load,
            "certified": sch.certified,
            "certificate": (f"{len(c) - len(bad)}/{len(c)} check points pass on the coupled "
                            f"spine; certified envelope +-{min(env):.2f} deg at {load:g} kg, "
                            "references beyond it limited") if env else "none",
            "envelope_deg": env}


def default_governor(params: SpineParams, arch: str,
                     load_kg: float | None = None) -> ReferenceGovernor | None:
    """The reference governor of a default schedule at a tip load: every joint's
    reference limited to its certified envelope, changes ramped over
    ``governor_ramp_s``.

    Parameters
    ----------
    params : SpineParams
        The spine parameters.
    arch : str
        An architecture name (see :func:`default_gain_schedule`).
    load_kg : float, optional
        Tip load [kg] (default ``schedule_load_kg``).

    Returns
    -------
    ReferenceGovernor or None
        None for a schedule without an envelope.
    """
    targets = GainTargets.from_params(params)
    load = targets.schedule_load_kg if load_kg is None else float(load_kg)
    return governor_for(default_gain_schedule(params, arch), load, n=params.n)
