"""PI gain design for both cascaded architectures, and gain schedules over joint angle.

The loops (paper Section IV, Figs 13-14; :mod:`spinectl.controllers`):

* outer position PI per joint: tau* = kp e + ki int e, e = theta* - theta;
* architecture 1 (``arch="current"``): eq 20 torque-to-current conversion
  i* = sqrt(|tau*| / tau_lookup(theta)) and a PI current loop on i* - i -> duty;
* architecture 2 (``arch="torque"``): eq 20 torque estimate tau_hat = tau_lookup(theta) i^2
  and a PI torque loop on |tau*| - tau_hat -> duty.

Each loop is designed on the small-signal plant of :mod:`spinectl.linearize` at an
operating point (trim), the other joints held there:

* inner loop (duty -> current, or duty -> torque estimate, at fixed angle): the
  first-order plant b / (s + R/L) from the incremental inductance L and R; the PI
  zero cancels the coil pole (ki / kp = R / L) and kp puts the crossover at the
  bandwidth target, so the loop is w_bw / s times the sampling delay;
* outer loop: the plant tau* -> theta with the inner loop, the lookup conversion (and
  its angle feedback) and the sampling delays closed; the PI zero and gain place the
  crossover at the target with at least the requested phase margin at *every* gain
  crossing (the joints are lightly damped, so a resonance can add crossings). When the
  target cannot be met the crossover is lowered and the design says so, with the best
  margins it achieved.

Every design is checked with python-control (``stability_margins``, closed-loop
poles, ``step_info``); those numbers are what the reports show. Sampling delays are
modelled as first-order Pade approximations of ``delay_samples`` loop periods.

A schedule repeats the design on a grid of joint angles (and tip loads) per joint and
gives :class:`spinectl.controllers.PIGains` scheduled over the measured angle.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import control
import numpy as np
import pandas as pd

from . import linearize as lz
from .controllers import PIGains
from .errors import ConfigError, DataError, DomainError
from .io import numeric_column, read_csv, read_toml
from .lookup import TorqueTable
from .params import SpineParams, load_params

ARCHS = ("current", "torque")


# ------------------------------------------------------------------ targets

@dataclass(frozen=True)
class GainTargets:
    """Design targets of the ``[gains]`` table (units in the names).

    Attributes
    ----------
    inner_bandwidth_radps : float
        Inner (current / torque) loop crossover = closed-loop bandwidth target [rad/s].
    inner_phase_margin_deg : float
        Least acceptable inner-loop phase margin [deg].
    outer_crossover_radps : tuple of float
        Position-loop crossover target per joint [rad/s].
    outer_phase_margin_deg : float
        Position-loop phase margin target [deg], required at every gain crossing.
    outer_gain_margin_db : float
        Least acceptable position-loop gain margin [dB].
    max_integral_lag_deg : float
        Most phase lag the PI zero may add at the crossover [deg].
    grid_points : int
        Angles of a schedule across the joint range.
    grid_span : float
        Fraction of the joint limit the grid spans (interior points only).
    loads_kg : tuple of float
        Tip loads tabulated by ``spinectl gains``.
    schedule_load_kg : float
        Tip load of :func:`default_schedule`.
    min_current_A : float
        Architecture 1: the small-signal current -> torque gain is taken at no less
        than this current (it vanishes at zero current) [A].
    torque_loop_min_current_A : float
        Architecture 2: the torque estimate is linearised at no less than this current [A].
    delay_samples : float
        Sampling delay of each loop in its own sample periods (Pade approximation).
    spec_settling_s, spec_overshoot_pct : float
        Acceptance spec of a small position step (2 % settling time, overshoot).
    """

    inner_bandwidth_radps: float
    inner_phase_margin_deg: float
    outer_crossover_radps: tuple[float, ...]
    outer_phase_margin_deg: float
    outer_gain_margin_db: float
    max_integral_lag_deg: float
    grid_points: int
    grid_span: float
    loads_kg: tuple[float, ...]
    schedule_load_kg: float
    min_current_A: float
    torque_loop_min_current_A: float
    delay_samples: float
    spec_settling_s: float
    spec_overshoot_pct: float

    @classmethod
    def from_params(cls, params: SpineParams) -> GainTargets:
        """Read and validate the ``[gains]`` table of ``params``."""
        where = params.source or "parameters"
        tab = params.sections.get("gains")
        if not isinstance(tab, dict):
            raise ConfigError(f"{where}: missing table [gains] (design targets of the PI gain "
                              "schedules; see the shipped data/spine_p1.toml)")
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name not in tab:
                raise ConfigError(f"{where}: missing field 'gains.{f.name}'")
            v = tab[f.name]
            name = f"{where}: field 'gains.{f.name}'"
            if f.name == "grid_points":
                if isinstance(v, bool) or not isinstance(v, int) or v < 3:
                    raise ConfigError(f"{name}: expected an integer >= 3, got {v!r}")
                kw[f.name] = v
                continue
            if f.name in ("outer_crossover_radps", "loads_kg"):
                vals = v if isinstance(v, list) else [v]
                if not vals or not all(isinstance(x, int | float) and not isinstance(x, bool)
                                       for x in vals):
                    raise ConfigError(f"{name}: expected a number or a list of numbers, "
                                      f"got {v!r}")
                if f.name == "outer_crossover_radps":
                    if len(vals) == 1:
                        vals = vals * params.n
                    if len(vals) != params.n or min(vals) <= 0:
                        raise ConfigError(f"{name}: expected one positive number or "
                                          f"{params.n} (one per joint), got {v!r}")
                elif min(vals) < 0:
                    raise ConfigError(f"{name}: loads must be >= 0, got {v!r}")
                kw[f.name] = tuple(float(x) for x in vals)
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"{name}: expected a number, got {v!r}")
            kw[f.name] = float(v)
        t = cls(**kw)
        checks = [("inner_bandwidth_radps", t.inner_bandwidth_radps > 0, "> 0"),
                  ("inner_phase_margin_deg", 0 < t.inner_phase_margin_deg < 90, "in (0, 90)"),
                  ("outer_phase_margin_deg", 0 < t.outer_phase_margin_deg < 90, "in (0, 90)"),
                  ("outer_gain_margin_db", t.outer_gain_margin_db >= 0, ">= 0"),
                  ("max_integral_lag_deg", 0 < t.max_integral_lag_deg < 90, "in (0, 90)"),
                  ("grid_span", 0 < t.grid_span < 1, "in (0, 1)"),
                  ("schedule_load_kg", t.schedule_load_kg >= 0, ">= 0"),
                  ("min_current_A", t.min_current_A > 0, "> 0"),
                  ("torque_loop_min_current_A", t.torque_loop_min_current_A > 0, "> 0"),
                  ("delay_samples", t.delay_samples >= 0, ">= 0"),
                  ("spec_settling_s", t.spec_settling_s > 0, "> 0"),
                  ("spec_overshoot_pct", t.spec_overshoot_pct >= 0, ">= 0")]
        for key, ok, expect in checks:
            if not ok:
                raise ConfigError(f"{where}: field 'gains.{key}': expected a number {expect}, "
                                  f"got {getattr(t, key)!r}")
        return t

    def with_(self, **kw) -> GainTargets:
        """Copy with fields replaced (``outer_crossover_radps`` may be a scalar)."""
        if "outer_crossover_radps" in kw:
            v = np.atleast_1d(np.asarray(kw["outer_crossover_radps"], dtype=float))
            if v.size == 1:
                v = np.repeat(v, len(self.outer_crossover_radps))
            kw["outer_crossover_radps"] = tuple(float(x) for x in v)
        return dataclasses.replace(self, **kw)

    def grid(self, params: SpineParams) -> np.ndarray:
        """Schedule grid of joint angles [rad] (symmetric, increasing)."""
        lim = self.grid_span * params.mechanics.joint_limit_rad
        return np.linspace(-lim, lim, self.grid_points)


# ------------------------------------------------------------------ design results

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


# ------------------------------------------------------------------ state-space blocks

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


def _margins(loop):
    """(gm_db, pm_deg, wgc) of a SISO loop (A, B, C, D) from control.stability_margins."""
    sys = control.ss(*loop)
    with np.errstate(over="ignore", invalid="ignore"):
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


# ------------------------------------------------------------------ the loops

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
        """tau* -> theta with the inner loop closed and the outer delay included (A,B,C,D)."""
        blocks, conn = self._blocks(inner, None)
        blocks["dl_out"] = _pade(self.delay_samples * self.outer_dt_s)
        conn[("dl_out", 0)] = [(1.0, ("ext", 0))]
        conn[("ref", 0)] = [(1.0, ("dl_out", 0))]
        return _connect(blocks, conn, ["tau_ref", "tau_ext"], [("joint", 0)])

    def closed_loop(self, inner, outer, outputs=("theta",)):
        """theta* (and tau_ext) -> outputs with both loops closed, as (A, B, C, D)."""
        blocks, conn = self._blocks(inner, outer)
        idx = {"theta": ("joint", 0), "m": ("joint", 1), "i": ("joint", 2)}
        return _connect(blocks, conn, ["theta_ref", "tau_ext"], [idx[o] for o in outputs])

    def statespace(self, inner, outer) -> control.StateSpace:
        """The closed cascade as a named :class:`control.StateSpace`."""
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
    """:class:`LoopModel` of ``joint`` (0-based) at ``op`` for architecture ``arch``."""
    return loop_models(model, [op], [joint], arch, targets, table, params)[0]


def _lookup(table: TorqueTable, th):
    """tau_lookup(th) and its slope (central difference over one table cell)."""
    h = float(np.min(np.diff(table.theta_rad)))
    f = table(th)
    slope = (table(th + 0.5 * h) - table(th - 0.5 * h)) / h
    return np.asarray(f, float), np.asarray(slope, float)


def loop_models(model, ops, joints, arch, targets: GainTargets, table=None, params=None):
    """:class:`LoopModel` for every (operating point, joint) pair (one mapped Jacobian call)."""
    if arch not in ARCHS:
        raise ConfigError(f"gains: architecture must be one of {ARCHS}, got {arch!r}")
    model = lz._as_model(model)
    par = params or model.params
    table = table or TorqueTable.from_coeffs(par.flux, par.mechanics.joint_limit_rad)
    floor = targets.min_current_A if arch == "current" else targets.torque_loop_min_current_A
    lin_ops, coils, cur = [], [], []
    for op, j in zip(ops, joints, strict=True):
        coil = op.coil[j]
        if coil == "none":
            coil = "right" if op.theta_rad[j] < 0 else "left"
        i0 = float(op.i_left_A[j] if coil == "left" else op.i_right_A[j])
        i_lin = max(i0, floor)
        if i_lin != i0:
            op = with_current(model, op, j, coil, i_lin, par)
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
    current; the result is no longer an equilibrium)."""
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


