"""``spinectl export-c``: a cascaded PI or PIDF controller as standalone C99."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import ConfigError

#: The choices of --arch and --precision: the keys of ``spinectl.export.ARCHS`` and
#: ``PRECISIONS`` (spelled out so that ``--help`` imports no numerics; a test compares).
ARCH_CHOICES = ("pi-current", "pi-torque", "pid-current", "pid-torque")
PRECISION_CHOICES = ("double", "single")

EXPORT_EPILOG = """\
examples:
  spinectl export-c --arch pi-current --out fw/ctrl
      architecture 1 (position PI -> current PI) with the default fixed gains
  spinectl gains --arch pi-torque --out sched/
  spinectl export-c --arch pi-torque --gains sched/ --load-kg 0 --precision single \
      --out fw/ctrl
      architecture 2 with the no-load gain schedule designed by `spinectl gains`, in
      float arithmetic
  spinectl export-c --arch pid-torque --gains sched_pid/ --out fw/ctrl
      architecture 2 under a PIDF position loop, with the schedule that
      `spinectl gains --arch pid-torque --out sched_pid/` designed (kp, ki, kd per angle;
      an envelope.csv in the folder adds its reference governor)
  spinectl export-c --arch pi-current --no-build --out fw/ctrl
      only write the sources (no host compiler needed)

The folder holds NAME.h/.c (API), NAME_core.h/.c (generated step), README.md (API,
units, sample times) and export.json. Call NAME_step every plant sample (inner loop);
the position loop runs inside every k-th call. Without --no-build the code is
compiled on the host with -std=c99 -Wall -Wextra -Werror, checked against the CasADi
controller, and its object size (-Os) and time per step (-O2) are printed.
"""


#: Library field (the first word of an error message) -> the option that sets it.
_FLAGS = {"arch": "--arch", "gains": "--gains", "load_kg": "--load-kg", "table": "--table"}


def add_cli(sub) -> None:
    """Add ``spinectl export-c`` to the subcommand parsers.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``spinectl`` subcommand parsers.
    """
    p = sub.add_parser(
        "export-c", help="export a cascaded PI or PIDF controller to standalone C99",
        description="Generate standalone C99 (no dynamic allocation) of a cascaded "
        "controller for the module's microcontroller: CasADi code generation of the same "
        "controller Function the simulator runs (reference governor, position PI or PIDF, "
        "coil selection, torque lookup or estimate, inner PI, saturation and anti-windup, "
        "gain-schedule interpolation), wrapped in a small init/step API.",
        epilog=EXPORT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", required=True, choices=ARCH_CHOICES,
                   help="pi-current: position PI -> current PI (paper architecture 1); "
                   "pi-torque: position PI -> torque PI (architecture 2); pid-current, "
                   "pid-torque: a PIDF position loop (derivative on the measured angle, not "
                   "the error, with a first-order filter) over the current or torque PI")
    p.add_argument("--gains", type=Path, metavar="SCHEDULE",
                   help="gain schedule written by `spinectl gains` for the same --arch "
                   "(default: fixed [control] gains for pi-*, the default PIDF schedule for "
                   "pid-*); an envelope.csv in its folder adds the reference governor")
    p.add_argument("--load-kg", type=float, help="tip load [kg] whose designs to take from a "
                   "schedule that tabulates several")
    p.add_argument("--precision", choices=PRECISION_CHOICES, default="double",
                   help="C floating-point type (default double; single = float)")
    p.add_argument("--params", type=Path, help="spine parameter file (default: shipped P1)")
    p.add_argument("--table", type=Path, help="torque lookup table CSV (theta_rad, "
                   "torque_Nm_per_A2; default: from the flux model, eq 19)")
    p.add_argument("--name", default="spine_ctrl",
                   help="C prefix of the exported symbols and files (default spine_ctrl)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.add_argument("--no-build", action="store_true",
                   help="only generate the sources: no host compile, size or timing")
    p.set_defaults(func=_cmd_export)


def _with_flag(e: ConfigError) -> ConfigError:
    """The library error with the option instead of the field it names, if one sets it."""
    head, sep, rest = str(e).partition(": ")
    flag = _FLAGS.get(head)
    return ConfigError(f"{flag}: {rest}") if sep and flag else e


def _require_compiler() -> None:
    """:class:`CompilerError` when there is no C compiler, naming the --no-build way out."""
    from ..codegen import compiler
    from ..export import CompilerError

    if compiler() is None:
        raise CompilerError("no C compiler found ($CC, cc, gcc or clang on PATH): install one "
                            "(e.g. apt-get install gcc) or set CC, or pass --no-build to only "
                            "generate the sources")


def _title(a, ctrl) -> str:
    """The controller's description in the sources and the README."""
    if a.gains:
        gains = f"gain schedule {a.gains.name}"
    else:
        gains = "default gain schedule" if ctrl.outer.scheduled else "fixed gains"
    loop = "PIDF" if ctrl.outer.rate else "PI"
    gov = ", reference governor" if ctrl.governor is not None else ""
    return f"{a.arch} cascaded {loop}, {gains}{gov}"


def _cmd_export(a) -> int:
    from .. import io
    from ..export import build_controller, export_c
    from ..model import Spine
    from ..params import load_params

    io.check_writable(a.out, a.force)
    if not a.no_build:
        _require_compiler()
    par = load_params(a.params)
    try:
        ctrl = build_controller(par, a.arch, a.gains, a.table, a.load_kg)
    except ConfigError as e:
        raise _with_flag(e) from None
    cmd = ["spinectl export-c", f"--arch {a.arch}"]
    if a.gains:
        cmd.append(f"--gains {a.gains}")
    if a.load_kg is not None:
        cmd.append(f"--load-kg {a.load_kg:g}")
    if a.params:
        cmd.append(f"--params {a.params}")
    if a.table:
        cmd.append(f"--table {a.table}")
    cmd += [f"--precision {a.precision}", f"--out {a.out}"]
    if a.name != "spine_ctrl":
        cmd.append(f"--name {a.name}")
    title = _title(a, ctrl)
    res = export_c(ctrl, Spine(par), a.out, precision=a.precision, name=a.name,
                   force=a.force, build=not a.no_build, title=title, command=" ".join(cmd))
    print(f"wrote {res}")
    return 0
