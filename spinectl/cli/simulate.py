"""``spinectl simulate``: one scenario on the spine, open or closed loop."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..errors import SpinectlError

SIMULATE_EPILOG = """\
examples:
  spinectl simulate --scenario fig9 --out fig9.csv
      paper Fig 9 open loop: constant joint torques, no coils
  spinectl simulate --duty 0.02 --duration 2 --out duty.csv
      open loop, 2 % duty on every left coil
  spinectl simulate --controller pi-current --scenario fig16 --step-deg 3 --out run/
      paper Fig 16: architecture 1 (PI current loop), joint 5 stepped to 3 deg
  spinectl simulate --controller pi-torque --scenario table3 --angle-deg 2 --out t3/
      paper Table III: every joint to 2 deg with the 0.458 kg tip load, architecture 2
  spinectl simulate --controller pi-torque --scenario tip-torque --tip-torque-Nm 0.02 --out d/
      every joint held at 2 deg, a pure torque on the top link from 1 s to 1.5 s
  spinectl simulate --controller pi-torque --scenario refs.csv --out r/
      references from a CSV (t_s, ref1_rad.. or ref1_deg..)

A closed-loop --out folder holds timeseries.csv (every state, current, duty and
controller signal, units in the column names), metrics.csv (one row per joint:
rise/settling time, overshoot, steady-state error, currents, copper-loss energy,
steady bus power, duty saturation, stop contacts, chattering flag, reference_limited:
whether a governed controller limited the reference to its certified envelope) and
plot.png (positions and references, coil currents and their references, as in Fig 16).
Angles in degrees only where the option says so (--step-deg, --angle-deg).
Controllers: open-loop, pi-current, pi-torque, pi-current-sched, pi-torque-sched,
pid-current-sched, pid-torque-sched, nmpc, nmpc-rti (those whose modules are installed).
The scheduled controllers (..-sched) limit every joint's reference to the envelope their
schedule certifies at the scenario's tip load and ramp reference changes.
"""


def add_cli(sub) -> None:
    """Add ``spinectl simulate`` to the subcommand parsers ``sub``.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``spinectl`` subcommand parsers.
    """
    p = sub.add_parser(
        "simulate", help="run a scenario on the spine (open loop or closed loop)",
        description="Simulate the full electromechanical spine with contacts. Open loop: "
        "the fig9 torques, constant duties or a CSV time series. Closed loop: a controller "
        "(--controller) on a named scenario (fig16, table3, tip-torque) or CSV references; "
        "the plant, contacts and CasADi controllers run as one compiled Function.",
        epilog=SIMULATE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--params", type=Path, help="spine parameter file (default: the shipped P1)")
    p.add_argument("--scenario", default=None,
                   help="fig9 (open-loop default), fig16 (closed-loop default), table3, "
                   "tip-torque, or a CSV time series (columns t_s, duty_left1.., tau1_Nm.., "
                   "ref1_rad.. or ref1_deg..)")
    p.add_argument("--controller", default="open-loop", help="open-loop (default), pi-current, "
                   "pi-torque, pi-current-sched, pi-torque-sched, pid-current-sched (PIDF position "
                   "loop), pid-torque-sched, nmpc, nmpc-rti")
    p.add_argument("--duty", type=float, help="open loop: constant duty on every left coil")
    p.add_argument("--duration", type=float, help="simulated time [s] (default: the scenario's)")
    p.add_argument("--step-deg", type=float, default=1.0,
                   help="fig16: step amplitude of the stepped joint [deg] (default 1)")
    p.add_argument("--joint", type=int, default=5, help="fig16: stepped joint, 1-based "
                   "(default 5, the top one)")
    p.add_argument("--angle-deg", type=float, default=2.0,
                   help="table3 / tip-torque: angle of every joint [deg] (default 2)")
    p.add_argument("--load-kg", type=float, default=None,
                   help="table3 / tip-torque: tip load [kg] (table3 default 0.458, tip-torque 0)")
    p.add_argument("--tip-torque-Nm", type=float, default=0.02,
                   help="tip-torque: pure torque on the top link [N m] (default 0.02)")
    p.add_argument("--out", type=Path, help="open loop: a CSV file; closed loop: a folder")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.add_argument("--vm", action="store_true", help="use the CasADi VM instead of compiled C")
    p.set_defaults(func=_cmd_simulate)


def _closed_loop_scenario(a, n):
    from .. import scenarios

    name = a.scenario or "fig16"
    kw = {}
    if a.duration is not None:
        kw["duration_s"] = a.duration
    if name == "fig16":
        return scenarios.fig16(n, step_deg=a.step_deg, joint=a.joint, **kw)
    if name == "table3":
        if a.load_kg is not None:
            kw["load_kg"] = a.load_kg
        return scenarios.table3(n, angle_deg=a.angle_deg, **kw)
    if name == "tip-torque":
        return scenarios.tip_disturbance(n, torque_Nm=a.tip_torque_Nm, angle_deg=a.angle_deg,
                                         load_kg=a.load_kg or 0.0, **kw)
    if name.endswith(".csv"):
        sc = scenarios.reference_from_csv(name, n)
        if a.duration is not None:
            sc = scenarios.Scenario(sc.name, a.duration, reference=sc.reference,
                                    torque=sc.torque, description=sc.description, meta=sc.meta)
        return sc
    raise SpinectlError(f"--scenario: unknown closed-loop scenario {name!r} (expected fig16, "
                        "table3, tip-torque or a CSV file of references)")


def _check_values(a, par) -> None:
    """The command line's own numbers (joint index, duty), checked before any work; the
    scenario's are checked once it is built (:func:`_check_built`)."""
    if not 1 <= a.joint <= par.n:
        raise SpinectlError(f"--joint: expected a joint 1..{par.n}, got {a.joint}")
    if a.duty is not None and not (math.isfinite(a.duty) and 0 <= a.duty <= 1):
        raise SpinectlError(f"--duty: expected a duty cycle in [0, 1], got {a.duty:g}")