# ------------------------------------------------------------------ designers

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


def _series(first, second):
    """second(first(u)) of two SISO blocks."""
    return _connect({"a": first, "b": second}, {("a", 0): [(1.0, ("ext", 0))],
                                                ("b", 0): [(1.0, ("a", 0))]},
                    ["u"], [("b", 0)])


def _feedback(loop):
    """Unity negative feedback r -> y around a SISO loop y = L(r - y)."""
    return _connect({"L": loop}, {("L", 0): [(1.0, ("ext", 0)), (-1.0, ("L", 0))]},
                    ["r"], [("L", 0)])


_W = np.logspace(-2, 5, 700)
_WC_FACTORS = np.concatenate([[1.0], np.geomspace(0.93, 0.05, 41), np.geomspace(1.1, 20, 30)])


def _grid_margins(lw):
    """Smallest phase margin over all gain crossings [deg] and gain margin [dB] of loops
    sampled on ``_W`` along the last axis."""
    shape = lw.shape[:-1]
    lw = lw.reshape(-1, lw.shape[-1])
    big = np.abs(lw) > 1.0
    r, c = np.nonzero(big[:, :-1] != big[:, 1:])
    pm = np.full(lw.shape[0], np.inf)
    np.minimum.at(pm, r, np.remainder(np.angle(lw[r, c], deg=True), 360.0) - 180.0)
    up = lw.imag > 0
    r, c = np.nonzero((up[:, :-1] != up[:, 1:]) & (lw.real[:, :-1] < 0))
    gm = np.full(lw.shape[0], np.inf)
    np.minimum.at(gm, r, -20 * np.log10(np.abs(lw[r, c])))
    return pm.reshape(shape), gm.reshape(shape)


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
    np.minimum.at(pm, k, np.remainder(np.angle(lw, deg=True), 360.0) - 180.0)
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
                 crossover_radps: float | None = None) -> PIDesign:
    """Outer position PI for a crossover and phase-margin target on the plant with the
    inner loop closed.

    At the crossover w_c the PI adds the phase lag phi = atan(w_z / w_c) (w_z = ki/kp)
    that leaves exactly the target phase margin, or more lag (up to
    ``max_integral_lag_deg``) while another gain crossing, e.g. at the joint's
    resonance, has too little margin; kp gives |L(j w_c)| = 1. If no such PI exists at
    w_c, the crossover is moved (lower first, then higher) to the nearest one where it
    does; failing that, the design with the best phase margin among the stabilising
    ones is returned and reported as not meeting the targets.
    """
    wc_t = float(crossover_radps or targets.outer_crossover_radps[lm.plant.joint])
    pm_t = targets.outer_phase_margin_deg
    gm_t = targets.outer_gain_margin_db
    max_lag = targets.max_integral_lag_deg
    inner_g = (inner.kp, inner.ki)
    plant = lm.outer_plant(inner_g)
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
    return _check_outer(lm, plant, mod, inner_g, float(kp), float(ki), float(wc), wc_t,
                        found is not None, note, targets)


