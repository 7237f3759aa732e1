"""``spinectl gains``: design and certify the gain schedules of the cascaded controllers."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ConfigError

#: The --arch choices (spinectl.gains.NAMES, spelled out so that --help imports nothing).
NAMES = ("pi-current", "pi-torque", "pid-current", "pid-torque")
#: The [gains] fields the options set: field -> (attribute, option).
FLAGS = {"grid_points": ("points", "--points"),
         "outer_crossover_radps": ("crossover", "--crossover"),
         "outer_phase_margin_deg": ("phase_margin", "--phase-margin"),
         "inner_bandwidth_radps": ("bandwidth", "--bandwidth"),
         "loads_kg": ("load_kg", "--loads-kg")}


def _cmd_gains(a) -> int:
    from .. import io
    from ..gains import GainTargets, confidence_points, robust_certificate, schedule
    from ..params import load_params

    par = load_params(a.params)
    arch = a.arch
    targets = _targets(GainTargets.from_params(par), a)
    if a.envelope_deg is not None and not 0 < a.envelope_deg < 90:
        raise ConfigError(f"--envelope-deg: expected an angle in (0, 90) deg, got "
                          f"{a.envelope_deg:g}")
    if a.no_certify and (arch.startswith("pid-") or a.envelope_deg is not None):
        raise ConfigError("--no-certify: the pid-* architectures and --envelope-deg need the "
                          "coupled design and its certificate")
    plants = []
    if a.robust:
        if a.no_certify:
            raise ConfigError("--robust: certifies the coupled design; drop --no-certify")
        plants = confidence_points(par.flux)  # refuses coefficients without a covariance
    io.check_writable(a.out, a.force)
    sch = schedule(par, arch, targets, progress=not a.quiet, coupled=not a.no_certify)
    robust = None
    if a.robust:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(plants) + 1, desc="certificate over the fit's 95 % set",
                   unit="plant", disable=a.quiet)
        robust = robust_certificate(par, sch, progress=bar.update)
        bar.close()
    with io.output_dir(a.out, a.force) as tmp:
        sch.to_csv(tmp / "schedule.csv")
        (tmp / "schedule.toml").write_text(sch.to_toml())
        for load in sch.loads_kg:
            sch.plot(tmp / f"gains_load{load:g}kg.png", load)
            if sch.certificate is not None:
                sch.certificate_figure(load).savefig(tmp / f"certificate_load{load:g}kg.png",
                                                     dpi=150)
        if sch.certificate is not None:
            sch.certificate.to_csv(tmp / "certificate.csv", index=False)
            sch.envelope.to_csv(tmp / "envelope.csv", index=False)
        if robust is not None:
            robust.to_csv(tmp / "certificate_robust.csv", index=False)
    print(sch.summary())
    print(f"wrote {a.out}/schedule.csv, schedule.toml, "
          + ("certificate.csv, envelope.csv, " if sch.certificate is not None else "")
          + "and the plots")
    code = 0
    if a.envelope_deg is not None:
        code = _envelope_verdict(sch, a.envelope_deg, a.out)
    if robust is not None:
        bad = robust[~robust["passed_worst"]]
        print(f"robust to the fit: {len(robust) - len(bad)}/{len(robust)} points pass at every "
              f"one of the {len(plants)} axis points of the coefficients' 95 % confidence set "
              f"(least disk margin {robust.disk_margin_worst.min():.3f}, nominal "
              f"{robust.disk_margin.min():.3f}); {a.out}/certificate_robust.csv")
        if len(bad):
            pts = "; ".join(f"{r.situation} joint {r.joint} at {r.theta_deg:.3f} deg, "
                            f"{r.load_kg:g} kg ({r.failures_worst})"
                            for _, r in bad.head(5).iterrows())
            more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
            print(f"spinectl gains: {len(bad)} of {len(robust)} schedule points fail the "
                  f"certificate somewhere in the fit's 95 % confidence set: {pts}{more}",
                  file=sys.stderr)
            code = code or 3
    return code


def _targets(targets, a):
    """The ``[gains]`` targets with the options' values, checked by the targets (an error
    names the option that set the field)."""
    given = {field: getattr(a, dest) for field, (dest, _) in FLAGS.items()}
    changes = {k: tuple(v) if isinstance(v, list) else v
               for k, v in given.items() if v is not None}
    try:
        return targets.with_(**changes) if changes else targets
    except ConfigError as e:
        head, sep, rest = str(e).partition(": ")
        flag = next((f for k, (_, f) in FLAGS.items() if head == f"field 'gains.{k}'"), None)
        raise (ConfigError(f"{flag}: {rest}") if sep and flag else e) from None


def _envelope_verdict(sch, want_deg: float, out) -> int:
    """3 (naming the failing check points inside +-want_deg) when a design load's
    certified envelope is less than +-want_deg, else 0."""
    import numpy as np

    short = [load for load in sch.loads_kg if sch.envelope_deg(load) < want_deg - 1e-9]
    if not short:
        print(f"envelope: +-{want_deg:g} deg certified at every design load")
        return 0
    c = sch.certificate
    bad = c[~c["passed"].astype(bool) & np.isin(c["load_kg"], short)
            & (np.abs(c["theta_deg"]) <= want_deg + 1e-9)]
    pts = "; ".join(f"{r.situation} joint {r.joint} at {r.theta_deg:.3f} deg, {r.load_kg:g} kg"
                    f" ({r.failures.split(';')[0]})" for _, r in bad.head(6).iterrows())
    more = f" and {len(bad) - 6} more" if len(bad) > 6 else ""
    got = ", ".join(f"+-{sch.envelope_deg(v):.2f} deg at {v:g} kg" for v in short)
    print(f"spinectl gains: less than +-{want_deg:g} deg certified ({got}): {pts}{more} (see "
          f"{out}/certificate.csv)", file=sys.stderr)
    return 3


def add_cli(sub) -> None:
    """Register ``spinectl gains``.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subcommands of the ``spinectl`` parser.
    """
    p = sub.add_parser(
        "gains", help="design and certify the gain schedules of the cascaded controllers",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Tune the position loop (PI, or PIDF: a derivative on the measured angle "
        "with a first-order filter) over the inner current (..-current) or torque "
        "(..-torque) PI of every joint, at each angle of a grid across the joint range, per "
        "tip load of the [gains] table. All joints' position gains at an angle are tuned "
        "together against the coupled linearised spine in both situations the schedule is "
        "used in (one joint at the angle: Fig 16; every joint at it: Table III), maximising "
        "the least normalised slack of the requirements: closed-loop poles with a decay "
        "floor, damping, loop-at-a-time phase and gain margins of every loop, the "
        "multivariable disk margin, below the gain ceilings. The schedule is then certified "
        "on a check grid finer than the design grid and at 1.2x the largest design load, and "
        "the certified envelope (the largest |angle| inside which every check point passes) "
        "is printed; the scheduled controllers limit their references to it. Exit status 0; "
        "with --envelope-deg X, 3 when less than +-X deg is certified at a design load "
        "(naming the points that fail); 2 for bad input. Writes schedule.csv, "
        "schedule.toml, certificate.csv, envelope.csv and plots of gains and certificate vs "
        "angle into the --out folder.",
        epilog="examples:\n"
        "  spinectl gains --arch pid-torque --out sched/\n"
        "  spinectl gains --arch pid-torque --envelope-deg 3.5 --out sched/ --force\n"
        "  spinectl gains --arch pi-current --points 7 --loads-kg 0 0.458 --out s2/\n"
        "  spinectl gains --arch pi-torque --no-certify --out s3/   # fast per-joint PI design\n"
        "  spinectl gains --params my_spine.toml --robust --out s4/ # [flux] file = coeffs.toml\n")
    p.add_argument("--arch", choices=NAMES, default="pi-current",
                   help="pi-current / pi-torque: PI position loop over the current (paper "
                   "architecture 1) or torque (architecture 2) PI; pid-current / pid-torque: "
                   "PIDF position loop over the same inner loops")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--params", type=Path, help="spine parameter file (default: shipped P1)")
    p.add_argument("--points", type=int, help="grid angles across the range (default [gains])")
    p.add_argument("--crossover", type=float, metavar="RADPS",
                   help="outer crossover target [rad/s] for every joint")
    p.add_argument("--phase-margin", type=float, metavar="DEG",
                   help="outer phase margin target [deg]")
    p.add_argument("--bandwidth", type=float, metavar="RADPS",
                   help="inner loop bandwidth target [rad/s]")
    p.add_argument("--loads-kg", "--load-kg", dest="load_kg", type=float, nargs="+",
                   metavar="KG", help="tip loads to design for [kg] (default [gains] loads_kg)")
    p.add_argument("--envelope-deg", type=float, metavar="DEG",
                   help="exit 3 unless at least +-DEG is certified at every design load")
    p.add_argument("--no-certify", action="store_true",
                   help="the fast per-joint design only, without the coupled-spine design "
                   "and certificate")
    p.add_argument("--robust", action="store_true",
                   help="also certify every point on the 2p axis points of the flux fit's 95 %% "
                   "confidence set (needs coefficients from spinectl fit, which hold their "
                   "covariance); writes certificate_robust.csv (nominal and worst case)")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_gains)
