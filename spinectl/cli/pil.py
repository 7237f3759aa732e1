"""``spinectl pil``: an exported controller on an emulated Cortex-M4F against the plant."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import ConfigError, SpinectlError

#: The choices of --arch, --precision and --scenario (spelled out so that ``--help``
#: imports no numerics; the same as ``spinectl export-c``'s).
ARCH_CHOICES = ("pi-current", "pi-torque", "pid-current", "pid-torque")
PRECISION_CHOICES = ("double", "single")
SCENARIO_CHOICES = ("fig16", "table3")

PIL_EPILOG = """\
examples:
  spinectl pil --arch pi-torque --scenario fig16 --step-deg 2 --out pil_t/
      architecture 2 with its fixed gains, joint 5 stepped by 2 deg, in double precision
  spinectl pil --arch pi-torque --sched --precision single --scenario fig16 --step-deg 2 \\
      --out pil_ts/
      the same with the shipped gain schedule (spinectl simulate's pi-torque-sched) in
      float arithmetic: what the Cortex-M4F's FPU computes in hardware
  spinectl pil --arch pi-current --precision single --scenario table3 --angle-deg 2 \\
      --load-kg 0.458 --duration 2 --out pil_c/
      the current-loop architecture holding every joint at 2 deg with the tip load
  spinectl pil --arch pid-torque --gains sched_pid/ --precision single --out pil_pid/
      a PIDF schedule written by `spinectl gains --arch pid-torque`

What happens: the controller is exported exactly as `spinectl export-c` writes it
(DIR/export/), its two C files are cross-compiled unchanged for a Cortex-M4F
(-mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -O2) with a minimal startup file,
linker script (no heap) and PIL firmware (DIR/firmware/), and the image runs on QEMU's
mps2-an386 board. The plant runs on the host; every 100 us plant sample the host sends
the sensed angles, coil currents and references to the emulated MCU over semihosting
and applies the duties it returns.

What it measures: flash and RAM of the controller's objects and of the whole image
(arm-none-eabi-size), the stack's high-water mark, and the instructions of every
controller step from QEMU's -icount clock (every instruction advances virtual time by
2^shift ns) read through the board's 25 MHz timer; their time at --clock-mhz assumes one
cycle per instruction, a lower bound. The target's duties are compared with the same C
compiled for the host on the same measurements, and the closed loop with the run of
the controller on the host (the simulator).

DIR holds timeseries.csv, metrics.csv and plot.png as `spinectl simulate` writes them,
pil_cost.png (instructions per step), pil_compare.png (PIL against host), pil.json and
README.md (the report). Needs the Debian packages gcc-arm-none-eabi,
libnewlib-arm-none-eabi and qemu-system-arm, and a host C compiler.
"""


def add_cli(sub) -> None:
    """Add ``spinectl pil`` to the subcommand parsers.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``spinectl`` subcommand parsers.
    """
    p = sub.add_parser(
        "pil", help="run an exported controller on an emulated Cortex-M4F against the plant "
        "(QEMU): flash, RAM, instructions per step",
        description="Processor in the loop: cross-compile the controller that `spinectl "
        "export-c` exports for a Cortex-M4F, run it under QEMU against the simulated spine "
        "on the host, and report its flash, RAM and instructions per control step, its "
        "duties against the host-compiled C and its closed loop against the host run.",
        epilog=PIL_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", required=True, choices=ARCH_CHOICES,
                   help="the cascaded controller, as for `spinectl export-c`: pi-current, "
                   "pi-torque (position PI over the current or torque PI), pid-current, "
                   "pid-torque (a PIDF position loop)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--gains", type=Path, metavar="SCHEDULE",
                   help="gain schedule written by `spinectl gains` for the same --arch (its "
                   "designs at the scenario's tip load)")
    g.add_argument("--sched", action="store_true",
                   help="the default gain schedule of --arch at the scenario's tip load, with "
                   "its reference governor: the controller `spinectl simulate --controller "
                   "ARCH-sched` runs")
    p.add_argument("--precision", choices=PRECISION_CHOICES, default="double",
                   help="C floating-point type (default double, which the M4F computes in "
                   "software; single = float, in its FPU)")
    p.add_argument("--scenario", choices=SCENARIO_CHOICES, default="fig16",
                   help="fig16 (default): one joint stepped; table3: every joint to "
                   "--angle-deg with the tip load")
    p.add_argument("--step-deg", type=float, default=1.0,
                   help="fig16: step of the stepped joint [deg] (default 1)")
    p.add_argument("--joint", type=int, default=5, help="fig16: stepped joint, 1-based "
                   "(default 5, the top one)")
    p.add_argument("--angle-deg", type=float, default=2.0,
                   help="table3: angle of every joint [deg] (default 2)")
    p.add_argument("--load-kg", type=float, default=None,
                   help="table3: tip load [kg] (default 0.458; fig16 runs unloaded)")
    p.add_argument("--duration", type=float, help="simulated time [s] (default: the "
                   "scenario's, 4 s for fig16 and 12 s for table3; about 2-3 s of wall time "
                   "per simulated second)")
    p.add_argument("--clock-mhz", type=float, default=168.0,
                   help="clock of the module's microcontroller for the time per step [MHz] "
                   "(default 168)")
    p.add_argument("--icount-shift", type=int, default=8, metavar="N",
                   help="QEMU -icount shift: 2^N ns of virtual time per instruction (0-10, "
                   "default 8: 6.4 timer ticks per instruction)")
    p.add_argument("--params", type=Path, help="spine parameter file (default: shipped P1)")
    p.add_argument("--table", type=Path, help="torque lookup table CSV (default: from the "
                   "flux model, eq 19)")
    p.add_argument("--name", default="spine_ctrl", help="C prefix of the exported symbols")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.set_defaults(func=_cmd_pil)


def _scenario(a, n: int):
    """The run's scenario from the command line."""
    from .. import scenarios

    kw = {} if a.duration is None else {"duration_s": a.duration}
    if a.scenario == "fig16":
        if a.load_kg not in (None, 0.0):
            raise SpinectlError("--load-kg: fig16 runs unloaded; use --scenario table3")
        if not 1 <= a.joint <= n:
            raise SpinectlError(f"--joint: expected a joint 1..{n}, got {a.joint}")
        return scenarios.fig16(n, step_deg=a.step_deg, joint=a.joint, **kw)
    if a.load_kg is not None:
        kw["load_kg"] = a.load_kg
    return scenarios.table3(n, angle_deg=a.angle_deg, **kw)