#: The flag that sets each scenario option (:func:`spinectl.scenario_limits.check_scenario`).
_FLAGS = {"duration_s": "--duration", "load_kg": "--load-kg"}


def _check_built(sc, par, a) -> None:
    """The built scenario against the spine (duration, load, references), naming the
    flag that set what is wrong."""
    from ..scenario_limits import check_scenario  # not at import: `--help` stays quick

    amp = {"fig16": "--step-deg", "table3": "--angle-deg", "tip-torque": "--angle-deg"}.get(
        a.scenario or "fig16", "--scenario")
    check_scenario(sc, par, lambda opt: _FLAGS.get(opt, opt), amp)


def _cmd_simulate(a) -> int:
    from .. import io, scenarios, simulate
    from ..model import Spine
    from ..params import load_params

    par = load_params(a.params)
    _check_values(a, par)
    model = Spine(par)
    if a.out is not None:
        io.check_writable(a.out, a.force, inputs=(a.params, a.scenario))
    if a.controller != "open-loop":
        return _simulate_closed_loop(a, par, model)
    if a.duty is not None:
        sc = scenarios.constant_duty(par.n, a.duty, 0.0, a.duration or 1.0)
    elif a.scenario in (None, "fig9"):
        sc = scenarios.fig9(par.n, a.duration or 3.0)
    elif a.scenario.endswith(".csv"):
        sc = scenarios.from_csv(a.scenario, par.n)
    elif a.scenario in ("fig16", "table3", "tip-torque"):
        raise SpinectlError(f"--scenario {a.scenario}: a closed-loop scenario; pass "
                            "--controller pi-current, pi-torque, ...")
    else:
        raise SpinectlError(f"--scenario: unknown open-loop scenario {a.scenario!r} "
                            "(expected fig9 or a CSV file)")
    _check_built(sc, par, a)
    res = simulate.run(model, sc, native=not a.vm)
    print(res)
    if a.out is not None:
        io.atomic_write(a.out, lambda p: res.data.to_csv(p, index=False), a.force)
        print(f"wrote {a.out}")
    return 0


def _simulate_closed_loop(a, par, model) -> int:
    from .. import controllers, io, metrics, plots

    if a.duty is not None:
        raise SpinectlError("--duty: only for open-loop runs (--controller open-loop)")
    if a.scenario == "fig9":
        raise SpinectlError("--scenario fig9: an open-loop scenario (constant joint torques); "
                            "use fig16, table3, tip-torque or a CSV of references")
    sc = _closed_loop_scenario(a, par.n)
    _check_built(sc, par, a)
    # a load-scheduled controller at the scenario's tip load (its gains and envelope)
    kw = {"load_kg": sc.load_kg} if controllers.takes_load(a.controller) else {}
    ctrl = controllers.make(a.controller, par, **kw)
    res = controllers.run(model, sc, ctrl, par, native=not a.vm, progress=True)
    ms = metrics.compute(res, par)
    print(res)
    for m in ms:
        print(" ", m)
    if a.out is not None:
        with io.output_dir(a.out, a.force) as tmp:
            res.data.to_csv(tmp / "timeseries.csv", index=False)
            metrics.table([res], par).to_csv(tmp / "metrics.csv", index=False)
            plots.fig16(res, tmp / "plot.png", joint_limit_rad=par.mechanics.joint_limit_rad)
        print(f"wrote {a.out}/timeseries.csv, metrics.csv, plot.png")
    return 0
