"""The certificate of a schedule over the flux fit's confidence set (robust to the fit)."""

import dataclasses

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from identification import fit_flux
from identification.coeffile import coefficient_text
from spinectl import cli
from spinectl import gains as gn
from spinectl.errors import ConfigError
from spinectl.io import data_path
from spinectl.params import load_coeffs, load_params

P = load_params()


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """The sample FEA map fitted, its coefficient file and the spine that uses it."""
    fit = fit_flux(data_path("sample_flux_fea.csv"))
    folder = tmp_path_factory.mktemp("fit")
    coef = folder / "coeffs.toml"
    coef.write_text(coefficient_text(fit))
    spine = folder / "spine.toml"
    text = data_path("spine_p1.toml").read_text()
    start = text.index("[flux]")
    end = text.index("\n[", start + 1) + 1
    spine.write_text(text[:start] + '[flux]\nfile = "coeffs.toml"\n\n' + text[end:])
    return fit, coef, spine


@pytest.fixture(scope="module")
def small(fitted):
    par = load_params(fitted[2])
    targets = gn.GainTargets.from_params(par).with_(grid_points=3)
    return par, gn.schedule(par, "current", targets, loads=[0.0])


def test_the_coefficient_file_keeps_the_fits_covariance(fitted):
    fit, coef, _ = fitted
    c = load_coeffs(coef)
    assert np.allclose(np.array(c.covariance), fit.covariance, rtol=1e-12, atol=0)
    assert c.dof == fit.dof


def test_axis_points_lie_on_the_95_percent_ellipsoid(fitted):
    c = load_coeffs(fitted[1])
    pts = gn.confidence_points(c)
    p = len(c.vector)
    cov = np.array(c.covariance)
    r2 = p * stats.f.ppf(0.95, p, c.dof)
    d = np.array([q.vector - c.vector for q in pts])
    assert len(pts) == 2 * p
    maha = np.einsum("ki,ij,kj->k", d, np.linalg.inv(cov), d)
    assert np.allclose(maha, r2, rtol=1e-6)
    assert np.allclose(d[:p], -d[p:])  # +- along each axis
    # the set is wider than the coefficients' own 95 % intervals, which it contains
    lo, hi = np.min(d, axis=0), np.max(d, axis=0)
    se = np.sqrt(np.diag(cov))
    t = stats.t.ppf(0.975, c.dof)
    assert np.all(hi <= np.sqrt(r2) * se * (1 + 1e-9)) and np.all(hi > 0.2 * t * se)
    assert np.all(lo < 0)


def test_no_covariance_is_refused_naming_the_field():
    with pytest.raises(ConfigError, match="flux.covariance"):
        gn.confidence_points(P.flux)


def test_the_nominal_recertification_is_the_designs_own_certificate(small):
    par, s = small
    grid = gn.check_grid(s.grid_of(0.0), s.targets.check_refine)
    again = gn.certify_schedule(par, s, 0.0, grid=grid)
    mine = s.certificate[s.certificate.load_kg == 0.0]
    for col in ("disk_margin", "min_damping", "outer_pm_deg", "outer_gm_db", "inner_pm_deg"):
        assert np.allclose(again[col].to_numpy(float), mine[col].to_numpy(float),
                           rtol=1e-9, atol=1e-12), col
    assert (again.passed.to_numpy() == mine.passed.astype(bool).to_numpy()).all()


def test_worst_case_is_no_better_than_nominal_and_shrinks_to_it(small):
    par, s = small
    rob = gn.robust_certificate(par, s)
    for k in gn._robust.FIGURES:
        if k == "max_real_per_s":
            assert (rob[f"{k}_worst"] >= rob[k] - 1e-12).all()
        else:
            assert (rob[f"{k}_worst"] <= rob[k] + 1e-12).all(), k
    assert not (rob.passed_worst & ~rob.passed.astype(bool)).any()
    # a fit a million times surer: the worst case is the nominal one
    cov = np.array(par.flux.covariance) * 1e-12
    sure = par.with_(flux=dataclasses.replace(par.flux, covariance=tuple(map(tuple, cov))))
    tight = gn.robust_certificate(sure, s)
    assert np.allclose(tight.disk_margin_worst, tight.disk_margin, rtol=1e-4)
    assert (tight.passed_worst == tight.passed.astype(bool)).all()


def test_cli_robust_writes_the_worst_case_or_names_what_is_missing(fitted, tmp_path, capsys):
    out = tmp_path / "s"
    code = cli.main(["gains", "--params", str(fitted[2]), "--points", "3", "--loads-kg", "0",
                     "--robust", "--quiet", "--out", str(out)])
    rob = pd.read_csv(out / "certificate_robust.csv")
    assert code == (0 if rob.passed_worst.all() else 3)
    assert {"disk_margin_worst", "outer_pm_deg_worst", "worst_plant"} <= set(rob.columns)
    assert "robust to the fit" in capsys.readouterr().out
    assert cli.main(["gains", "--points", "3", "--robust", "--quiet",
                     "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "flux.covariance" in err[0] and not (tmp_path / "t").exists()


@pytest.mark.parametrize("edit,words", [
    (lambda c: c[:-1], "6 rows of 6 numbers"),
    (lambda c: [r[:] for r in c[:-1]] + [[c[-1][0] + 1.0, *c[-1][1:]]], "symmetric"),
    (lambda c: [[-abs(v) if i == j else v for j, v in enumerate(r)] for i, r in enumerate(c)],
     "positive semi-definite"),
])
def test_a_bad_covariance_is_refused(fitted, tmp_path, edit, words):
    import tomllib

    doc = tomllib.loads(fitted[1].read_text())
    cov = edit(doc["flux"]["covariance"])
    text = fitted[1].read_text()
    start = text.index("covariance = ")
    end = text.index("\n", start)
    bad = tmp_path / "c.toml"
    bad.write_text(text[:start] + f"covariance = {cov!r}" + text[end:])
    with pytest.raises(ConfigError, match=words) as e:
        load_coeffs(bad)
    assert str(bad) in str(e.value) and "flux.covariance" in str(e.value)
