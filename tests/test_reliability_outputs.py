"""No input is ever lost: every command that writes a folder, run with each of its inputs
inside that folder, and every command that writes a file, with that file being one of
its inputs, each with --force: exit 2, one line naming the input, every input byte for
byte as it was, nothing else written. Also: outputs that are symbolic links, names over
the file system's limit, two writers of one output."""

from __future__ import annotations

import shutil
import socket
from pathlib import Path

import pytest

from spinectl import io
from spinectl.cli import main
from spinectl.io import data_path
from tests.test_bad_inputs import SHORT, SPINE

FLUX_TABLE = "alpha = [2.5242, -1.1867, 0.1599]\nbeta = [375.9, -123.4, 8.234]"
COEFFS = "[flux]\n" + FLUX_TABLE + "\n"
REFS = "t_s,ref1_rad,ref2_rad,ref3_rad,ref4_rad,ref5_rad\n0,0,0,0,0,0\n0.05,0,0,0,0,0.01\n"
TABLE = "theta_rad,torque_Nm_per_A2\n-0.08,0.2\n0,0.058\n0.08,0.2\n"


def _params(coeffs: str) -> str:
    assert FLUX_TABLE in SPINE
    return SPINE.replace(FLUX_TABLE, f'file = "{coeffs}"', 1)


def _fill(d: Path, box: Path) -> None:
    """Every input file a command may read, in ``d``; ``*_box`` variants name the
    copy in ``box`` of the file they reference."""
    d.mkdir()
    (d / "coeffs.toml").write_text(COEFFS)
    (d / "spine.toml").write_text(_params("coeffs.toml"))
    (d / "spine_box_coeffs.toml").write_text(_params(str(box / "coeffs.toml")))
    (d / "refs.csv").write_text(REFS)
    (d / "table.csv").write_text(TABLE)
    (d / "spec.toml").write_text('[sweep]\nparams = "spine.toml"\n' + SHORT)
    (d / "spec_box_params.toml").write_text(f'[sweep]\nparams = "{box / "spine.toml"}"\n'
                                            + SHORT)
    for name, src in (("flux.csv", "sample_flux_fea.csv"), ("steps.csv",
                      "sample_voltage_steps.csv"), ("torque.csv", "sample_torque_fea.csv"),
                      ("motors.csv", "motors.csv"), ("table1.csv", "table1.csv"),
                      ("design.toml", "design.toml"), ("geometry.toml", "geometry_p1.toml")):
        shutil.copy(data_path(src), d / name)
    shutil.copytree(data_path("schedules/pi-torque"), d / "sched")
    (d / "cache").mkdir()
    (d / "cache" / "entry.bin").write_bytes(b"cached run")


#: Each input of a command: its key, the file in the folder, and the file named in the
#: message (a variant file that references the folder's copy names that copy).
INPUTS = {"params": "spine.toml", "coeffs": "coeffs.toml", "refs": "refs.csv",
          "table": "table.csv", "spec": "spec.toml", "spec_params": "spine.toml",
          "flux": "flux.csv", "steps": "steps.csv", "torque": "torque.csv",
          "motors": "motors.csv", "designs": "table1.csv", "settings": "design.toml",
          "geometry": "geometry.toml", "sched": "sched", "cache": "cache"}
#: A key whose file lives in the safe folder but names its input in the output folder.
VARIANTS = {"coeffs": ("params", "spine_box_coeffs.toml"),
            "spec_params": ("spec", "spec_box_params.toml")}

#: Commands that write a folder: (command line, the inputs it reads).
FOLDERS = {
    "simulate": (["simulate", "--controller", "pi-torque", "--params", "{params}",
                  "--scenario", "{refs}"], ["params", "coeffs", "refs"]),
    "gains": (["gains", "--params", "{params}", "--no-certify"], ["params", "coeffs"]),
    "design": (["design", "--motors", "{motors}", "--designs", "{designs}", "--settings",
                "{settings}"], ["motors", "designs", "settings"]),
    "compare": (["compare", "--spec", "{spec}", "--cache", "{cache}"],
                ["spec", "spec_params", "cache"]),
    "export-c": (["export-c", "--arch", "pi-torque", "--no-build", "--params", "{params}",
                  "--gains", "{sched}", "--table", "{table}"],
                 ["params", "coeffs", "sched", "table"]),
}

