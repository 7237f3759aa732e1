"""Identification: flux-linkage fits (eq 16), voltage steps, torque tables (eq 20).

The truth in these tests is spinectl's own model with the paper's coefficients
(spinectl.flux / spinectl.model), never numbers copied from the fit's output.
"""

import hashlib

import casadi as ca
import numpy as np
import pandas as pd
import pytest

from identification import synthetic
from identification.coeffile import coefficient_text, write_coefficients
from identification.data import FluxData, StepsData, read_flux_csv, read_torque_csv
from identification.fit import (
    Objective,
    fit_flux,
    levenberg_marquardt,
    per_angle_start,
    point_terms,
    start_values,
)
from identification.steps import fit_steps, flux_points
from identification.table import table_from_coeffs, table_from_torque
from spinectl import flux as fx
from spinectl.errors import DataError, SolverError
from spinectl.model import Spine
from spinectl.params import data_path, load_coeffs, load_params

PAPER = load_params().flux
TRUE = PAPER.vector
LIMIT = np.deg2rad(4.5)


def sweep_data(seed=0, noise=0.01, coeffs=None, **kw) -> FluxData:
    df = synthetic.flux_sweep(coeffs, noise=noise, seed=seed, **kw)
    return FluxData.from_arrays(np.deg2rad(df["theta_deg"]), df["current_A"], df["flux_Wb"])


def flux_grid(limit=LIMIT, i_min=0.125):
    th, i = np.meshgrid(np.linspace(-limit, limit, 37), np.linspace(i_min, 5.0, 40))
    return th.ravel(), i.ravel()


def max_flux_error(coeffs, truth=PAPER, limit=LIMIT, i_min=0.125):
    """Largest relative flux error on the data's domain."""
    th, i = flux_grid(limit, i_min)
    return float(np.max(np.abs(fx.flux_linkage(th, i, coeffs) / fx.flux_linkage(th, i, truth)
                               - 1)))


def steps_data(df: pd.DataFrame, name="sim") -> StepsData:
    frame = pd.DataFrame({"experiment": df["experiment"], "t_s": df["t_s"],
                          "voltage_V": df["voltage_V"], "current_A": df["current_A"],
                          "theta_rad": np.deg2rad(df["theta_deg"]), "coil": "left",
                          "line": np.arange(len(df)) + 2})
    return StepsData(frame, name)


# --------------------------------------------------------------------------- objective