def _controller(a, par, load_kg: float):
    """The controller to export, built for the scenario's tip load."""
    from ..export import build_controller

    if a.sched:
        from .. import controllers

        return controllers.make(f"{a.arch}-sched", par, load_kg=load_kg)
    try:
        return build_controller(par, a.arch, a.gains, a.table, load_kg)
    except ConfigError as e:
        head, sep, rest = str(e).partition(": ")
        flag = {"arch": "--arch", "gains": "--gains", "load_kg": "--load-kg",
                "table": "--table"}.get(head)
        raise (ConfigError(f"{flag}: {rest}") if sep and flag else e) from None


def _command(a) -> str:
    cmd = ["spinectl pil", f"--arch {a.arch}"]
    if a.gains:
        cmd.append(f"--gains {a.gains}")
    if a.sched:
        cmd.append("--sched")
    cmd += [f"--precision {a.precision}", f"--scenario {a.scenario}"]
    cmd.append(f"--step-deg {a.step_deg:g}" if a.scenario == "fig16"
               else f"--angle-deg {a.angle_deg:g}")
    for flag, v in (("--load-kg", a.load_kg), ("--duration", a.duration)):
        if v is not None:
            cmd.append(f"{flag} {v:g}")
    return " ".join([*cmd, f"--out {a.out}"])


def _cmd_pil(a) -> int:
    from .. import io
    from ..export import pil, pil_summary, require_compiler, require_pil_tools
    from ..model import Spine
    from ..params import load_params
    from ..scenario_limits import check_scenario

    require_pil_tools()  # one line saying what to install, before any work
    require_compiler()
    io.check_writable(a.out, a.force, inputs=(a.params, a.gains, a.table), folder=True)
    par = load_params(a.params)
    sc = _scenario(a, par.n)
    check_scenario(sc, par, lambda opt: {"duration_s": "--duration",
                                         "load_kg": "--load-kg"}.get(opt, opt),
                   "--step-deg" if a.scenario == "fig16" else "--angle-deg")
    ctrl = _controller(a, par, sc.load_kg)
    gains = (f"gain schedule {a.gains.name}" if a.gains else "default gain schedule"
             if a.sched or a.arch.startswith("pid") else "fixed gains")
    run = pil(ctrl, Spine(par), sc, a.out, precision=a.precision, name=a.name,
              title=f"{a.arch} cascaded, {gains}", command=_command(a), force=a.force,
              icount_shift=a.icount_shift, clock_mhz=a.clock_mhz, progress=True)
    print("\n".join(pil_summary(run)))
    print(f"wrote {a.out}/timeseries.csv, metrics.csv, plot.png, pil_cost.png, "
          "pil_compare.png, pil.json, README.md, export/, firmware/")
    return 0