def _check_outer(lm, plant, plant_mod, inner_g, kp, ki, wc, wc_t, found, note, targets):
    """The outer design's report: python-control margins of the loop, closed-loop poles,
    bandwidth and step response of the linear cascade."""
    pm_t = targets.outer_phase_margin_deg
    gm_t = targets.outer_gain_margin_db
    loop = _series(_pi(kp, ki), plant)
    gm, pm, wgc = _margins(loop)
    closed = lm.closed_loop(inner_g, (kp, ki))
    cl1 = (closed[0], closed[1][:, :1], closed[2], closed[3][:, :1])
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
    """
    model = lz._as_model(model)
    par = params or model.params
    targets = targets or GainTargets.from_params(par)
    lm = loop_model(model, op, joint, arch, targets, table, par)
    inner = design_inner(lm, targets)
    return design_outer(lm, inner, targets), inner


# ------------------------------------------------------------------ schedules

_COLUMNS = ["joint", "load_kg", "theta_rad", "theta_deg", "coil", "current_A", "torque_Nm",
            "inner_kp", "inner_ki", "inner_crossover_radps", "inner_phase_margin_deg",
            "inner_gain_margin_db", "inner_bandwidth_radps", "inner_met",
            "outer_kp", "outer_ki", "outer_crossover_radps", "outer_phase_margin_deg",
            "outer_gain_margin_db", "outer_bandwidth_radps", "rise_time_s", "settling_time_s",
            "overshoot_pct", "stable", "outer_met", "spec_met", "note"]


@dataclass
class GainSchedule:
    """Gains and margins of one architecture over a grid of joint angles and tip loads.

    Attributes
    ----------
    arch : str
    theta_grid_rad : ndarray (m,)
    table : pandas.DataFrame
        One row per (joint, load, angle), columns :data:`_COLUMNS` (units in the names;
        inner gains in duty per A or per N m, outer gains in N m per rad).
    targets : GainTargets
    wall_s : float
        Time the design took [s].
    """

    arch: str
    theta_grid_rad: np.ndarray
    table: pd.DataFrame
    targets: GainTargets
    wall_s: float = 0.0

    @property
    def loads_kg(self) -> list[float]:
        return sorted(set(self.table["load_kg"]))

    def gains(self, load_kg: float | None = None) -> tuple[PIGains, PIGains]:
        """(outer, inner) :class:`PIGains` scheduled over ``theta_grid_rad`` at one load."""
        load = self.loads_kg[0] if load_kg is None else load_kg
        tab = self.table[np.isclose(self.table["load_kg"], load)]
        if tab.empty:
            raise DomainError(f"gain schedule: no designs for load {load} kg "
                              f"(have {self.loads_kg})")
        n = int(tab["joint"].max())
        m = self.theta_grid_rad.size

        def arr(col):
            a = np.zeros((n, m))
            for j in range(n):
                a[j] = tab[tab["joint"] == j + 1].sort_values("theta_rad")[col].to_numpy()
            return a

        g = self.theta_grid_rad
        return (PIGains(arr("outer_kp"), arr("outer_ki"), g),
                PIGains(arr("inner_kp"), arr("inner_ki"), g))

    def summary(self) -> str:
        t = self.table
        lines = [f"gain schedule, architecture {self.arch}: {t['joint'].nunique()} joints x "
                 f"{self.theta_grid_rad.size} angles x {len(self.loads_kg)} loads "
                 f"({len(t)} designs, {self.wall_s:.2f} s)"]
        for (j, load), g in t.groupby(["joint", "load_kg"]):
            lines.append(
                f"  joint {j} load {load:g} kg: outer kp {g.outer_kp.min():.3g}..."
                f"{g.outer_kp.max():.3g} N m/rad, ki {g.outer_ki.min():.3g}..."
                f"{g.outer_ki.max():.3g}; inner kp {g.inner_kp.min():.3g}...{g.inner_kp.max():.3g}"
                f"; outer PM >= {g.outer_phase_margin_deg.min():.1f} deg, crossover "
                f"{g.outer_crossover_radps.min():.3g}...{g.outer_crossover_radps.max():.3g} rad/s;"
                f" targets met at {int(g.outer_met.sum() + 0)}/{len(g)} (outer), "
                f"{int(g.inner_met.sum())}/{len(g)} (inner)")
        return "\n".join(lines)

    __str__ = summary

    def __repr__(self):
        return (f"GainSchedule(arch={self.arch!r}, {self.theta_grid_rad.size} angles, "
                f"{len(self.table)} designs)")

    # ---- files
    def to_csv(self, path) -> None:
        self.table.to_csv(path, index=False)

    def to_toml(self) -> str:
        """The schedule as TOML: per load and joint the grid and the gain arrays."""
        def arr(v):
            return "[" + ", ".join(f"{x:.10g}" for x in v) + "]"

        out = [f"# PI gain schedule, architecture {self.arch} (spinectl gains)",
               "# outer: tau* [N m] = kp e + ki int e, e [rad]; inner: duty = kp e + ki int e,",
               "# e in " + ("A (current loop)" if self.arch == "current" else
                            "N m (torque loop on |tau*| - tau_lookup i^2)"),
               f'arch = "{self.arch}"', f"theta_grid_rad = {arr(self.theta_grid_rad)}", ""]
        t = self.targets
        out += ["[targets]", f"inner_bandwidth_radps = {t.inner_bandwidth_radps:g}",
                f"outer_crossover_radps = {arr(t.outer_crossover_radps)}",
                f"outer_phase_margin_deg = {t.outer_phase_margin_deg:g}", ""]
        for k, load in enumerate(self.loads_kg):
            tab = self.table[np.isclose(self.table["load_kg"], load)]
            for j, g in tab.groupby("joint"):
                g = g.sort_values("theta_rad")
                out += [f"[[schedule]]  # load {k + 1}, joint {j}", f"load_kg = {load:g}",
                        f"joint = {j}"]
                for col in ("outer_kp", "outer_ki", "inner_kp", "inner_ki",
                            "outer_phase_margin_deg", "outer_crossover_radps",
                            "inner_phase_margin_deg"):
                    out.append(f"{col} = {arr(g[col].to_numpy())}")
                out.append("")
        return "\n".join(out)

    def plot(self, path, load_kg: float | None = None) -> None:
        """Gains and margins vs angle per joint (PNG)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        load = self.loads_kg[0] if load_kg is None else load_kg
        tab = self.table[np.isclose(self.table["load_kg"], load)]
        fig, ax = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
        panels = [("outer_kp", "outer kp [N m/rad]"), ("outer_ki", "outer ki [N m/(rad s)]"),
                  ("inner_kp", "inner kp [1/A]" if self.arch == "current" else
                   "inner kp [1/(N m)]"),
                  ("inner_ki", "inner ki [1/(A s)]" if self.arch == "current" else
                   "inner ki [1/(N m s)]"),
                  ("outer_phase_margin_deg", "outer phase margin [deg]"),
                  ("outer_crossover_radps", "outer crossover [rad/s]")]
        for a, (col, label) in zip(ax.ravel(), panels, strict=True):
            for j, g in tab.groupby("joint"):
                g = g.sort_values("theta_rad")
                a.plot(g.theta_deg, g[col], label=f"joint {j}")
            a.set_ylabel(label)
            a.grid(True, alpha=0.3)
            if col in ("inner_kp", "inner_ki", "outer_ki"):
                a.set_yscale("log")
        ax[2, 0].axhline(self.targets.outer_phase_margin_deg, color="k", ls="--", lw=0.8)
        for a in ax[-1]:
            a.set_xlabel("joint angle [deg]")
        ax[0, 0].legend(fontsize=8)
        fig.suptitle(f"PI gain schedule, architecture {self.arch}, tip load {load:g} kg")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)


