"""Inputs a careless or unlucky user gives: FIFOs and devices, file references that
loop, numbers far out of range, physically impossible sample times, suspicious data,
user text in generated C. Each is refused (exit 2; 1 for a run that fails) with one
line naming the file, field or option, before any output is written."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
from pathlib import Path

import pytest

from spinectl.cli import main
from spinectl.io import data_path
from tests.test_bad_inputs import FLUX, SHORT, SPINE, spine

FLUX_TABLE = "alpha = [2.5242, -1.1867, 0.1599]\nbeta = [375.9, -123.4, 8.234]"
SIM = ["simulate", "--duration", "0.01", "--out", "{out}"]


def _refers(to: str) -> str:
    return SPINE.replace(FLUX_TABLE, f'file = "{to}"', 1)


def _dup_column(text: str, col: str) -> str:
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    lines[k] += "," + col
    for j in range(k + 1, len(lines)):
        if lines[j].strip() and not lines[j].startswith("#"):
            lines[j] += "," + lines[j].split(",")[lines[k].split(",").index(col)]
    return "\n".join(lines) + "\n"


def _chain(tmp: Path, n: int) -> str:
    """Coefficient files c0 -> c1 -> ... -> c{n}; returns the first's name."""
    for k in range(n):
        (tmp / f"c{k}.toml").write_text(f'[flux]\nfile = "c{k + 1}.toml"\n')
    (tmp / f"c{n}.toml").write_text("[flux]\n" + FLUX_TABLE + "\n")
    return "c0.toml"


#: (command line, {name: text of a file written first}, text the message must name).
CASES = [
    # inputs that are no regular files, references that loop or nest too deep
    (["simulate", "--params", "{tmp}/fifo.toml", *SIM[1:]], {"fifo.toml": "FIFO"},
     "fifo.toml: a FIFO"),
    (["fit", "{tmp}/fifo.csv", "--out", "{out}"], {"fifo.csv": "FIFO"}, "fifo.csv: a FIFO"),
    (["compare", "--spec", "{tmp}/fifo.toml", "--out", "{out}"], {"fifo.toml": "FIFO"},
     "fifo.toml: a FIFO"),
    (["trim", "--params", "/dev/zero", "--out", "{out}"], {}, "/dev/zero: a character device"),
    (["simulate", "--params", "{tmp}/self.toml", *SIM[1:]], {"self.toml": _refers("self.toml")},
     "self.toml: field 'flux.file': names its own file"),
    (["trim", "--params", "{tmp}/a.toml", "--out", "{out}"],
     {"a.toml": _refers("b.toml"), "b.toml": '[flux]\nfile = "a.toml"\n'},
     "b.toml: field 'flux.file': names"),
    (["table", "--from", "{tmp}/c0.toml", "--out", "{out}"], {"chain": 12},
     "nested more than 8 deep"),
    (["compare", "--spec", "{tmp}/spec.toml", "--out", "{out}"],
     {"spec.toml": '[sweep]\nparams = "self.toml"\n' + SHORT, "self.toml": _refers("self.toml")},
     "names its own file"),
    # numbers out of range, from files and from the command line
    (["simulate", "--params", "{tmp}/big.toml", *SIM[1:]],
     {"big.toml": spine("joints = 5", "joints = 1" + "0" * 400)},
     "field 'mechanics.joints': an integer of 401 digits"),
    (["compare", "--spec", "{tmp}/spec.toml", "--out", "{out}"],
     {"spec.toml": "[sweep]\nmax_points = 9" + "9" * 399 + "\n" + SHORT}, "sweep.max_points"),
    (["compare", "--spec", "{tmp}/spec.toml", "--workers", "100000000000", "--out", "{out}"],
     {"spec.toml": SHORT}, "--workers: expected worker processes 1..1024"),
    (["fea", "--jobs", "100000000000", "--out", "{out}"], {}, "--jobs"),
    (["table", "--from", "{params}", "--points", "10000000000", "--out", "{out}"], {},
     "GiB"),
    (["fea", "--angles", "100000", "--currents", "100000", "--out", "{out}"], {},
     "10000000000 solves"),
    (["gains", "--points", "1000000000000", "--out", "{out}"], {}, "--points"),
    (["simulate", "--duration", "1e300", "--out", "{out}"], {}, "--duration"),
    (["fit", "{flux}", "--degree", "1" + "0" * 30, "--out", "{out}"], {},
     "--degree: expected polynomial degree 0..12, got an integer of 31 digits"),
    (["trim", "--at-deg", "nan", "--out", "{out}"], {}, "--at-deg"),
    (["gains", "--crossover", "inf", "--out", "{out}"], {}, "--crossover"),
    (["fea", "--refine", "0", "--out", "{out}"], {}, "--refine"),
    (["simulate", "--controller", "pi-torque", "--angle-deg", "1e308", "--scenario", "table3",
      "--out", "{out}"], {}, "--angle-deg"),
    # physics: a sample time that does not resolve the coils
    (["simulate", "--params", "{tmp}/slow.toml", *SIM[1:]],
     {"slow.toml": spine("plant_dt_s = 1e-4", "plant_dt_s = 1e-3").replace(
         "inner_dt_s = 1e-4", "inner_dt_s = 1e-3")},
     "field 'timing.plant_dt_s': 0.001 s does not resolve"),
    (["simulate", "--controller", "pi-torque", "--params", "{tmp}/slow.toml",
      "--duration", "0.01", "--out", "{out}"],
     {"slow.toml": spine("plant_dt_s = 1e-4", "plant_dt_s = 1e-3").replace(
         "inner_dt_s = 1e-4", "inner_dt_s = 1e-3")}, "timing.plant_dt_s"),
    # suspicious data
    (["fit", "{tmp}/dup.csv", "--out", "{out}"], {"dup.csv": _dup_column(FLUX, "flux_Wb")},
     "column 'flux_Wb' is given twice"),
    (["gains", "--loads-kg", "0", "0.458", "0", "--out", "{out}"], {},
     "--loads-kg: 0 is given twice"),
    (["compare", "--spec", "{tmp}/spec.toml", "--out", "{out}"],
     {"spec.toml": "[sweep]\nseeds = [0, -1]\n" + SHORT}, "field 'sweep.seeds': expected seeds"),
    (["simulate", "--params", "{tmp}/seed.toml", *SIM[1:]],
     {"seed.toml": spine("sensor_seed = 0", "sensor_seed = -3")}, "control.sensor_seed"),
]


