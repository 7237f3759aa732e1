"""The paper's two cascaded PI position controllers (Section IV, Figs 13-14).

Both architectures share the outer loop: a discrete PI position controller per
joint, sampled every ``outer_dt_s``, turns the position error into a desired
joint torque tau*. The sign of tau* selects the coil (left coil, coil 1, for
tau* >= 0; the other coil gets no drive and its inner integrator is frozen). The
inner loop, sampled every ``inner_dt_s``, drives the selected coil's buck
converter with a duty cycle saturated to [0, 1] (conditional-integration
anti-windup):

* ``arch="current"`` (Fig 13, architecture 1): the torque-to-current conversion
  of eq 20, i* = sqrt(|tau*| / tau_lookup(theta)), and a PI *current* controller
  on i* - i.
* ``arch="torque"`` (Fig 14, architecture 2): the torque estimate of eq 20,
  tau_hat = tau_lookup(theta) i^2, and a PI *torque* controller on |tau*| - tau_hat.

``tau_lookup`` is the normalised torque at 1 A of :class:`spinectl.lookup.TorqueTable`
(left coil; the right coil reads it mirrored). The desired torque is limited to
what the selected coil gives at the current limit, tau_lookup(theta) i_max^2.

The whole controller step, for every joint, is ONE CasADi Function
``(xc, meas, cmd, pc) -> (xc_next, u, aux)`` evaluated every plant sample
(:meth:`CascadedPI.build`); a sample counter in the controller state runs the
two loops at their own rates. The gains, sample-time ratios and the current
limit are numeric parameters ``pc`` (:meth:`CascadedPI.pvec`), so new gains do
not recompile; the torque table and a gain schedule's angle grid are part of the
Function's structure (:meth:`CascadedPI.cache_key`).

Controller state ``xc`` (length 1 + 6N): sample counter, outer integrators [N m]
(N), held tau* [N m] (N), inner integrators [duty] of the left then right coils
(2N), held duty cycles (2N). A PIDF position loop (outer gains with ``kd``) adds the
angle of the last outer sample [rad] (N) and the filtered angle rate [rad/s] (N): its
derivative acts on the measured angle, ``- kd s / (filter_s s + 1) theta``, discretised
by backward Euler. A :class:`ReferenceGovernor` adds the shaped reference [rad] (N), its
ramp rate [rad/s] (N) and the last limited target [rad] (N).

What the model shows with the default gains of ``data/spine_p1.toml`` (tests in
``tests/test_controllers.py``): architecture 1 tracks the 1 and 2 deg steps of joint
5 on coil 1 and chatters from 3 deg on, snapping into the upper stop again and
again. The cause is the magnetic negative stiffness d tau/d theta at fixed
current (4.3 N m/rad at the 3 deg hold point, 9.6 at 4 deg, against a net spring
stiffness of 1.93): eq 20 compensates it through the measured angle only within
the current loop's bandwidth, which falls as the coil inductance grows with the
angle. Architecture 2 holds the same steps: its loop gain d tau_hat/d i =
2 tau_lookup(theta) i grows with the angle faster than the inductance.
"""

from __future__ import annotations

import hashlib
from types import SimpleNamespace

import casadi as ca
import numpy as np

from .errors import ConfigError
from .gains import PIGains, ReferenceGovernor
from .lookup import TorqueTable
from .mechanics import MECH_PARAMS, mech_vector, mechanics_function
from .params import SpineParams
from .simulate import RolledController, Sensors

ARCHS = ("current", "torque")

#: Gain names of the ``[control]`` table per inner-loop architecture (kp, ki).
_INNER_KEYS = {"current": ("current_kp_per_A", "current_ki_per_As"),
               "torque": ("torque_kp_per_Nm", "torque_ki_per_Nms")}
_OUTER_KEYS = ("position_kp_Nm_per_rad", "position_ki_Nm_per_rads")

