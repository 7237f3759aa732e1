"""Physics checks of `spinectl fea` (2D planar nonlinear magnetostatics) on coarse meshes."""

import math

import numpy as np
import pandas as pd
import pytest

from spinectl.errors import ConfigError, OutputExistsError
from spinectl.fea.geometry import MU0, check_angle, load_geometry

GEOM = load_geometry()


def coarse(g=GEOM, **kw):
    """The shipped geometry on a coarse mesh (the checks compare like with like)."""
    d = dict(max_size_m=0.012, iron_size_m=0.004, pole_size_m=0.001, air_margin_m=0.025)
    d.update(kw)
    return g.replace(**d)


# ------------------------------------------------------------------ geometry (no NGSolve)

def test_shipped_gap_is_eq5_and_stops_clear():
    assert GEOM.gap_m == pytest.approx(GEOM.length_m * math.tan(GEOM.flexibility_rad / 4),
                                       rel=1e-4)
    gap = check_angle(GEOM, GEOM.theta_max_rad)
    assert GEOM.min_clearance_m < gap < 0.1e-3  # nearly closed, but meshable


def test_overlap_names_the_part():
    with pytest.raises(ConfigError, match="armature overlaps the left limb"):
        check_angle(GEOM, math.radians(5.0))
    with pytest.raises(ConfigError, match="coil side left_go"):
        check_angle(GEOM.replace(width_m=0.0095), 0.0)


def test_gap_disagreeing_with_eq5_is_refused(tmp_path):
    from spinectl.fea.geometry import validate

    with pytest.raises(ConfigError, match="eq 5"):
        validate(GEOM.replace(gap_m=0.002))
    bad = tmp_path / "g.toml"
    bad.write_text(open(GEOM.source).read().replace("turns = 600", "turns = -3"))
    with pytest.raises(ConfigError, match=r"\[coil\] turns"):
        load_geometry(bad)


# ------------------------------------------------------------------ field solutions

ng = pytest.importorskip("ngsolve", reason="the FEA checks need the fea extra "
                         "(pip install 'spinectl[fea]': NGSolve and Netgen)")
ng.SetNumThreads(1)

from spinectl.fea.solve import FieldModel, reluctivity  # noqa: E402
from spinectl.fea.sweep import run_map  # noqa: E402


def test_reluctivity_reproduces_the_bh_curve_and_its_energy():
    from netgen.geom2d import unit_square

    mesh = ng.Mesh(unit_square.GenerateMesh(maxh=0.5))
    s = ng.Parameter(0.0)
    nu, nint, dnu = reluctivity(GEOM, s)

    def at(cf, s_value):
        s.Set(s_value)
        return cf(mesh(0.5, 0.5))

    for b, h in zip(GEOM.B_T[1:], GEOM.H_A_per_m[1:], strict=True):
        assert at(nu, b * b) * b == pytest.approx(h, rel=1e-9)  # H = nu(B^2) B
    b_hi = GEOM.B_T[-1] + 0.5  # saturated: dB/dH = mu0 beyond the curve
    h_hi = GEOM.H_A_per_m[-1] + 0.5 / MU0
    assert at(nu, b_hi**2) * b_hi == pytest.approx(h_hi, rel=1e-9)
    for s0 in (0.3, 1.7, 2.9, 4.6, 7.0):
        d = 1e-6
        assert (at(nint, s0 + d) - at(nint, s0 - d)) / (2 * d) == pytest.approx(
            at(nu, s0), rel=1e-6)
        assert (at(nu, s0 + d) - at(nu, s0 - d)) / (2 * d) == pytest.approx(
            at(dnu, s0), rel=1e-5)


