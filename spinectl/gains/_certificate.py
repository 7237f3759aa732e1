"""Certificate of a gain schedule on the coupled spine.

At an operating point every joint's cascade is closed at its scheduled gains around the
whole linearised spine (:mod:`spinectl.gains._coupled`) and checked:

* closed-loop poles: all in the open left half plane, and the least damping ratio of
  the oscillatory ones (the chain's sway modes are the lightly damped ones);
* loop at a time: each joint's position loop (broken at tau*) and inner loop (broken at
  the duty), every other loop closed: phase margin (the least over all gain crossings)
  and gain margin (the least gain change, up or down, that reaches -1 at a phase
  crossing). From the transfer matrix L of all 2N loops broken at once,
  the loop k transfer with the others closed is 1 / [(I + L)^-1]_kk - 1;
* the multivariable disk margin (skew 0, one complex perturbation per position loop,
  simultaneously) of the position loops with the inner loops closed, from
  ``control.disk_margins``. ``control.disk_margins`` bounds mu at each frequency with
  SLICOT's AB13MD; it is called at the frequencies where the unstructured bound
  1 / sigma_max(S - I/2) <= disk margin could be smallest, in that order, until the
  bound at every remaining frequency is above the least margin found (so the result is
  the grid minimum).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np
from threadpoolctl import threadpool_limits

from ._coupled import CoupledPoint, blocks, broken_loops
from ._ss import _connect, _grid_margins
from ._targets import GainTargets

#: Decorator: the wrapped design or certificate runs with one BLAS thread. Its matrices
#: are small (tens of states, hundreds of frequencies), where BLAS threads cost more
#: than they give: a (10 x 40) by (40 x 480) complex product takes 0.6 ms on one thread
#: and 30 ms on two threads of a 2-core machine with another process busy.
serial_blas = threadpool_limits.wrap(limits=1, user_api="blas")

#: Frequency grid of the certificate [rad/s]: the sway modes (~1 Hz) to past the
#: inner loops' phase crossings (the Pade poles of the inner delay sit at 4e4 rad/s).
W_CERT = np.logspace(-1, 5, 480)


@dataclass(frozen=True)
class Requirements:
    """What a certified point must show (the ``[gains]`` targets, see :class:`GainTargets`).

    Attributes
    ----------
    min_damping : float
        Least damping ratio of every oscillatory closed-loop pole.
    phase_margin_deg, gain_margin_db : float
        Least loop-at-a-time margins of every loop [deg, dB].
    disk_margin : float
        Least multivariable disk margin (skew 0) of the position loops.
    min_decay_per_s : float
        Least decay rate -Re of the slowest closed-loop pole [1/s].
    max_gains : tuple of float
        Ceilings of the position gains (kp [N m/rad], ki [N m/(rad s)], kd [N m s/rad]).

    Examples
    --------
    >>> Requirements(0.05, 30.0, 6.0, 0.3, 0.5).min_decay_per_s
    0.5
    """

    min_damping: float
    phase_margin_deg: float
    gain_margin_db: float
    disk_margin: float
    min_decay_per_s: float = 0.0
    max_gains: tuple = (np.inf, np.inf, np.inf)

    @classmethod
    def from_targets(cls, t: GainTargets, rate: bool = False) -> Requirements:
        """The certificate requirements of a ``[gains]`` table.

        Parameters
        ----------
        t : GainTargets
            The design targets (their ``cert_*`` fields and gain ceilings).
        rate : bool
            For a PIDF schedule (its own decay floor).

        Returns
        -------
        Requirements
        """
        return cls(t.cert_min_damping, t.cert_phase_margin_deg, t.cert_gain_margin_db,
                   t.cert_disk_margin,
                   t.pid_cert_min_decay_per_s if rate else t.cert_min_decay_per_s,
                   (t.max_position_kp_Nm_per_rad, t.max_position_ki_Nm_per_rads,
                    t.max_position_kd_Nms_per_rad))


@dataclass(frozen=True)
class PointCertificate:
    """The checks of one operating point with every joint's cascade closed.

    Attributes
    ----------
    stable : bool
        Every closed-loop pole in the open left half plane.
    max_real : float
        Largest real part of the closed-loop poles [1/s].
    min_damping : float
        Least damping ratio of the oscillatory poles (``inf`` if none).
    damping_hz : float
        Frequency of that pole [Hz].
    outer_pm_deg, outer_gm_db, inner_pm_deg, inner_gm_db : ndarray (N,)
        Loop-at-a-time margins per joint (every other loop closed).
    disk_margin : float
        Multivariable disk margin of the position loops (skew 0).
    disk_hz : float
        Frequency where it is least [Hz].
    failures : tuple of str
        The requirements not met (empty: certified).
    slack : float
        The least of the figures over their requirements, minus 1 (>= 0 when every
        requirement is met; -1 - max_real when unstable): how far from passing.
    """

    stable: bool
    max_real: float
    min_damping: float
    damping_hz: float
    outer_pm_deg: np.ndarray = field(repr=False)
    outer_gm_db: np.ndarray = field(repr=False)
    inner_pm_deg: np.ndarray = field(repr=False)
    inner_gm_db: np.ndarray = field(repr=False)
    disk_margin: float
    disk_hz: float
    failures: tuple = ()

    slack: float = 0.0

    @property
    def passed(self) -> bool:
        """All requirements met."""
        return not self.failures

    def __str__(self):
        verdict = "certified" if self.passed else "NOT certified: " + "; ".join(self.failures)
        return (f"{'stable' if self.stable else 'UNSTABLE'} (max Re {self.max_real:.3g} 1/s), "
                f"least damping {self.min_damping:.3f} at {self.damping_hz:.3g} Hz, outer PM >= "
                f"{np.min(self.outer_pm_deg):.1f} deg, GM >= {np.min(self.outer_gm_db):.1f} dB, "
                f"inner PM >= {np.min(self.inner_pm_deg):.1f} deg, GM >= "
                f"{np.min(self.inner_gm_db):.1f} dB, disk margin {self.disk_margin:.3f}; "
                f"{verdict}")


def damping(poles) -> tuple[float, float]:
    """(least damping ratio, its frequency [Hz]) of the oscillatory poles."""
    osc = poles[np.abs(poles.imag) > 1e-9 * np.maximum(1.0, np.abs(poles))]
    if not osc.size:
        return np.inf, np.nan
    z = -osc.real / np.abs(osc)
    k = int(np.argmin(z))
    return float(z[k]), float(abs(osc[k].imag) / (2 * np.pi))


def _scaled_bound(m):
    """An upper bound of mu(M) with one complex scalar block per channel, at each frequency:
    sigma_max(D M D^-1) with the Perron scaling of |M| (mu <= sigma_max(D M D^-1) for
    every diagonal D > 0). ``m`` (nw, n, n)."""
    am = np.abs(m) + 1e-300
    x = np.ones(m.shape[:2])
    y = np.ones(m.shape[:2])
    for _ in range(12):  # Perron vectors of |M| and |M|^T by power iteration
        x = np.einsum("wij,wj->wi", am, x)
        x /= x.sum(axis=1, keepdims=True)
        y = np.einsum("wji,wj->wi", am, y)
        y /= y.sum(axis=1, keepdims=True)
    d = np.sqrt(y / x)
    ms = d[:, :, None] * m / d[:, None, :]
    return np.linalg.svd(ms, compute_uv=False)[:, 0]


def _disk_margin(cp: CoupledPoint, outer, inner, s_oo, exact: bool = True):
    """(disk margin, frequency [rad/s]) of the position loops with the inner loops
    closed; ``s_oo`` (nw, N, N) is their sensitivity (I + L_o)^-1 on :data:`W_CERT`.
    Not ``exact``: the least of the lower bounds 1 / sigma_max(D (S - I/2) D^-1)."""
    n = cp.n
    m = s_oo - 0.5 * np.eye(n)[None]
    # sigma_max(M) per frequency, from the eigenvalues of M^H M (<= disk margin)
    bound = 1.0 / np.sqrt(np.linalg.eigvalsh(np.conj(np.swapaxes(m, 1, 2)) @ m)[:, -1])
    near = np.nonzero(bound < 2.0 * bound.min())[0]  # the Perron-scaled bound there
    bound[near] = 1.0 / _scaled_bound(m[near])
    order = np.argsort(bound)
    if not exact:
        return float(bound[order[0]]), float(W_CERT[order[0]])
    blk, conn, ext, src = blocks(cp, outer, inner, open_outer=range(n))
    a, b, c, d = _connect(blk, conn, ext, src)
    loop = control.ss(a, b[:, 2 * n:], -c, -d[:, 2 * n:])
    best, w_best = np.inf, np.nan
    k, size = 0, 2
    while k < order.size and bound[order[k]] < best:
        sel = order[k:k + size]
        dm = control.disk_margins(loop, W_CERT[sel], skew=0.0, returnall=True)[0]
        j = int(np.argmin(dm))
        if dm[j] < best:
            best, w_best = float(dm[j]), float(W_CERT[sel][j])
        k += size
        size *= 2
    return best, w_best


def certify(cp: CoupledPoint, outer, inner, req: Requirements,
            exact_disk: bool = True) -> PointCertificate:
    """Certificate of one operating point with every joint at the given gains.

    Parameters
    ----------
    cp : CoupledPoint
    outer, inner : array_like (2, N)
        (kp, ki) per joint of the position and inner loops; ``outer`` (3, N) adds kd
        (PIDF).
    req : Requirements
    exact_disk : bool
        False: the disk margin is its scaled lower bound (no ``control.disk_margins``
        call; a point that passes with the bound passes with the exact margin). The
        designs search with it and certify their result exactly.

    Returns
    -------
    PointCertificate
    """
    n = cp.n
    # every loop broken: injections v -> loop signals y = G v; closing them (v = y + r)
    # gives the closed loop and r -> v = (I - G)^-1 = (I + L)^-1 = S, L = -G
    a, b, c, d = broken_loops(cp, outer, inner)
    e = np.linalg.inv(np.eye(2 * n) - d)
    a_cl = a + b @ e @ c
    poles, v = np.linalg.eig(a_cl)
    max_re = float(np.max(poles.real))
    zeta, hz = damping(poles)
    cv = (e @ c).astype(complex) @ v
    vb = np.linalg.solve(v, (b @ e).astype(complex))
    h = 1.0 / (1j * W_CERT[:, None] - poles[None, :])
    s_kk = (cv * vb.T) @ h.T + np.diag(e)[:, None]  # sum_m cv[k,m] vb[m,k] h[w,m]
    with np.errstate(divide="ignore", invalid="ignore"):
        pm, gm = _grid_margins(1.0 / s_kk - 1.0, absolute=True)  # loop k, others closed
    # the position loops' block of S is (I + L_o)^-1, L_o their loop with the inner closed
    s_oo = (cv[:n][None] * h[:, None, :]) @ vb[:, :n] + e[None, :n, :n]
    dm, w_dm = _disk_margin(cp, outer, inner, s_oo, exact_disk)
    fail = []
    if max_re >= 0:
        fail.append(f"unstable (pole at Re {max_re:.3g} 1/s)")
    elif -max_re < req.min_decay_per_s:
        fail.append(f"slowest pole decays at {-max_re:.3g} < {req.min_decay_per_s:g} 1/s")
    go = np.asarray(outer, float)
    for row, name, unit in ((0, "kp", "N m/rad"), (1, "ki", "N m/(rad s)"), (2, "kd", "N m s/rad")):
        if row < go.shape[0] and np.any(go[row] > req.max_gains[row] * (1 + 1e-9)):
            j = int(np.argmax(go[row]))
            fail.append(f"{name} joint {j + 1} {go[row, j]:.3g} above its ceiling "
                        f"{req.max_gains[row]:g} {unit}")
    if zeta < req.min_damping:
        fail.append(f"damping {zeta:.3f} < {req.min_damping:g} at {hz:.3g} Hz")
    for what, vals, lim, unit in (("outer PM", pm[:n], req.phase_margin_deg, "deg"),
                                  ("outer GM", gm[:n], req.gain_margin_db, "dB"),
                                  ("inner PM", pm[n:], req.phase_margin_deg, "deg"),
                                  ("inner GM", gm[n:], req.gain_margin_db, "dB")):
        bad = np.nonzero(vals < lim)[0]
        if bad.size:
            fail.append(f"{what} " + ", ".join(f"joint {j + 1} {vals[j]:.1f}" for j in bad)
                        + f" < {lim:g} {unit}")
    if dm < req.disk_margin:
        fail.append(f"disk margin {dm:.3f} < {req.disk_margin:g} at {w_dm / (2 * np.pi):.3g} Hz")
    ratios = [zeta / max(req.min_damping, 1e-9), np.min(pm) / max(req.phase_margin_deg, 1e-9),
              np.min(gm) / max(req.gain_margin_db, 1e-9), dm / max(req.disk_margin, 1e-9)]
    if req.min_decay_per_s > 0:
        ratios.append(-max_re / req.min_decay_per_s)
    slack = float(min(ratios)) - 1.0 if max_re < 0 else -1.0 - max_re
    return PointCertificate(max_re < 0, max_re, zeta, hz, pm[:n], gm[:n], pm[n:], gm[n:], dm,
                            w_dm / (2 * np.pi), tuple(fail), slack)