@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_sums_equal_the_plain_casadi_jacobian(degree):
    """The moment-form sums the fit uses equal J^T W J, J^T W r of CasADi's plain
    Jacobian of eq 16, compiled and in the VM."""
    rng = np.random.default_rng(degree)
    n = 517  # not a multiple of the chunk: exercises the padding
    th, i = rng.uniform(-LIMIT, LIMIT, n), rng.uniform(0, 5, n)
    lam, w = rng.uniform(0, 0.1, n), rng.uniform(0.2, 2.0, n)
    p = np.concatenate([rng.normal(0, 0.1, degree), [0.16], rng.normal(0, 5, degree), [8.0]])
    ref = point_terms(degree).map("m", "serial", n, [4], [0, 1, 2])(th, i, lam, w, p)
    for native in (True, False):
        c, g, a = Objective(th, i, lam, w, degree, native)(p)
        assert c == pytest.approx(float(ref[0]), rel=1e-12)
        np.testing.assert_allclose(g, np.asarray(ref[1]).ravel(), rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(a, np.asarray(ref[2]), rtol=1e-10, atol=1e-14)


def test_gradient_matches_finite_differences_of_the_model():
    """J^T W r against central differences of a cost built from spinectl.flux's numpy API."""
    d = sweep_data(seed=3)
    w = np.linspace(0.5, 1.5, d.n)
    obj = Objective(d.theta_rad, d.current_A, d.flux_Wb, w, 2)
    p = TRUE * 1.01

    def cost(q):
        r = fx.flux_linkage(d.theta_rad, d.current_A, fx.FluxCoeffs.from_vector(q)) - d.flux_Wb
        return 0.5 * np.sum(w * r**2)

    c, g, _ = obj(p)
    assert c == pytest.approx(cost(p), rel=1e-12)
    for k in range(p.size):
        h = 1e-6 * abs(p[k])
        e = np.zeros(p.size)
        e[k] = h
        fd = (cost(p + e) - cost(p - e)) / (2 * h)
        assert g[k] == pytest.approx(fd, rel=1e-5)


def test_levenberg_marquardt_on_rosenbrock():
    """The solver on a classic hard least-squares problem (not the flux model)."""
    def obj(p):
        r = np.array([10 * (p[1] - p[0] ** 2), 1 - p[0]])
        j = np.array([[-20 * p[0], 10], [-1, 0]])
        return 0.5 * r @ r, j.T @ r, j.T @ j

    res = levenberg_marquardt(obj, [-1.2, 1.0], max_iter=200)
    assert res.converged
    np.testing.assert_allclose(res.p, [1, 1], atol=1e-8)


# --------------------------------------------------------------------------- recovery

def test_noise_free_sweep_recovers_the_paper_coefficients_exactly():
    res = fit_flux(sweep_data(noise=0.0))
    np.testing.assert_allclose(res.coeffs.vector, TRUE, rtol=1e-7)
    assert res.r2 == pytest.approx(1.0, abs=1e-12)
    assert res.rmse_Wb < 1e-10
    assert res.positive and res.positive_both_coils


def test_one_percent_noise_recovers_the_model_within_one_percent():
    """1 % Gaussian noise on every point of the 19 x 40 sweep (relative weighting, as the
    noise is relative).

    Within 1 %: alpha3 and beta3 (the values at theta = 0) and the fitted flux
    linkage everywhere on the data's domain. Not every raw coefficient: on +-4.5 deg
    theta^2 <= 0.006 rad^2, so the theta^2 coefficients carry little of the flux and
    their standard errors are 4 % (alpha1) and 2 % (beta1) of their values with this
    design (alpha2, beta2: 1 %, 0.8 %); about 10^5 points would be needed for 1 %.
    Instead each coefficient is checked against its own 95 % interval (below, and the
    coverage test)."""
    res = fit_flux(sweep_data(seed=0), weighting="relative")
    assert abs(res.coeffs.alpha[2] / PAPER.alpha[2] - 1) < 0.01
    assert abs(res.coeffs.beta[2] / PAPER.beta[2] - 1) < 0.01
    assert max_flux_error(res.coeffs) < 0.01
    for lo_hi, t in zip(np.vstack([res.alpha_ci95, res.beta_ci95]), TRUE, strict=True):
        assert lo_hi[0] <= t <= lo_hi[1]
    # the noise level is recovered too: sigma of a relative fit is the relative noise
    assert res.sigma == pytest.approx(0.01, rel=0.1)
    # uniform weighting (the default) also gets the flux within 1 % of its full scale
    uni = fit_flux(sweep_data(seed=0))
    th, i = flux_grid()
    scale = fx.flux_linkage(th, i, PAPER).max()
    assert np.max(np.abs(fx.flux_linkage(th, i, uni.coeffs) - fx.flux_linkage(th, i, PAPER))) \
        < 0.01 * scale


def test_confidence_intervals_cover_the_truth_in_most_repeats():
    """20 seeded repeats: each 95 % interval should cover the truth ~19 times; at least
    16 (P(<= 15) < 2 % for a correct interval)."""
    hits = np.zeros(6)
    flux_ok = 0
    for seed in range(20):
        res = fit_flux(sweep_data(seed=100 + seed), weighting="relative")
        ci = np.vstack([res.alpha_ci95, res.beta_ci95])
        hits += (ci[:, 0] <= TRUE) & (TRUE <= ci[:, 1])
        flux_ok += max_flux_error(res.coeffs) < 0.01
    assert np.all(hits >= 16), hits
    assert flux_ok == 20


def test_theta_deg_and_theta_rad_files_give_the_same_fit(tmp_path):
    df = synthetic.flux_sweep(seed=4)
    f_deg, f_rad = tmp_path / "deg.csv", tmp_path / "rad.csv"
    df.to_csv(f_deg, index=False)
    df.assign(theta_rad=np.deg2rad(df["theta_deg"])).drop(columns="theta_deg").to_csv(
        f_rad, index=False, float_format="%.17g")
    a, b = fit_flux(f_deg), fit_flux(f_rad)
    np.testing.assert_allclose(a.coeffs.vector, b.coeffs.vector, rtol=1e-9)
    assert a.data.theta_column == "theta_deg"
    assert a.theta_range_rad == pytest.approx((-LIMIT, LIMIT))


def test_degree_3():
    """A cubic truth is recovered exactly; on the paper's quadratic data a cubic fit
    finds cubic terms indistinguishable from 0 and the same flux."""
    cubic = fx.FluxCoeffs(alpha=(-8.0,) + PAPER.alpha, beta=(900.0,) + PAPER.beta)
    assert cubic.positive_range(-LIMIT, LIMIT)
    res = fit_flux(sweep_data(noise=0.0, coeffs=cubic), degree=3)
    np.testing.assert_allclose(res.coeffs.vector, cubic.vector, rtol=1e-6)
    res = fit_flux(sweep_data(seed=5), degree=3, weighting="relative")
    assert res.degree == 3
    assert res.alpha_ci95[0, 0] <= 0 <= res.alpha_ci95[0, 1]
    assert res.beta_ci95[0, 0] <= 0 <= res.beta_ci95[0, 1]
    assert max_flux_error(res.coeffs) < 0.01


def test_right_coil_rows_are_mirrored():
    """Data measured on the right coil (lambda_R(theta) = lambda_L(-theta)) fit the same
    left-coil coefficients."""
    df = synthetic.flux_sweep(noise=0.0)
    th = np.deg2rad(df["theta_deg"].to_numpy())
    lam_r = fx.flux_linkage(th, df["current_A"], PAPER, coil="right")
    d = FluxData.from_arrays(th, df["current_A"], lam_r, coil="right")
    np.testing.assert_allclose(fit_flux(d).coeffs.vector, TRUE, rtol=1e-7)


def test_robust_loss_resists_outliers():
    d = sweep_data(seed=6)
    rng = np.random.default_rng(6)
    bad = rng.choice(d.n, size=15, replace=False)
    d.flux_Wb[bad] *= 1.3
    plain = fit_flux(d)
    assert int(d.lines[np.argmax(np.abs(plain.residuals_Wb))]) in set(d.lines[bad])
    for loss in ("huber", "cauchy"):
        rob = fit_flux(d, loss=loss)
        assert max_flux_error(rob.coeffs) < 0.5 * max_flux_error(plain.coeffs)
        assert max_flux_error(rob.coeffs) < 0.015
        assert rob.worst.line in set(d.lines[bad])
    # zero weights drop the outliers exactly
    w = np.ones(d.n)
    w[bad] = 0
    d0 = FluxData.from_arrays(d.theta_rad, d.current_A, d.flux_Wb, weight=w)
    keep = np.setdiff1d(np.arange(d.n), bad)
    d1 = FluxData.from_arrays(d.theta_rad[keep], d.current_A[keep], d.flux_Wb[keep])
    np.testing.assert_allclose(fit_flux(d0).coeffs.vector, fit_flux(d1).coeffs.vector,
                               rtol=1e-7)


def test_per_angle_froehlich_fits():
    d = sweep_data(noise=0.0)
    pa = per_angle_start(d)
    assert pa["ok"].all() and len(pa) == 19
    np.testing.assert_allclose(pa["alpha_Wb"], PAPER.alpha_at(pa["theta_rad"]), rtol=1e-8)
    np.testing.assert_allclose(pa["beta_A"], PAPER.beta_at(pa["theta_rad"]), rtol=1e-8)
    np.testing.assert_allclose(start_values(pa, 2), TRUE, rtol=1e-6)
    noisy = sweep_data(seed=7)
    lin, nonlin = per_angle_start(noisy), per_angle_start(noisy, refine=True)
    # the nonlinear refinement lowers every angle's flux residual
    for k in range(len(lin)):
        sel = np.isclose(noisy.theta_rad, lin["theta_rad"][k])

        def sse(row, sel=sel):
            c = fx.FluxCoeffs((row["alpha_Wb"],), (row["beta_A"],))
            r = fx.flux_linkage(noisy.theta_rad[sel], noisy.current_A[sel], c) - noisy.flux_Wb[sel]
            return np.sum(r**2)
        assert sse(nonlin.iloc[k]) <= sse(lin.iloc[k]) * (1 + 1e-12)


def test_domain_violation_is_reported():
    """Data that reach past beta's root (theta > 0.0932 rad for the paper's beta) fit
    exactly, and the result says that beta > 0 fails on the data range."""
    th, i = np.meshgrid(np.linspace(0.0, 0.10, 11), np.linspace(0.5, 5.0, 10))
    lam = fx.flux_linkage(th.ravel(), i.ravel(), PAPER, check="off")
    res = fit_flux(FluxData.from_arrays(th.ravel(), i.ravel(), lam))
    np.testing.assert_allclose(res.coeffs.vector, TRUE, rtol=1e-6)
    assert not res.positive
    assert "NO" in str(res)


def test_fit_failures_raise_with_a_diagnosis():
    th, i = np.meshgrid(np.deg2rad(np.arange(-4.5, 4.6, 1.5)), np.arange(1, 11) * 0.5)
    unsaturated = 0.02 * i.ravel()  # a straight line: no Fröhlich curve
    with pytest.raises(SolverError, match="per-angle Fröhlich fit"):
        fit_flux(FluxData.from_arrays(th.ravel(), i.ravel(), unsaturated))
    with pytest.raises(SolverError, match="no convergence in 1 iterations"):
        fit_flux(sweep_data(seed=1), max_iter=1, start=TRUE * 1.3)
    with pytest.raises(DataError, match="distinct angle"):
        fit_flux(sweep_data(angles_deg=[0.0, 1.0]))


def test_str_reports_what_the_issue_asks():
    res = fit_flux(sweep_data(seed=8))
    text = str(res)
    for word in ("alpha1", "beta3", "std err", "95 % interval", "RMSE", "R^2", "worst residual",
                 "data range", "alpha > 0 and beta > 0"):
        assert word in text
    assert f"{res.coeffs.alpha[2]:.6g}" in text


# --------------------------------------------------------------------------- files

def test_coefficient_file_is_read_by_spinectl(tmp_path):
    src = data_path(synthetic.FLUX_FILE)
    res = fit_flux(src)
    out = write_coefficients(tmp_path / "coeffs.toml", res)
    c = load_coeffs(out)
    np.testing.assert_allclose(c.vector, res.coeffs.vector, rtol=1e-15)
    np.testing.assert_allclose(c.alpha_se + c.beta_se, res.coeffs.alpha_se + res.coeffs.beta_se)
    assert c.theta_range_rad == pytest.approx((-LIMIT, LIMIT))
    assert c.current_range_A == pytest.approx((0.125, 5.0))
    assert c.stats["csv_sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert c.stats["n_points"] == 760 and c.stats["rmse_Wb"] == pytest.approx(res.rmse_Wb)
    for key in ("r2", "worst_residual_Wb", "worst_row", "positive_on_data_range"):
        assert key in c.stats
    with pytest.raises(FileExistsError):
        write_coefficients(out, res)
    # a spine file that references the coefficients builds a model with them
    spine = data_path("spine_p1.toml").read_text()
    start = spine.index("[flux]")
    end = spine.index("\n[", start + 6) + 1
    (tmp_path / "spine.toml").write_text(spine[:start] + '[flux]\nfile = "coeffs.toml"\n\n'
                                         + spine[end:])
    p = load_params(tmp_path / "spine.toml")
    assert p.flux.alpha == c.alpha
    model = Spine(p)
    pv = model.pvec()
    k = model.layout.p_names().index("beta3")
    assert pv[k] == c.beta[2]


def test_shipped_samples_are_what_the_script_writes(tmp_path):
    paths = synthetic.write_samples(tmp_path)
    for p in paths:
        shipped = data_path(p.name)
        head = shipped.read_text().splitlines()[0]
        assert head.startswith("# synthetic")
        a = pd.read_csv(shipped, comment="#")
        b = pd.read_csv(p, comment="#")
        assert list(a.columns) == list(b.columns) and len(a) == len(b)
        num = a.select_dtypes("number").columns
        np.testing.assert_allclose(a[num].to_numpy(), b[num].to_numpy(), rtol=1e-6, atol=1e-9)


def test_readers_name_row_and_column(tmp_path):
    f = tmp_path / "x.csv"
    f.write_text("# comment line\n\ntheta_deg,current_A,flux_Wb\n0,1,0.1\n1,abc,0.1\n")
    with pytest.raises(DataError, match=r"x.csv: row 5, column 'current_A': .*'abc'"):
        read_flux_csv(f)
    f.write_text("theta_rad,current_A,torque_Nm,coil\n0,1,0.1,left\n0,1,0.1,middle\n")
    with pytest.raises(DataError, match=r"row 3, column 'coil'"):
        read_torque_csv(f)


# --------------------------------------------------------------------------- voltage steps

def test_voltage_steps_recover_resistance_and_coefficients():
    """Noise-free blocked-rotor steps simulated with spinectl.model.Spine at R = 3.1 ohm
    (not the default), logged at 10 kHz, give back R and the coefficients (to the
    sampling's integration error)."""
    p = load_params().with_(coil_resistance_ohm=3.1)
    df = synthetic.voltage_steps(p, step_V=15.5, dt_s=1e-4, voltage_noise_V=0.0,
                                 current_noise_A=0.0)
    res = fit_steps(steps_data(df))
    assert res.resistance_method == "flux-return"
    assert res.resistance_ohm == pytest.approx(3.1, rel=1e-5)
    np.testing.assert_allclose(res.fit.coeffs.vector, TRUE, rtol=1e-3)
    assert max_flux_error(res.fit.coeffs, limit=np.deg2rad(4), i_min=0.25) < 2e-3
    assert np.all(np.abs(res.experiments["end_flux_Wb"]) < 5e-5)


def test_shipped_voltage_steps():
    """The shipped noisy sample: R within 0.1 %, the flux within 1 %, and the per-sample
    flux integral is the model's flux at the logged current."""
    res = fit_steps(data_path(synthetic.STEPS_FILE))
    assert res.resistance_ohm == pytest.approx(load_params().electrical.coil_resistance_ohm,
                                               rel=1e-3)
    assert len(res.experiments) == 9
    assert abs(res.fit.coeffs.alpha[2] / PAPER.alpha[2] - 1) < 0.01
    assert abs(res.fit.coeffs.beta[2] / PAPER.beta[2] - 1) < 0.01
    th, i = np.meshgrid(np.deg2rad(np.arange(-4, 4.1, 1.0)), np.linspace(0.5, 5, 10))
    err = fx.flux_linkage(th, i, res.fit.coeffs) / fx.flux_linkage(th, i, PAPER) - 1
    assert np.max(np.abs(err)) < 0.01
    pts = res.points
    model_flux = fx.flux_linkage(pts.theta_rad, pts.current_A, PAPER, check="off")
    assert np.sqrt(np.mean((pts.flux_Wb - model_flux) ** 2)) < 1e-3
    assert res.fit.coeffs.stats["coil_resistance_ohm"] == res.resistance_ohm


def test_voltage_step_resistance_methods():
    p = load_params()
    df = synthetic.voltage_steps(p, angles_deg=[-2.0, 2.0], voltage_noise_V=0.0,
                                 current_noise_A=0.0)
    # cut each experiment before the switch-off: only the settled tail gives R
    on = df[df["t_s"] < 0.005 + 0.15 - 1e-9]
    res = flux_points(steps_data(on))
    assert res.resistance_method == "steady-state"
    assert res.resistance_ohm == pytest.approx(2.5, rel=2e-3)
    given = flux_points(steps_data(df), resistance=2.6)
    assert given.resistance_method == "given" and given.resistance_ohm == 2.6
    # a wrong R leaves flux at the end of the record; the estimated one does not
    assert np.all(np.abs(given.experiments["end_flux_Wb"]) > 10 * np.abs(
        flux_points(steps_data(df)).experiments["end_flux_Wb"]))
    # the drive holds its voltage: integrating it as linear between samples is worse
    zoh = flux_points(steps_data(df), voltage_hold="zoh").points
    lin = flux_points(steps_data(df), voltage_hold="linear").points

    def err(pts):
        return np.max(np.abs(pts.flux_Wb - fx.flux_linkage(pts.theta_rad, pts.current_A, PAPER,
                                                           check="off")))
    assert err(zoh) < 0.5 * err(lin)


def test_step_that_does_not_start_at_zero_current():
    df = synthetic.voltage_steps(angles_deg=[0.0], voltage_noise_V=0.0, current_noise_A=0.0)
    late = df[df["t_s"] > 0.02].reset_index(drop=True)
    with pytest.raises(DataError, match="de-energised start"):
        flux_points(steps_data(late))


# --------------------------------------------------------------------------- torque tables

def test_table_from_torque_data_matches_eq19_at_1A():
    res = table_from_torque(data_path(synthetic.TORQUE_FILE))
    th = np.asarray(res.table.theta_rad)
    exact = fx.torque(th, 1.0, PAPER)
    np.testing.assert_allclose(res.table.torque_Nm_per_A2, exact, rtol=0.03)
    assert (res.per_angle["method"] == "interpolated").all()
    # the CasADi interpolant the controllers use equals the table at and between nodes
    f = res.table.casadi()
    mid = 0.5 * (th[:-1] + th[1:])
    np.testing.assert_allclose(np.asarray(f(ca.DM(th).T)).ravel(), res.table.torque_Nm_per_A2)
    np.testing.assert_allclose(np.asarray(f(ca.DM(mid).T)).ravel(), res.table(mid), rtol=1e-12)


def test_table_from_torque_points_near_1A(tmp_path):
    th = np.deg2rad(np.arange(-4.0, 4.1, 2.0))
    rows = []
    for t in th:
        for i in (0.5, 0.9):  # 1 A is not bracketed: nearest (0.9 A) within the tolerance
            rows.append((t, i, fx.torque(t, i, PAPER), "left"))
            # the same points measured on the right coil (mirrored)
            rows.append((-t, i, fx.torque(-t, i, PAPER, coil="right"), "right"))
    f = tmp_path / "tq.csv"
    pd.DataFrame(rows, columns=["theta_rad", "current_A", "torque_Nm", "coil"]).to_csv(f,
                                                                                       index=False)
    res = table_from_torque(f)
    np.testing.assert_allclose(res.table.theta_rad, th, atol=1e-12)
    np.testing.assert_allclose(res.table.torque_Nm_per_A2, fx.torque(th, 0.9, PAPER) / 0.81,
                               rtol=1e-9)
    assert (res.per_angle["method"] == "nearest").all()
    with pytest.raises(DataError, match="current nearest 1 A is 0.9 A"):
        table_from_torque(f, current_tol_A=0.05)


def test_table_from_coeffs():
    res = table_from_coeffs(PAPER, LIMIT, 37)
    th = np.asarray(res.table.theta_rad)
    assert th[0] == pytest.approx(-LIMIT) and th[-1] == pytest.approx(LIMIT) and th.size == 37
    np.testing.assert_allclose(res.table.torque_Nm_per_A2, fx.torque(th, 1.0, PAPER), rtol=1e-12)
    # the check values of eq 19 at 1 A (docs/model.md, section "Co-energy and torque")
    for deg, tau in ((0, 0.058), (2, 0.133), (4, 0.537)):
        assert float(res.table(np.deg2rad(deg))) == pytest.approx(tau, rel=0.03)


def test_coefficient_text_is_valid_toml_with_steps(tmp_path):
    import tomllib

    res = fit_steps(data_path(synthetic.STEPS_FILE))
    doc = tomllib.loads(coefficient_text(res.fit, res))
    assert doc["steps"]["coil_resistance_ohm"] == pytest.approx(res.resistance_ohm)
    assert len(doc["steps"]["experiment"]) == 9
    assert doc["flux"]["degree"] == 2 and len(doc["flux"]["alpha_ci95"]) == 3
