"""`spinectl fit`, `fit-steps`, `table`: outputs, and one-line errors (exit 2) that leave
no output file behind."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from identification import synthetic
from spinectl import cli
from spinectl import flux as fx
from spinectl.lookup import TorqueTable
from spinectl.params import data_path, load_coeffs, load_params

PAPER = load_params().flux
ROOT = Path(__file__).resolve().parents[1]


def run(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, *words):
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.fixture
def flux_csv(tmp_path):
    """A small valid flux file (5 angles x 10 currents) as text lines."""
    df = synthetic.flux_sweep(angles_deg=[-4, -2, 0, 2, 4], currents_A=np.arange(1, 11) * 0.5,
                              noise=0.0)
    text = df.to_csv(index=False).splitlines()
    return tmp_path, text


def write(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


# --------------------------------------------------------------------------- success

def test_fit_writes_coefficients_and_plot(tmp_path, capsys):
    out, fig = tmp_path / "coeffs.toml", tmp_path / "fit.png"
    rc, stdout, _ = run(["fit", data_path(synthetic.FLUX_FILE), "--out", out, "--plot", fig],
                        capsys)
    assert rc == 0
    assert "alpha1" in stdout and "95 % interval" in stdout and f"wrote {out}" in stdout
    c = load_coeffs(out)
    th, i = np.meshgrid(np.deg2rad(np.linspace(-4.5, 4.5, 19)), np.linspace(0.125, 5, 40))
    err = fx.flux_linkage(th, i, c) / fx.flux_linkage(th, i, PAPER) - 1
    assert np.max(np.abs(err)) < 0.015
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # refuses to overwrite, and leaves the file as it was
    before = out.read_bytes()
    rc, _, err_text = run(["fit", data_path(synthetic.FLUX_FILE), "--out", out], capsys)
    assert_one_line_error(rc, err_text, str(out), "--force")
    assert out.read_bytes() == before
    rc, _, _ = run(["fit", data_path(synthetic.FLUX_FILE), "--out", out, "--degree", "3",
                    "--force"], capsys)
    assert rc == 0 and len(load_coeffs(out).alpha) == 4


def test_existing_plot_blocks_before_any_work(tmp_path, capsys):
    out, fig = tmp_path / "c.toml", tmp_path / "fit.png"
    fig.write_bytes(b"old")
    rc, _, err = run(["fit", data_path(synthetic.FLUX_FILE), "--out", out, "--plot", fig], capsys)
    assert_one_line_error(rc, err, str(fig))
    assert not out.exists() and fig.read_bytes() == b"old"


def test_fit_steps_and_refit_of_its_points(tmp_path, capsys):
    out, pts, fig = tmp_path / "s.toml", tmp_path / "pts.csv", tmp_path / "s.png"
    rc, stdout, _ = run(["fit-steps", data_path(synthetic.STEPS_FILE), "--out", out,
                         "--points-out", pts, "--plot", fig], capsys)
    assert rc == 0 and "coil resistance R" in stdout
    c = load_coeffs(out)
    assert c.stats["coil_resistance_ohm"] == pytest.approx(2.5, rel=1e-3)
    rc, _, _ = run(["fit", pts, "--out", tmp_path / "again.toml"], capsys)
    assert rc == 0
    np.testing.assert_allclose(load_coeffs(tmp_path / "again.toml").vector, c.vector, rtol=1e-6)
    rc, _, _ = run(["fit-steps", data_path(synthetic.STEPS_FILE), "--out", tmp_path / "g.toml",
                    "--resistance", "2.5"], capsys)
    assert rc == 0
    assert load_coeffs(tmp_path / "g.toml").stats["resistance_method"] == "given"


def test_table_from_data_and_from_coefficients(tmp_path, capsys):
    t1, t2, fig = tmp_path / "t1.csv", tmp_path / "t2.csv", tmp_path / "t.png"
    rc, stdout, _ = run(["table", data_path(synthetic.TORQUE_FILE), "--out", t1, "--plot", fig,
                         "--model", data_path("spine_p1.toml")], capsys)
    assert rc == 0 and "torque table at 1 A" in stdout
    tab = TorqueTable.from_csv(t1)
    th = np.asarray(tab.theta_rad)
    np.testing.assert_allclose(tab.torque_Nm_per_A2, fx.torque(th, 1.0, PAPER), rtol=0.03)
    assert fig.read_bytes()[:4] == b"\x89PNG"
    rc, _, _ = run(["table", "--from", data_path("spine_p1.toml"), "--out", t2,
                    "--theta-max-deg", "4", "--points", "9"], capsys)
    assert rc == 0
    tab2 = TorqueTable.from_csv(t2)
    assert len(tab2.theta_rad) == 9 and tab2.theta_rad[-1] == pytest.approx(np.deg2rad(4))
    np.testing.assert_allclose(tab2.torque_Nm_per_A2, fx.torque(tab2.theta_rad, 1.0, PAPER),
                               rtol=1e-6)


@pytest.mark.parametrize("command", ["fit", "fit-steps", "table"])
def test_help_teaches(command, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main([command, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "examples:" in out and f"spinectl {command}" in out and "--force" in out


# --------------------------------------------------------------------------- bad input

BAD_FLUX = [
    # (what, edit of the text lines, words the error must contain)
    ("missing column", lambda t: [",".join(r.split(",")[:2]) for r in t],
     ["missing column", "'flux_Wb'"]),
    ("unknown unit", lambda t: ["theta_grad" + t[0][len("theta_deg"):]] + t[1:],
     ["column 'theta_grad'", "unknown unit 'grad'"]),
    ("no unit", lambda t: ["theta" + t[0][len("theta_deg"):]] + t[1:],
     ["column 'theta'", "no unit"]),
    ("non-numeric", lambda t: t[:7] + ["2,abc,0.01"] + t[8:],
     ["row 8", "column 'current_A'", "'abc'"]),
    ("NaN", lambda t: t[:4] + ["0,1.5,nan"] + t[5:], ["row 5", "column 'flux_Wb'", "missing"]),
    ("empty cell", lambda t: t[:3] + [",1.0,0.01"] + t[4:], ["row 4", "column 'theta_deg'",
                                                            "empty"]),
    ("infinite", lambda t: t[:3] + ["0,inf,0.01"] + t[4:], ["row 4", "column 'current_A'",
                                                           "finite"]),
    ("negative current", lambda t: t[:10] + ["0,-0.5,0.01"] + t[11:],
     ["row 11", "column 'current_A'", ">= 0"]),
    ("two angles", lambda t: [t[0]] + [r for r in t[1:] if float(r.split(",")[0]) in (-4, 0)],
     ["column 'theta_deg'", "2 distinct angle", "at least 3"]),
    ("too few points", lambda t: [t[0]] + [r for r in t[1:]
                                           if float(r.split(",")[1]) in (0.5, 1.0)][:6],
     ["rows 2-7", "column 'current_A'", "at least 7"]),
    ("bad coil", lambda t: [t[0] + ",coil"] + [r + ",left" for r in t[1:5]]
     + [t[5] + ",top"] + [r + ",left" for r in t[6:]], ["row 6", "column 'coil'", "'top'"]),
    ("negative weight", lambda t: [t[0] + ",weight"] + [r + ",1" for r in t[1:9]]
     + [t[9] + ",-1"] + [r + ",1" for r in t[10:]], ["row 10", "column 'weight'"]),
    ("empty file", lambda t: ["# nothing here"], ["empty file"]),
    ("header only", lambda t: t[:1], ["no data rows"]),
]


@pytest.mark.parametrize("what,edit,words", BAD_FLUX, ids=[b[0] for b in BAD_FLUX])
def test_bad_flux_input(flux_csv, capsys, what, edit, words):
    tmp, lines = flux_csv
    f = write(tmp / "bad.csv", edit(lines))
    out, fig = tmp / "c.toml", tmp / "f.png"
    rc, _, err = run(["fit", f, "--out", out, "--plot", fig], capsys)
    assert_one_line_error(rc, err, "spinectl fit: error:", str(f), *words)
    assert not out.exists() and not fig.exists()
    assert not list(tmp.glob(".c.toml*")) and not list(tmp.glob(".f.png*"))


def test_missing_file_and_unsaturated_data(tmp_path, capsys):
    rc, _, err = run(["fit", tmp_path / "nope.csv", "--out", tmp_path / "c.toml"], capsys)
    assert_one_line_error(rc, err, "nope.csv", "no such file")
    th, i = np.meshgrid([-0.05, 0.0, 0.05], np.arange(1, 9) * 0.5)
    f = tmp_path / "line.csv"
    pd.DataFrame({"theta_rad": th.ravel(), "current_A": i.ravel(),
                  "flux_Wb": 0.02 * i.ravel()}).to_csv(f, index=False)
    rc, _, err = run(["fit", f, "--out", tmp_path / "c.toml"], capsys)
    assert_one_line_error(rc, err, "Fröhlich")
    assert not (tmp_path / "c.toml").exists()


def steps_lines():
    df = synthetic.voltage_steps(angles_deg=[-2.0, 0.0, 2.0], voltage_noise_V=0.0,
                                 current_noise_A=0.0)
    return df.to_csv(index=False).splitlines()


BAD_STEPS = [
    ("no experiment column", lambda t: [",".join(r.split(",")[1:]) for r in t],
     ["missing column 'experiment'"]),
    ("time goes back", lambda t: t[:20] + [t[19]] + t[21:], ["row 21", "column 't_s'",
                                                             "increase"]),
    ("energised start", lambda t: [t[0]] + [r for r in t[1:] if float(r.split(",")[1]) > 0.01],
     ["row 2", "column 'current_A'", "de-energised"]),
    ("non-numeric voltage", lambda t: t[:30] + [t[30].rsplit(",", 2)[0] + ",x,0.1"] + t[31:],
     ["row 31", "column 'voltage_V'", "'x'"]),
    ("negative current", lambda t: t[:40] + [t[40].rsplit(",", 1)[0] + ",-2"] + t[41:],
     ["row 41", "column 'current_A'", ">= 0"]),
    ("angle moves", lambda t: t[:50] + ["step01," + t[50].split(",", 2)[1] + ",3,"
                                        + ",".join(t[50].split(",")[3:])] + t[51:],
     ["row 51", "column 'theta_deg'", "blocked-rotor"]),
]


@pytest.mark.parametrize("what,edit,words", BAD_STEPS, ids=[b[0] for b in BAD_STEPS])
def test_bad_steps_input(tmp_path, capsys, what, edit, words):
    f = write(tmp_path / "steps.csv", edit(steps_lines()))
    out, pts = tmp_path / "s.toml", tmp_path / "p.csv"
    rc, _, err = run(["fit-steps", f, "--out", out, "--points-out", pts], capsys)
    assert_one_line_error(rc, err, "spinectl fit-steps: error:", *words)
    assert not out.exists() and not pts.exists()


def test_bad_table_input(tmp_path, capsys):
    out = tmp_path / "t.csv"
    rc, _, err = run(["table", "--out", out], capsys)
    assert_one_line_error(rc, err, "exactly one")
    rc, _, err = run(["table", data_path(synthetic.TORQUE_FILE), "--from",
                      data_path("spine_p1.toml"), "--out", out], capsys)
    assert_one_line_error(rc, err, "exactly one")
    f = tmp_path / "far.csv"
    pd.DataFrame({"theta_deg": [0, 0, 2, 2], "current_A": [2.0, 3.0, 2.0, 3.0],
                  "torque_Nm": [0.2, 0.4, 0.5, 1.0]}).to_csv(f, index=False)
    rc, _, err = run(["table", f, "--out", out], capsys)
    assert_one_line_error(rc, err, str(f), "row 2", "column 'current_A'", "1 A")
    g = tmp_path / "neg.csv"
    pd.DataFrame({"theta_deg": [0, 0, 2, 2], "current_A": [1.0, 2.0, 1.0, 2.0],
                  "torque_Nm": [0.05, 0.2, -0.1, -0.4]}).to_csv(g, index=False)
    rc, _, err = run(["table", g, "--out", out], capsys)
    assert_one_line_error(rc, err, "row 4", "column 'torque_Nm'", "coil = right")
    rc, _, err = run(["table", "--from", tmp_path / "none.toml", "--out", out], capsys)
    assert_one_line_error(rc, err, "none.toml")
    assert not out.exists()


@pytest.mark.slow
def test_console_exit_code_and_no_traceback(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("theta_deg,current_A,flux_Wb\n0,1,0.1\n1,oops,0.1\n")
    r = subprocess.run([sys.executable, "-m", "spinectl.cli", "fit", str(f), "--out",
                        str(tmp_path / "c.toml")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert "row 3, column 'current_A'" in r.stderr
    assert not (tmp_path / "c.toml").exists()


@pytest.mark.parametrize("bad", ["1.0", "-0.1", "nan"])
def test_the_current_fraction_is_checked_where_the_fit_reads_it(bad, tmp_path, capsys):
    """fit-steps' --min-current-fraction is refused by the fit itself (the library says
    min_current_fraction, the command line its flag), before anything is written."""
    from identification.steps import flux_points
    from spinectl.errors import DataError

    rc, _, err = run(["fit-steps", data_path(synthetic.STEPS_FILE), "--out",
                      tmp_path / "s.toml", "--min-current-fraction", bad], capsys)
    assert_one_line_error(rc, err, "--min-current-fraction", "0 <= F < 1")
    assert not (tmp_path / "s.toml").exists()
    with pytest.raises(DataError, match="min_current_fraction"):
        flux_points(data_path(synthetic.STEPS_FILE), min_current_fraction=float(bad))