def schedule(params: SpineParams, arch: str = "current", targets: GainTargets | None = None,
             joints=None, grid=None, loads=None, table: TorqueTable | None = None,
             progress: bool = False) -> GainSchedule:
    """Design both loops of ``arch`` on a grid of joint angles (and loads), per joint.

    At grid angle theta_k of joint j the spine is trimmed with joint j at theta_k and the
    other joints upright (the Fig 16 situation); all trims and Jacobians of a load are one
    vectorised CasADi call.

    Parameters
    ----------
    params : SpineParams
    arch : {"current", "torque"}
    targets : GainTargets, optional
        Default from ``[gains]``.
    joints : iterable of int, optional
        0-based joints (default all).
    grid : array_like, optional
        Joint angles [rad] (default ``targets.grid(params)``).
    loads : iterable of float, optional
        Tip loads [kg] (default ``targets.loads_kg``).
    table : TorqueTable, optional
        Eq-20 table of the controllers (default eq 19 at 1 A).
    progress : bool
        Show a progress bar.

    Returns
    -------
    GainSchedule
    """
    if arch not in ARCHS:
        raise ConfigError(f"gains: architecture must be one of {ARCHS}, got {arch!r}")
    t0 = time.perf_counter()
    targets = targets or GainTargets.from_params(params)
    model = lz.model_for(params)
    n = params.n
    joints = list(range(n)) if joints is None else [int(j) for j in joints]
    grid = targets.grid(params) if grid is None else np.asarray(grid, dtype=float)
    loads = list(targets.loads_kg) if loads is None else [float(v) for v in loads]
    jobs = [(load, j, th) for load in loads for j in joints for th in grid]
    theta = np.zeros((len(jobs), n))
    for k, (_, j, th) in enumerate(jobs):
        theta[k, j] = th
    ops = lz.trim_many(model, theta, [load for load, _, _ in jobs], params=params)
    lms = loop_models(model, ops, [j for _, j, _ in jobs], arch, targets, table, params)
    rows = []
    it = zip(jobs, ops, lms, strict=True)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, total=len(jobs), desc=f"gains {arch}", unit="design")
    for (load, j, th), op, lm in it:
        inner = design_inner(lm, targets)
        outer = design_outer(lm, inner, targets)
        st = outer.step
        spec = bool(outer.stable and st["SettlingTime"] <= targets.spec_settling_s
                    and st["Overshoot"] <= targets.spec_overshoot_pct)
        rows.append({
            "joint": j + 1, "load_kg": load, "theta_rad": th, "theta_deg": np.rad2deg(th),
            "coil": lm.plant.coil, "current_A": op.current_A[j], "torque_Nm": op.torque_Nm[j],
            "inner_kp": inner.kp, "inner_ki": inner.ki,
            "inner_crossover_radps": inner.crossover_radps,
            "inner_phase_margin_deg": inner.phase_margin_deg,
            "inner_gain_margin_db": inner.gain_margin_db,
            "inner_bandwidth_radps": inner.bandwidth_radps, "inner_met": inner.met,
            "outer_kp": outer.kp, "outer_ki": outer.ki,
            "outer_crossover_radps": outer.crossover_radps,
            "outer_phase_margin_deg": outer.phase_margin_deg,
            "outer_gain_margin_db": outer.gain_margin_db,
            "outer_bandwidth_radps": outer.bandwidth_radps, "rise_time_s": st["RiseTime"],
            "settling_time_s": st["SettlingTime"], "overshoot_pct": st["Overshoot"],
            "stable": outer.stable, "outer_met": outer.met, "spec_met": spec,
            "note": "; ".join(x for x in (inner.note, outer.note) if x)})
    tab = pd.DataFrame(rows, columns=_COLUMNS)
    return GainSchedule(arch, np.asarray(grid, float), tab, targets, time.perf_counter() - t0)