#: The share of the model's holding torque that a scheduled PI controller feeds forward
#: (``pi-*-sched``, and ``export-c`` of a PI schedule). The eq-20 estimate under-reads
#: the coil's torque by 10-16 % at the Fig 16 holds (under 1 A the coil gives more than
#: tau_lookup i^2), so the whole holding torque puts joint 5 past its reference and, on
#: the limited 4 deg step, onto the stop. 0.6 is the largest share tried (0.5, 0.6, 0.7,
#: 0.85, 1) with which no run of the default comparison's PI schedules touches a stop
#: (0.7 puts the base joint on it once in the limited, loaded 4 deg hold): it stays short
#: of every hold and the integrators close the rest from below.
SCHEDULED_PI_FEEDFORWARD = 0.6


# --------------------------------------------------------------------------- [control] table

def default_gains(params: SpineParams, arch: str = "current") -> tuple[PIGains, PIGains]:
    """The fixed gains of an architecture from the ``[control]`` table.

    Parameters
    ----------
    params : SpineParams
    arch : {"current", "torque"}
        Inner-loop architecture.

    Returns
    -------
    outer, inner : PIGains
        Position-loop gains and inner-loop gains.
    """
    if arch not in ARCHS:
        raise ConfigError(f"controller architecture: expected one of {ARCHS}, got {arch!r}")
    n = params.n
    where = params.source or "parameters"
    outer = PIGains.fixed(*(params.control.gain(k, where) for k in _OUTER_KEYS), n)
    inner = PIGains.fixed(*(params.control.gain(k, where) for k in _INNER_KEYS[arch]), n)
    return outer, inner


def default_sensors(params: SpineParams) -> Sensors:
    """Sensor models from the ``[control]`` table (ideal where the fields are absent).

    Parameters
    ----------
    params : SpineParams
        Its ``[control]`` table's ``encoder_resolution_rad`` [rad], ``current_noise_A``
        [A] and ``sensor_seed``.

    Returns
    -------
    Sensors
    """
    c = params.control
    return Sensors(encoder_rad=c.encoder_resolution_rad, current_noise_A=c.current_noise_A,
                   seed=c.sensor_seed)


# --------------------------------------------------------------------------- controller

def _ratio(dt: float, plant_dt: float, what: str) -> int:
    r = dt / plant_dt
    if round(r) < 1 or abs(r - round(r)) > 1e-9:
        raise ConfigError(f"timing.{what}: {dt} s is not a whole multiple of the plant sample "
                          f"time {plant_dt} s")
    return int(round(r))


