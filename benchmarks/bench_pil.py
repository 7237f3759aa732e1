"""Instructions per control step of every exported controller on the emulated Cortex-M4F,
and what they take at the module MCU's clock beside the 100 us inner-loop sample.

Each variant (the four ``export-c`` architectures; fixed gains for the PI ones and the
shipped gain schedules, ``data/schedules/ARCH`` at no load, for all four; double and
single precision) is exported, cross-compiled (``-mcpu=cortex-m4 -mfpu=fpv4-sp-d16
-mfloat-abi=hard -O2``) and run under QEMU (``mps2-an386``, ``-icount shift=8``) in closed
loop on a short Fig 16 step (2 deg, joint 5) with the plant on the host. The counts come
from QEMU's instruction-counting virtual clock, not wall time, so they do not depend on
the machine's load; the time at ``--clock-mhz`` assumes one cycle per instruction and is a
lower bound.

    python benchmarks/bench_pil.py [--duration 0.3] [--clock-mhz 168] [--only single]

Needs gcc-arm-none-eabi, libnewlib-arm-none-eabi and qemu-system-arm.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from spinectl import export, scenarios
from spinectl.gains._files import shipped_folder
from spinectl.model import Spine
from spinectl.params import load_params


def variants(par):
    """(label, controller) of every architecture with fixed and scheduled gains."""
    for arch in ("pi-current", "pi-torque"):
        yield f"{arch} fixed", export.build_controller(par, arch)
    for arch in export.ARCHS:
        yield f"{arch} sched", export.build_controller(par, arch, shipped_folder(arch),
                                                       load_kg=0.0)


def measure(ctrl, model, sc, precision: str, clock_mhz: float, tmp: Path) -> dict:
    """Export, build and run one variant; its sizes and instructions per step."""
    folder = tmp / f"{ctrl.name}-{precision}"
    export.export_c(ctrl, model, folder, precision=precision, timing=False, check_steps=0,
                    force=True)
    run = export.run_pil(folder, model, sc, clock_mhz=clock_mhz)
    return {"instructions": run.instruction_stats(), "us": run.step_time_us(),
            "flash": run.image.flash_bytes, "ctrl_flash": run.image.controller_bytes["text"]
            + run.image.controller_bytes["data"], "state": run.start.state_bytes,
            "stack": run.end.stack_peak_bytes, "duty_error": run.duty_error}


def main(argv=None) -> int:
    """Print one row per variant.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments.

    Returns
    -------
    int
        Exit status (2 without the PIL's packages).
    """
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=0.3, help="simulated time [s]")
    ap.add_argument("--clock-mhz", type=float, default=export.CLOCK_MHZ)
    ap.add_argument("--only", choices=("double", "single"), help="one precision only")
    a = ap.parse_args(argv)
    if export.find_pil_tools() is None:
        print(f"bench_pil: {export.PILToolsMissing.__doc__.strip()} "
              f"(apt-get install {' '.join(export.DEBIAN_PACKAGES)})", file=sys.stderr)
        return 2
    par = load_params(None)
    model = Spine(par)
    sc = scenarios.fig16(par.n, step_deg=2.0, duration_s=a.duration)
    sample_us = par.timing.plant_dt_s * 1e6
    precisions = (a.only,) if a.only else ("double", "single")
    print(f"{par.n} joints, Fig 16 step of 2 deg over {a.duration:g} s "
          f"({int(round(a.duration / par.timing.plant_dt_s))} steps), mps2-an386 under QEMU; "
          f"time at {a.clock_mhz:g} MHz, 1 cycle per instruction (lower bound), against the "
          f"{sample_us:g} us inner-loop sample")
    head = (f"{'variant':<18} {'prec':<6} {'instr min':>9} {'median':>8} {'max':>8} "
            f"{'us med':>7} {'us max':>7} {'% of T_s':>8} {'ctrl flash':>10} {'state':>6} "
            f"{'stack':>6} {'|dduty|':>8}")
    print(head)
    print("-" * len(head))
    with tempfile.TemporaryDirectory() as tmp:
        for label, ctrl in variants(par):
            for prec in precisions:
                r = measure(ctrl, model, sc, prec, a.clock_mhz, Path(tmp))
                i, us = r["instructions"], r["us"]
                print(f"{label:<18} {prec:<6} {i['min']:>9.0f} {i['median']:>8.0f} "
                      f"{i['max']:>8.0f} {us['median']:>7.1f} {us['max']:>7.1f} "
                      f"{100 * us['max'] / sample_us:>7.0f}% {r['ctrl_flash']:>10d} "
                      f"{r['state']:>6d} {r['stack']:>6d} {r['duty_error']:>8.1e}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
