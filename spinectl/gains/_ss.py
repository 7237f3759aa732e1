"""A small state-space toolkit for the loop models: blocks, interconnection, modal
frequency responses, margins and step responses (checked against python-control in
``tests/test_gains_ss.py``)."""

from __future__ import annotations

import control
import numpy as np


def _block(a, b, c, d):
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    c = np.asarray(c, float)
    d = np.asarray(d, float)
    nx = a.shape[0] if a.size else 0
    return (a.reshape(nx, nx), b.reshape(nx, -1) if nx else np.zeros((0, d.shape[1])),
            c.reshape(-1, nx) if nx else np.zeros((d.shape[0], 0)), d)


def _pi(kp, ki):
    """PI controller kp + ki / s."""
    return _block([[0.0]], [[1.0]], [[ki]], [[kp]])


def _pade(delay):
    """First-order Pade approximation of a delay: (1 - s T/2) / (1 + s T/2)."""
    if delay <= 0:
        return _block(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[1.0]])
    return _block([[-2.0 / delay]], [[1.0]], [[4.0 / delay]], [[-1.0]])


def _gain(k):
    k = np.atleast_2d(np.asarray(k, float))
    return _block(np.zeros((0, 0)), np.zeros((0, k.shape[1])), np.zeros((k.shape[0], 0)), k)


def _connect(blocks: dict, inputs: dict, ext_in: list, ext_out: list):
    """Interconnect state-space blocks.

    ``blocks``: name -> (A, B, C, D) with inputs/outputs addressed as (name, index).
    ``inputs``: (name, index) -> list of (coef, source) where source is (name, index)
    of a block output or ("ext", k) of an external input. Unlisted block inputs are 0.
    Returns (A, B, C, D) from the external inputs to ``ext_out`` [(name, index), ...].
    """
    names = list(blocks)
    xo, uo, yo = {}, {}, {}
    nx = nu = ny = 0
    for nm in names:
        a, b, c, d = blocks[nm]
        xo[nm], uo[nm], yo[nm] = nx, nu, ny
        nx += a.shape[0]
        nu += d.shape[1]
        ny += d.shape[0]
    A = np.zeros((nx, nx))
    B = np.zeros((nx, nu))
    C = np.zeros((ny, nx))
    D = np.zeros((ny, nu))
    for nm in names:
        a, b, c, d = blocks[nm]
        i, j, k = xo[nm], uo[nm], yo[nm]
        A[i:i + a.shape[0], i:i + a.shape[0]] = a
        B[i:i + b.shape[0], j:j + b.shape[1]] = b
        C[k:k + c.shape[0], i:i + c.shape[1]] = c
        D[k:k + d.shape[0], j:j + d.shape[1]] = d
    ne = len(ext_in)
    K = np.zeros((nu, ny))
    E = np.zeros((nu, ne))
    for (nm, idx), srcs in inputs.items():
        row = uo[nm] + idx
        for coef, (sn, si) in srcs:
            if sn == "ext":
                E[row, si] += coef
            else:
                K[row, yo[sn] + si] += coef
    # y = C x + D (K y + E r)  ->  y = S (C x + D E r),  S = (I - D K)^-1
    S = np.linalg.inv(np.eye(ny) - D @ K)
    Cy = S @ C
    Dy = S @ D @ E
    Af = A + B @ K @ Cy
    Bf = B @ (K @ Dy + E)
    sel = [yo[nm] + idx for nm, idx in ext_out]
    return Af, Bf, Cy[sel], Dy[sel]


def _modal(sys):
    """Modal form of a SISO (A, B, C, D): poles, residue factors and feedthrough."""
    a, b, c, d = sys
    lam, v = np.linalg.eig(a)
    # elementwise sums, not BLAS: tiny complex matrix-vector products are slow under
    # OpenBLAS threading on a busy machine
    cv = np.einsum("j,jk->k", c[0].astype(complex), v)
    return lam, cv * np.linalg.solve(v, b[:, :1])[:, 0], d[0, 0]


def _freq_modal(mod, w):
    """Frequency response at ``w`` [rad/s] of a modal form from :func:`_modal`."""
    lam, r, d = mod
    return (r[None, :] / (1j * np.asarray(w)[:, None] - lam[None, :])).sum(axis=1) + d


def _freq(sys, w):
    """Frequency response of a SISO (A, B, C, D) at frequencies ``w`` [rad/s]."""
    if sys[0].shape[0] == 0:
        return np.full(np.shape(w), sys[3][0, 0], dtype=complex)
    return _freq_modal(_modal(sys), w)


def _step(sys, t_end, npts=400, mod=None):
    """Unit step response of a SISO (A, B, C, D) from its modal form (stable systems)."""
    lam, r, d = _modal(sys) if mod is None else mod
    t = np.linspace(0.0, t_end, npts)
    with np.errstate(over="ignore", invalid="ignore"):
        e = np.where(np.abs(lam) > 1e-12, np.expm1(np.outer(t, lam)) / np.where(
            np.abs(lam) > 1e-12, lam, 1.0), t[:, None])
    return t, np.einsum("ij,j->i", e, r).real + d


_W_BW = np.logspace(-3, 6, 1400)


def _bandwidth(sys, mod=None):
    """First frequency [rad/s] where |T| falls 3 dB below its DC gain."""
    mod = _modal(sys) if mod is None else mod
    dc = abs(_freq_modal(mod, np.array([0.0]))[0])
    w = _W_BW
    mag = np.abs(_freq_modal(mod, w))
    below = np.nonzero(mag < dc / np.sqrt(2))[0]
    if not below.size:
        return np.inf
    k = below[0]
    if k == 0:
        return float(w[0])
    lo, hi = np.log10(mag[k - 1]), np.log10(mag[k])
    f = (lo - np.log10(dc / np.sqrt(2))) / (lo - hi)
    return float(10 ** (np.log10(w[k - 1]) + f * (np.log10(w[k]) - np.log10(w[k - 1]))))