class CascadedPI(RolledController):
    """Cascaded PI position control of every joint (paper Figs 13 and 14).

    Parameters
    ----------
    params : SpineParams
        Supplies N, the sample times ([timing]), the current limit, the default
        gains ([control]) and the default torque table (eq 19 at 1 A).
    arch : {"current", "torque"}
        Inner loop: PI current control after eq-20 torque-to-current conversion
        (architecture 1, Fig 13) or PI torque control on the eq-20 torque estimate
        (architecture 2, Fig 14).
    outer, inner : PIGains, optional
        Position-loop gains (tau* [N m] from the error [rad]) and inner-loop gains
        (duty from the current [A] or torque [N m] error). Default: ``[control]``.
    table : TorqueTable, optional
        Normalised torque at 1 A; default ``TorqueTable.for_params(params)`` (the
        spine's coil model at 1 A over its joint range).
    name : str, optional
        Label in results (default ``"pi-current"`` / ``"pi-torque"``, ``"pid-..."`` for
        PIDF outer gains).
    governor : ReferenceGovernor, optional
        Limit and shape the references (the scheduled controllers' certified envelope).
    feedforward_load_kg : float, optional
        Add the holding torque of the (shaped) reference pose with this tip load [kg] to
        tau*, from the model's statics (eq 14 at rest: g(theta*) + K theta*), so that the
        integrators correct only the model's error. None: no feedforward (the paper's
        loops).
    feedforward_fraction : float
        The share (0, 1] of that holding torque fed forward. Below 1 where the eq-20
        estimate under-reads the coil's torque (at currents under 1 A the coil gives more
        than ``tau_lookup i^2``), so that the fed-forward torque stays short of the hold
        and the integrators close the rest from below instead of unwinding an overshoot.

    Notes
    -----
    The multi-rate timing assumes the plant runs at ``params.timing.plant_dt_s``.
    Logged signals (``aux``): ``tau_ref{j}_Nm`` (tau*), ``tau_hat{j}_Nm``
    (eq-20 torque estimate of the selected coil), ``i_ref_left{j}_A`` and
    ``i_ref_right{j}_A`` (the coil current references; for the torque
    architecture the current that eq 20 says gives tau*); with a governor also
    ``ref_shaped{j}_rad`` (the reference the position loop tracks) and
    ``ref_limited{j}`` (1 where the reference lies outside the envelope).
    """

    command = "reference"

    def __init__(self, params: SpineParams, arch: str = "current", outer: PIGains | None = None,
                 inner: PIGains | None = None, table: TorqueTable | None = None,
                 name: str | None = None, governor: ReferenceGovernor | None = None,
                 feedforward_load_kg: float | None = None, feedforward_fraction: float = 1.0):
        if arch not in ARCHS:
            raise ConfigError(f"controller architecture: expected one of {ARCHS}, got {arch!r}")
        self.params = params
        self.arch = arch
        n = params.n
        if outer is None or inner is None:
            d_outer, d_inner = default_gains(params, arch)
            outer = outer or d_outer
            inner = inner or d_inner
        for what, g in (("outer", outer), ("inner", inner)):
            if not isinstance(g, PIGains):
                raise ConfigError(f"{what} gains: expected PIGains, got {type(g).__name__}")
            if g.n != n:
                raise ConfigError(f"{what} gains: {g.n} joints, the spine has {n}")
        if inner.rate:
            raise ConfigError("inner gains: the current / torque loop is a PI (no kd)")
        if governor is not None and len(governor.envelope_rad) != n:
            raise ConfigError(f"reference governor: {len(governor.envelope_rad)} envelope "
                              f"values, the spine has {n} joints")
        if feedforward_load_kg is not None and not (np.isfinite(feedforward_load_kg)
                                                    and feedforward_load_kg >= 0):
            raise ConfigError(f"feedforward_load_kg: expected a tip load >= 0 kg, got "
                              f"{feedforward_load_kg!r}")
        if not (np.isfinite(feedforward_fraction) and 0 < feedforward_fraction <= 1):
            raise ConfigError(f"feedforward_fraction: expected a share in (0, 1], got "
                              f"{feedforward_fraction!r}")
        self.outer = outer
        self.inner = inner
        self.governor = governor
        self.feedforward_load_kg = (None if feedforward_load_kg is None
                                    else float(feedforward_load_kg))
        self.feedforward_fraction = float(feedforward_fraction)
        self.table = table or TorqueTable.for_params(params)
        self.name = name or f"{'pid' if outer.rate else 'pi'}-{arch}"
        t = params.timing
        self.r_outer = _ratio(t.outer_dt_s, t.plant_dt_s, "outer_dt_s")
        self.r_inner = _ratio(t.inner_dt_s, t.plant_dt_s, "inner_dt_s")
        if self.r_outer % self.r_inner:
            raise ConfigError(f"timing.outer_dt_s: {t.outer_dt_s} s is not a whole multiple of "
                              f"inner_dt_s = {t.inner_dt_s} s")
        self.nxc = 1 + 6 * n + 2 * n * outer.rate + 3 * n * (governor is not None)
        j = range(1, n + 1)
        self.aux_names = tuple([f"tau_ref{k}_Nm" for k in j] + [f"tau_hat{k}_Nm" for k in j]
                               + [f"i_ref_left{k}_A" for k in j]
                               + [f"i_ref_right{k}_A" for k in j]
                               + ([f"ref_shaped{k}_rad" for k in j] + [f"ref_limited{k}"
                                                                       for k in j]
                                  if governor is not None else []))
        self._fn = None

    # ----------------------------------------------------------------- parameters
    def pvec(self) -> np.ndarray:
        """The numeric parameters of the step Function.

        Returns
        -------
        numpy.ndarray
            ``[outer gains, inner gains, outer_dt_s, inner_dt_s, r_outer, r_inner,
            current_limit_A]`` (see :meth:`PIGains.vector` for the gain layout), then the
            derivative filter's ``filter_s`` of PIDF outer gains, then a governor's
            ``envelope_rad`` (N) and ``ramp_s``, then the feedforward's mechanical
            parameters (:data:`spinectl.mechanics.MECH_PARAMS`, the tip load among them),
            joint springs [N m/rad] (N) and ``feedforward_fraction``.
        """
        t = self.params.timing
        extra = [[self.outer.filter_s]] if self.outer.rate else []
        if self.governor is not None:
            extra += [self.governor.envelope_rad, [self.governor.ramp_s]]
        if self.feedforward_load_kg is not None:
            extra += [mech_vector(self.params, self.feedforward_load_kg),
                      self.params.mechanics.springs_Nm_per_rad, [self.feedforward_fraction]]
        return np.concatenate([self.outer.vector(), self.inner.vector(),
                               [t.outer_dt_s, t.inner_dt_s, self.r_outer, self.r_inner,
                                self.params.electrical.current_limit_A], *extra])

    def with_gains(self, outer: PIGains | None = None, inner: PIGains | None = None,
                   name: str | None = None) -> CascadedPI:
        """A copy with other gains (same compiled Function when the structure matches).

        Parameters
        ----------
        outer, inner : PIGains, optional
            New position-loop and inner-loop gains (default: this controller's).
        name : str, optional
            Label of the copy (default: this controller's).

        Returns
        -------
        CascadedPI
        """
        return CascadedPI(self.params, self.arch, outer or self.outer, inner or self.inner,
                          self.table, name or self.name, self.governor,
                          self.feedforward_load_kg, self.feedforward_fraction)

    @property
    def dt_s(self) -> float:
        """Sample time [s] of the fastest loop (the inner loop's ``timing.inner_dt_s``)."""
        return self.params.timing.inner_dt_s

    def cache_key(self) -> str:
        """What the step Function's structure depends on.

        Returns
        -------
        str
            Architecture, N, the gains' structures (fixed or the schedule's grid) and a
            hash of the torque table.
        """
        h = hashlib.sha256(np.array(self.table.theta_rad + self.table.torque_Nm_per_A2
                                    ).tobytes()).hexdigest()[:12]
        gov = ("-gov" if self.governor is not None else "") + (
            "-ff" if self.feedforward_load_kg is not None else "")
        return (f"CascadedPI-{self.arch}-n{self.params.n}-o{self.outer.structure()}"
                f"-i{self.inner.structure()}-t{h}{gov}")

    def xc0(self, model, x0: np.ndarray) -> np.ndarray:
        """The initial controller state: zero counters, integrators and held outputs; the
        derivative's last angle and the governor's shaped reference at the initial angles.

        Parameters
        ----------
        model : Spine
        x0 : numpy.ndarray or None
            Initial plant state (its first N entries are the joint angles [rad]; None:
            upright).

        Returns
        -------
        numpy.ndarray
            Length :attr:`nxc`.
        """
        n = self.params.n
        xc = np.zeros(self.nxc)
        th0 = np.zeros(n) if x0 is None else np.asarray(x0, float)[:n]
        k = 1 + 6 * n
        if self.outer.rate:
            xc[k:k + n] = th0
            k += 2 * n
        if self.governor is not None:
            env = np.asarray(self.governor.envelope_rad)
            xc[k:k + n] = np.clip(th0, -env, env)
            xc[k + 2 * n:k + 3 * n] = xc[k:k + n]
        return xc

    # ----------------------------------------------------------------- the step
    def build(self, model=None) -> ca.Function:
        """The controller step ``(xc, meas, cmd, pc) -> (xc_next, u, aux)``.

        Parameters
        ----------
        model : Spine, optional
            Checked for the number of joints.

        Returns
        -------
        casadi.Function
            ``meas = [theta (N), i_left (N), i_right (N)]`` [rad, A], ``cmd`` the joint
            references [rad] (N), ``u = [duty_left (N), duty_right (N)]``; built once
            and kept.
        """
        if self._fn is not None:
            return self._fn
        n = self.params.n
        if model is not None and model.n != n:
            raise ConfigError(f"controller for {n} joints, model has {model.n}")
        xc = ca.SX.sym("xc", self.nxc)
        meas = ca.SX.sym("meas", 3 * n)
        ref = ca.SX.sym("cmd", n)
        npc = self.pvec().size
        pc = ca.SX.sym("pc", npc)
        no, ni = self.outer.vector().size, self.inner.vector().size
        pv_out, pv_in = pc[:no], pc[no:no + ni]
        dt_o, dt_i, r_o, r_i, i_max = (pc[no + ni + k] for k in range(5))
        q = no + ni + 5  # the optional parameters: filter_s, then the governor's

        k = xc[0]
        i_out = xc[1:1 + n]
        tau_held = xc[1 + n:1 + 2 * n]
        i_in = xc[1 + 2 * n:1 + 4 * n]
        d_held = xc[1 + 4 * n:1 + 6 * n]
        th = meas[:n]
        i_l, i_r = meas[n:2 * n], meas[2 * n:]
        outer_now = k == 0
        inner_now = ca.fmod(k, r_i) == 0
        lookup = self.table.casadi()

        kp_o, ki_o, kd_o = _gains_at(self.outer, pv_out, th, "sched_outer")
        kp_i, ki_i, _ = _gains_at(self.inner, pv_in, th, "sched_inner")

        x_next = [None] * self.nxc
        u_l, u_r, aux_tr, aux_th, aux_il, aux_ir = [], [], [], [], [], []
        x_next[0] = ca.if_else(k + 1 >= r_o, 0, k + 1)
        xs = 1 + 6 * n  # the optional states
        rate = [ca.SX(0)] * n
        if self.outer.rate:
            rate = self._filtered_rates(xc, th, pc[q], xs, dt_o, outer_now, x_next)
            q, xs = q + 1, xs + 2 * n
        target = [ref[j] for j in range(n)]
        aux_gov = []
        if self.governor is not None:
            target, aux_gov = self._governed(xc, ref, pc, q, xs, dt_o, outer_now, x_next)
            q += n + 1
        ff = self._feedforward(target, pc, q)
        st = SimpleNamespace(i_out=i_out, tau_held=tau_held, i_in=i_in, d_held=d_held,
                             i_l=i_l, i_r=i_r, outer_now=outer_now, inner_now=inner_now,
                             dt_o=dt_o, dt_i=dt_i, i_max=i_max, lookup=lookup)
        for j in range(n):
            s, tl, tau_ref = self._position_step(
                j, st, target[j] - th[j], th[j], (kp_o[j], ki_o[j], kd_o[j]), rate[j], ff[j],
                x_next)
            d_l, d_r, tau_hat, i_ref = self._coil_step(j, st, s, tl, tau_ref,
                                                       (kp_i[j], ki_i[j]), x_next)
            u_l.append(d_l)
            u_r.append(d_r)
            aux_tr.append(tau_ref)
            aux_th.append(tau_hat)
            aux_il.append(s * i_ref)
            aux_ir.append((1 - s) * i_ref)
        outs = ca.cse([ca.vertcat(*x_next), ca.vertcat(*u_l, *u_r),
                       ca.vertcat(*aux_tr, *aux_th, *aux_il, *aux_ir, *aux_gov)])
        self._fn = ca.Function(f"cascaded_pi_{self.arch}", [xc, meas, ref, pc], outs,
                               ["xc", "meas", "cmd", "pc"], ["xc_next", "u", "aux"])
        return self._fn

    def _feedforward(self, target, pc, q: int) -> list:
        """The fed-forward share of the (shaped) reference pose's holding torque [N m],
        eq 14 at rest: f (g(theta*) + K theta*) (zero without ``feedforward_load_kg``)."""
        n = self.params.n
        if self.feedforward_load_kg is None:
            return [ca.SX(0)] * n
        nm = len(MECH_PARAMS)
        g = mechanics_function(n)(ca.vertcat(*target), ca.SX.zeros(n), pc[q:q + nm])[2]
        share = pc[q + nm + n]
        return [share * (g[j] + pc[q + nm + j] * target[j]) for j in range(n)]

    def _position_step(self, j: int, st, e, th_j, gains, rate_j, ff_j, x_next):
        """Joint j's discrete PI(DF) position controller -> desired torque tau* [N m],
        limited to what the coil selected by sign(tau*) gives at the current limit, with
        conditional-integration anti-windup. Returns (coil selected: 1 left, 0 right,
        tau_lookup of that coil [N m/A^2], tau*)."""
        n = self.params.n
        kp, ki, kd = gains
        v = kp * e + st.i_out[j] - kd * rate_j + ff_j
        s = ca.if_else(st.outer_now, v, st.tau_held[j]) >= 0  # coil selection by sign(tau*)
        tl = st.lookup((2 * s - 1) * th_j)  # normalised torque of the selected coil
        tau_lim = tl * st.i_max**2  # what the selected coil gives at the current limit
        v_sat = ca.fmin(ca.fmax(v, -tau_lim), tau_lim)
        integrate = ca.logic_or(v == v_sat, e * v < 0)  # anti-windup
        x_next[1 + j] = ca.if_else(st.outer_now, st.i_out[j] + integrate * ki * st.dt_o * e,
                                   st.i_out[j])
        tau_ref = ca.if_else(st.outer_now, v_sat, st.tau_held[j])
        x_next[1 + n + j] = tau_ref
        return s, tl, tau_ref

    def _coil_step(self, j: int, st, s, tl, tau_ref, gains, x_next):
        """Joint j's eq-20 conversion and inner PI current / torque controller -> duty of
        the selected coil (the other coil's integrator frozen). Returns (duty left, duty
        right, torque estimate [N m], current reference [A])."""
        n = self.params.n
        kp, ki = gains
        mag = ca.fabs(tau_ref)
        i_sel = ca.if_else(s, st.i_l[j], st.i_r[j])
        i_ref = ca.fmin(ca.sqrt(mag / tl), st.i_max)  # eq 20: i* = sqrt(|tau*| / tau_lookup)
        tau_hat = tl * i_sel**2  # eq 20: torque estimate of the selected coil
        err = i_ref - i_sel if self.arch == "current" else mag - tau_hat
        i_int = ca.if_else(s, st.i_in[j], st.i_in[n + j])
        dv = kp * err + i_int
        d = ca.fmin(ca.fmax(dv, 0), 1)
        ok = ca.logic_or(dv == d, (dv > 1) * (err < 0) + (dv < 0) * (err > 0))
        i_int_new = ca.if_else(st.inner_now, i_int + ok * ki * st.dt_i * err, i_int)
        d_l = ca.if_else(st.inner_now, s * d, st.d_held[j])
        d_r = ca.if_else(st.inner_now, (1 - s) * d, st.d_held[n + j])
        # the unselected coil's integrator is frozen until its coil is selected again
        x_next[1 + 2 * n + j] = ca.if_else(s, i_int_new, st.i_in[j])
        x_next[1 + 3 * n + j] = ca.if_else(s, st.i_in[n + j], i_int_new)
        x_next[1 + 4 * n + j] = d_l
        x_next[1 + 5 * n + j] = d_r
        return d_l, d_r, tau_hat, i_ref

    def _filtered_rates(self, xc, th, tf, xs: int, dt_o, outer_now, x_next) -> list:
        """The PIDF derivative's step: backward Euler of s / (tf s + 1) on each measured
        angle, y_k = (tf y_k-1 + theta_k - theta_k-1) / (tf + dt), on outer samples.
        Writes the last angles and rates into ``x_next``; returns the rates [rad/s]."""
        n = self.params.n
        th_prev, y_prev = xc[xs:xs + n], xc[xs + n:xs + 2 * n]
        rate = []
        for j in range(n):
            y = (tf * y_prev[j] + th[j] - th_prev[j]) / (tf + dt_o)
            rate.append(ca.if_else(outer_now, y, y_prev[j]))
            x_next[xs + j] = ca.if_else(outer_now, th[j], th_prev[j])
            x_next[xs + n + j] = rate[j]
        return rate

    def _governed(self, xc, ref, pc, q: int, xs: int, dt_o, outer_now, x_next):
        """The governor's step: each reference limited to the envelope, and every change
        of the limited target shaped into a ramp of ``ramp_s`` from the shaped reference.
        Writes the governor's next states into ``x_next``; returns the shaped references
        and the aux signals (shaped references, then the limited flags)."""
        n = self.params.n
        env, ramp = pc[q:q + n], pc[q + n]
        r_int, slope, last = xc[xs:xs + n], xc[xs + n:xs + 2 * n], xc[xs + 2 * n:xs + 3 * n]
        shaped, limited = [], []
        for j in range(n):
            tgt = ca.fmin(ca.fmax(ref[j], -env[j]), env[j])
            new = ca.logic_and(outer_now, tgt != last[j])
            sl = ca.if_else(new, (tgt - r_int[j]) / ramp, slope[j])
            step = r_int[j] + sl * dt_o
            moved = ca.if_else(sl >= 0, ca.fmin(step, tgt), ca.fmax(step, tgt))
            r_new = ca.if_else(outer_now, moved, r_int[j])
            x_next[xs + j] = r_new
            x_next[xs + n + j] = sl
            x_next[xs + 2 * n + j] = ca.if_else(outer_now, tgt, last[j])
            shaped.append(r_new)
            limited.append(ca.fabs(ref[j]) > env[j])
        return shaped, shaped + limited

    def __repr__(self):
        t = self.params.timing
        gov = "" if self.governor is None else f", {self.governor}"
        return (f"CascadedPI({self.name}: arch={self.arch}, outer {self.outer} every "
                f"{t.outer_dt_s:g} s, inner {self.inner} every {t.inner_dt_s:g} s, "
                f"table {len(self.table.theta_rad)} points{gov})")


