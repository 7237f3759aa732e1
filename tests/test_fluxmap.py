"""The flux-map model (spinectl.fluxmap) and the comparison of the model forms."""

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from identification.data import read_flux_csv
from identification.forms import compare_forms
from spinectl import flux as fx
from spinectl.errors import DataError
from spinectl.fluxmap import FluxMap
from spinectl.params import load_params

COEFFS = load_params().flux
TH = np.linspace(-0.0785, 0.0785, 9)
CUR = np.linspace(0.5, 5.0, 10)
TT, CC = np.meshgrid(TH, CUR, indexing="ij")
LAM = fx.flux_linkage(TT, CC, COEFFS)
TAU = fx.torque(TT, CC, COEFFS)


def test_map_of_eq16_reproduces_flux_torque_and_derivatives():
    """Built from eq 16's flux (and torque) on a 9 x 10 grid, the map's flux, incremental
    inductance and torque between the grid points are those of eq 16 and 19."""
    m = FluxMap.from_grid(TH, CUR, LAM, TAU)
    th = np.array([-0.07, -0.031, 0.012, 0.05, 0.071])
    i = np.array([0.7, 1.0, 2.3, 3.7, 4.6])
    lam, l_i, l_th, w, tau = m.evaluate(th, i)
    assert lam == pytest.approx(fx.flux_linkage(th, i, COEFFS), rel=0.01)
    assert l_i == pytest.approx(fx.incremental_inductance(th, i, COEFFS), rel=0.05)
    assert w == pytest.approx(fx.coenergy(th, i, COEFFS), rel=0.01)
    assert tau == pytest.approx(fx.torque(th, i, COEFFS), rel=0.02)
    assert l_th == pytest.approx(fx.motional_coefficient(th, i, COEFFS), rel=0.05)
    assert m.monotone()


def test_torque_is_the_coenergy_gradient_and_right_coil_mirrors():
    m = FluxMap.from_grid(TH, CUR, LAM, TAU)
    th, i, h = 0.02, 2.0, 1e-6
    w_p, w_m = m.evaluate([th + h, th - h], i)[3]
    assert m.torque(th, i) == pytest.approx((w_p - w_m) / (2 * h), rel=1e-5)
    lam_p, lam_m = m.evaluate(th, [i + h, i - h])[3]
    assert m.flux_linkage(th, i) == pytest.approx((lam_p - lam_m) / (2 * h), rel=1e-5)
    assert m.flux_linkage(th, i, "right") == pytest.approx(m.flux_linkage(-th, i))
    assert m.torque(th, i, "right") == pytest.approx(-m.torque(-th, i))


def test_casadi_functions_are_drop_in_and_invert():
    m = FluxMap.from_grid(TH, CUR, LAM, TAU)
    f = m.coil_function()
    assert f.name_out() == fx.coil_function(2).name_out()
    assert f.name_in() == ["theta", "i"]
    inv = m.current_function()
    lam = float(f(0.03, 2.7)[0])
    assert float(inv(lam, 0.03)) == pytest.approx(2.7, rel=1e-6)
    assert "np.float64" not in m.to_toml()
    import casadi as ca
    th, i = ca.SX.sym("th"), ca.SX.sym("i")
    sym = ca.Function("s", [th, i], list(m.coil_symbolic(th, i, "right")))
    num = m.evaluate(0.03, 2.7, "right")
    assert [float(v) for v in sym(0.03, 2.7)] == pytest.approx([float(v) for v in num])


def test_toml_round_trip(tmp_path):
    m = FluxMap.from_grid(TH, CUR, LAM)
    p = tmp_path / "m.toml"
    p.write_text(m.to_toml())
    m2 = FluxMap.from_toml(p)
    assert m2.flux_linkage(0.01, 1.3) == pytest.approx(m.flux_linkage(0.01, 1.3), rel=1e-12)


def test_not_a_grid_is_refused(tmp_path):
    df = pd.DataFrame({"theta_rad": TT.ravel(), "current_A": CC.ravel(), "flux_Wb": LAM.ravel()})
    df = df.drop(index=3)
    p = tmp_path / "f.csv"
    df.to_csv(p, index=False)
    with pytest.raises(DataError, match="full angle x current grid"):
        compare_forms(p)


def test_forms_on_eq16_data_and_on_the_fea_map(tmp_path):
    """On data made by eq 16 both forms describe it; on the shipped FEA map the Froehlich
    form is far off near the stop while the flux map describes it: held-out flux error
    <= 2 % everywhere, torque at 1 A within 3 % (of the peak: the FEA torque crosses zero
    near -3.9 deg), and within 3 % of the FEA torque wherever that exceeds 5 % of it."""
    df = pd.DataFrame({"theta_rad": TT.ravel(), "current_A": CC.ravel(),
                       "flux_Wb": LAM.ravel(), "torque_Nm": TAU.ravel()})
    p = tmp_path / "eq16.csv"
    df.to_csv(p, index=False)
    r = compare_forms(p)
    assert r.scores["froehlich"].heldout_max_rel < 1e-6
    # eq 16's knee near the stop (beta = 0.87 A at 4.5 deg) falls between 0 and 1 A when
    # 0.5 A is held out, so only the rms is tight there
    assert r.scores["fluxmap"].heldout_rms_rel < 0.015
    assert r.scores["fluxmap"].torque_max_rel_of_peak < 0.01
    fea = compare_forms(Path(__file__).parents[1] / "data" / "p1_fea_flux.csv")
    s_f, s_m = fea.scores["froehlich"], fea.scores["fluxmap"]
    assert s_f.heldout_max_rel > 0.2 and s_f.torque_max_rel_of_peak > 0.2
    assert s_m.heldout_rms_rel < 0.01 and s_m.torque_max_rel_of_peak < 0.03
    assert s_m.heldout_max_rel <= 0.02
    assert "fluxmap describes the data" in fea.verdict()
    csv = Path(__file__).parents[1] / "data" / "p1_fea_flux.csv"
    df = pd.read_csv(csv, comment="#")
    at1 = df[np.isclose(df.current_A, 1.0)]
    tq = at1.torque_Nm.to_numpy()
    big = np.abs(tq) > 0.05 * np.abs(tq).max()
    model = FluxMap.from_data(read_flux_csv(csv), df.torque_Nm.to_numpy()).torque(
        at1.theta_rad.to_numpy(), 1.0)
    assert np.max(np.abs(model[big] / tq[big] - 1)) < 0.03
    assert fea.coupling["ratio"].max() > 0.3  # the shared centre limb couples the coils
    assert "neglects this mutual coupling" in str(fea)
    assert math.isfinite(s_m.heldout_max_rel)
