"""``spinectl design``: the Section II sizing analysis (eq 1-11, Figs 5-7)."""

from __future__ import annotations

import argparse
from pathlib import Path

EPILOG = """\
examples:
  spinectl design --out sizing/                      shipped Table I and typical motors
  spinectl design --out sizing/ --motors mine.csv    your motors (columns as data/motors.csv)
  spinectl design --out sizing/ --designs my.csv --force

Outputs: one CSV per figure (fig5_..., fig6_..., fig7_...), crossover.csv, derived tables,
PNG plots and summary.txt. Files use SI units and radians (columns say so); the summary
prints angles in degrees.
"""


def add_cli(subparsers) -> None:
    """Add ``spinectl design`` to the subcommand parsers.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The ``spinectl`` subcommand parsers.
    """
    p = subparsers.add_parser(
        "design", help="Section II sizing: actuator vs geared motors (eq 1-11, Figs 5-7)",
        description="Compare the gearless normal-stress actuator with conventional brushless\n"
        "motors: torque capability vs angular flexibility at equal volume and equal\n"
        "B J (Fig 5) with the crossover angle, copper loss vs torque at equal volume\n"
        "(Fig 6), and acceleration vs copper loss with each motor geared to the\n"
        "reference design's torque at 0 deg (Fig 7).\n\n"
        "The shipped motors hold TYPICAL values of motor classes, not datasheet values:\n"
        "pass your own with --motors.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output folder (written atomically)")
    p.add_argument("--motors", type=Path, metavar="CSV",
                   help="motor CSV (default: the shipped data/motors.csv)")
    p.add_argument("--designs", type=Path, metavar="CSV",
                   help="actuator design CSV (default: the shipped Table I, data/table1.csv)")
    p.add_argument("--settings", type=Path, metavar="TOML",
                   help="assumptions TOML (default: the shipped data/design.toml)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=_cmd_design)


def _cmd_design(a) -> int:
    from ..design import run_design

    rep = run_design(a.out, a.motors, a.designs, a.force, a.settings)
    print(rep)
    return 0
