"""``spinectl gains``."""

from __future__ import annotations

import argparse
from pathlib import Path

from .. import io
from ..errors import ConfigError
from ..params import load_params
from ._schedule import schedule
from ._targets import GainTargets


def _cmd_gains(a) -> int:
    par = load_params(a.params)
    arch = a.arch.removeprefix("pi-")
    targets = GainTargets.from_params(par)
    changes = {}
    if a.points is not None:
        changes["grid_points"] = a.points
    if a.crossover is not None:
        changes["outer_crossover_radps"] = a.crossover
    if a.phase_margin is not None:
        changes["outer_phase_margin_deg"] = a.phase_margin
    if a.bandwidth is not None:
        changes["inner_bandwidth_radps"] = a.bandwidth
    if a.load_kg is not None:
        changes["loads_kg"] = tuple(a.load_kg)
    targets = targets.with_(**changes) if changes else targets
    if targets.grid_points < 3:
        raise ConfigError("--points: expected an integer >= 3")
    io.check_writable(a.out, a.force)
    sch = schedule(par, arch, targets, progress=not a.quiet)
    with io.output_dir(a.out, a.force) as tmp:
        sch.to_csv(tmp / "schedule.csv")
        (tmp / "schedule.toml").write_text(sch.to_toml())
        for load in sch.loads_kg:
            sch.plot(tmp / f"gains_load{load:g}kg.png", load)
    print(sch.summary())
    print(f"wrote {a.out}/schedule.csv, schedule.toml and the plots")
    return 0


def add_cli(sub) -> None:
    """Register ``spinectl gains``."""
    p = sub.add_parser(
        "gains", help="design PI gain schedules of the cascaded controllers",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Design the outer position PI and the inner current (pi-current) or torque "
        "(pi-torque) PI of every joint at each angle of a grid across the joint range, from the "
        "linearized model and the targets of the [gains] table (inner bandwidth, outer "
        "crossover and phase margin). Writes schedule.csv (gains, margins, crossover, "
        "bandwidth, step response per joint, load and angle), schedule.toml and plots of "
        "gains and margins vs angle into the --out folder.",
        epilog="examples:\n"
        "  spinectl gains --arch pi-current --out sched/\n"
        "  spinectl gains --arch pi-torque --crossover 8 --phase-margin 55 --out sched2/\n"
        "  spinectl gains --arch pi-current --points 21 --load-kg 0 0.458 --out s3/ --force\n")
    p.add_argument("--arch", choices=("pi-current", "pi-torque"), default="pi-current",
                   help="architecture 1 (current loop) or 2 (torque loop)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--params", type=Path, help="spine parameter file (default: shipped P1)")
    p.add_argument("--points", type=int, help="grid angles across the range (default [gains])")
    p.add_argument("--crossover", type=float, metavar="RADPS",
                   help="outer crossover target [rad/s] for every joint")
    p.add_argument("--phase-margin", type=float, metavar="DEG",
                   help="outer phase margin target [deg]")
    p.add_argument("--bandwidth", type=float, metavar="RADPS",
                   help="inner loop bandwidth target [rad/s]")
    p.add_argument("--load-kg", type=float, nargs="+", help="tip loads to tabulate [kg]")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_gains)
