"""What every command is checked for before its work starts: the numbers of its command
line within their ranges, and its outputs against its inputs (:func:`spinectl.io.guard`).

The command line's attributes are classified by name, the same for every command:
:data:`OUTPUTS` are written, :data:`INPUTS` read (with the shipped file a command reads
when the option is not given, :data:`DEFAULTS`); :data:`INTS` and :data:`FLOATS` bound
the numbers.
"""

from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path

from ..errors import ConfigError, SpinectlError

#: Attributes that name an output file or folder.
OUTPUTS = ("out", "plot", "points_out")
#: Attributes that name an input file or folder.
INPUTS = ("params", "spec", "csv", "coeffs", "model", "gains", "table", "motors", "designs",
          "settings", "geometry", "cache")
#: The shipped file read when an input option is not given (in ``data/``).
DEFAULTS = {"params": "spine_p1.toml", "spec": "compare_default.toml",
            "motors": "motors.csv", "designs": "table1.csv", "settings": "design.toml",
            "geometry": "geometry_p1.toml"}
#: Largest grid, table or sweep: points (angles x currents for the FEA).
MAX_POINTS = 10 ** 7
#: Integer options: (least, most, what); ``(command, attribute)`` keys come first.
INTS = {
    "workers": (1, 1024, "worker processes"),
    "jobs": (1, 1024, "worker processes"),
    ("gains", "points"): (3, 10 ** 4, "grid angles"),
    "points": (2, MAX_POINTS, "angles"),
    "angles": (1, 10 ** 5, "angles"),
    "currents": (1, 10 ** 5, "currents"),
    "degree": (0, 12, "polynomial degree"),
    "joint": (1, 10 ** 3, "joint"),
}
#: Float options: (least, most, unit); the least is excluded where marked by ``>``.
FLOATS = {
    "duration": (">0", 1e5, "s"),
    "step_deg": (-360.0, 360.0, "deg"),
    "angle_deg": (-360.0, 360.0, "deg"),
    "load_kg": (0.0, 1e3, "kg"),
    "tip_torque_Nm": (-1e3, 1e3, "N m"),
    "crossover": (">0", 1e6, "rad/s"),
    "bandwidth": (">0", 1e7, "rad/s"),
    "phase_margin": (">0", 90.0, "deg"),
    "envelope_deg": (">0", 90.0, "deg"),
    "current_max": (">0", 1e4, "A"),
    "theta_max_deg": (">0", 90.0, "deg"),
    "refine": (0.1, 100.0, "(factor)"),
    "current_tol": (">0", 1e3, "A"),
    "resistance": (">0", 1e6, "ohm"),
    "f_scale": (">0", 1e6, ""),
}


def _flags(parser, command: str) -> dict:
    """Each attribute of ``command`` to the option that sets it (its first long one)."""
    sub = next((a for a in parser._actions if a.dest == "command"), None)
    p = sub.choices.get(command) if sub is not None else None
    out = {}
    for act in getattr(p, "_actions", ()):
        longs = [s for s in act.option_strings if s.startswith("--")]
        out[act.dest] = longs[0] if longs else act.dest
    return out


def _show(v) -> str:
    if isinstance(v, int) and len(str(abs(v))) > 20:
        return f"an integer of {len(str(abs(v)))} digits"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _check_int(flag: str, v: int, bounds) -> None:
    lo, hi, what = bounds
    if not lo <= v <= hi:
        raise ConfigError(f"{flag}: expected {what} {lo}..{hi}, got {_show(v)}")


def _check_float(flag: str, v: float, bounds) -> None:
    lo, hi, unit = bounds
    strict = isinstance(lo, str)
    low = float(lo[1:]) if strict else lo
    ok = math.isfinite(v) and (v > low if strict else v >= low) and v <= hi
    if not ok:
        rng = f"({low:g}, {hi:g}]" if strict else f"[{low:g}, {hi:g}]"
        raise ConfigError(f"{flag}: expected a number in {rng} {unit}".rstrip()
                          + f", got {_show(v)}")


