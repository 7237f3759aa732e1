"""Processor in the loop (spinectl.export.pil): the exported controller cross-compiled for a
Cortex-M4F and run under QEMU against the host plant.

The runs are short (0.3 s of a Fig 16 step: 3000 controller steps). Without
arm-none-eabi-gcc, newlib or qemu-system-arm the tests that need them skip; the message
``spinectl pil`` gives without them is tested everywhere.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from spinectl import controllers, export, scenarios
from spinectl.cli import main
from spinectl.codegen import compiler
from spinectl.export import _pil_build
from spinectl.export._pil_protocol import Op, Status, c_structs, dtypes, frame_fields
from spinectl.model import Spine
from spinectl.params import load_params

TOOLS = export.find_pil_tools()
needs_pil = pytest.mark.skipif(
    TOOLS is None or compiler() is None,
    reason="no arm-none-eabi-gcc / newlib / qemu-system-arm (apt-get install "
    "gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm) or no host C compiler")

#: Simulated time of a test run [s] (the step is at 0.2 s).
DURATION_S = 0.3
#: Largest duty difference against the host-compiled C [1, of full duty].
DUTY_TOL = 1e-6
#: Largest joint angle difference against `spinectl simulate` [deg].
ANGLE_TOL_DEG = 0.01


@pytest.fixture(scope="module")
def par():
    return load_params(None)


@pytest.fixture(scope="module")
def fixed_run(par, tmp_path_factory):
    """pi-torque with its fixed gains, double precision, through the library."""
    model = Spine(par)
    ctrl = export.build_controller(par, "pi-torque")
    folder = tmp_path_factory.mktemp("pil") / "export"
    export.export_c(ctrl, model, folder, timing=False, check_steps=0)
    sc = scenarios.fig16(par.n, step_deg=2.0, duration_s=DURATION_S)
    return export.run_pil(folder, model, sc, ctrl)


def test_the_frames_are_the_same_fields_on_both_sides():
    """The host's dtypes and the firmware's structs come from one field list, with every
    double 8-byte aligned (no padding the two compilers could place differently)."""
    fields = frame_fields(5, 20)
    dt = dtypes(5, 20)
    text = c_structs(5, 20)
    for struct, flist in fields.items():
        assert list(dt[struct].names) == [f[0] for f in flist]
        assert f"}} {struct};" in text
        for name, _, _, _ in flist:
            assert dt[struct].fields[name][1] % (8 if name in ("theta", "duty_left", "aux")
                                                 else 4) == 0
    assert dt["pil_request"].itemsize == 8 + 4 * 5 * 8
    for op in Op:
        assert f"#define PIL_OP_{op.name} {op.value}" in text
    assert f"#define PIL_STATUS_OK {Status.OK.value}" in text


def test_without_the_packages_pil_says_in_one_line_what_to_install(monkeypatch, tmp_path,
                                                                   capsys):
    monkeypatch.setattr(_pil_build, "find_tools", lambda: None)
    rc = main(["pil", "--arch", "pi-torque", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1
    assert "apt-get install" in err[0]
    for pkg in export.DEBIAN_PACKAGES:
        assert pkg in err[0]
    assert not (tmp_path / "out").exists()


@needs_pil
def test_the_image_uses_no_heap_and_fits_the_regions(fixed_run):
    img = fixed_run.image
    assert img.heap_symbols == set()
    assert "spine_ctrl_step" in img.linked_symbols
    assert 0 < img.controller_bytes["text"] < img.image_bytes["text"]
    assert img.controller_bytes["data"] == img.controller_bytes["bss"] == 0  # state is the caller's
    assert img.flash_bytes <= img.board.flash_kb * 1024
    assert img.ram_bytes <= img.board.ram_kb * 1024
    assert 0 < fixed_run.end.stack_peak_bytes < fixed_run.end.stack_bytes
    # double precision runs in libgcc's software routines on the single-precision FPU
    assert {"__aeabi_dmul", "__aeabi_dadd"} <= img.controller_needs


@needs_pil
def test_code_that_allocates_does_not_link(fixed_run, tmp_path):
    """The linker script has no heap: an export whose init calls malloc is refused."""
    src = fixed_run.image.folder
    bad = tmp_path / "export"
    bad.mkdir()
    for f in src.iterdir():
        if f.is_file():
            (bad / f.name).write_bytes(f.read_bytes())
    c = (bad / "spine_ctrl.c").read_text()
    head = "int spine_ctrl_init(spine_ctrl_state* s) {"
    assert head in c
    c = "#include <stdlib.h>\n" + c.replace(
        head, head + "\n  { void* volatile p = malloc(8); free(p); }")
    (bad / "spine_ctrl.c").write_text(c)
    with pytest.raises(export.PILBuildError, match="did not link.*_sbrk"):
        export.build_image(bad, tmp_path / "fw", tools=TOOLS)


@needs_pil
def test_the_instruction_count_is_calibrated_and_stable(fixed_run):
    """The NOP block reads as its length (the -icount clock counts instructions), and a
    step's count is stable over the run (max <= 2x median)."""
    assert abs(fixed_run.calibration_instructions - fixed_run.start.nop_count) < 3
    assert fixed_run.resolution_instructions < 1
    st = fixed_run.instruction_stats()
    assert fixed_run.instructions.size == int(round(DURATION_S / 1e-4))
    assert 100 < st["min"] <= st["median"] <= st["max"] <= 2 * st["median"]
    us = fixed_run.step_time_us(168.0)
    assert us["median"] == pytest.approx(st["median"] / 168.0)