#: Commands that write files: (command line, {output option: the inputs it may be}).
FILES = {
    "simulate": (["simulate", "--params", "{params}", "--duration", "0.01"],
                 {"--out": ["params", "coeffs"]}),
    "fit": (["fit", "{flux}", "--out", "{tmp}/c.toml"], {"--out": ["flux"],
                                                          "--plot": ["flux"]}),
    "fit-steps": (["fit-steps", "{steps}", "--out", "{tmp}/c.toml"],
                  {"--out": ["steps"], "--points-out": ["steps"], "--plot": ["steps"]}),
    "table-data": (["table", "{torque}", "--model", "{coeffs}"],
                   {"--out": ["torque", "coeffs"], "--plot": ["torque"]}),
    "table-from": (["table", "--from", "{coeffs}"], {"--out": ["coeffs"]}),
    "trim": (["trim", "--params", "{params}"], {"--out": ["params", "coeffs"]}),
    "linearize": (["linearize", "--params", "{params}"], {"--out": ["params", "coeffs"]}),
    "fea": (["fea", "{geometry}", "--angles", "1", "--currents", "1"],
            {"--out": ["geometry"]}),
}


def _folder_cases():
    for cmd, (argv, keys) in FOLDERS.items():
        for k in keys:
            yield cmd, argv, k


def _file_cases():
    for cmd, (argv, outs) in FILES.items():
        for opt, keys in outs.items():
            for k in keys:
                yield cmd, argv, opt, k


