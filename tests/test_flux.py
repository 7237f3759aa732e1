"""Flux linkage, co-energy and torque (eq 15-19) against finite differences and closed forms."""

import warnings

import numpy as np
import pytest

from spinectl import flux as fx
from spinectl.errors import DomainError
from spinectl.params import load_params

P = load_params()
C = P.flux
RNG = np.random.default_rng(1)
TH = RNG.uniform(-0.075, 0.075, 40)
I = RNG.uniform(0.05, 4.5, 40)


def closed_form_torque(theta, i, c):
    """Eq 19 as the model page writes it (docs/model.md, section "Co-energy and torque"),
    by hand from eq 18."""
    a = np.polyval(c.alpha, theta)
    b = np.polyval(c.beta, theta)
    da = np.polyval(np.polyder(c.alpha), theta)
    db = np.polyval(np.polyder(c.beta), theta)
    return da * (i - b * np.log1p(i / b)) + a * db * (i / (b + i) - np.log1p(i / b))


def test_flux_is_froehlich_form():
    a, b = C.alpha_at(TH), C.beta_at(TH)
    np.testing.assert_allclose(fx.flux_linkage(TH, I, C), a * I / (b + I), rtol=1e-12)


@pytest.mark.parametrize("coil", ["left", "right"])
def test_derivatives_match_finite_differences(coil):
    h = 1e-6
    lam = lambda t, i: fx.flux_linkage(t, i, C, coil)  # noqa: E731
    fd_i = (lam(TH, I + h) - lam(TH, I - h)) / (2 * h)
    fd_t = (lam(TH + h, I) - lam(TH - h, I)) / (2 * h)
    np.testing.assert_allclose(fx.incremental_inductance(TH, I, C, coil), fd_i, rtol=1e-6)
    np.testing.assert_allclose(fx.motional_coefficient(TH, I, C, coil), fd_t, rtol=1e-5,
                               atol=1e-9)
    w = lambda t, i: fx.coenergy(t, i, C, coil)  # noqa: E731
    fd_tau = (w(TH + h, I) - w(TH - h, I)) / (2 * h)
    np.testing.assert_allclose(fx.torque(TH, I, C, coil), fd_tau, rtol=1e-5, atol=1e-9)
    # dW'/di = lambda: the co-energy is the integral of the flux over current
    fd_wi = (w(TH, I + h) - w(TH, I - h)) / (2 * h)
    np.testing.assert_allclose(fd_wi, lam(TH, I), rtol=1e-6)


def test_torque_matches_closed_form_of_design():
    np.testing.assert_allclose(fx.torque(TH, I, C), closed_form_torque(TH, I, C), rtol=1e-10)


def test_coenergy_is_integral_of_flux():
    from scipy.integrate import quad
    for t, i in zip(TH[:5], I[:5], strict=True):
        val, _ = quad(lambda x, t=t: fx.flux_linkage(t, x, C), 0, i, epsabs=1e-14)
        assert fx.coenergy(t, i, C) == pytest.approx(val, rel=1e-9)


def test_torque_at_one_amp_check_values():
    # docs/model.md, "Co-energy and torque": 0, 2, 4, 4.5 deg -> 0.058, 0.133, 0.537, 0.970 N m
    tau = fx.torque(np.deg2rad([0, 2, 4, 4.5]), 1.0, C)
    np.testing.assert_allclose(tau, [0.058, 0.133, 0.537, 0.970], atol=6e-4)


def test_small_current_limit():
    i = 1e-3
    a, b = C.alpha_at(TH), C.beta_at(TH)
    ratio = lambda t: C.alpha_at(t) / C.beta_at(t)  # noqa: E731 - small-signal inductance
    d_ab = (ratio(TH + 1e-6) - ratio(TH - 1e-6)) / 2e-6
    np.testing.assert_allclose(fx.torque(TH, i, C), 0.5 * i**2 * d_ab, rtol=2e-3)
    assert np.all(a > 0) and np.all(b > 0)


def test_right_coil_mirrors_left():
    np.testing.assert_allclose(fx.flux_linkage(TH, I, C, "right"), fx.flux_linkage(-TH, I, C))
    np.testing.assert_allclose(fx.torque(TH, I, C, "right"), -fx.torque(-TH, I, C))
    assert np.all(fx.torque(TH, I, C, "left") > 0) and np.all(fx.torque(TH, I, C, "right") < 0)


def test_current_inverts_flux():
    lam = fx.flux_linkage(TH, I, C)
    np.testing.assert_allclose(fx.current_from_flux(lam, TH, C), I, rtol=1e-10)
    lam_r = fx.flux_linkage(TH, I, C, "right")
    np.testing.assert_allclose(fx.current_from_flux(lam_r, TH, C, "right"), I, rtol=1e-10)


def test_broadcasting_shapes():
    th = np.linspace(-0.07, 0.07, 7)[:, None]
    i = np.linspace(0, 3, 4)[None, :]
    assert fx.torque(th, i, C).shape == (7, 4)
    assert isinstance(fx.torque(0.01, 1.0, C), float)


def test_other_degree():
    c3 = fx.FluxCoeffs(alpha=(1.0,) + C.alpha, beta=(10.0,) + C.beta)
    assert c3.degree == 3
    np.testing.assert_allclose(fx.torque(TH, I, c3), closed_form_torque(TH, I, c3), rtol=1e-10)


def test_domain_checks():
    with pytest.raises(DomainError, match="current"):
        fx.flux_linkage(0.0, -1.0, C)
    with pytest.raises(DomainError, match="beta"):
        fx.torque(0.12, 1.0, C)  # beta < 0 beyond 0.0932 rad
    with pytest.warns(UserWarning, match="validity"):
        fx.torque(0.0, 7.0, C)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fx.torque(0.05, 4.0, C)
    assert C.positive_range(-0.0785, 0.0785)
    assert not C.positive_range(-0.1, 0.1)


def test_domain_half_width_is_the_nearest_zero_of_alpha_or_beta():
    # alpha = 0.02 (1 - (theta / 0.1)^2) vanishes at +-0.1 rad, beta = 2 + 30 theta at -1/15
    c = fx.FluxCoeffs(alpha=(-2.0, 0.0, 0.02), beta=(0.0, 30.0, 2.0))
    assert c.domain_half_width(1.0) == pytest.approx(1 / 15, rel=1e-12)
    assert c.domain_half_width(0.05) == 0.05  # capped
    assert not c.positive_range(-1 / 15 - 1e-6, 1 / 15 + 1e-6)
    assert c.positive_range(-1 / 15 + 1e-6, 1 / 15 - 1e-6)
    flat = fx.FluxCoeffs(alpha=(1.0, 0.0, 0.02), beta=(0.0, 0.0, 2.0))  # no real zeros
    assert flat.domain_half_width(3.0) == 3.0