@needs_pil
def test_the_target_duties_equal_the_host_compiled_c(fixed_run):
    """Fed the measurement sequence the target saw, the same C compiled for the host
    returns the same duties (to 1e-6 of full duty), and the duties move."""
    assert fixed_run.duty_error is not None
    assert fixed_run.duty_error <= DUTY_TOL
    assert np.ptp(fixed_run.duty_pil) > 1e-3  # the step drives the coils


@needs_pil
def test_the_pil_run_follows_spinectl_simulate(fixed_run, par):
    """The closed loop with the controller on the target stays within 0.01 deg of
    `spinectl simulate --controller pi-torque` (controller built by name)."""
    model = Spine(par)
    sc = scenarios.fig16(par.n, step_deg=2.0, duration_s=DURATION_S)
    sim = controllers.run(model, sc, controllers.make("pi-torque", par), par)
    d = fixed_run.pil.data
    assert len(d) == len(sim.data)
    for j in range(1, par.n + 1):
        diff = np.rad2deg(np.abs(d[f"theta{j}_rad"] - sim.data[f"theta{j}_rad"]))
        assert diff.max() <= ANGLE_TOL_DEG
    assert np.rad2deg(d["theta5_rad"].iloc[-1]) > 0.05  # it moved toward the step
    missing = set(sim.data.columns) - set(d.columns)
    assert not missing, f"columns of spinectl simulate's table missing: {missing}"


@needs_pil
@pytest.mark.slow
@pytest.mark.parametrize("args, sim_name", [
    (["--arch", "pi-torque", "--sched", "--precision", "single"], "pi-torque-sched"),
    (["--arch", "pi-current", "--precision", "single"], "pi-current"),
], ids=["pi-torque-sched-single", "pi-current-single"])
def test_spinectl_pil_runs_the_scheduled_and_current_loop_variants(args, sim_name, par,
                                                                   tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["pil", *args, "--scenario", "fig16", "--step-deg", "2", "--duration",
               str(DURATION_S), "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0
    for what in ("flash", "RAM", "instructions per step", "at 168 MHz"):
        assert what in printed
    for f in ("timeseries.csv", "metrics.csv", "plot.png", "pil_cost.png", "pil_compare.png",
              "pil.json", "README.md", "export/spine_ctrl_core.c", "firmware/image.elf"):
        assert (out / f).exists(), f
    fig = json.loads((out / "pil.json").read_text())
    assert fig["precision"] == "single"
    assert fig["heap_symbols"] == []
    # the float export computes in the FPU: no software double routine in the controller
    assert fig["controller_needs"] and not any(s.startswith("__aeabi_d")
                                               for s in fig["controller_needs"])
    assert fig["duty_error_vs_host_c"] <= DUTY_TOL
    ins = fig["instructions"]
    assert ins["max"] <= 2 * ins["median"]
    import pandas as pd

    d = pd.read_csv(out / "timeseries.csv")
    model = Spine(par)
    sc = scenarios.fig16(par.n, step_deg=2.0, duration_s=DURATION_S)
    kw = {"load_kg": 0.0} if controllers.takes_load(sim_name) else {}
    sim = controllers.run(model, sc, controllers.make(sim_name, par, **kw), par)
    for j in range(1, par.n + 1):
        diff = np.rad2deg(np.abs(d[f"theta{j}_rad"] - sim.data[f"theta{j}_rad"]))
        assert diff.max() <= ANGLE_TOL_DEG