_SCHEDULES: dict = {}


_SCHED_COLS = ("joint", "load_kg", "theta_rad", "outer_kp", "outer_ki", "inner_kp", "inner_ki")


def read_schedule(path: str | Path, arch: str) -> tuple[GainSchedule, Path]:
    """Read a schedule written by ``spinectl gains``: its output folder (gains from
    ``schedule.csv``, exact, and the architecture from ``schedule.toml``), a
    ``schedule.toml`` (checked against ``arch``; gains to 10 digits) or a
    ``schedule.csv``. Returns the schedule and the file the gains came from."""
    path = Path(path)
    toml_path = None
    if path.is_dir():
        toml_path = path / "schedule.toml" if (path / "schedule.toml").exists() else None
        if (path / "schedule.csv").exists():
            path = path / "schedule.csv"
        elif toml_path is not None:
            path = toml_path
        else:
            raise ConfigError(f"--gains: {path}: no schedule.toml or schedule.csv in the folder")
    elif path.suffix == ".toml":
        toml_path = path
    if not path.exists():
        raise ConfigError(f"--gains: {path}: no such file or folder")
    file_arch = None
    if toml_path is not None:
        doc = read_toml(toml_path, "schedule file")
        file_arch = doc.get("arch")
    if path.suffix == ".toml":
        grid = doc.get("theta_grid_rad")
        blocks = doc.get("schedule")
        if not isinstance(grid, list) or not isinstance(blocks, list) or not blocks:
            raise DataError(f"{path}: expected 'theta_grid_rad' and [[schedule]] tables")
        rows = []
        for b, blk in enumerate(blocks, 1):
            for key in ("joint", "load_kg", "outer_kp", "outer_ki", "inner_kp", "inner_ki"):
                if key not in blk:
                    raise DataError(f"{path}: [[schedule]] entry {b}: missing field '{key}'")
            for key in ("outer_kp", "outer_ki", "inner_kp", "inner_ki"):
                if not isinstance(blk[key], list) or len(blk[key]) != len(grid):
                    raise DataError(f"{path}: [[schedule]] entry {b}, field '{key}': expected "
                                    f"{len(grid)} numbers (one per theta_grid_rad point)")
            for k, th in enumerate(grid):
                rows.append({"joint": blk["joint"], "load_kg": blk["load_kg"], "theta_rad": th,
                             **{c: blk[c][k] for c in _SCHED_COLS[3:]}})
        df = pd.DataFrame(rows)
    else:
        df = read_csv(path)
    for col in _SCHED_COLS:
        df[col] = numeric_column(df, col, path)
    if file_arch is not None and file_arch != arch:
        raise ConfigError(f"--gains: {path} is a schedule for architecture {file_arch!r}, "
                          f"not {arch!r} (the inner-loop gains differ in units)")
    df["joint"] = df["joint"].astype(int)
    return GainSchedule(file_arch or arch, np.sort(df["theta_rad"].unique()), df, None), path


