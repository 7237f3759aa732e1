"""A corpus of bad inputs across the commands: each gives exit status 2, one line on stderr
naming the file or the field, and writes nothing.

Each case is (command line, text the message must contain). ``{tmp}`` in an argument is
the test's temporary folder, ``{p}`` a parameter-file variant, ``{csv}`` a CSV variant
and ``{spec}`` a sweep-spec variant written there first; ``{out}`` is an output that must
not exist afterwards.
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pytest

from spinectl.cli import main
from spinectl.io import data_path

SPINE = data_path("spine_p1.toml").read_text()
FLUX = data_path("sample_flux_fea.csv").read_text()
TORQUE = data_path("sample_torque_fea.csv").read_text()
STEPS = data_path("sample_voltage_steps.csv").read_text()


def spine(old: str, new: str) -> str:
    assert old in SPINE, old
    return SPINE.replace(old, new, 1)


def csv_rows(text: str, edit) -> str:
    """``text`` with ``edit(header, rows)`` applied to its data lines."""
    lines = text.splitlines()
    head = [ln for ln in lines if ln.startswith("#")]
    body = [ln for ln in lines if not ln.startswith("#") and ln.strip()]
    header, rows = edit(body[0], body[1:])
    return "\n".join(head + [header] + rows) + "\n"


def cell(text: str, row: int, col: str, value: str) -> str:
    def edit(header, rows):
        k = header.split(",").index(col)
        cells = rows[row].split(",")
        cells[k] = value
        rows[row] = ",".join(cells)
        return header, rows
    return csv_rows(text, edit)


def drop(text: str, col: str) -> str:
    def edit(header, rows):
        k = header.split(",").index(col)
        keep = [i for i in range(len(header.split(","))) if i != k]
        return (",".join(header.split(",")[i] for i in keep),
                [",".join(r.split(",")[i] for i in keep) for r in rows])
    return csv_rows(text, edit)


SIM = ["simulate", "--duration", "0.01", "--out", "{out}"]

#: (parameter-file text, expected text) run through ``spinectl simulate --params``.
PARAMS = [
    (spine("damping_ratio = 0.2", "damping_ratio = 0.2\ndamping_Nms_per_rads = [0, 0, 0, 0, 0]"),
     "mechanics.damping_Nms_per_rads"),
    (spine("current_noise_A = 0.0", "current_noise_a = 0.0"), "control.current_noise_a"),
    (spine("springs_Nm_per_rad = [9.0, 7.0, 5.0, 4.0, 2.0]",
           "springs_Nm_per_rad = [nan, 7, 5, 4, 2]"), "mechanics.springs_Nm_per_rad"),
    (spine("springs_Nm_per_rad = [9.0, 7.0, 5.0, 4.0, 2.0]", "springs_Nm_per_rad = [9, 7, 5]"),
     "mechanics.springs_Nm_per_rad"),
    (spine("current_kp_per_A = 0.0525", "current_kp_per_A = nan"), "control.current_kp_per_A"),
    (spine("current_kp_per_A = 0.0525", 'current_kp_per_A = "0.05"'), "control.current_kp_per_A"),
    (spine("position_kp_Nm_per_rad = [9.0, 7.0, 5.0, 4.0, 2.0]",
           "position_kp_Nm_per_rad = [9.0, 7.0]"), "control.position_kp_Nm_per_rad"),
    (spine("bus_voltage_V = 47.6", "bus_voltage_V = 1e9"), "electrical.bus_voltage_V"),
    (spine("bus_voltage_V = 47.6", "bus_voltage_V = -47.6"), "electrical.bus_voltage_V"),
    (spine("mass_kg = 0.458", "mass_kg = -5"), "load.mass_kg"),
    (spine("flexibility_rad = 0.15707963268", "flexibility_rad = 0.1"),
     "mechanics.joint_limit_rad"),
    (spine("joints = 5", "joints = 0"), "mechanics.joints"),
    (spine("joints = 5", "joints = 5.0"), "mechanics.joints"),
    (spine("plant_dt_s = 1e-4", "plant_dt_s = 0"), "timing.plant_dt_s"),
    (spine("outer_dt_s = 1e-3", "outer_dt_s = 1.5e-4"), "timing.outer_dt_s"),
    (spine("alpha = [2.5242, -1.1867, 0.1599]", "alpha = [2.5242, nan, 0.1599]"), "flux.alpha"),
    (spine("alpha = [2.5242, -1.1867, 0.1599]", "alpha = [2.5242, -1.1867]"), "flux.alpha"),
    (spine("horizon = 20", "horizon = 1"), "mpc.horizon"),
    (spine('qp_solver = "hpipm-ocp"', 'qp_solver = "cplex"'), "mpc.qp_solver"),
    (spine("preview = false", 'preview = "no"'), "mpc.preview"),
    (spine("grid_points = 21", "grid_points = 2"), "gains.grid_points"),
    (spine("backoff = 0.8", "backoff = 1.5"), "gains.backoff"),
    (spine("[mpc]", "[mcp]"), "'mcp'"),
    (spine("[timing]", "[timings]"), "timings"),
    (spine("length_m = 0.050", "length_m = 0.050\nlength_m = 0.06"), "spine.toml"),
    ("\ufeff" + SPINE.replace("[mechanics]", "[mechanics", 1), "spine.toml"),
    ("", "missing table [mechanics]"),
]

#: (flux CSV text, expected text) run through ``spinectl fit``.
FLUX_CSVS = [
    (drop(FLUX, "flux_Wb"), "flux"),
    (cell(FLUX, 3, "flux_Wb", "nan"), "flux_Wb"),
    (cell(FLUX, 3, "current_A", "abc"), "current_A"),
    (cell(FLUX, 5, "theta_deg", ""), "theta_deg"),
    (csv_rows(FLUX, lambda h, r: (h, [])), "flux.csv"),
    ("", "flux.csv"),
    (FLUX.replace("theta_deg", "theta_furlongs"), "theta"),
]

#: (steps CSV text, expected text) run through ``spinectl fit-steps``.
STEPS_CSVS = [
    (drop(STEPS, "current_A"), "current"),
    (cell(STEPS, 10, "voltage_V", "nan"), "voltage_V"),
    (csv_rows(STEPS, lambda h, r: (h, r[:40] + r[39:])), "steps.csv"),
]

#: (torque CSV text, expected text) run through ``spinectl table``.
TORQUE_CSVS = [
    (drop(TORQUE, "torque_Nm"), "torque"),
    (cell(TORQUE, 2, "torque_Nm", "inf"), "torque_Nm"),
]

#: Command lines with a bad value (no file variant).
LINES = [
    (["simulate", "--duration", "-1", "--out", "{out}"], "duration"),
    (["simulate", "--duration", "nan", "--out", "{out}"], "duration"),
    (["simulate", "--controller", "pi-torque", "--scenario", "fig16", "--step-deg", "1000",
      "--out", "{out}"], "step"),
    (["simulate", "--controller", "pi-torque", "--scenario", "table3", "--load-kg", "-1",
      "--out", "{out}"], "load"),
    (["simulate", "--controller", "pi-torque", "--joint", "9", "--out", "{out}"], "joint"),
    (["simulate", "--controller", "no-such-controller", "--out", "{out}"],
     "no-such-controller"),
    (["simulate", "--scenario", "fig17", "--out", "{out}"], "fig17"),
    (["simulate", "--scenario", "{tmp}", "--out", "{out}"], "{tmp}"),
    (["simulate", "--params", "{tmp}/missing.toml", "--out", "{out}"], "missing.toml"),
    (["simulate", "--duration", "0.01", "--out", "{file}/run.csv"], "{file}"),
    (["simulate", "--duration", "0.01", "--out", "{file}"], "{file}"),
    (["trim", "--at-deg", "1,x", "--out", "{out}"], "at-deg"),
    (["trim", "--at-deg", "90", "--out", "{out}"], "90"),
    (["linearize", "--at-deg", "1,2,3", "--out", "{out}"], "3"),
    (["gains", "--loads-kg", "-1", "--out", "{out}"], "load"),
    (["gains", "--points", "2", "--out", "{out}"], "points"),
    (["fit", "{tmp}/none.csv", "--out", "{out}"], "none.csv"),
    (["fit", "{flux}", "--out", "{flux}", "--force"], "{flux}"),
    (["fit", "{flux}", "--degree", "-1", "--out", "{out}"], "degree"),
    (["table", "--from", "{tmp}/none.toml", "--out", "{out}"], "none.toml"),
    (["export-c", "--arch", "pi-torque", "--table", "{tmp}", "--out", "{out}"], "{tmp}"),
    (["export-c", "--arch", "pi-torque", "--gains", "{tmp}/none", "--out", "{out}"], "none"),
    (["design", "--motors", "{tmp}/none.csv", "--out", "{out}"], "none.csv"),
    (["compare", "--spec", "{tmp}", "--out", "{out}"], "{tmp}"),
    (["compare", "--spec", "{tmp}/none.toml", "--out", "{out}"], "none.toml"),
    (["compare", "--spec", "{tmp}/none.toml", "--workers", "0", "--out", "{out}"], "workers"),
    (["compare", "--spec", "{spec_ok}", "--out", "{file}/report"], "{file}"),
    (["gains", "--points", "5", "--out", "{file}/g"], "{file}"),
    (["design", "--out", "{file}/d"], "{file}"),
    (["export-c", "--arch", "pi-torque", "--no-build", "--out", "{file}/e"], "{file}"),
    (["trim", "--at-deg", "1", "--out", "{file}/t.csv"], "{file}"),
    (["fit", "{flux}", "--out", "{file}/c.toml"], "{file}"),
]

#: A spec that would run quickly if it were not refused (one PI, a 50 ms run).
ONE = '[controllers]\ninclude = ["pi-torque"]\n[[scenarios]]\nkind = "fig16"\n'
SHORT = ONE + "duration_s = 0.05\nt_step_s = 0.01\n"

#: (spec text, expected text) run through ``spinectl compare --spec``.
SPECS = [
    ('[sweep]\nnmae = "x"\n' + SHORT, "sweep.nmae"),
    ("[sweep]\nmax_points = 3\n" + SHORT, "sweep.max_points"),
    ('[sweep]\nseeds = [0, "1"]\n' + SHORT, "sweep.seeds"),
    ('[controllers]\ninclude = ["pi-torque"]\n[[scenarios]]\nkind = "fig99"\n', "fig99"),
    ("[sweep]\n", "scenarios"),
    ('[controllers]\ninclude = ["no-such"]\n[[scenarios]]\nkind = "fig16"\n', "no-such"),
    (SHORT + "load_kg = -5\n", "load_kg"),
    (ONE + "duration_s = -1\n", "duration_s"),
    (ONE + "duration_s = 1e7\n", "duration_s"),
    (SHORT + "step_deg = 1000\n", "step_deg"),
    (SHORT + 'step_deg = "2"\n', "step_deg"),
    ("[sensors]\ncurrent_noise_A = -1\n" + SHORT, "current_noise_A"),
    ("[[scenarios]\nkind = 'fig16'\n", "spec.toml"),
]


GEOMETRY = data_path("geometry_p1.toml").read_text()

#: (geometry text, expected text) run through ``spinectl fea`` (needs the fea extra).
GEOMETRIES = [
    ("x = 1\n", "missing table [geometry]"),
    (GEOMETRY.replace("\nlimb_m = 0.01 ", "\nlimb_m = -0.01 ", 1), "limb_m"),
    (GEOMETRY.replace("\ndepth_m = 0.01 ", "\ndepth_mm = 0.01 ", 1), "depth_mm"),
]


def cases():
    for text, want in PARAMS:
        yield SIM[:1] + ["--params", "{p}"] + SIM[1:], want, {"p": ("spine.toml", text)}
    for text, want in FLUX_CSVS:
        yield ["fit", "{csv}", "--out", "{out}"], want, {"csv": ("flux.csv", text)}
    for text, want in STEPS_CSVS:
        yield ["fit-steps", "{csv}", "--out", "{out}"], want, {"csv": ("steps.csv", text)}
    for text, want in TORQUE_CSVS:
        yield ["table", "{csv}", "--out", "{out}"], want, {"csv": ("torque.csv", text)}
    for text, want in SPECS:
        yield ["compare", "--spec", "{spec}", "--out", "{out}"], want, {
            "spec": ("spec.toml", text)}
    for argv, want in LINES:
        yield argv, want, {}
    if importlib.util.find_spec("ngsolve") is not None:
        for text, want in GEOMETRIES:
            yield ["fea", "{csv}", "--angles", "3", "--out", "{out}"], want, {
                "csv": ("geometry.toml", text)}


CASES = list(cases())


def test_the_corpus_is_large():
    assert len(CASES) >= 60


@pytest.mark.parametrize("k", range(len(CASES)), ids=lambda k: " ".join(CASES[k][0])[:60])
def test_bad_input_is_one_line_exit_2_nothing_written(k, tmp_path, capsys, monkeypatch):
    argv, want, files = CASES[k]
    monkeypatch.chdir(tmp_path)
    subs = {"tmp": str(tmp_path), "out": str(tmp_path / "out")}
    afile = tmp_path / "afile"
    afile.write_text("not a folder\n")
    subs["file"] = str(afile)
    flux = tmp_path / "good_flux.csv"
    shutil.copy(data_path("sample_flux_fea.csv"), flux)
    subs["flux"] = str(flux)
    ok = tmp_path / "ok.toml"
    ok.write_text(SHORT)
    subs["spec_ok"] = str(ok)
    for key, (name, text) in files.items():
        (tmp_path / name).write_text(text, encoding="utf-8")
        subs[key] = str(tmp_path / name)
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")}
    args = [a.format(**subs) for a in argv]
    code = main(args)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, f"exit {code} for {args}: {err[-500:]}"
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}: {err[-800:]}"
    assert want.format(**subs) in lines[0], lines[0]
    assert "Traceback" not in err and "np.float64" not in err
    after = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")}
    assert after == before, f"written: {sorted(set(after) - set(before))}"
    assert not Path(subs["out"]).exists()