def test_small_gap_high_permeability_limit():
    """With very permeable linear iron, lambda tends to the magnetic-circuit value
    N^2 i / R, R = 1.5 g / (mu0 a D) (left gap in series with the centre and right gaps in
    parallel, equal widths), and the other coil links half the flux, as the gap shrinks."""
    mu_r = 1e5
    b = [0.0, 1.0, 2.0]
    h = [0.0, 1.0 / (MU0 * mu_r), 2.0 / (MU0 * mu_r)]
    errs, ratios = [], []
    for gap in (1.0e-3, 0.5e-3, 0.25e-3):
        g = coarse(gap_m=gap, B_T=tuple(b), H_A_per_m=tuple(h), min_clearance_m=1e-5)
        p = FieldModel(g, 0.0).solve(0.2)
        circuit = g.turns**2 * 0.2 * MU0 * g.limb_m * g.depth_m / (1.5 * gap)
        errs.append(p.flux_Wb / circuit - 1)
        ratios.append(p.flux_other_Wb / p.flux_Wb)
    assert all(e > 0 for e in errs)  # fringing and slot leakage only add flux
    # first-order convergence: the excess (fringing ~ g / a) halves with the gap
    assert errs[1] < 0.6 * errs[0] and errs[2] < 0.6 * errs[1]
    assert errs[2] < 0.1
    assert ratios[0] < ratios[1] < ratios[2] < 0.5
    assert 0.5 - ratios[2] < 0.03


def test_virtual_work_torque_matches_coenergy_difference():
    g = coarse()
    th, d = math.radians(2.0), math.radians(0.25)
    tau = FieldModel(g, th).solve(2.0).torque_Nm
    w_hi = FieldModel(g, th + d).solve(2.0).coenergy_J
    w_lo = FieldModel(g, th - d).solve(2.0).coenergy_J
    assert tau > 0  # the left coil pulls its own gap shut
    assert tau == pytest.approx((w_hi - w_lo) / (2 * d), rel=0.02)


def test_coenergy_is_integral_of_flux_over_current():
    g = coarse()
    fm = FieldModel(g, math.radians(3.0))  # saturating near the stop
    currents = np.linspace(0.0, 3.0, 7)
    pts = [fm.solve(i) for i in currents]
    lam = np.array([p.flux_Wb for p in pts])
    h = currents[1] - currents[0]
    simpson = h / 3 * (lam[0] + 4 * lam[1:-1:2].sum() + 2 * lam[2:-1:2].sum() + lam[-1])
    assert lam[-1] / currents[-1] < lam[1] / currents[1]  # saturation is in the data
    assert pts[-1].coenergy_J == pytest.approx(simpson, rel=0.01)


@pytest.mark.slow
def test_mesh_convergence_of_flux_linkage():
    th = math.radians(2.25)
    lam1 = FieldModel(GEOM, th).solve(2.0).flux_Wb
    lam2 = FieldModel(GEOM, th, refine=2.0).solve(2.0).flux_Wb
    assert lam1 == pytest.approx(lam2, rel=0.005)


@pytest.mark.slow
def test_map_resumes_and_refuses_to_overwrite(tmp_path):
    g = coarse()
    thetas, currents = [0.0, math.radians(1.0)], [1.0]
    out = tmp_path / "map.csv"
    df = run_map(g, thetas[:1], currents, out, progress=False)
    assert list(df.columns[:4]) == ["theta_rad", "current_A", "flux_Wb", "torque_Nm"]
    assert "# versions: spinectl" in out.read_text()
    with pytest.raises(OutputExistsError):
        run_map(g, thetas[:1], currents, out, progress=False)
    # an interrupted two-angle run: the finished angle's row (marked) must be kept
    from spinectl.fea.sweep import COLUMNS, header
    out2 = tmp_path / "map2.csv"
    row = df.copy()
    row["flux_Wb"] = 123.0
    (tmp_path / "map2.csv.partial").write_text(
        header(g, thetas, currents) + ",".join(COLUMNS) + "\n" + row.to_csv(header=False,
                                                                             index=False))
    df2 = run_map(g, thetas, currents, out2, progress=False)
    assert len(df2) == 2 and not (tmp_path / "map2.csv.partial").exists()
    assert df2.loc[df2["theta_rad"] == 0.0, "flux_Wb"].item() == 123.0
    new = df2.loc[df2["theta_rad"] > 0]
    assert 0 < new["flux_Wb"].item() < 1
    assert pd.read_csv(out2, comment="#").shape == (2, len(COLUMNS))
