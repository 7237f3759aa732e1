"""Small-signal loop models of one joint inside the spine (inner and outer loops)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import control
import numpy as np

from .. import linearize as lz
from ..errors import ConfigError
from ..lookup import TorqueTable
from ..params import SpineParams
from ._ss import _block, _connect, _gain, _pade, _pi
from ._targets import ARCHS, GainTargets


@dataclass(frozen=True)
class LoopModel:
    """Small-signal loop gains of one joint for one architecture (see :func:`loop_model`).

    Attributes
    ----------
    plant : JointPlant
        Evaluated at ``current_A`` (the trim current, floored for the small signals).
    arch : str
    sign : float
        +1 when the left coil holds the joint, -1 the right coil.
    lookup, lookup_slope : float
        tau_lookup at the conducting coil's angle [N m/A^2] and its derivative with
        respect to the joint angle [N m/(A^2 rad)].
    current_A : float
        Current the small signals are taken at [A].
    """

    plant: lz.JointPlant
    arch: str
    sign: float
    lookup: float
    lookup_slope: float
    current_A: float
    inner_dt_s: float
    outer_dt_s: float
    delay_samples: float
    coupled: tuple = dataclasses.field(repr=False, default=())

    # measured inner variable m (current, or |tau_hat|) = m_theta dtheta + m_i di
    @property
    def m_gains(self) -> tuple[float, float]:
        if self.arch == "current":
            return 0.0, 1.0
        i = self.current_A
        return self.lookup_slope * i * i, 2.0 * self.lookup * i  # eq 20 linearised

    @property
    def inner_plant(self):
        """duty -> measured inner variable at fixed angle: (a, b) of b / (s + a)."""
        jp = self.plant
        _, mi = self.m_gains
        return -jp.e_flux, jp.e_duty * jp.i_flux * mi

    def _joint(self):
        """The joint as the loops see it: states theta (N), omega (N) of the whole spine and
        the conducting coil's flux; inputs (duty, tau_ext) of this joint; outputs theta,
        the inner measurement m and the coil current of this joint."""
        a, b, c = self.coupled
        mt, mi = self.m_gains
        j = self.plant.joint
        cm = np.vstack([np.eye(a.shape[0])[j], mt * np.eye(a.shape[0])[j] + mi * c[0], c[0]])
        return _block(a, b, cm, np.zeros((3, 2)))

    def _blocks(self, inner: tuple[float, float], outer: tuple[float, float] | None):
        """Blocks and connections of the cascade; the outer PI is optional (open at tau*)."""
        s = self.sign
        blocks = {"joint": self._joint(), "pi_in": _pi(*inner),
                  "dl_in": _pade(self.delay_samples * self.inner_dt_s)}
        if self.arch == "current":
            i = self.current_A
            # eq 20: i* = sqrt(s tau* / tau_lookup(s theta)), linearised
            a_tau = s / (2.0 * self.lookup * i)
            a_th = -0.5 * i * self.lookup_slope / self.lookup
        else:
            a_tau, a_th = s, 0.0  # m* = |tau*| = s tau*
        conn = {("pi_in", 0): [(1.0, ("ref", 0)), (-1.0, ("joint", 1))],
                ("dl_in", 0): [(1.0, ("pi_in", 0))],
                ("joint", 0): [(1.0, ("dl_in", 0))],
                ("joint", 1): [(1.0, ("ext", 1))]}  # external torque disturbance
        blocks["ref"] = _gain([[a_tau, a_th]])
        conn[("ref", 1)] = [(1.0, ("joint", 0))]
        if outer is None:
            conn[("ref", 0)] = [(1.0, ("ext", 0))]
        else:
            blocks["pi_out"] = _pi(*outer)
            blocks["dl_out"] = _pade(self.delay_samples * self.outer_dt_s)
            conn[("pi_out", 0)] = [(1.0, ("ext", 0)), (-1.0, ("joint", 0))]
            conn[("dl_out", 0)] = [(1.0, ("pi_out", 0))]
            conn[("ref", 0)] = [(1.0, ("dl_out", 0))]
        return blocks, conn

    def outer_plant(self, inner: tuple[float, float]):
        """tau* -> theta with the inner loop closed and the outer delay included (A,B,C,D).

        Parameters
        ----------
        inner : tuple of float
            (kp, ki) of the inner loop.

        Returns
        -------
        tuple of ndarray
            (A, B, C, D) from tau* [N m] to theta [rad].
        """
        blocks, conn = self._blocks(inner, None)
        blocks["dl_out"] = _pade(self.delay_samples * self.outer_dt_s)
        conn[("dl_out", 0)] = [(1.0, ("ext", 0))]
        conn[("ref", 0)] = [(1.0, ("dl_out", 0))]
        return _connect(blocks, conn, ["tau_ref", "tau_ext"], [("joint", 0)])

    def closed_loop(self, inner, outer, outputs=("theta",)):
        """theta* (and tau_ext) -> outputs with both loops closed, as (A, B, C, D).

        Parameters
        ----------
        inner, outer : tuple of float
            (kp, ki) of the inner loop (duty per A or per N m) and of the position loop
            [N m/rad, N m/(rad s)].
        outputs : tuple of str
            Signals out: ``"theta"`` [rad], ``"tau"`` [N m], ``"current"`` [A], ``"duty"``.

        Returns
        -------
        tuple of ndarray
            (A, B, C, D).
        """
        blocks, conn = self._blocks(inner, outer)
        idx = {"theta": ("joint", 0), "m": ("joint", 1), "i": ("joint", 2)}
        return _connect(blocks, conn, ["theta_ref", "tau_ext"], [idx[o] for o in outputs])

    def statespace(self, inner, outer) -> control.StateSpace:
        """The closed cascade as a named :class:`control.StateSpace`.

        Parameters
        ----------
        inner, outer : tuple of float
            (kp, ki) of the inner and the position loop.

        Returns
        -------
        control.StateSpace
        """
        a, b, c, d = self.closed_loop(inner, outer, ("theta", "m", "i"))
        k = self.plant.joint + 1
        m = "i" if self.arch == "current" else "tau_hat"
        nj = (self.coupled[0].shape[0] - 1) // 2
        states = ([f"theta{q + 1}_rad" for q in range(nj)]
                  + [f"omega{q + 1}_radps" for q in range(nj)]
                  + [f"flux_{self.plant.coil}{k}_Wb", "pi_inner"])
        states += (["delay_inner"] if self.delay_samples > 0 else []) + ["pi_outer"]
        states += ["delay_outer"] if self.delay_samples > 0 else []
        return control.ss(a, b, c, d, states=states,
                          inputs=[f"theta_ref{k}_rad", f"tau_ext{k}_Nm"],
                          outputs=[f"theta{k}_rad", f"{m}{k}", f"i_{self.plant.coil}{k}_A"],
                          name=f"cascade_{self.arch}{k}")


def loop_model(model, op: lz.OperatingPoint, joint: int, arch: str, targets: GainTargets,
               table: TorqueTable | None = None, params: SpineParams | None = None) -> LoopModel:
    """:class:`LoopModel` of ``joint`` (0-based) at ``op`` for architecture ``arch``.

    Parameters
    ----------
    model : Spine or SpineParams
        The spine.
    op : OperatingPoint
        Trimmed operating point.
    joint : int
        0-based joint.
    arch : {"current", "torque"}
        Architecture.
    targets : GainTargets
        Design targets (current floors, sampling delay).
    table : TorqueTable, optional
        The controllers' eq-20 table (default eq 19 at 1 A).
    params : SpineParams, optional
        Parameters, when ``model`` does not carry them.

    Returns
    -------
    LoopModel
    """
    return loop_models(model, [op], [joint], arch, targets, table, params)[0]


def _lookup(table: TorqueTable, th):
    """tau_lookup(th) and its slope (central difference over one table cell)."""
    h = float(np.min(np.diff(table.theta_rad)))
    f = table(th)
    slope = (table(th + 0.5 * h) - table(th - 0.5 * h)) / h
    return np.asarray(f, float), np.asarray(slope, float)


def loop_setup(model, arch: str, targets: GainTargets, table=None, params=None):
    """(model, parameters, eq-20 table, current floor [A]) of a loop design, checked."""
    if arch not in ARCHS:
        raise ConfigError(f"gains: architecture must be one of {ARCHS}, got {arch!r}")
    model = lz._as_model(model)
    par = params or model.params
    table = table or TorqueTable.for_params(par)
    floor = targets.min_current_A if arch == "current" else targets.torque_loop_min_current_A
    return model, par, table, floor


def conducting(model, op: lz.OperatingPoint, j: int, floor: float, params: SpineParams):
    """(operating point, coil, current [A]) joint j's small signals are taken at: its
    conducting coil (where none conducts, the one of its angle's sign, left at 0) and its
    current raised to ``floor`` (``with_current``: the small-signal gains of tau ~ i^2
    vanish at 0 A)."""
    coil = op.coil[j]
    if coil == "none":
        coil = "right" if op.theta_rad[j] < 0 else "left"
    i0 = float(op.i_left_A[j] if coil == "left" else op.i_right_A[j])
    i_lin = max(i0, floor)
    if i_lin != i0:
        op = with_current(model, op, j, coil, i_lin, params)
    return op, coil, i_lin


def loop_models(model, ops, joints, arch, targets: GainTargets, table=None, params=None):
    """:class:`LoopModel` for every (operating point, joint) pair (one mapped Jacobian call).

    Parameters
    ----------
    model : Spine or SpineParams
        The spine.
    ops : sequence of OperatingPoint
        Trimmed operating points.
    joints : sequence of int
        0-based joint of each operating point.
    arch : {"current", "torque"}
        Architecture.
    targets : GainTargets
        Design targets.
    table : TorqueTable, optional
        The controllers' eq-20 table (default eq 19 at 1 A).
    params : SpineParams, optional
        Parameters, when ``model`` does not carry them.

    Returns
    -------
    list of LoopModel
    """
    model, par, table, floor = loop_setup(model, arch, targets, table, params)
    lin_ops, coils, cur = [], [], []
    for op, j in zip(ops, joints, strict=True):
        op, coil, i_lin = conducting(model, op, j, floor, par)
        lin_ops.append(op)
        coils.append(coil)
        cur.append(i_lin)
    jac = lz.jacobians(model, lin_ops, par)
    plants = lz.joint_plants(model, lin_ops, joints, jac=jac, params=par, coils=coils)
    sg = np.array([1.0 if c == "left" else -1.0 for c in coils])
    th = np.array([op.theta_rad[j] for op, j in zip(ops, joints, strict=True)])
    lk, slope = _lookup(table, sg * th)
    t = par.timing
    return [LoopModel(jp, arch, float(s), float(f), float(s * g), float(i), t.inner_dt_s,
                      t.outer_dt_s, targets.delay_samples,
                      _coupled(jac, k, jp.joint, jp.coil, model.n))
            for k, (jp, s, f, g, i) in enumerate(zip(plants, sg, lk, slope, cur, strict=True))]


def _coupled(jac: dict, k: int, j: int, coil: str, n: int):
    """Joint ``j``'s loop plant inside the whole spine: every joint free, the coil currents
    of all other coils held fixed (their inner loops), the conducting coil of joint j
    with its flux dynamics. Returns (A, B, C_i) on the states (theta, omega, flux_j):
    B columns (duty_j, tau_ext_j), C_i the row of joint j's coil current."""
    a, b, bw, c = (jac[name][k] for name in ("A", "B", "Bw", "C"))
    lam_j = 2 * n + j if coil == "left" else 3 * n + j
    # x_full = T z, z = (theta, omega, flux_j); fixed current: d flux = dflux/dtheta d theta
    t = np.zeros((4 * n, 2 * n + 1))
    t[:2 * n, :2 * n] = np.eye(2 * n)
    t[lam_j, 2 * n] = 1.0
    for m in range(n):
        for side in (0, 1):
            lam = (2 + side) * n + m
            if lam == lam_j:
                continue
            row = (1 + side) * n + m  # that coil's current output
            t[lam, m] = -c[row, m] / c[row, lam]
    keep = list(range(2 * n)) + [lam_j]
    du = j if coil == "left" else n + j
    az = a[keep] @ t
    bz = np.column_stack([b[keep, du], bw[keep, j]])
    i_row = n + j if coil == "left" else 2 * n + j
    return az, bz, (c[i_row] @ t)[None, :]


def with_current(model, op: lz.OperatingPoint, joint: int, coil: str, current: float,
                 params: SpineParams | None = None) -> lz.OperatingPoint:
    """``op`` with the current of one coil replaced (for small-signal gains near zero
    current; the result is no longer an equilibrium).

    Parameters
    ----------
    model : Spine or SpineParams
        The spine.
    op : OperatingPoint
        Trimmed operating point.
    joint : int
        0-based joint.
    coil : {"left", "right"}
        The coil whose current is set.
    current : float
        Its current [A].
    params : SpineParams, optional
        Parameters, when ``model`` does not carry them.

    Returns
    -------
    OperatingPoint
    """
    model = lz._as_model(model)
    par = params or model.params
    n = model.n
    x = op.x.copy()
    th = op.theta_rad[joint]
    lam_l, lam_r = model.flux_for_current(np.array([th]), np.array([current]),
                                          np.array([current]))
    i_l, i_r = op.i_left_A.copy(), op.i_right_A.copy()
    if coil == "left":
        x[2 * n + joint] = float(np.ravel(lam_l)[0])
        i_l[joint] = current
    else:
        x[3 * n + joint] = float(np.ravel(lam_r)[0])
        i_r[joint] = current
    d_l, d_r = lz.steady_duty(par, i_l), lz.steady_duty(par, i_r)
    return dataclasses.replace(op, x=x, u=np.r_[d_l, d_r], i_left_A=i_l, i_right_A=i_r,
                               duty_left=d_l, duty_right=d_r)