def _check_sizes(a) -> None:
    """A grid or table over :data:`MAX_POINTS` points, refused with what it would need."""
    if a.command == "fea" and isinstance(a.angles, int) and isinstance(a.currents, int):
        n = a.angles * a.currents
        if n > MAX_POINTS:
            raise ConfigError(f"--angles x --currents: {n} solves, over the most of "
                              f"{MAX_POINTS} (at about a second each, "
                              f"{n / 3.15e7:.3g} years)")
    if a.command == "table" and isinstance(a.points, int) and a.points > MAX_POINTS:
        gib = a.points * 8 * 6 / 2 ** 30  # angles, torques and their working copies
        raise ConfigError(f"--points: {a.points} angles would need about {gib:.3g} GiB of "
                          f"memory; expected at most {MAX_POINTS}")


def check_numbers(a, parser) -> None:
    """Every number of the command line within its range (:data:`INTS`,
    :data:`FLOATS`), a grid within :data:`MAX_POINTS`, no load given twice.

    Parameters
    ----------
    a : argparse.Namespace
        The parsed command line.
    parser : argparse.ArgumentParser
        The ``spinectl`` parser (names the options in the messages).

    Raises
    ------
    ConfigError
        Naming the option, its range and the value.
    """
    _check_sizes(a)
    flags = _flags(parser, a.command)
    for dest, v in vars(a).items():
        flag = flags.get(dest, "--" + dest.replace("_", "-"))
        ints = INTS.get((a.command, dest), INTS.get(dest))
        floats = FLOATS.get(dest)
        if ints and isinstance(v, int) and not isinstance(v, bool):
            _check_int(flag, v, ints)
        elif floats and isinstance(v, float):
            _check_float(flag, v, floats)
        elif floats and isinstance(v, list):
            for x in v:
                _check_float(flag, x, floats)
            twice = sorted({x for x in v if v.count(x) > 1})
            if twice:
                raise ConfigError(f"{flag}: {twice[0]:g} is given twice (expected each value "
                                  "once)")


def _inputs(a) -> list:
    from ..io import data_path

    out = []
    for dest in INPUTS:
        if not hasattr(a, dest):
            continue
        v = getattr(a, dest)
        if v is None and dest in DEFAULTS:
            v = data_path(DEFAULTS[dest])
        out.append(v)
    sc = getattr(a, "scenario", None)
    if isinstance(sc, str) and (sc.endswith(".csv") or os.path.sep in sc):
        out.append(Path(sc))
    return [p for p in out if isinstance(p, str | Path)]


def _check_cache(a) -> None:
    """A ``--cache`` folder that exists, or can be made, and can be written."""
    cache = getattr(a, "cache", None)
    if cache is None:
        return
    p = Path(cache)
    if p.exists() and not p.is_dir():
        raise SpinectlError(f"--cache: {p}: a file is there, expected a folder")
    d = p
    while not d.exists() and d != d.parent:
        d = d.parent
    if not d.is_dir() or not os.access(d, os.W_OK | os.X_OK):
        raise SpinectlError(f"--cache: {p}: cannot be written (no permission to write in "
                            f"{d})")


def check_files(a) -> None:
    """The command's outputs against its inputs (:func:`spinectl.io.guard`), its cache
    writable; every output locked for the command's run.

    Parameters
    ----------
    a : argparse.Namespace
        The parsed command line.

    Raises
    ------
    SpinectlError
        Naming the path that is wrong.
    """
    from .. import io

    outs = [getattr(a, d, None) for d in OUTPUTS]
    _check_cache(a)
    io.guard(outs, _inputs(a), protected=_protected())


def _protected() -> list[Path]:
    """The shipped data and code: no output may be one of these folders or hold one."""
    from ..io import data_path

    here = Path(__file__).resolve().parents[1]
    out = [data_path("spine_p1.toml").parent, here]
    spec = importlib.util.find_spec("identification")
    if spec is not None and spec.origin:
        out.append(Path(spec.origin).resolve().parent)
    return out