def _snapshot(*folders):
    return {p: p.read_bytes() for d in folders for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture
def boxes(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    box, safe = tmp_path / "box", tmp_path / "safe"
    _fill(box, box)
    _fill(safe, box)
    return tmp_path, box, safe


def _subs(tmp, box, safe, key, argv):
    """Every input from the safe folder but ``key``, which is the folder's copy (named
    directly on the command line, or by a variant of the file that references it)."""
    subs = {k: str(safe / f) for k, f in INPUTS.items()}
    subs["tmp"] = str(tmp)
    if key in VARIANTS and "{" + key + "}" not in argv:
        via, name = VARIANTS[key]
        subs[via] = str(safe / name)
    else:
        subs[key] = str(box / INPUTS[key])
    return subs


def _run_refused(argv, capsys, *folders, want):
    before = _snapshot(*folders)
    listing = sorted(p for d in folders for p in d.rglob("*"))
    code = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, f"exit {code} for {argv}: {err[-600:]}"
    assert len(lines) == 1, err
    assert want in lines[0], lines[0]
    assert "Traceback" not in err
    assert _snapshot(*folders) == before, "an input changed"
    assert sorted(p for d in folders for p in d.rglob("*")) == listing, "a file was left"


@pytest.mark.parametrize("cmd,argv,key", list(_folder_cases()),
                         ids=[f"{c}-{k}" for c, _, k in _folder_cases()])
def test_a_folder_output_holding_an_input_is_refused(cmd, argv, key, boxes, capsys):
    tmp, box, safe = boxes
    subs = _subs(tmp, box, safe, key, argv)
    args = [a.format(**subs) for a in argv] + ["--out", str(box), "--force"]
    _run_refused(args, capsys, box, safe, want=str(box / INPUTS[key]))


@pytest.mark.parametrize("cmd,argv,opt,key", list(_file_cases()),
                         ids=[f"{c}{o}-{k}" for c, _, o, k in _file_cases()])
def test_a_file_output_that_is_an_input_is_refused(cmd, argv, opt, key, boxes, capsys):
    tmp, box, safe = boxes
    subs = _subs(tmp, box, safe, key, argv)
    args = [a.format(**subs) for a in argv]
    target = str(box / INPUTS[key])
    if opt in args:
        args[args.index(opt) + 1] = target
    else:
        args += [opt, target]
    if "--out" not in args:
        args += ["--out", str(tmp / "other.out")]
    _run_refused(args + ["--force"], capsys, box, safe, want=target)


def test_an_input_given_through_a_link_is_still_refused(boxes, capsys):
    tmp, box, safe = boxes
    (tmp / "link.toml").symlink_to(box / "spine.toml")
    _run_refused(["trim", "--params", str(tmp / "link.toml"), "--out", str(box), "--force"],
                 capsys, box, safe, want=str(tmp / "link.toml"))


def test_an_output_folder_that_is_a_link_to_the_inputs_is_refused(boxes, capsys):
    tmp, box, safe = boxes
    (tmp / "out").symlink_to(box)
    _run_refused(["gains", "--params", str(box / "spine.toml"), "--no-certify", "--out",
                  str(tmp / "out"), "--force"], capsys, box, safe,
                 want=str(box / "spine.toml"))


def test_the_shipped_data_folder_is_never_an_output(tmp_path, capsys):
    data = data_path("spine_p1.toml").parent
    before = _snapshot(data)
    assert main(["design", "--out", str(data.parent), "--force"]) == 2
    err = capsys.readouterr().err.strip()
    assert str(data.parent) in err and len(err.splitlines()) == 1
    assert _snapshot(data) == before


def test_a_dangling_link_as_output_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "op.json").symlink_to(tmp_path / "nowhere" / "op.json")
    assert main(["trim", "--at-deg", "1", "--out", "op.json"]) == 2
    err = capsys.readouterr().err.strip()
    assert "op.json" in err and "symbolic link" in err and len(err.splitlines()) == 1
    assert (tmp_path / "op.json").is_symlink() and not (tmp_path / "nowhere").exists()


def test_a_link_to_a_file_is_written_through_with_force(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "real").mkdir()
    (tmp_path / "real" / "c.toml").write_text("old\n")
    (tmp_path / "c.toml").symlink_to(tmp_path / "real" / "c.toml")
    assert main(["table", "--from", str(data_path("spine_p1.toml")), "--points", "5",
                 "--out", "c.toml"]) == 2  # exists: not replaced without --force
    assert (tmp_path / "real" / "c.toml").read_text() == "old\n"
    capsys.readouterr()
    assert main(["table", "--from", str(data_path("spine_p1.toml")), "--points", "5",
                 "--out", "c.toml", "--force"]) == 0
    assert (tmp_path / "c.toml").is_symlink(), "the link was replaced"
    assert "theta_rad" in (tmp_path / "real" / "c.toml").read_text()
    assert sorted(p.name for p in (tmp_path / "real").iterdir()) == ["c.toml"]


@pytest.mark.parametrize("argv", [
    ["trim", "--at-deg", "1", "--out", "{long}.json"],
    ["gains", "--no-certify", "--points", "3", "--out", "{long}"],
    ["compare", "--spec", "{spec}", "--out", "{long}"],
], ids=["file", "folder", "compare"])
def test_an_output_name_over_the_name_limit_is_refused_up_front(argv, tmp_path, capsys,
                                                                monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "spec.toml").write_text(SHORT)
    long = "x" * 246  # fits, its temporary sibling .NAME.XXXXXXXX does not
    args = [a.format(long=long, spec=tmp_path / "spec.toml") for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "255-byte limit" in err and len(err.splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.toml"]


def test_a_second_writer_of_one_output_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "op.json"
    other = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)  # another command writes it
    other.bind(io._guard.lock_address(out))
    try:
        assert main(["trim", "--at-deg", "1", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert "another spinectl command is writing" in err and str(out) in err
        assert len(err.splitlines()) == 1 and not out.exists()
    finally:
        other.close()
    assert main(["trim", "--at-deg", "1", "--out", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["op.json"], "a file left"


def test_two_compares_on_one_output_cannot_both_run(tmp_path):
    import subprocess
    import sys
    import time

    # a run long enough to be still at work when the second starts (it is killed below)
    (tmp_path / "spec.toml").write_text(SHORT.replace("duration_s = 0.05", "duration_s = 300"))
    cmd = [sys.executable, "-m", "spinectl.cli", "compare", "--spec", "spec.toml",
           "--workers", "1", "--quiet", "--cache", "c", "--out", "r"]
    first = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    try:
        # the first holds the lock once its sweep has started (its cache folder exists)
        end = time.monotonic() + 60
        while not (tmp_path / "c").exists() and first.poll() is None:
            assert time.monotonic() < end, "the first compare did not start its sweep"
            time.sleep(0.05)
        second = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True,
                                timeout=60)
        assert first.poll() is None, "the first ended too early to test the lock"
        assert second.returncode == 2, second.stderr
        assert "another spinectl command is writing" in second.stderr
    finally:
        first.kill()
        first.wait()


def test_a_cache_that_cannot_be_written_is_refused_up_front(tmp_path, capsys):
    (tmp_path / "spec.toml").write_text(SHORT)
    (tmp_path / "cachefile").write_text("not a folder\n")
    assert main(["compare", "--spec", str(tmp_path / "spec.toml"), "--cache",
                 str(tmp_path / "cachefile"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--cache" in err and "cachefile" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r").exists()
