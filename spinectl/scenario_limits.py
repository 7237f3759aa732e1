"""What a scenario must respect before the plant runs it: a positive, finite duration
whose time series fits in memory, a tip load >= 0, finite signals, and references inside
the joint range. One check for the sweep's spec entries and the ``simulate`` command."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .errors import ConfigError
from .params import SpineParams
from .scenarios import Scenario

#: Most bytes a run's time series may take (its duration is refused beyond).
MAX_SERIES_BYTES = 2e9


def series_columns(n: int) -> int:
    """Columns of a closed-loop run's time series (time, states, inputs, fluxes, torques
    and controller signals): 16 N + 3 (83 for N = 5).

    Parameters
    ----------
    n : int
        Joints of the spine.

    Returns
    -------
    int
    """
    return 16 * n + 3


def check_scenario(sc: Scenario, params: SpineParams, field: Callable[[str], str],
                   amplitude: str = "reference") -> None:
    """Refuse a scenario the plant cannot meaningfully run.

    Parameters
    ----------
    sc : Scenario
        The built scenario.
    params : SpineParams
        The spine (its joint limit and plant sample time).
    field : callable
        Maps an option name (``"duration_s"``, ``"load_kg"`` or ``amplitude``) to the
        prefix of the message naming where it was given (a spec field, a flag).
    amplitude : str
        The option that sets the scenario's references (``"step_deg"``, ...).

    Raises
    ------
    ConfigError
        ``"<field(option)>: <what is wrong>"``: a duration that is not positive and finite
        or whose time series would pass :data:`MAX_SERIES_BYTES`, a negative tip load, a
        signal that is not finite, a reference outside the joint range.
    """
    def err(opt, msg):
        return ConfigError(f"{field(opt)}: {msg}")

    d, dt = float(sc.duration_s), params.timing.plant_dt_s
    if not (math.isfinite(d) and d > 0):
        raise err("duration_s", f"expected a positive, finite duration [s], got {d:g}")
    cols = series_columns(params.n)
    size = (d / dt + 1) * cols * 8
    if size > MAX_SERIES_BYTES:
        most = (MAX_SERIES_BYTES / (cols * 8) - 1) * dt
        raise err("duration_s", f"{d:g} s would log {d / dt + 1:.3g} samples x {cols} columns "
                  f"({size / 1e9:.3g} GB), over the {MAX_SERIES_BYTES / 1e9:g} GB bound of a "
                  f"run's time series: at most {most:.4g} s at the plant's {dt:g} s sample time")
    if not (math.isfinite(sc.load_kg) and sc.load_kg >= 0):
        raise err("load_kg", f"a tip load must be a mass >= 0 kg, got {sc.load_kg:g}")
    for what, sig in (("references", sc.reference), ("torques", sc.torque),
                      ("duty cycles", sc.duty)):
        if sig is not None and not (np.isfinite(np.asarray(sig.values, dtype=float)).all()
                                    and np.isfinite(np.asarray(sig.times, dtype=float)).all()):
            raise err(amplitude, f"the scenario's {what} are not all finite numbers")
    lim = params.mechanics.joint_limit_rad
    if sc.reference is not None:
        peak = float(np.max(np.abs(np.asarray(sc.reference.values, dtype=float))))
        if peak > lim * (1 + 1e-12):
            raise err(amplitude, f"a reference of {np.rad2deg(peak):.4g} deg is outside the "
                      f"joint range +-{np.rad2deg(lim):.4g} deg (mechanics.joint_limit_rad = "
                      f"{lim:g} rad)")
