"""Command line: ``spinectl SUBCOMMAND ...``. Each subcommand parses its arguments,
calls one library function and writes files; errors print as one line (exit 2)."""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings
from pathlib import Path

from .errors import SpinectlError

#: Modules that add subcommands through ``add_cli(subparsers)``.
PLUGINS = ("identification.cli", "spinectl.linearize", "spinectl.gains", "spinectl.design",
           "spinectl.sweep", "spinectl.export")

EPILOG = """\
examples:
  spinectl simulate --scenario fig9 --out fig9.csv       paper Fig 9, constant torques
  spinectl simulate --duty 0.02 --duration 2 --out run/  open loop, 2 % duty on every left coil
  spinectl compare --out report/                         the default controller comparison

Units are SI and radians in files and in the library; options that take degrees
say so in their name (--step-deg).
"""


def _add_simulate(sub):
    p = sub.add_parser(
        "simulate", help="run a scenario on the spine (open loop or closed loop)",
        description="Simulate the full electromechanical spine with contacts. Open loop: "
        "the fig9 torques, constant duties or a CSV time series. Closed loop: a controller "
        "(--controller) on a named scenario.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--params", type=Path, help="spine parameter file (default: the shipped P1)")
    p.add_argument("--scenario", default="fig9",
                   help="named scenario (fig9, or a controller scenario) or a CSV time series "
                   "(columns t_s, duty_left1.., tau1_Nm.., ref1_rad..)")
    p.add_argument("--controller", default="open-loop", help="open-loop (default) or a "
                   "closed-loop controller name")
    p.add_argument("--duty", type=float, help="open loop: constant duty on every left coil")
    p.add_argument("--duration", type=float, help="simulated time [s]")
    p.add_argument("--out", type=Path, help="CSV file, or a folder for closed-loop runs")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.add_argument("--vm", action="store_true", help="use the CasADi VM instead of compiled C")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(a) -> int:
    from . import io, scenarios, simulate
    from .model import Spine
    from .params import load_params

    par = load_params(a.params)
    model = Spine(par)
    if a.out is not None:
        io.check_writable(a.out, a.force)
    if a.duty is not None:
        sc = scenarios.constant_duty(par.n, a.duty, 0.0, a.duration or 1.0)
    elif a.scenario == "fig9":
        sc = scenarios.fig9(par.n, a.duration or 3.0)
    elif a.scenario.endswith(".csv"):
        sc = scenarios.from_csv(a.scenario, par.n)
    else:
        raise SpinectlError(f"--scenario: unknown open-loop scenario {a.scenario!r} "
                            "(expected fig9 or a CSV file)")
    res = simulate.run(model, sc, native=not a.vm)
    print(res)
    if a.out is not None:
        io.atomic_write(a.out, lambda p: res.data.to_csv(p, index=False), a.force)
        print(f"wrote {a.out}")
    return 0


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="spinectl", epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Model-based control and identification of the bioinspired "
        "reluctance-actuated spine: fit flux models, design PI gains, simulate and compare "
        "controllers offline.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    _add_simulate(sub)
    for name in PLUGINS:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue
            raise
        mod.add_cli(sub)
    return ap


def main(argv=None) -> int:
    ap = parser()
    a = ap.parse_args(argv)
    if not getattr(a, "func", None):
        ap.print_help()
        return 2
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            return int(a.func(a) or 0)
    except SpinectlError as e:
        print(f"spinectl {a.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("spinectl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
