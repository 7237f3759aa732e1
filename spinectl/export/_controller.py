"""The cascaded PI controller to export, from the files ``spinectl gains`` writes (gain
schedules) and an optional torque lookup table."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..controllers import CascadedPI, PIGains
from ..errors import ConfigError
from ..lookup import TorqueTable
from ..params import SpineParams

#: Architecture names (as the CLI and the simulator spell them) -> ``CascadedPI(arch=...)``.
ARCHS = {"pi-current": "current", "pi-torque": "torque"}


def build_controller(params: SpineParams, arch: str, gains: str | Path | None = None,
                     table: str | Path | None = None,
                     load_kg: float | None = None) -> CascadedPI:
    """The cascaded PI controller of ``arch`` with fixed or scheduled gains.

    Parameters
    ----------
    params : SpineParams
        The spine parameters (fixed gains from ``[control]``).
    arch : {"pi-current", "pi-torque"}
        Architecture 1 (position PI -> current PI) or 2 (position PI -> torque PI).
    gains : path, optional
        A gain schedule folder or file written by ``spinectl gains`` (default: fixed
        gains).
    table : path, optional
        Torque lookup table CSV (``theta_rad``, ``torque_Nm_per_A2``; default: from the
        flux model, eq 19).
    load_kg : float, optional
        Tip load [kg] whose designs to take from a schedule that tabulates several.

    Returns
    -------
    CascadedPI
        The controller.
    """
    if arch not in ARCHS:
        raise ConfigError(f"arch: expected one of {', '.join(ARCHS)}, got {arch!r}")
    tab = TorqueTable.from_csv(table) if table is not None else None
    kw = {}
    if gains is not None:
        kw["outer"], kw["inner"] = load_schedule(gains, ARCHS[arch], load_kg)
    return CascadedPI(params, arch=ARCHS[arch], table=tab, **kw)


def load_schedule(path: str | Path, arch: str,
                  load_kg: float | None = None) -> tuple[PIGains, PIGains]:
    """Position-loop and inner-loop gains from a gain schedule written by ``spinectl gains``.

    Parameters
    ----------
    path : path
        Schedule folder, ``schedule.csv`` or ``schedule.toml`` (read by
        :func:`spinectl.gains.read_schedule`, which checks the architecture).
    arch : {"current", "torque"}
        The architecture the gains are for.
    load_kg : float, optional
        Tip load [kg] to take; required when the schedule holds several.

    Returns
    -------
    tuple of PIGains
        (outer, inner), scheduled over the common angle grid [rad].
    """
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
    return sched.gains(load_kg)
