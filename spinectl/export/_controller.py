"""The cascaded PI or PIDF controller to export, from the files ``spinectl gains`` writes
(gain schedules, a reference envelope) and an optional torque lookup table."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..cascaded import SCHEDULED_PI_FEEDFORWARD
from ..controllers import CascadedPI, PIGains
from ..errors import ConfigError, option
from ..lookup import TorqueTable
from ..params import SpineParams

#: Architecture names (as the CLI spells them) -> (``CascadedPI(arch=...)``, whether the
#: position loop is a PIDF: outer gains with ``kd``).
ARCHS = {"pi-current": ("current", False), "pi-torque": ("torque", False),
         "pid-current": ("current", True), "pid-torque": ("torque", True)}

#: The file of a schedule folder that tabulates the certified reference envelope.
ENVELOPE_FILE = "envelope.csv"


def build_controller(params: SpineParams, arch: str, gains: str | Path | None = None,
                     table: str | Path | None = None,
                     load_kg: float | None = None) -> CascadedPI:
    """The cascaded controller of ``arch`` with fixed or scheduled gains.

    Parameters
    ----------
    params : SpineParams
        The spine parameters (fixed PI gains from ``[control]``).
    arch : {"pi-current", "pi-torque", "pid-current", "pid-torque"}
        Position PI (``pi-``) or PIDF (``pid-``: derivative on the measured angle with a
        first-order filter) over the current PI (architecture 1) or the torque PI
        (architecture 2).
    gains : path, optional
        A gain schedule folder or file written by ``spinectl gains`` (default: the fixed
        ``[control]`` gains for ``pi-``, the default PIDF schedule for ``pid-``). A folder
        holding ``envelope.csv`` adds the reference governor it certifies; a PI schedule
        adds the holding-torque feedforward of the scheduled PI controllers
        (:data:`spinectl.cascaded.SCHEDULED_PI_FEEDFORWARD` of it, at ``load_kg``).
    table : path, optional
        Torque lookup table CSV (``theta_rad``, ``torque_Nm_per_A2``; default: from the
        flux model, eq 19).
    load_kg : float, optional
        Tip load [kg] whose designs to take from a schedule that tabulates several.

    Returns
    -------
    CascadedPI
        The controller (named ``pi-...`` or ``pid-...``).
    """
    if arch not in ARCHS:
        raise ConfigError(f"arch: expected one of {', '.join(ARCHS)}, got {arch!r}")
    cascade, rate = ARCHS[arch]
    tab = TorqueTable.from_csv(table) if table is not None else None
    kw = {}
    if gains is not None:
        outer, inner, load, source = _scheduled(gains, cascade, load_kg)
        _check_rate(outer, arch, rate, f"gains: {source}")
        kw["outer"], kw["inner"] = outer, inner
        kw["governor"] = _governor(gains, load)
        if not rate:  # as pi-*-sched: the share of the holding torque fed forward
            kw["feedforward_load_kg"] = load
            kw["feedforward_fraction"] = SCHEDULED_PI_FEEDFORWARD
    elif rate:
        kw["outer"], kw["inner"], kw["governor"] = _default_pidf(params, arch, load_kg)
    return CascadedPI(params, arch=cascade, table=tab, **kw)


def _check_rate(outer: PIGains, arch: str, rate: bool, where: str) -> None:
    """Refuse PI gains for a ``pid-`` architecture and PIDF gains for a ``pi-`` one."""
    if outer.rate != rate:
        have = "PIDF position gains (kd)" if outer.rate else "PI position gains (no kd)"
        want = ("pid-" if outer.rate else "pi-") + ARCHS[arch][0]
        alt = "" if outer.rate else f" or a schedule written with {option('arch', arch)}"
        raise ConfigError(f"{where}: {have}, not what {option('arch', arch)} takes (use "
                          f"{option('arch', want)}{alt})")


def _default_pidf(params: SpineParams, arch: str, load_kg: float | None):
    """(outer, inner, governor) of the default PIDF schedule of ``arch`` at a tip load
    (:func:`spinectl.gains.default_schedule`, :func:`spinectl.gains.default_governor`)."""
    from ..gains import default_governor, default_schedule

    outer, inner = default_schedule(params, arch, load_kg)
    return outer, inner, default_governor(params, arch, load_kg)


def _scheduled(path: str | Path, arch: str,
               load_kg: float | None) -> tuple[PIGains, PIGains, float, Path]:
    """(outer, inner, the tip load taken [kg], the file read) of a schedule file or folder."""
    # spinectl.gains imports python-control and slycot (seconds): only a schedule needs it
    from .. import gains as gmod

    sched, path = gmod.read_schedule(path, arch)
    loads = list(sched.loads_kg)
    if load_kg is None:
        if len(loads) > 1:
            raise ConfigError(f"load_kg: {path} holds tip loads {loads} kg; choose one")
        load_kg = loads[0]
    elif not np.any(np.isclose(loads, load_kg)):
        raise ConfigError(f"load_kg: {path} has no designs for {load_kg:g} kg (has {loads})")
    tab = sched.table[np.isclose(sched.table["load_kg"], load_kg)]
    grid = np.sort(tab["theta_rad"].unique())
    for j, g in tab.groupby("joint"):
        if not np.array_equal(np.sort(g["theta_rad"].to_numpy()), grid):
            raise ConfigError(f"gains: {path}: joint {j} is not tabulated on the common "
                              "angle grid")
    sched.theta_grid_rad = grid
    outer, inner = sched.gains(load_kg)
    return outer, inner, float(load_kg), path


def load_schedule(path: str | Path, arch: str,
                  load_kg: float | None = None) -> tuple[PIGains, PIGains]:
    """Position-loop and inner-loop gains from a gain schedule written by ``spinectl gains``.

    Parameters
    ----------
    path : path
        Schedule folder, ``schedule.csv`` or ``schedule.toml`` (read by
        :func:`spinectl.gains.read_schedule`, which checks the architecture).
    arch : {"current", "torque"}
        The inner-loop architecture the gains are for.
    load_kg : float, optional
        Tip load [kg] to take; required when the schedule holds several.

    Returns
    -------
    tuple of PIGains
        (outer, inner), scheduled over the common angle grid [rad]; the outer gains have
        ``kd`` when the schedule is a PIDF one.
    """
    outer, inner, _, _ = _scheduled(path, arch, load_kg)
    return outer, inner


def _governor(path: str | Path, load_kg: float):
    """The reference governor a schedule folder certifies (its ``envelope.csv``, read by
    :func:`spinectl.gains.governor_for`), or None without one."""
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    if not (folder / ENVELOPE_FILE).exists():
        return None
    from ..gains import governor_for

    return governor_for(path, load_kg)
