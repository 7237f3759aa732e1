"""The cascade of every joint closed around the whole linearised spine.

One :class:`CoupledPoint` holds the small-signal spine at an operating point (all N
joints, both coils of each: the model's 4N states theta, omega, flux_left, flux_right) and
what the controllers see there: the conducting coil of each joint, the current its small
signals are taken at, and the eq-20 table value and *local* slope (the slope of the
table cell the controller interpolates in). :func:`blocks` closes, per joint,

* the outer PI on theta*_j - theta_j -> tau*_j, then the outer sampling delay;
* eq 20: i* = sqrt(|tau*| / tau_lookup(theta)) (architecture 1) or the torque reference
  |tau*| (architecture 2), linearised in tau* and theta_j;
* the inner PI on the reference minus the measurement (the coil current, or the eq-20
  torque estimate tau_lookup(theta) i^2), then the inner sampling delay, into the duty
  of the conducting coil; the other coil gets no drive.

Any loop can be left open at its controller output (the outer PI's tau*, the inner
delay's duty) with an injection in its place: :func:`outer_plant` (joint j's position
loop open, every other loop closed: the plant its position PI is designed on) and the
loop-at-a-time and disk margins of :mod:`spinectl.gains._certificate` come from there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import linearize as lz
from ..errors import ConfigError
from ..lookup import TorqueTable
from ..params import SpineParams
from ._loops import conducting, loop_setup
from ._ss import _block, _connect, _gain, _pade, _pi
from ._targets import GainTargets


@dataclass(frozen=True)
class CoupledPoint:
    """The linearised spine at one operating point, as the cascades of every joint see it.

    Attributes
    ----------
    op : OperatingPoint
        The trim (joint angles, tip load, holding currents).
    arch : str
        "current" or "torque".
    coils : tuple of str
        Conducting coil of each joint ("left" or "right").
    current_A : ndarray (N,)
        Current each joint's small signals are taken at [A] (the holding current, floored
        at the design's ``min_current_A`` / ``torque_loop_min_current_A``).
    lookup : ndarray (N,)
        tau_lookup at each conducting coil's angle [N m/A^2].
    lookup_slope : ndarray (N,)
        d tau_lookup(s theta_j) / d theta_j of the table cell the controller
        interpolates in (the mean of the two cells at a table node) [N m/(A^2 rad)].
    a, b, c : ndarray
        Jacobians of the ODE (4N x 4N), of the ODE in (duty (2N), tau_ext (N)), and of
        the outputs [theta, i_left, i_right, tau_e] (4N x 4N).
    inner_dt_s, outer_dt_s, delay_samples : float
        Loop sample times [s] and the sampling delay in samples of each loop (first-order
        Pade approximations).
    filter_s : float
        Time constant of the position loops' derivative filter [s] (PIDF gains).
    """

    op: lz.OperatingPoint
    arch: str
    coils: tuple
    current_A: np.ndarray
    lookup: np.ndarray
    lookup_slope: np.ndarray
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    inner_dt_s: float
    outer_dt_s: float
    delay_samples: float
    filter_s: float = 5e-3

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.coils)

    @property
    def sign(self) -> np.ndarray:
        """+1 where the left coil conducts, -1 the right coil (N,)."""
        return np.array([1.0 if c == "left" else -1.0 for c in self.coils])

    def __repr__(self):
        deg = np.array2string(np.rad2deg(self.op.theta_rad), precision=3)
        return (f"CoupledPoint({self.arch}, theta {deg} deg, load {self.op.load_kg:g} kg, "
                f"coils {''.join(c[0] for c in self.coils)})")


def lookup_local(table: TorqueTable, theta) -> tuple[np.ndarray, np.ndarray]:
    """tau_lookup(theta) [N m/A^2] and the slope of the cell the linear interpolation uses
    at ``theta`` [N m/(A^2 rad)] (the mean of the two adjacent cells at a node; 0 past
    the table's ends, where the controller clamps)."""
    th = np.asarray(table.theta_rad)
    tv = np.asarray(table.torque_Nm_per_A2)
    x = np.asarray(theta, float)
    cell = np.diff(tv) / np.diff(th)
    k = np.clip(np.searchsorted(th, x, side="right") - 1, 0, cell.size - 1)
    slope = cell[k]
    node = np.isclose(x, th[k], rtol=0, atol=1e-12) & (k > 0)
    slope = np.where(node, 0.5 * (cell[k] + cell[np.maximum(k - 1, 0)]), slope)
    slope = np.where((x < th[0]) | (x > th[-1]), 0.0, slope)
    return np.interp(x, th, tv), slope


def coupled_points(model, ops, arch: str, targets: GainTargets, table: TorqueTable | None = None,
                   params: SpineParams | None = None) -> list[CoupledPoint]:
    """:class:`CoupledPoint` of every operating point in ``ops`` (one mapped Jacobian call).

    A joint that needs no torque conducts on the coil of its angle's sign (left at 0); a
    conducting current below the design's floor is raised to it (``with_current``: the
    small-signal gains of tau ~ i^2 vanish at 0 A), as in the single-joint loop models.

    Parameters
    ----------
    model : Spine or SpineParams
        The spine (its linearisation model).
    ops : sequence of OperatingPoint
        Trimmed operating points (:func:`spinectl.linearize.trim_many`).
    arch : {"current", "torque"}
        Architecture of the cascades.
    targets : GainTargets
        Design targets (current floors, sampling delay).
    table : TorqueTable, optional
        The controllers' eq-20 table (default eq 19 at 1 A).
    params : SpineParams, optional
        Parameters, when ``model`` does not carry them.

    Returns
    -------
    list of CoupledPoint
        One per operating point.
    """
    model, par, table, floor = loop_setup(model, arch, targets, table, params)
    n = model.n
    lin_ops, coil_sets, currents = [], [], []
    for op in ops:
        coils, cur = [], np.zeros(n)
        for j in range(n):
            op, coil, cur[j] = conducting(model, op, j, floor, par)
            coils.append(coil)
        lin_ops.append(op)
        coil_sets.append(tuple(coils))
        currents.append(cur)
    jac = lz.jacobians(model, lin_ops, par)
    t = par.timing
    out = []
    for k, (op, coils, cur) in enumerate(zip(ops, coil_sets, currents, strict=True)):
        s = np.array([1.0 if c == "left" else -1.0 for c in coils])
        lk, slope = lookup_local(table, s * op.theta_rad)
        out.append(CoupledPoint(op, arch, coils, cur, lk, s * slope, jac["A"][k],
                                np.hstack([jac["B"][k], jac["Bw"][k]]), jac["C"][k],
                                t.inner_dt_s, t.outer_dt_s, targets.delay_samples,
                                targets.derivative_filter_s))
    return out


def _gains(g, n: int, what: str, rate: bool = False) -> np.ndarray:
    g = np.asarray(g, float)
    if g.shape != (2, n) and not (rate and g.shape == (3, n)):
        want = "(kp, ki) or (kp, ki, kd)" if rate else "(kp, ki)"
        raise ConfigError(f"{what} gains: expected {want} of {n} joints, got shape {g.shape}")
    return g


def _pidf(kp: float, ki: float, kd: float, tf: float):
    """Position controller on (e, theta): kp e + ki int e - kd s / (tf s + 1) theta, the
    derivative on the measured angle through a first-order filter of time constant tf."""
    return _block([[0.0, 0.0], [0.0, -1.0 / tf]], [[1.0, 0.0], [0.0, 1.0 / tf]],
                  [[ki, kd / tf]], [[kp, -kd / tf]])


def blocks(cp: CoupledPoint, outer, inner, open_outer=(), open_inner=(), plant_only=False):
    """Blocks and connections (see :func:`spinectl.gains._ss._connect`) of the whole
    cascade at ``cp``.

    Parameters
    ----------
    outer, inner : array_like (2, N)
        (kp, ki) per joint of the position loops [N m/rad, N m/(rad s)] and of the inner
        loops [1/A, 1/(A s)] or [1/(N m), 1/(N m s)]; ``outer`` (3, N) adds the
        derivative gain kd [N m s/rad] on the measured angle (filter ``cp.filter_s``).
    open_outer, open_inner : iterable of int
        Joints whose position loop is open at tau* (the outer delay's input), or whose
        inner loop is open at the duty (the plant's input).
    plant_only : bool
        Leave the position PIs of ``open_outer`` out (their integrators would be modes
        of the result that nothing drives).

    Returns
    -------
    blocks, conn, ext, sources
        External inputs ``ext``: theta* (N), tau_ext (N), then one injection per open
        loop (outer ones first). ``sources``: per open loop the block output it breaks
        (``("pi_out{j}", 0)`` or ``("dl_in{j}", 0)``), for the loop transfer functions.
    """
    n = cp.n
    go, gi = _gains(outer, n, "outer", rate=True), _gains(inner, n, "inner")
    open_outer, open_inner = list(open_outer), list(open_inner)
    s = cp.sign
    i = cp.current_A
    c_rows = np.zeros((3 * n, 4 * n))
    c_rows[:n] = cp.c[:n]  # theta
    cur_rows = np.array([n + j if cp.coils[j] == "left" else 2 * n + j for j in range(n)])
    cur = cp.c[cur_rows]  # conducting coils' currents
    if cp.arch == "current":
        m_theta, m_i = np.zeros(n), np.ones(n)
        a_tau, a_th = s / (2.0 * cp.lookup * i), -0.5 * i * cp.lookup_slope / cp.lookup
    else:  # eq 20 torque estimate tau_hat = tau_lookup(s theta) i^2, linearised
        m_theta, m_i = cp.lookup_slope * i * i, 2.0 * cp.lookup * i
        a_tau, a_th = s, np.zeros(n)
    c_rows[n:2 * n] = m_theta[:, None] * cp.c[:n] + m_i[:, None] * cur
    c_rows[2 * n:] = cur
    blk = {"spine": _block(cp.a, cp.b, c_rows, np.zeros((3 * n, 3 * n)))}
    ext = [f"theta_ref{j + 1}" for j in range(n)] + [f"tau_ext{j + 1}" for j in range(n)]
    conn = {("spine", 2 * n + j): [(1.0, ("ext", n + j))] for j in range(n)}
    sources = []
    d_in = cp.delay_samples * cp.inner_dt_s
    d_out = cp.delay_samples * cp.outer_dt_s
    for j in range(n):
        if not (plant_only and j in open_outer):
            if go.shape[0] == 3:  # PIDF: the derivative on the measured angle
                blk[f"pi_out{j}"] = _pidf(go[0, j], go[1, j], go[2, j], cp.filter_s)
                conn[(f"pi_out{j}", 1)] = [(1.0, ("spine", j))]
            else:
                blk[f"pi_out{j}"] = _pi(go[0, j], go[1, j])
            conn[(f"pi_out{j}", 0)] = [(1.0, ("ext", j)), (-1.0, ("spine", j))]
        blk[f"dl_out{j}"] = _pade(d_out)
        blk[f"ref{j}"] = _gain([[a_tau[j], a_th[j]]])
        blk[f"pi_in{j}"] = _pi(gi[0, j], gi[1, j])
        blk[f"dl_in{j}"] = _pade(d_in)
        conn[(f"ref{j}", 0)] = [(1.0, (f"dl_out{j}", 0))]
        conn[(f"ref{j}", 1)] = [(1.0, ("spine", j))]
        conn[(f"pi_in{j}", 0)] = [(1.0, (f"ref{j}", 0)), (-1.0, ("spine", n + j))]
        conn[(f"dl_in{j}", 0)] = [(1.0, (f"pi_in{j}", 0))]
    for j in open_outer:
        conn[(f"dl_out{j}", 0)] = [(1.0, ("ext", len(ext)))]
        ext.append(f"inject_tau{j + 1}")
        sources.append((f"pi_out{j}", 0))
    for j in range(n):
        if j not in open_outer:
            conn[(f"dl_out{j}", 0)] = [(1.0, (f"pi_out{j}", 0))]
    for j in range(n):
        du = j if cp.coils[j] == "left" else n + j
        if j in open_inner:
            conn[("spine", du)] = [(1.0, ("ext", len(ext)))]
            ext.append(f"inject_duty{j + 1}")
            sources.append((f"dl_in{j}", 0))
        else:
            conn[("spine", du)] = [(1.0, (f"dl_in{j}", 0))]
    return blk, conn, ext, sources


def closed_loop(cp: CoupledPoint, outer, inner):
    """theta* (N) -> theta (N) with every loop closed, as (A, B, C, D)."""
    blk, conn, ext, _ = blocks(cp, outer, inner)
    a, b, c, d = _connect(blk, conn, ext, [("spine", j) for j in range(cp.n)])
    return a, b[:, :cp.n], c, d[:, :cp.n]


def outer_plant(cp: CoupledPoint, outer, inner, joint: int, also_open=()):
    """tau*_j -> theta_j (SISO (A, B, C, D), the outer delay included) with joint j's
    position loop open and every other loop of the spine closed (but the position loops
    of ``also_open``): the plant joint j's position PI acts on."""
    opened = [q for q in also_open if q != joint] + [joint]
    blk, conn, ext, _ = blocks(cp, outer, inner, open_outer=opened, plant_only=True)
    a, b, c, d = _connect(blk, conn, ext, [("spine", joint)])
    k = len(ext) - 1
    return a, b[:, k:k + 1], c, d[:, k:k + 1]


def broken_loops(cp: CoupledPoint, outer, inner, open_outer=None, open_inner=None):
    """Every listed loop open at once (default all 2N): (A, B, C, D) from the injections
    to the signals the loops were broken at. With ``G`` its transfer matrix, the loop
    transfer matrix in the negative-feedback convention is ``L = -G``."""
    n = cp.n
    open_outer = range(n) if open_outer is None else open_outer
    open_inner = range(n) if open_inner is None else open_inner
    blk, conn, ext, src = blocks(cp, outer, inner, open_outer, open_inner)
    a, b, c, d = _connect(blk, conn, ext, src)
    return a, b[:, 2 * n:], c, d[:, 2 * n:]


