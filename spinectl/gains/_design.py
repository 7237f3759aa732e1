"""Inner and outer PI designs of one joint on its loop model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import linearize as lz
from ..errors import DomainError
from ..lookup import TorqueTable
from ..params import SpineParams
from ._loops import LoopModel, loop_model
from ._ss import (
    _bandwidth,
    _feedback,
    _freq_modal,
    _margins,
    _modal,
    _pade,
    _phase_distance,
    _pi,
    _series,
    _step_info,
)
from ._targets import GainTargets


@dataclass(frozen=True)
class PIDesign:
    """One PI loop design and its check on the linear model (python-control numbers).

    Attributes
    ----------
    loop : str
        "current", "torque" (inner loops) or "position".
    kp, ki : float
        Gains (units: see :class:`spinectl.controllers.PIGains`).
    target_crossover_radps, target_phase_margin_deg : float
        What was asked.
    crossover_radps, phase_margin_deg, gain_margin_db : float
        From ``control.stability_margins`` of the loop transfer function (the smallest
        phase margin over all gain crossings, and its crossing).
    bandwidth_radps : float
        Closed-loop -3 dB bandwidth of reference -> output.
    stable : bool
        All closed-loop poles in the open left half plane.
    step : dict
        ``control.step_info`` of the linear closed loop (unit reference step).
    met : bool
        Targets met within tolerance (crossover within 5 %, margins at least the targets).
    note : str
        Why a target was not met, or what was changed.
    """

    loop: str
    kp: float
    ki: float
    target_crossover_radps: float
    target_phase_margin_deg: float
    crossover_radps: float
    phase_margin_deg: float
    gain_margin_db: float
    bandwidth_radps: float
    stable: bool
    step: dict
    met: bool
    note: str = ""

    def __str__(self):
        s = self.step
        flag = "met" if self.met else "NOT met"
        txt = (f"{self.loop} PI: kp={self.kp:.5g} ki={self.ki:.5g}; crossover "
               f"{self.crossover_radps:.4g} rad/s (target {self.target_crossover_radps:.4g}), "
               f"phase margin {self.phase_margin_deg:.1f} deg (target "
               f"{self.target_phase_margin_deg:.1f}), gain margin {self.gain_margin_db:.1f} dB, "
               f"bandwidth {self.bandwidth_radps:.4g} rad/s, rise {s.get('RiseTime', np.nan):.3g}"
               f" s, settling {s.get('SettlingTime', np.nan):.3g} s, overshoot "
               f"{s.get('Overshoot', np.nan):.1f} %; targets {flag}")
        return txt + (f" ({self.note})" if self.note else "")

    __repr__ = __str__



_INNER_CHECKS: dict = {}


def _inner_check(wb0: float, delay: float, pm_min: float):
    """Margins, bandwidth and step of the normalised inner loop w_bw / s times the delay
    (the same at every operating point once the PI zero cancels the coil pole)."""
    key = (wb0, delay, pm_min)
    if key not in _INNER_CHECKS:
        wb, note = wb0, ""
        for _ in range(60):
            # kp (s + a) / s * b / (s + a) = w_bw / s once ki = kp a and kp = w_bw / b
            loop = _series(_pi(0.0, wb), _pade(delay))
            gm, pm, wgc = _margins(loop)
            if pm >= pm_min or wb < 1e-3 * wb0:
                break
            wb *= 0.95
            note = (f"bandwidth lowered to {wb:.4g} rad/s to keep the phase margin >= "
                    f"{pm_min:g} deg")
        closed = _feedback(loop)
        stable = bool(np.all(np.linalg.eigvals(closed[0]).real < 0))
        _INNER_CHECKS[key] = (wb, gm, pm, wgc, _bandwidth(closed), stable,
                              _step_info(closed, 10.0 / wb), note)
    return _INNER_CHECKS[key]


def design_inner(lm: LoopModel, targets: GainTargets) -> PIDesign:
    """Inner PI (current or torque loop) from the bandwidth target.

    The PI zero cancels the coil pole R/L of the plant b / (s + a) and kp = w_bw / b
    makes the loop w_bw / s (times the sampling delay): crossover = bandwidth target.
    If the delay leaves less than the least phase margin, the bandwidth is lowered
    until it does and the design says so. The loop is then the same at every
    operating point, so its python-control check is computed once and reused.

    Parameters
    ----------
    lm : LoopModel
        The joint's loop model at the operating point.
    targets : GainTargets
        Inner bandwidth [rad/s] and phase-margin [deg] targets, sampling delay.

    Returns
    -------
    PIDesign
    """
    a, b = lm.inner_plant
    if not (b > 0 and a > 0):
        raise DomainError(f"gains: joint {lm.plant.joint + 1}: inner plant has no positive "
                          f"gain (b = {b:.3g}, a = {a:.3g}) at "
                          f"{np.rad2deg(lm.plant.theta_rad):.3f} deg")
    wb, gm, pm, wgc, bw, stable, step, note = _inner_check(
        targets.inner_bandwidth_radps, lm.delay_samples * lm.inner_dt_s,
        targets.inner_phase_margin_deg)
    kp, ki = wb / b, wb * a / b
    met = (stable and pm >= targets.inner_phase_margin_deg - 1e-6
           and abs(wgc - targets.inner_bandwidth_radps) <= 0.05 * targets.inner_bandwidth_radps)
    return PIDesign(lm.arch, kp, ki, targets.inner_bandwidth_radps,
                    targets.inner_phase_margin_deg, wgc, pm, gm, bw, stable, dict(step), met,
                    note)


_W = np.logspace(-2, 5, 700)
_WC_FACTORS = np.concatenate([[1.0], np.geomspace(0.93, 0.05, 41), np.geomspace(1.1, 20, 30)])


def _symdiff(kind_a, s_a, kind_b, s_b, n):
    """Positions in 0..n-1 that belong to exactly one of two sets A, B, each a suffix
    [s, n) (kind 0) or a prefix [0, s) (kind 1): as two intervals [lo1, hi1), [lo2, hi2)."""
    mn, mx = np.minimum(s_a, s_b), np.maximum(s_a, s_b)
    same = kind_a == kind_b
    return (np.where(same, mn, 0), np.where(same, mx, mn),
            np.where(same, 0, mx), np.where(same, 0, n))


def _expand(lo, hi):
    """(interval index, position) of every position of the intervals [lo, hi)."""
    n = np.maximum(hi - lo, 0).ravel()
    grp = np.repeat(np.arange(n.size), n)
    start = np.repeat(lo.ravel() - (np.cumsum(n) - n), n)
    return grp, start + np.arange(grp.size)


def _crossings(kind, split, perm):
    """(candidate, sample c) of every change of a candidate's set membership between
    samples c and c + 1, given per group g and sample the set of sorted positions
    (``kind``, ``split`` of shape (G, nw); see :func:`_symdiff`) and per group the sort
    permutation ``perm`` (G, n) of the candidates."""
    n = perm.shape[1]
    nw = kind.shape[1]
    lo1, hi1, lo2, hi2 = _symdiff(kind[:, :-1], split[:, :-1], kind[:, 1:], split[:, 1:], n)
    out_k, out_c = [], []
    for lo, hi in ((lo1, hi1), (lo2, hi2)):
        grp, pos = _expand(lo, hi)
        row, c = np.divmod(grp, nw - 1)
        out_k.append(perm[row, pos])
        out_c.append(c)
    return np.concatenate(out_k), np.concatenate(out_c)


def _pi_family_margins(wcs, tz, kp, ki, pc2, pw):
    """:func:`_grid_margins` of the loops L = (kp + ki / (j w)) P(j w), P sampled on ``_W``
    (``pw``), for the PI family of :func:`design_outer`: per crossover w_c (row) the
    lags tan(phi) = ``tz`` with kp = 1 / (|P(j w_c)| sqrt(1 + tz^2)), ki = kp w_c tz
    (``pc2`` = |P(j w_c)|^2). The same crossings as on the whole grid, found without
    forming every loop:

    * |L|^2 = |P|^2 (w^2 + w_c^2 t) / (|P_c|^2 w^2 (1 + t)) with t = tz^2, so |L| > 1
      reads t a > b with a = |P|^2 w_c^2 - |P_c|^2 w^2, b = w^2 (|P_c|^2 - |P|^2): at
      each sample the candidates with |L| > 1 are a prefix or a suffix of the row
      sorted by t;
    * Im L = kp (Im P - w_z Re P / w) with w_z = ki / kp = w_c tz, so Im L > 0 reads
      w_z Re P < w Im P: a prefix or a suffix of all candidates sorted by w_z.

    The loop is formed only at the crossing samples, as :func:`_grid_margins` does.
    Returns (pm [deg], gm [dB]) shaped like ``tz``.
    """
    rows, n = tz.shape
    w2 = _W * _W
    p2 = pw.real * pw.real + pw.imag * pw.imag
    kp = kp.ravel()
    ki = ki.ravel()
    # gain crossings, per row
    t = tz * tz
    perm = np.argsort(t, axis=1, kind="stable")
    ts = np.take_along_axis(t, perm, axis=1)
    a = p2[None, :] * (wcs * wcs)[:, None] - pc2[:, None] * w2[None, :]
    b = w2[None, :] * (pc2[:, None] - p2[None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        th = b / a
    split = np.empty(a.shape, dtype=np.intp)
    for r in range(rows):
        split[r] = np.where(a[r] > 0, np.searchsorted(ts[r], th[r], "right"),
                            np.searchsorted(ts[r], th[r], "left"))
    kind = (a < 0).astype(np.int8)  # t > th: suffix; t < th: prefix
    zero = a == 0
    split[zero] = np.where(b[zero] < 0, 0, n)  # 0 > b: every candidate
    kind[zero] = 0
    k, c = _crossings(kind, split, perm + n * np.arange(rows)[:, None])
    lw = (kp[k] + ki[k] / (1j * _W[c])) * pw[c]
    pm = np.full(kp.size, np.inf)
    np.minimum.at(pm, k, _phase_distance(np.angle(lw, deg=True)))
    # phase crossings, all candidates at once
    wz = (wcs[:, None] * tz).ravel()
    perm = np.argsort(wz, kind="stable")
    wzs = wz[perm]
    with np.errstate(divide="ignore", invalid="ignore"):
        g = _W * pw.imag / pw.real
    re = pw.real
    split = np.where(re > 0, np.searchsorted(wzs, g, "left"), np.searchsorted(wzs, g, "right"))
    kind = (re > 0).astype(np.int8)  # w_z < g: prefix; w_z > g: suffix
    zero = re == 0
    split[zero] = np.where(pw.imag[zero] > 0, 0, wz.size)
    kind[zero] = 0
    k, c = _crossings(kind[None], split[None], perm[None])
    lw = (kp[k] + ki[k] / (1j * _W[c])) * pw[c]
    neg = lw.real < 0
    gm = np.full(kp.size, np.inf)
    np.minimum.at(gm, k[neg], -20 * np.log10(np.abs(lw[neg])))
    return pm.reshape(tz.shape), gm.reshape(tz.shape)


def _closed_poles(plant, kp, ki):
    """Closed-loop poles of the outer loop for arrays of PI gains (batched)."""
    a, b, c, d = plant
    n = a.shape[0]
    kp = np.asarray(kp, float).ravel()
    ki = np.asarray(ki, float).ravel()
    m = np.zeros((kp.size, n + 1, n + 1))
    m[:, :n, :n] = a[None] - kp[:, None, None] * np.outer(b[:, 0], c[0])[None]
    m[:, :n, n] = ki[:, None] * b[None, :, 0]
    m[:, n, :n] = -c[0]
    return np.linalg.eigvals(m)


def _first_stable(plant, kp, ki, first: int = 2) -> int | None:
    """Index of the first (kp[k], ki[k]) whose outer loop is stable, or None. Checked in
    growing batches from the front, so a stable candidate early on costs few eigenvalue
    problems."""
    k0, size = 0, first
    while k0 < kp.size:
        sel = slice(k0, k0 + size)
        stable = np.all(_closed_poles(plant, kp[sel], ki[sel]).real < 0, axis=1)
        if stable.any():
            return k0 + int(np.argmax(stable))
        k0 += size
        size *= 4
    return None


#: Rows (crossover candidates, in preference order) searched at once: most designs meet
#: the targets at the first one.
_ROW_BLOCKS = (1, 6, 18, 42, _WC_FACTORS.size)


def design_outer(lm: LoopModel, inner: PIDesign, targets: GainTargets,
                 crossover_radps: float | None = None, plant=None) -> PIDesign:
    """Outer position PI for a crossover and phase-margin target on the plant with the
    inner loop closed.

    At the crossover w_c the PI adds the phase lag phi = atan(w_z / w_c) (w_z = ki/kp)
    that leaves exactly the target phase margin, or more lag (up to
    ``max_integral_lag_deg``) while another gain crossing, e.g. at the joint's
    resonance, has too little margin; kp gives |L(j w_c)| = 1. If no such PI exists at
    w_c, the crossover is moved (lower first, then higher) to the nearest one where it
    does; failing that, the design with the best phase margin among the stabilising
    ones is returned and reported as not meeting the targets.

    ``plant`` replaces the loop model's own plant tau* -> theta (with the inner loop and
    the outer delay): :func:`spinectl.gains.outer_plant_coupled` gives it inside the
    whole spine with every other joint's loops closed.

    Parameters
    ----------
    lm : LoopModel
        The joint's loop model at the operating point.
    inner : PIDesign
        The inner loop's design (closed inside the plant).
    targets : GainTargets
        Phase-margin [deg], gain-margin [dB] and integral-lag [deg] targets.
    crossover_radps : float, optional
        Crossover target [rad/s] (default the joint's ``outer_crossover_radps``).
    plant : tuple of ndarray, optional
        (A, B, C, D) of tau* [N m] -> theta [rad] to design on instead of the loop model's.

    Returns
    -------
    PIDesign
    """
    wc_t = float(crossover_radps or targets.outer_crossover_radps[lm.plant.joint])
    pm_t = targets.outer_phase_margin_deg
    gm_t = targets.outer_gain_margin_db
    max_lag = targets.max_integral_lag_deg
    inner_g = (inner.kp, inner.ki)
    plant = lm.outer_plant(inner_g) if plant is None else plant
    if plant[3].size and abs(plant[3][0, 0]) > 1e-9:
        raise AssertionError("outer plant must be strictly proper")
    mod = _modal(plant)
    pw = _freq_modal(mod, _W)
    ph_unwrapped = np.rad2deg(np.unwrap(np.angle(pw)))
    lo = np.linspace(0.0, 1.0, 8, endpoint=False)
    hi = np.linspace(0.0, 1.0, 16)

    # candidates: one row of PI lags per crossover (preference: crossover order, then
    # least lag); the first hi.size lags leave at least the target margin at w_c
    wcs = wc_t * _WC_FACTORS
    p_c = _freq_modal(mod, wcs)
    ph_c = np.interp(np.log(wcs), np.log(_W), ph_unwrapped)
    first = np.clip(180.0 + ph_c - pm_t, 0.5, max_lag)  # lag that leaves exactly pm_t
    lags = np.concatenate([first[:, None] + (max_lag - first)[:, None] * hi[None],
                           0.5 + (first[:, None] - 0.5) * lo[None]], axis=1)
    tz = np.tan(np.deg2rad(lags))
    kp_all = 1.0 / (np.abs(p_c)[:, None] * np.hypot(1.0, tz))
    ki_all = kp_all * wcs[:, None] * tz
    pc2 = p_c.real * p_c.real + p_c.imag * p_c.imag
    pm_all = np.empty(kp_all.shape)

    found = None
    r0 = 0
    for r1 in _ROW_BLOCKS:
        kp, ki = kp_all[r0:r1], ki_all[r0:r1]
        pm, gm = _pi_family_margins(wcs[r0:r1], tz[r0:r1], kp, ki, pc2[r0:r1], pw)
        pm_all[r0:r1] = pm
        ok = (pm[:, :hi.size] >= pm_t - 0.5) & (gm[:, :hi.size] >= gm_t)
        rows, cols = np.nonzero(ok)
        if rows.size:
            k = _first_stable(plant, kp[rows, cols], ki[rows, cols])
            if k is not None:
                found = (kp[rows[k], cols[k]], ki[rows[k], cols[k]], wcs[r0 + rows[k]])
                break
        r0 = r1
    best = None
    if found is None:  # every candidate, for the best-effort design
        pm, kp, ki = pm_all.ravel(), kp_all.ravel(), ki_all.ravel()
        wc_rep = np.repeat(wcs, kp_all.shape[1])
        order = np.argsort(-pm)
        k = _first_stable(plant, kp[order], ki[order], first=8)
        if k is not None:
            k = order[k]
            best = (pm[k], kp[k], ki[k], wc_rep[k])
    note = ""
    if found is not None:
        kp, ki, wc = found
        if abs(wc - wc_t) > 1e-9 * wc_t:
            note = (f"crossover moved to {wc:.4g} rad/s: at {wc_t:.4g} rad/s no PI gives "
                    f"{pm_t:g} deg at every gain crossing and {gm_t:g} dB gain margin")
    elif best is not None:
        _, kp, ki, wc = best
    else:
        raise DomainError(f"gains: joint {lm.plant.joint + 1} at "
                          f"{np.rad2deg(lm.plant.theta_rad):.3f} deg: no PI position "
                          "controller found that stabilises the linear model")
    return _check_outer(lm, plant, mod, float(kp), float(ki), float(wc), wc_t,
                        found is not None, note, targets)


def check_outer(lm: LoopModel, plant, kp: float, ki: float, wc_t: float, note: str,
                targets: GainTargets) -> PIDesign:
    """The report of given position gains (kp, ki) on ``plant`` (tau* -> theta, SISO
    (A, B, C, D)), as :func:`design_outer` gives it for its own gains."""
    return _check_outer(lm, plant, _modal(plant), kp, ki, wc_t, wc_t, True, note, targets)


def _check_outer(lm, plant, plant_mod, kp, ki, wc, wc_t, found, note, targets):
    """The outer design's report: python-control margins of the loop, closed-loop poles,
    bandwidth and step response of the linear cascade."""
    pm_t = targets.outer_phase_margin_deg
    gm_t = targets.outer_gain_margin_db
    loop = _series(_pi(kp, ki), plant)
    gm, pm, wgc = _margins(loop)
    cl1 = _feedback(loop)  # theta* -> theta
    mod = _modal(cl1)
    poles = mod[0]
    stable = bool(np.all(poles.real < 0))
    if not found:
        note = (f"targets cannot be met with a PI (the plant the {lm.arch} cascade sees is "
                + ("open-loop unstable" if np.max(plant_mod[0].real) > 0
                   else "too lightly damped")
                + f"); best: phase margin {pm:.1f} deg, gain margin {gm:.1f} dB at "
                f"{wgc:.4g} rad/s")
    slow = float(np.min(np.abs(poles.real))) if poles.size else 1.0
    t_end = float(np.clip(8.0 / max(slow, 1e-9), 20.0 / wc, 400.0 / wc))
    step = _step_info(cl1, t_end, mod) if stable else {
        "RiseTime": np.nan, "SettlingTime": np.nan, "Overshoot": np.nan}
    met = bool(found and stable and pm >= pm_t - 0.5 and gm >= gm_t - 1e-9
               and abs(wgc - wc_t) <= 0.05 * wc_t)
    return PIDesign("position", kp, ki, wc_t, pm_t, wgc, pm, gm, _bandwidth(cl1, mod),
                    stable, step, met, note)


def design(model, op: lz.OperatingPoint, joint: int, arch: str = "current",
           targets: GainTargets | None = None, table: TorqueTable | None = None,
           params: SpineParams | None = None) -> tuple[PIDesign, PIDesign]:
    """(outer, inner) PI designs of one joint at one operating point.

    Parameters
    ----------
    model : Spine or SpineParams
    op : OperatingPoint
        From :func:`spinectl.linearize.trim`.
    joint : int
        0-based joint index.
    arch : {"current", "torque"}
    targets : GainTargets, optional
        Default: the ``[gains]`` table of the parameters.
    table : TorqueTable, optional
        The controllers' eq-20 table (default eq 19 at 1 A over the joint range).
    params : SpineParams, optional
        Parameters, when ``model`` does not carry them.

    Returns
    -------
    (PIDesign, PIDesign)
    """
    model = lz._as_model(model)
    par = params or model.params
    targets = targets or GainTargets.from_params(par)
    lm = loop_model(model, op, joint, arch, targets, table, par)
    inner = design_inner(lm, targets)
    return design_outer(lm, inner, targets), inner