#: Frequencies [rad/s] of the sampled loops of :func:`_margins` (large state spaces).
_W_FRD = np.logspace(-3, 6, 1800)

#: State-space size up to which :func:`_margins` hands python-control the state space
#: itself (it forms the loop's polynomials, which are ill-conditioned for large loops).
_MAX_SS_STATES = 12


def _phase_distance(phase_deg):
    """Phase margin at a gain crossing of phase ``phase_deg`` [deg]: the least phase
    change that puts the loop on -1, 180 - |phase wrapped to [-180, 180)| (a crossing near
    L = +1 is 180 deg from -1, not -180)."""
    return 180.0 - np.abs(np.remainder(np.asarray(phase_deg) + 180.0, 360.0) - 180.0)


def _sampled_margins(lw, w):
    """(gm_db, pm_deg, wgc) of a loop sampled at ``w``: the least phase margin over the
    gain crossings (linear interpolation in log frequency) and the least -20 log10 |L|
    over the phase crossings, as control.stability_margins reports them."""
    mag = np.log(np.abs(lw))
    k = np.nonzero((mag[:-1] > 0) != (mag[1:] > 0))[0]
    pm, wgc = np.inf, np.nan
    if k.size:
        f = mag[k] / (mag[k] - mag[k + 1])
        lg = np.log(w[k]) + f * (np.log(w[k + 1]) - np.log(w[k]))
        ph = np.unwrap(np.angle(lw))
        phc = ph[k] + f * (ph[k + 1] - ph[k])
        pms = _phase_distance(np.rad2deg(phc))
        q = int(np.argmin(pms))
        pm, wgc = float(pms[q]), float(np.exp(lg[q]))
    up = lw.imag > 0
    k = np.nonzero((up[:-1] != up[1:]) & (lw.real[:-1] < 0))[0]
    gm = np.inf
    if k.size:
        f = lw.imag[k] / (lw.imag[k] - lw.imag[k + 1])
        re = lw.real[k] + f * (lw.real[k + 1] - lw.real[k])
        gm = float(np.min(-20 * np.log10(np.abs(re))))
    return gm, pm, wgc


def _margins(loop):
    """(gm_db, pm_deg, wgc) of a SISO loop (A, B, C, D): from control.stability_margins
    of the state space for small loops, from the loop's frequency response (modal form)
    on :data:`_W_FRD` for large ones such as the coupled spine's (the two agree on small
    loops, ``tests/test_gains_coupled.py``)."""
    if loop[0].shape[0] > _MAX_SS_STATES:
        return _sampled_margins(_freq(loop, _W_FRD), _W_FRD)
    sys = control.ss(*loop)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        gm, pm, _, _, wgc, _ = control.stability_margins(sys)
    gm_db = 20 * np.log10(gm) if np.isfinite(gm) and gm > 0 else np.inf
    return float(gm_db), float(pm), float(wgc)


def _step_info(closed, t_end, mod=None):
    mod = _modal(closed) if mod is None else mod
    t, y = _step(closed, t_end, mod=mod)
    if not np.all(np.isfinite(y)):
        return {"RiseTime": np.nan, "SettlingTime": np.nan, "Overshoot": np.nan}
    yf = float(_freq_modal(mod, np.array([0.0]))[0].real)
    try:
        info = control.step_info(y, t, final_output=yf)
    except (IndexError, ValueError):  # the response never reaches the 90 % level in t
        return {"RiseTime": np.nan, "SettlingTime": np.nan, "Overshoot": np.nan}
    return {k: float(v) for k, v in info.items()}


def _series(first, second):
    """second(first(u)) of two SISO blocks."""
    return _connect({"a": first, "b": second}, {("a", 0): [(1.0, ("ext", 0))],
                                                ("b", 0): [(1.0, ("a", 0))]},
                    ["u"], [("b", 0)])


def _feedback(loop):
    """Unity negative feedback r -> y around a SISO loop y = L(r - y)."""
    return _connect({"L": loop}, {("L", 0): [(1.0, ("ext", 0)), (-1.0, ("L", 0))]},
                    ["r"], [("L", 0)])


def _grid_margins(lw, absolute: bool = False):
    """Smallest phase margin over all gain crossings [deg] and gain margin [dB] of loops
    sampled on a frequency grid along the last axis. The gain margin is the least
    -20 log10 |L| over the phase crossings, or with ``absolute`` the least
    |20 log10 |L||: the gain change in either direction that reaches -1."""
    shape = lw.shape[:-1]
    lw = lw.reshape(-1, lw.shape[-1])
    big = np.abs(lw) > 1.0
    r, c = np.nonzero(big[:, :-1] != big[:, 1:])
    pm = np.full(lw.shape[0], np.inf)
    np.minimum.at(pm, r, _phase_distance(np.angle(lw[r, c], deg=True)))
    up = lw.imag > 0
    r, c = np.nonzero((up[:, :-1] != up[:, 1:]) & (lw.real[:, :-1] < 0))
    gm = np.full(lw.shape[0], np.inf)
    db = -20 * np.log10(np.abs(lw[r, c]))
    np.minimum.at(gm, r, np.abs(db) if absolute else db)
    return pm.reshape(shape), gm.reshape(shape)