def default_schedule(params: SpineParams, arch: str = "current") -> tuple[PIGains, PIGains]:
    """(outer, inner) gains scheduled over the measured angle for the controllers
    ``pi-current-sched`` / ``pi-torque-sched``: the ``[gains]`` targets, the schedule
    load, every joint; computed once per parameter set and architecture (cached)."""
    if arch.startswith("pi-"):
        arch = arch[3:].removesuffix("-sched")
    targets = GainTargets.from_params(params)
    key = (params, arch, targets)
    if key not in _SCHEDULES:
        s = schedule(params, arch, targets, loads=[targets.schedule_load_kg])
        _SCHEDULES[key] = s.gains(targets.schedule_load_kg)
    return _SCHEDULES[key]


# ------------------------------------------------------------------ CLI

def _cmd_gains(a) -> int:
    from . import io

    par = load_params(a.params)
    arch = a.arch.removeprefix("pi-")
    targets = GainTargets.from_params(par)
    changes = {}
    if a.points is not None:
        changes["grid_points"] = a.points
    if a.crossover is not None:
        changes["outer_crossover_radps"] = a.crossover
    if a.phase_margin is not None:
        changes["outer_phase_margin_deg"] = a.phase_margin
    if a.bandwidth is not None:
        changes["inner_bandwidth_radps"] = a.bandwidth
    if a.load_kg is not None:
        changes["loads_kg"] = tuple(a.load_kg)
    targets = targets.with_(**changes) if changes else targets
    if targets.grid_points < 3:
        raise ConfigError("--points: expected an integer >= 3")
    io.check_writable(a.out, a.force)
    sch = schedule(par, arch, targets, progress=not a.quiet)
    with io.output_dir(a.out, a.force) as tmp:
        sch.to_csv(tmp / "schedule.csv")
        (tmp / "schedule.toml").write_text(sch.to_toml())
        for load in sch.loads_kg:
            sch.plot(tmp / f"gains_load{load:g}kg.png", load)
    print(sch.summary())
    print(f"wrote {a.out}/schedule.csv, schedule.toml and the plots")
    return 0


