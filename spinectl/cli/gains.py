"""``spinectl gains``: design PI gain schedules of the cascaded controllers."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ConfigError


def _cmd_gains(a) -> int:
    from .. import io
    from ..gains import GainTargets, confidence_points, robust_certificate, schedule
    from ..params import load_params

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
        if robust is not None:
            robust.to_csv(tmp / "certificate_robust.csv", index=False)
    print(sch.summary())
    print(f"wrote {a.out}/schedule.csv, schedule.toml, "
          + ("certificate.csv, " if sch.certificate is not None else "") + "and the plots")
    code = 0
    bad = sch.failing()
    if len(bad):
        pts = "; ".join(f"{r.situation} joint {r.joint} at {r.theta_deg:.3f} deg, "
                        f"{r.load_kg:g} kg" for _, r in bad.head(8).iterrows())
        more = f" and {len(bad) - 8} more" if len(bad) > 8 else ""
        print(f"spinectl gains: {len(bad)} of {len(sch.certificate)} schedule points fail the "
              f"coupled-spine certificate: {pts}{more} (see {a.out}/certificate.csv)",
              file=sys.stderr)
        code = 2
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
            code = 2
    return code


def add_cli(sub) -> None:
    """Register ``spinectl gains``.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subcommands of the ``spinectl`` parser.
    """
    p = sub.add_parser(
        "gains", help="design PI gain schedules of the cascaded controllers",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Design the outer position PI and the inner current (pi-current) or torque "
        "(pi-torque) PI of every joint at each angle of a grid across the joint range, from the "
        "linearized model and the targets of the [gains] table (inner bandwidth, outer "
        "crossover and phase margin). The position loops are designed on the coupled spine "
        "(every other joint's loops closed) and every point is certified there: closed-loop "
        "poles and damping, loop-at-a-time margins of every loop, the multivariable disk "
        "margin, with one joint at each angle (Fig 16) and every joint at it (Table III); "
        "exit status 2 names the points that fail. Writes schedule.csv (gains, margins, "
        "crossover, "
        "bandwidth, step response per joint, load and angle), certificate.csv, schedule.toml "
        "and plots of gains, margins and the certificate vs angle into the --out folder.",
        epilog="examples:\n"
        "  spinectl gains --arch pi-current --out sched/\n"
        "  spinectl gains --arch pi-torque --crossover 8 --phase-margin 55 --out sched2/\n"
        "  spinectl gains --points 21 --loads-kg 0 0.229 0.458 --out s3/ --force\n"
        "  spinectl gains --params my_spine.toml --robust --out s4/ # [flux] file = coeffs.toml\n")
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
    p.add_argument("--loads-kg", "--load-kg", dest="load_kg", type=float, nargs="+",
                   metavar="KG", help="tip loads to design for [kg] (default [gains] loads_kg)")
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
