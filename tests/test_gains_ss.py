"""The gain design's private state-space toolkit (spinectl.gains._ss) against python-control:
interconnections against control.interconnect / series / feedback (poles and frequency
responses), frequency and step responses against control.frequency_response and
control.step_response, margins against control.stability_margins."""

import control
import numpy as np
import pytest

from spinectl.gains import _ss

W = np.logspace(-2, 3, 60)


def stable(rng, nx, nu, ny, shift=0.5):
    """A random stable (A, B, C, D): A's eigenvalues moved to real part <= -shift."""
    a = rng.normal(size=(nx, nx))
    a -= (np.max(np.linalg.eigvals(a).real) + shift) * np.eye(nx)
    return _ss._block(a, rng.normal(size=(nx, nu)), rng.normal(size=(ny, nx)),
                      0.3 * rng.normal(size=(ny, nu)))


def sorted_poles(a):
    p = np.linalg.eigvals(a)
    return p[np.lexsort((p.imag, p.real))]


def response(sys, w):
    """Frequency response (outputs x inputs x w) of a state space, by python-control."""
    return np.asarray(control.frequency_response(sys, w).complex).reshape(
        sys.noutputs, sys.ninputs, len(w))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mimo_feedback_loop_matches_control_interconnect(seed):
    """A 2x2 plant G under a 2x2 dynamic controller K (negative feedback, a weighted
    reference) and a disturbance entering G's second input, closed by _connect and by
    control.interconnect: the same poles and the same frequency responses."""
    rng = np.random.default_rng(seed)
    g = stable(rng, 4, 2, 2)
    g = (*g[:3], np.zeros((2, 2)))  # strictly proper (control.interconnect iterates static
    # loops; the algebraic loop is checked against control.feedback below)
    k = stable(rng, 2, 2, 2, shift=1.0)
    blocks = {"G": g, "K": k}
    inputs = {("K", 0): [(1.0, ("ext", 0)), (-1.0, ("G", 0))],
              ("K", 1): [(0.5, ("ext", 0)), (-1.0, ("G", 1))],
              ("G", 0): [(1.0, ("K", 0))],
              ("G", 1): [(1.0, ("K", 1)), (1.0, ("ext", 1))]}
    a, b, c, d = _ss._connect(blocks, inputs, ["r", "w"], [("G", 0), ("G", 1), ("K", 0)])

    G = control.ss(*g, inputs=["u0", "u1"], outputs=["y0", "y1"], name="G")
    K = control.ss(*k, inputs=["e0", "e1"], outputs=["v0", "v1"], name="K")
    r_to_e1 = control.ss([], [], [], [[0.5]], inputs="r", outputs="r_half", name="half")
    cl = control.interconnect(
        [G, K, r_to_e1],
        connections=[["K.e0", "-G.y0"], ["K.e1", "half.r_half", "-G.y1"],
                     ["G.u0", "K.v0"], ["G.u1", "K.v1"]],
        inplist=[["K.e0", "half.r"], "G.u1"], outlist=["G.y0", "G.y1", "K.v0"],
        inputs=["r", "w"], outputs=["y0", "y1", "v0"])

    assert a.shape == (6, 6)
    np.testing.assert_allclose(sorted_poles(a), sorted_poles(cl.A), rtol=1e-9, atol=1e-9)
    mine = control.ss(a, b, c, d)
    np.testing.assert_allclose(response(mine, W), response(cl, W), rtol=1e-8, atol=1e-10)
    # and the loop is closed: the open-loop plant's response differs
    assert not np.allclose(response(mine, W)[:2, 1], response(G, W)[:, 1], rtol=1e-3)


def test_series_and_feedback_match_python_control():
    rng = np.random.default_rng(3)
    p1, p2 = stable(rng, 3, 1, 1), stable(rng, 2, 1, 1)
    s1, s2 = control.ss(*p1), control.ss(*p2)
    ser = control.ss(*_ss._series(p1, p2))
    np.testing.assert_allclose(response(ser, W), response(control.series(s1, s2), W),
                               rtol=1e-9, atol=1e-12)
    loop = _ss._series(_ss._pi(2.0, 5.0), p1)
    fb = _ss._feedback(loop)
    ref = control.feedback(control.ss(*loop), 1)
    np.testing.assert_allclose(sorted_poles(fb[0]), sorted_poles(ref.A), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(response(control.ss(*fb), W), response(ref, W),
                               rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("nx", [1, 3, 6])
def test_modal_frequency_response_matches_control_frequency_response(nx):
    sys = stable(np.random.default_rng(nx), nx, 1, 1)
    want = response(control.ss(*sys), W)[0, 0]
    np.testing.assert_allclose(_ss._freq(sys, W), want, rtol=1e-9, atol=1e-12)
    static = _ss._gain([[2.5]])
    np.testing.assert_array_equal(_ss._freq(static, W), np.full(W.shape, 2.5 + 0j))


def test_blocks_are_the_transfer_functions_they_name():
    s = 1j * W
    np.testing.assert_allclose(_ss._freq(_ss._pi(2.0, 5.0), W), 2.0 + 5.0 / s, rtol=1e-12)
    t = 0.01
    np.testing.assert_allclose(_ss._freq(_ss._pade(t), W), (1 - s * t / 2) / (1 + s * t / 2),
                               rtol=1e-12)
    np.testing.assert_array_equal(_ss._freq(_ss._pade(0.0), W), np.ones(W.shape))


def test_step_response_matches_control_step_response():
    sys = stable(np.random.default_rng(7), 4, 1, 1)
    t, y = _ss._step(sys, 5.0, npts=200)
    ref = control.step_response(control.ss(*sys), T=t)
    np.testing.assert_allclose(y, np.asarray(ref.outputs).ravel(), rtol=1e-6, atol=1e-9)


def test_sampled_margins_agree_with_stability_margins_on_a_small_loop():
    """A PI on a lightly damped second-order plant with a delay: the sampled margins of the
    large-loop path agree with control.stability_margins (the small-loop path)."""
    wn, z = 20.0, 0.2
    plant = _ss._block([[0, 1], [-wn**2, -2 * z * wn]], [[0], [wn**2]], [[1, 0]], [[0]])
    loop = _ss._series(_ss._series(_ss._pi(0.8, 4.0), _ss._pade(0.01)), plant)
    gm, pm, wgc = _ss._margins(loop)
    gm_ref, pm_ref, _, _, wgc_ref, _ = control.stability_margins(control.ss(*loop))
    assert pm == pytest.approx(pm_ref, rel=1e-9) and wgc == pytest.approx(wgc_ref, rel=1e-9)
    assert gm == pytest.approx(20 * np.log10(gm_ref), rel=1e-9)
    w = np.logspace(-1, 4, 20000)
    gm_s, pm_s, wgc_s = _ss._sampled_margins(_ss._freq(loop, w), w)
    assert pm_s == pytest.approx(pm, abs=0.05) and wgc_s == pytest.approx(wgc, rel=1e-3)
    assert gm_s == pytest.approx(gm, abs=0.05)
    pm_g, gm_g = _ss._grid_margins(_ss._freq(loop, w)[None, :])
    assert pm_g[0] == pytest.approx(pm, abs=0.05) and gm_g[0] == pytest.approx(gm, abs=0.05)