def add_cli(sub) -> None:
    """Register ``spinectl gains``."""
    p = sub.add_parser(
        "gains", help="design PI gain schedules of the cascaded controllers",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Design the outer position PI and the inner current (pi-current) or torque "
        "(pi-torque) PI of every joint at each angle of a grid across the joint range, from the "
        "linearized model and the targets of the [gains] table (inner bandwidth, outer "
        "crossover and phase margin). Writes schedule.csv (gains, margins, crossover, "
        "bandwidth, step response per joint, load and angle), schedule.toml and plots of "
        "gains and margins vs angle into the --out folder.",
        epilog="examples:\n"
        "  spinectl gains --arch pi-current --out sched/\n"
        "  spinectl gains --arch pi-torque --crossover 8 --phase-margin 55 --out sched2/\n"
        "  spinectl gains --arch pi-current --points 21 --load-kg 0 0.458 --out s3/ --force\n")
    p.add_argument("--arch", choices=("pi-current", "pi-torque"), default="pi-current",
                   help="architecture 1 (current loop) or 2 (torque loop)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--params", type=Path, help="spine parameter file (default: shipped P1)")
    p.add_argument("--points", type=int, help="grid angles across the range (default [gains])")
    p.add_argument("--crossover", type=float, metavar="RADPS",
                   help="outer crossover target [rad/s] for every joint")
    p.add_argument("--phase-margin", type=float, metavar="DEG",
                   help="outer phase margin target [deg]")
    p.add_argument("--bandwidth", type=float, metavar="RADPS",
                   help="inner loop bandwidth target [rad/s]")
    p.add_argument("--load-kg", type=float, nargs="+", help="tip loads to tabulate [kg]")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_gains)