def _write(tmp: Path, files: dict) -> None:
    for name, text in files.items():
        if name == "chain":
            _chain(tmp, text)
        elif text == "FIFO":
            os.mkfifo(tmp / name)
        else:
            (tmp / name).write_text(text)


def _alarm(seconds):
    def boom(*_):
        raise TimeoutError("the command blocked")
    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    return old


@pytest.mark.parametrize("k", range(len(CASES)), ids=lambda k: " ".join(CASES[k][0])[:50])
def test_refused_with_one_line_nothing_written(k, tmp_path, capsys, monkeypatch):
    argv, files, want = CASES[k]
    monkeypatch.chdir(tmp_path)
    _write(tmp_path, files)
    shutil.copy(data_path("sample_flux_fea.csv"), tmp_path / "flux.csv")
    subs = {"tmp": str(tmp_path), "out": str(tmp_path / "out"),
            "flux": str(tmp_path / "flux.csv"), "params": str(data_path("spine_p1.toml"))}
    before = {p: (p.lstat().st_mtime_ns, p.lstat().st_size) for p in tmp_path.rglob("*")}
    old = _alarm(60)
    try:
        code = main([a.format(**subs) for a in argv])
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, f"exit {code}: {err[-600:]}"
    assert len(lines) == 1 and "Traceback" not in err, err[-800:]
    assert want in lines[0], lines[0]
    after = {p: (p.lstat().st_mtime_ns, p.lstat().st_size) for p in tmp_path.rglob("*")}
    assert after == before and not (tmp_path / "out").exists()


def test_a_run_whose_currents_pass_the_stall_current_fails(tmp_path, capsys, monkeypatch):
    from spinectl.simulate import _guards

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(_guards, "STALL_MARGIN", 0.01)  # 0.19 A: a 50 % duty passes it
    code = main(["simulate", "--duty", "0.5", "--duration", "0.2", "--out", "run.csv"])
    err = capsys.readouterr().err.strip()
    assert code == 1, err
    assert "run failed at t = " in err and "stall current V/R = 19" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "run.csv").exists()


def test_the_shipped_timing_passes_the_sample_time_guard():
    from spinectl.params import load_params
    from spinectl.simulate._guards import RESOLVE, check_sample_time, time_constant

    p = load_params()
    check_sample_time(p, p.timing.plant_dt_s)
    tau, _, _ = time_constant(p)
    assert p.timing.plant_dt_s < tau / RESOLVE < 2 * tau


def test_flux_in_milliweber_under_a_weber_header_is_warned(tmp_path, capsys):
    lines = FLUX.splitlines()
    k = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    col = lines[k].split(",").index("flux_Wb")
    for j in range(k + 1, len(lines)):
        if lines[j].strip():
            c = lines[j].split(",")
            c[col] = repr(float(c[col]) * 1000)
            lines[j] = ",".join(c)
    (tmp_path / "mwb.csv").write_text("\n".join(lines) + "\n")
    main(["fit", str(tmp_path / "mwb.csv"), "--out", str(tmp_path / "c.toml")])
    err = capsys.readouterr().err
    assert "mwb.csv: column 'flux_Wb'" in err and "unit error" in err
    main(["fit", str(data_path("sample_flux_fea.csv")), "--out", str(tmp_path / "d.toml")])
    assert "unit error" not in capsys.readouterr().err


def test_an_output_path_with_a_comment_end_keeps_the_header_compilable(tmp_path, capsys):
    out = tmp_path / "a*" / "b*/x"
    assert main(["export-c", "--arch", "pi-torque", "--no-build", "--out", str(out)]) == 0
    head = (out / "spine_ctrl.h").read_text()
    first = head.index("*/")
    assert str(out) not in head[:first] and "a* /b* /x" in head[:first]
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc:
        r = subprocess.run([cc, "-std=c99", "-fsyntax-only", "-Wall", "-Werror",
                            str(out / "spine_ctrl.h")], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
