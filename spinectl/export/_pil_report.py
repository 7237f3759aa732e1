"""The output folder of a processor-in-the-loop run: ``spinectl simulate``'s files for the
PIL run, the PIL's own figures and report, the export and the firmware it ran.

``timeseries.csv``, ``metrics.csv``, ``plot.png``
    As ``spinectl simulate`` writes them, for the run with the controller on the target
    (the table also has ``pil_instructions``, the instructions of each step);
    ``metrics.csv`` has a row per joint for the PIL run and one for the host run.
``pil_cost.png``, ``pil_compare.png``
    Instructions per step over the run and their spread; the PIL run against the host
    (joint angles against the simulator, duties against the host-compiled C).
``pil.json``, ``README.md``
    Sizes, instructions, equivalence and closed-loop metrics (machine-readable, and the
    report).
``export/``, ``firmware/``
    The exported controller (as ``spinectl export-c`` writes it) and the PIL image built
    from it (firmware sources, objects, ``image.elf``, ``image.map``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .. import io
from ..model import Spine
from ..scenarios import Scenario
from ._export import export_c
from ._pil import CLOCK_MHZ, PILRun, run_pil
from ._pil_build import MPS2_AN386, Board, require_tools
from ._pil_session import ICOUNT_SHIFT

#: Columns of the closed-loop comparison in the report, with their labels and scales.
_METRIC_COLUMNS = (("rise_time_s", "rise [s]", 1.0), ("settling_time_s", "settling [s]", 1.0),
                   ("overshoot_pct", "overshoot [%]", 1.0),
                   ("steady_state_error_rad", "ss error [deg]", float(np.rad2deg(1.0))),
                   ("peak_current_A", "peak current [A]", 1.0),
                   ("copper_energy_J", "copper energy [J]", 1.0))


def figures(run: PILRun) -> dict:
    """What the run measured, as plain numbers (``pil.json``).

    Parameters
    ----------
    run : PILRun

    Returns
    -------
    dict
    """
    img, st = run.image, run.instruction_stats()
    dt_us = float(img.meta["dt_s"]) * 1e6
    return {
        "board": img.board.machine, "flags": list(img.flags), "precision": img.meta["precision"],
        "controller": img.meta["controller"], "title": img.meta.get("title"),
        "controller_object_bytes": img.controller_bytes, "image_bytes": img.image_bytes,
        "flash_bytes": img.flash_bytes, "ram_bytes": img.ram_bytes,
        "state_bytes": run.start.state_bytes, "stack_peak_bytes": run.end.stack_peak_bytes,
        "stack_reserved_bytes": run.end.stack_bytes, "heap_symbols": sorted(img.heap_symbols),
        "controller_needs": sorted(img.controller_needs),
        "steps": int(run.instructions.size), "instructions": st,
        "icount_shift": run.icount_shift, "ns_per_instruction": 2.0 ** run.icount_shift,
        "timer_hz": img.board.timer_hz, "resolution_instructions": run.resolution_instructions,
        "calibration": {"nops": run.start.nop_count,
                        "measured_instructions": run.calibration_instructions},
        "clock_mhz": run.clock_mhz, "step_time_us_lower_bound": run.step_time_us(),
        "sample_time_us": dt_us,
        "sample_share_lower_bound": run.step_time_us()["max"] / dt_us,
        "duty_error_vs_host_c": run.duty_error, "angle_error_vs_host_deg": run.angle_error_deg(),
        "measured": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def _metric_rows(run: PILRun, params) -> tuple:
    """(metrics table of the PIL and host runs, Markdown rows of the report)."""
    from .. import metrics

    table = metrics.table([r for r in (run.pil, run.host) if r is not None], params)
    lines = ["| run | joint | " + " | ".join(lbl for _, lbl, _ in _METRIC_COLUMNS) + " |",
             "|---|---|" + "---|" * len(_METRIC_COLUMNS)]
    stepped = table[np.abs(table["step_rad"]) > 0] if "step_rad" in table else table
    for _, row in (stepped if len(stepped) else table).iterrows():
        vals = [f"{row[c] * s:.4g}" if np.isfinite(row[c]) else "-"
                for c, _, s in _METRIC_COLUMNS]
        lines.append(f"| {row['controller']} | {int(row['joint'])} | " + " | ".join(vals) + " |")
    return table, lines


def summary(run: PILRun) -> list[str]:
    """The lines ``spinectl pil`` prints: sizes, instructions per step, equivalence.

    Parameters
    ----------
    run : PILRun

    Returns
    -------
    list of str
    """
    f = figures(run)
    c, im, st, tu = (f["controller_object_bytes"], f["image_bytes"], f["instructions"],
                     f["step_time_us_lower_bound"])
    soft = [s for s in f["controller_needs"] if s.startswith("__aeabi_d")]
    lines = [
        f"{f['title'] or f['controller']} ({f['precision']}) on {f['board']} (QEMU), "
        f"{f['steps']} steps",
        f"  controller objects: flash {c['text'] + c['data']} B (text {c['text']}, data "
        f"{c['data']}), RAM {c['data'] + c['bss']} B static + its state struct "
        f"{f['state_bytes']} B",
        f"  whole image: flash {f['flash_bytes']} B, RAM {f['ram_bytes']} B (data {im['data']}, "
        f"bss {im['bss']} incl. {f['stack_reserved_bytes']} B stack; stack peak "
        f"{f['stack_peak_bytes']} B); heap: "
        + (", ".join(f["heap_symbols"]) if f["heap_symbols"] else "none"),
        f"  the controller takes from the C library: {', '.join(f['controller_needs'])} "
        f"(software double: {', '.join(soft) or 'none'})",
        f"  instructions per step: min {st['min']:.0f}, median {st['median']:.0f}, max "
        f"{st['max']:.0f} (resolution {f['resolution_instructions']:.3g} instructions: "
        f"-icount shift={f['icount_shift']}, {f['timer_hz'] / 1e6:g} MHz timer)",
        f"  at {f['clock_mhz']:g} MHz: >= {tu['median']:.1f} us median, >= {tu['max']:.1f} us "
        f"max per step ({100 * f['sample_share_lower_bound']:.0f} % or more of the "
        f"{f['sample_time_us']:g} us sample)",
    ]
    if f["duty_error_vs_host_c"] is not None:
        lines.append(f"  duties against the host-compiled C on the same measurements: max "
                     f"|difference| {f['duty_error_vs_host_c']:.3g}")
    if f["angle_error_vs_host_deg"] is not None:
        lines.append(f"  joint angles against the host run: max |difference| "
                     f"{f['angle_error_vs_host_deg']:.3g} deg")
    return lines


def _readme(run: PILRun, metric_lines: list[str], command: str) -> str:
    f = figures(run)
    lines = [f"# Processor in the loop: {f['title'] or f['controller']}", "",
             f"- command: `{command or 'spinectl pil ...'}`",
             f"- target: {f['board']} under QEMU, Cortex-M4F, `{' '.join(f['flags'])}`",
             f"- scenario: {run.pil.scenario}, {f['steps']} steps of {f['sample_time_us']:g} us",
             "", "## Measured", "", "```", *summary(run), "```", "",
             "Instructions are counted with QEMU's `-icount`: every instruction advances the "
             f"virtual clock by 2^{f['icount_shift']} ns, read through CMSDK timer 0 "
             f"({f['timer_hz'] / 1e6:g} MHz) right before and after `{run.image.meta['name']}"
             "_step` (the reads' own cost subtracted); one tick is "
             f"{f['resolution_instructions']:.3g} instructions. The firmware's "
             f"{f['calibration']['nops']} NOPs read as "
             f"{f['calibration']['measured_instructions']:.1f}. The time at "
             f"{f['clock_mhz']:g} MHz assumes one cycle per instruction: a lower bound "
             "(loads, FPU operations, software double arithmetic and flash wait states take "
             "more).", "", "## Closed loop: PIL run beside the host run", "", *metric_lines, "",
             "Files: `timeseries.csv`, `metrics.csv`, `plot.png` (as `spinectl simulate`), "
             "`pil_cost.png`, `pil_compare.png`, `pil.json`, `export/` (the exported C), "
             "`firmware/` (PIL sources, `image.elf`, `image.map`).", ""]
    return "\n".join(lines)


def _plot_cost(run: PILRun, path: Path) -> None:
    from ..plots import _plt

    plt = _plt()
    ins = run.instructions
    t = run.pil.data["t_s"].to_numpy()[:ins.size]
    budget = float(run.image.meta["dt_s"]) * run.clock_mhz * 1e6
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), gridspec_kw={"width_ratios": [3, 1]})
    a1.plot(t, ins, ".", ms=1.5)
    a1.axhline(budget, color="C3", ls="--", lw=0.8,
               label=f"{budget:.0f}: the sample at {run.clock_mhz:g} MHz, 1 cycle/instruction")
    a1.set_xlabel("time [s]")
    a1.set_ylabel("instructions per step")
    a1.set_ylim(0, max(budget, ins.max()) * 1.1)
    a1.legend(loc="lower right", fontsize=7)
    a1.set_title(f"{run.image.meta['controller']} ({run.image.meta['precision']}) on "
                 f"{run.image.board.machine}")
    a2.hist(ins, bins=40, orientation="horizontal")
    pad = max(0.05 * float(np.ptp(ins)), 1.0)
    a2.set_ylim(ins.min() - pad, ins.max() + pad)
    a2.set_xlabel("steps")
    a2.set_title("spread (zoomed)", fontsize=9)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    io.atomic_write(path, lambda p: fig.savefig(p, dpi=120, format="png"), True)
    plt.close(fig)


def _plot_compare(run: PILRun, path: Path) -> None:
    from ..plots import _plt

    plt = _plt()
    n = run.image.meta["n_joints"]
    d = run.pil.data
    t = d["t_s"].to_numpy()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    if run.host is not None:
        m = min(len(d), len(run.host.data))
        for j in range(1, n + 1):
            diff = d[f"theta{j}_rad"].to_numpy()[:m] - run.host.data[f"theta{j}_rad"].to_numpy()[:m]
            a1.plot(t[:m], np.rad2deg(diff), lw=0.8, label=f"joint {j}")
        a1.legend(fontsize=7, ncol=min(n, 5))
    a1.set_ylabel("angle: PIL - host run [deg]")
    a1.set_title("PIL run against the host (simulator) run and the host-compiled C")
    if run.duty_host_c is not None:
        err = np.max(np.abs(run.duty_pil - run.duty_host_c), axis=1)
        a2.semilogy(t[:err.size], np.maximum(err, 1e-18), ".", ms=1.5)
        a2.axhline(1e-6, color="C3", ls="--", lw=0.8, label="1e-6 of full duty")
        a2.legend(fontsize=7)
    a2.set_ylabel("max |duty PIL - host C|\n(1e-18: identical)")
    a2.set_xlabel("time [s]")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    io.atomic_write(path, lambda p: fig.savefig(p, dpi=120, format="png"), True)
    plt.close(fig)


def write_pil(run: PILRun, folder: str | Path, params, command: str = "") -> list[str]:
    """Write the run's files into an existing ``folder``.

    Parameters
    ----------
    run : PILRun
    folder : path
    params : SpineParams
        For the metrics (joint limits, tolerances).
    command : str
        The command that regenerates the folder (README.md).

    Returns
    -------
    list of str
        The names written.
    """
    from .. import plots

    folder = Path(folder)
    run.pil.data.to_csv(folder / "timeseries.csv", index=False)
    table, metric_lines = _metric_rows(run, params)
    table.to_csv(folder / "metrics.csv", index=False)
    plots.fig16(run.pil, folder / "plot.png", joint_limit_rad=params.mechanics.joint_limit_rad)
    _plot_cost(run, folder / "pil_cost.png")
    _plot_compare(run, folder / "pil_compare.png")
    (folder / "pil.json").write_text(json.dumps(figures(run), indent=1))
    (folder / "README.md").write_text(_readme(run, metric_lines, command))
    return ["timeseries.csv", "metrics.csv", "plot.png", "pil_cost.png", "pil_compare.png",
            "pil.json", "README.md", "export/", "firmware/"]


def pil(controller, model: Spine, scenario: Scenario, out: str | Path, *,
        precision: str = "double", name: str = "spine_ctrl", title: str | None = None,
        command: str = "", force: bool = False, board: Board = MPS2_AN386,
        icount_shift: int = ICOUNT_SHIFT, clock_mhz: float = CLOCK_MHZ,
        progress: bool = False) -> PILRun:
    """Export ``controller``, run ``scenario`` with it on the emulated MCU and write the
    output folder ``out`` (atomically; see the module's description).

    Parameters
    ----------
    controller : ExportableController
        The controller (as ``spinectl export-c`` builds it).
    model : Spine
        The plant.
    scenario : Scenario
        The run.
    out : path
        Output folder; never overwritten unless ``force``.
    precision : {"double", "single"}
        C type of the export.
    name : str
        C prefix of the exported symbols.
    title : str, optional
        Controller description.
    command : str
        The command that regenerates the folder.
    force : bool
        Replace an existing ``out``.
    board : Board
        The target.
    icount_shift : int
        ``-icount shift``.
    clock_mhz : float
        Clock of the module's microcontroller [MHz].
    progress : bool
        Progress bar over the steps.

    Returns
    -------
    PILRun
        Its paths point into ``out``.
    """
    tools = require_tools()  # before any work: one line saying what to install
    out = io.check_writable(out, force, folder=True)
    with io.output_dir(out, force) as tmp:
        export_c(controller, model, tmp / "export", precision=precision, name=name,
                 title=title, command=command, timing=False)
        run = run_pil(tmp / "export", model, scenario, controller, build_dir=tmp / "firmware",
                      board=board, tools=tools, icount_shift=icount_shift,
                      clock_mhz=clock_mhz, progress=progress)
        write_pil(run, tmp, model.params, command)
    run.image.elf = out / "firmware" / run.image.elf.name
    run.image.folder = out / "export"
    return run