def lookup_mode(grid) -> str:
    """CasADi interpolant index search: floored division on uniform grids, else a scan.

    Parameters
    ----------
    grid : array_like
        The interpolant's grid.

    Returns
    -------
    str
        ``"exact"`` for a uniform grid, else ``"linear"``.
    """
    d = np.diff(np.asarray(grid, dtype=float))
    # CasADi checks the spacing to about 1e-12 (a grid read back from 10 digits fails it)
    return "exact" if d.size and np.allclose(d, d[0], rtol=2e-13, atol=0) else "linear"


def _gains_at(g: PIGains, pv, th, name: str):
    """Symbolic (kp, ki, kd) per joint: fixed entries of ``pv``, or the schedule
    interpolated linearly in the measured angle (clamped to the grid's ends); kd is 0
    for a PI loop."""
    n = g.n
    w = 3 if g.rate else 2
    if not g.scheduled:
        kd = [pv[2 * n + j] for j in range(n)] if g.rate else [ca.SX(0)] * n
        return [pv[j] for j in range(n)], [pv[n + j] for j in range(n)], kd
    grid = [float(x) for x in g.theta_grid_rad]
    m = len(grid)
    interp = ca.interpolant(name, "linear", [grid], w,  # values parametric: pc entries
                            {"lookup_mode": [lookup_mode(grid)]})
    kp, ki, kd = [], [], []
    for j in range(n):
        thc = ca.fmin(ca.fmax(th[j], grid[0]), grid[-1])
        val = interp(thc, pv[w * m * j:w * m * (j + 1)])
        kp.append(val[0])
        ki.append(val[1])
        kd.append(val[2] if g.rate else ca.SX(0))
    return kp, ki, kd
