"""Number and unit formatting of the report page."""

from __future__ import annotations

import math

import numpy as np


def _unit(name: str) -> tuple[str, float, str]:
    """(display label, scale, unit) for a metric named with its SI unit suffix."""
    table = [("_rad_s", 180 / math.pi, "deg s"), ("_radps", 180 / math.pi, "deg/s"),
             ("_rad", 180 / math.pi, "deg"), ("_pct", 1.0, "%"), ("_s", 1.0, "s"),
             ("_A", 1.0, "A"), ("_W", 1.0, "W"), ("_J", 1.0, "J"), ("_Nm", 1.0, "N m"),
             ("_frac", 100.0, "%")]
    for suf, sc, u in table:
        if name.endswith(suf):
            return name[: -len(suf)].replace("_", " "), sc, u
    return name.replace("_", " "), 1.0, ""


#: Page headings of metrics whose column name reads badly.
NAMES = {"held_error_max_rad": "held joints: max |θ − ref|",
         "run_steady_power_W": "steady input power", "steady_state_error_rad": "steady-state error",
         "duty_saturation_frac": "duty saturated"}


def label(name: str) -> str:
    """Column heading with its display unit (radians shown in degrees).

    Parameters
    ----------
    name : str
        A metric named with its SI unit suffix.

    Returns
    -------
    str
    """
    lab, _, u = _unit(name)
    lab = NAMES.get(name, lab)
    return f"{lab} [{u}]" if u else lab


def display(name: str, v) -> float | None:
    """A metric value in its display unit (degrees for radians).

    Parameters
    ----------
    name : str
        The metric (its unit suffix picks the scale).
    v : object
        Its value in SI units.

    Returns
    -------
    float or object
        The scaled number; None, booleans and non-numbers as they are.
    """
    if v is None or isinstance(v, bool | np.bool_):
        return v
    try:
        x = float(v)
    except (TypeError, ValueError):
        return v
    return x * _unit(name)[1]


def fmt(v, digits: int = 4) -> str:
    """Compact number formatting for the page.

    Parameters
    ----------
    v : object
        A number (or anything: its ``str``).
    digits : int
        Significant digits of a float.

    Returns
    -------
    str
        ``–`` for None and NaN, ``yes``/``no`` for booleans.
    """
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        if v == 0:
            return "0"
        return f"{v:.{digits}g}"
    return str(v)


def unit_of(name: str) -> str:
    """The display unit of a metric.

    Parameters
    ----------
    name : str
        A metric named with its SI unit suffix.

    Returns
    -------
    str
        "" when it has none.
    """
    return _unit(name)[2]
