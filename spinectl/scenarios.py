"""Scenarios: what a run applies to the spine over time.

A scenario holds piecewise-constant (zero-order hold) signals sampled onto the
plant's time grid: joint references [rad] for closed-loop runs, duty cycles for
open-loop runs, external joint torques [N m], the tip load [kg] and the initial
angles. Signals are plain arrays, so a scenario hashes and pickles cleanly.
"""

from __future__ import annotations

import hashlib
import inspect
import json
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path

import numpy as np

from .errors import DataError
from .io import open_table

#: The constant joint torques of the paper's Fig 9 test [N m] (sourced).
FIG9_TORQUES_NM = (0.5751, 0.4224, 0.2748, 0.1434, 0.0445)


def _json_default(obj):
    """JSON form of a scenario's parts: a dataclass as its fields, one level at a time (what
    :func:`dataclasses.asdict` writes, without its deep copy of every sample), else ``str``."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in fields(obj)}
    return str(obj)


@dataclass(frozen=True)
class Signal:
    """Zero-order-hold signal: ``values[k]`` holds from ``times[k]`` to ``times[k+1]``.

    Parameters
    ----------
    times : tuple of float
        Break times [s], increasing, starting at 0.
    values : tuple of tuple of float
        One row per break time, one column per channel.
    """

    times: tuple[float, ...]
    values: tuple[tuple[float, ...], ...]

    @classmethod
    def constant(cls, value) -> Signal:
        """A signal that holds one value from time 0.

        Parameters
        ----------
        value : float or array_like
            One value per channel.

        Returns
        -------
        Signal
        """
        return cls((0.0,), (tuple(float(v) for v in np.atleast_1d(value)),))

    @classmethod
    def from_arrays(cls, times, values) -> Signal:
        """A signal from break times and a table of values.

        Parameters
        ----------
        times : array_like
            Break times [s], increasing, starting at 0.
        values : array_like
            One row per break time (or one column; transposed to match).

        Returns
        -------
        Signal
        """
        t = np.asarray(times, dtype=float).ravel()
        v = np.atleast_2d(np.asarray(values, dtype=float))
        if v.shape[0] != t.size:
            v = v.T
        return cls(tuple(t), tuple(tuple(r) for r in v))

    @property
    def width(self) -> int:
        """The number of channels."""
        return len(self.values[0])

    def sample(self, t) -> np.ndarray:
        """Values at times ``t`` (zero-order hold).

        Parameters
        ----------
        t : array_like
            Times [s].

        Returns
        -------
        ndarray
            Shape (len(t), width).
        """
        idx = np.searchsorted(np.asarray(self.times), np.asarray(t), side="right") - 1
        return np.asarray(self.values)[np.clip(idx, 0, None)]


@dataclass(frozen=True)
class Scenario:
    """A named run specification.

    Parameters
    ----------
    name : str
    duration_s : float
        Simulated time [s].
    reference : Signal, optional
        Joint angle references [rad] (closed loop), N channels.
    duty : Signal, optional
        Duty cycles (open loop), 2N channels: left coils then right coils.
    torque : Signal, optional
        External joint torques [N m], N channels (disturbances, the fig9 torques).
    load_kg : float
        Tip load mass [kg].
    theta0 : tuple of float, optional
        Initial joint angles [rad] (default upright).
    description : str
    meta : dict
        Free-form labels (step amplitude, joint, ...) carried into reports.
    """

    name: str
    duration_s: float
    reference: Signal | None = None
    duty: Signal | None = None
    torque: Signal | None = None
    load_kg: float = 0.0
    theta0: tuple[float, ...] | None = None
    description: str = ""
    meta: dict = field(default_factory=dict)

    def key(self) -> str:
        """Stable hash of everything that defines the scenario.

        Returns
        -------
        str
            16 hex digits.
        """
        text = json.dumps(_json_default(self), sort_keys=True, default=_json_default)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def fig9(n: int = 5, duration_s: float = 3.0) -> Scenario:
    """Paper Fig 9: constant joint torques applied directly (no coils).

    Parameters
    ----------
    n : int
        Joints of the spine (the test is defined for 5).
    duration_s : float
        Simulated time [s].

    Returns
    -------
    Scenario
    """
    if n != len(FIG9_TORQUES_NM):
        raise DataError(f"scenario fig9: defined for 5 joints, the spine has {n}")
    return Scenario("fig9", duration_s, torque=Signal.constant(FIG9_TORQUES_NM),
                    description="constant joint torques of Fig 9 applied directly (no coils)")


def constant_torque(n: int, torque_Nm, duration_s: float = 1.0) -> Scenario:
    """Open loop with constant external joint torques, no coils.

    Parameters
    ----------
    n : int
        Joints of the spine.
    torque_Nm : float or array_like
        Joint torques [N m] (a scalar is broadcast).
    duration_s : float
        Simulated time [s].

    Returns
    -------
    Scenario
    """
    tau = np.broadcast_to(np.asarray(torque_Nm, dtype=float), (n,))
    if not np.all(np.isfinite(tau)):
        raise DataError(f"joint torques: expected finite values, got {tau.tolist()}")
    return Scenario("torque", duration_s, torque=Signal.constant(tau),
                    description="constant joint torques applied directly (no coils)")


def constant_duty(n: int, duty_left, duty_right=0.0, duration_s: float = 1.0) -> Scenario:
    """Open loop with constant duty cycles per coil (scalars broadcast over joints).

    Parameters
    ----------
    n : int
        Joints of the spine.
    duty_left, duty_right : float or array_like
        Duty cycles in [0, 1] of the left and right coils.
    duration_s : float
        Simulated time [s].

    Returns
    -------
    Scenario
    """
    d = np.concatenate([np.broadcast_to(duty_left, (n,)), np.broadcast_to(duty_right, (n,))])
    if np.any(d < 0) or np.any(d > 1):
        raise DataError(f"duty cycles: expected values in [0, 1], got {d.tolist()}")
    return Scenario("duty", duration_s, duty=Signal.constant(d),
                    description="constant duty cycles, open loop")


def from_csv(path: str | Path, n: int, name: str | None = None) -> Scenario:
    """Scenario from a CSV time series (zero-order hold between rows).

    Columns: ``t_s`` and any of ``duty_left{j}``/``duty_right{j}`` (open loop),
    ``tau{j}_Nm`` (external joint torques), ``ref{j}_rad`` or ``ref{j}_deg``
    (references), for j = 1..N; missing channels of a group are 0.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    n : int
        Joints of the spine.
    name : str, optional
        Scenario name (default: the file's stem).

    Returns
    -------
    Scenario

    Raises
    ------
    DataError
        Naming the file, the row and the column that is wrong.
    """
    path = Path(path)
    tab = open_table(path)
    if "t_s" not in tab.columns:
        tab.fail("missing column 't_s' (time in seconds)")
    df = tab.load(tab.columns, finite=True).frame()
    t = df["t_s"].to_numpy()
    if t[0] != 0 or np.any(np.diff(t) <= 0):
        raise DataError(f"{path}: column 't_s': expected increasing times starting at 0")

    def group(fmt, scale=1.0, alt=None):
        cols = [fmt.format(j + 1) for j in range(n)]
        alts = [alt.format(j + 1) for j in range(n)] if alt else []
        if not any(c in df.columns for c in cols + alts):
            return None
        out = np.zeros((t.size, n))
        for j in range(n):
            if cols[j] in df.columns:
                out[:, j] = df[cols[j]].to_numpy()
            elif alts and alts[j] in df.columns:
                out[:, j] = np.deg2rad(df[alts[j]].to_numpy())
        return out * scale

    dl, dr = group("duty_left{}"), group("duty_right{}")
    duty = None
    if dl is not None or dr is not None:
        d = np.hstack([dl if dl is not None else np.zeros((t.size, n)),
                       dr if dr is not None else np.zeros((t.size, n))])
        if np.any(d < 0) or np.any(d > 1):
            r, c = np.argwhere((d < 0) | (d > 1))[0]
            raise DataError(f"{path}: row {r + 2}: duty cycles must lie in [0, 1], got {d[r, c]}")
        duty = Signal.from_arrays(t, d)
    tau = group("tau{}_Nm")
    ref = group("ref{}_rad", alt="ref{}_deg")
    if duty is None and tau is None and ref is None:
        raise DataError(f"{path}: no signal columns (expected duty_left1.., tau1_Nm.., "
                        "ref1_rad.. or ref1_deg..)")
    return Scenario(name or path.stem, float(t[-1]) if t.size > 1 else 1.0, duty=duty,
                    torque=None if tau is None else Signal.from_arrays(t, tau),
                    reference=None if ref is None else Signal.from_arrays(t, ref),
                    description=f"time series from {path.name}")


# --------------------------------------------------------------------------- closed loop

#: Tip load of the paper's Table III test [kg] (sourced: the 1 lb dumbbell, 0.458 kg).
TABLE3_LOAD_KG = 0.458
#: The step amplitudes of the paper's Fig 16 and the angles of Table III [deg] (sourced).
FIG16_STEPS_DEG = (1.0, 2.0, 3.0, 4.0)
TABLE3_ANGLES_DEG = (0.0, 1.0, 2.0, 3.0, 4.0)


def _ramp(n: int, target_rad, t0: float, ramp_s: float, dt: float = 1e-3) -> Signal:
    """Reference from 0 to ``target_rad`` (N values): held at 0 until ``t0``, then a
    straight ramp over ``ramp_s`` (sampled every ``dt``; a step when ``ramp_s`` is 0)."""
    target = np.broadcast_to(np.asarray(target_rad, dtype=float), (n,))
    times, vals = [0.0], [np.zeros(n)]
    if ramp_s > 0:
        k = max(1, int(round(ramp_s / dt)))
        for m in range(1, k + 1):
            times.append(t0 + (m - 1) * ramp_s / k)
            vals.append(target * m / k)
    else:
        times.append(t0)
        vals.append(target.copy())
    if t0 <= 0:  # the first break time must be 0
        times, vals = times[1:], vals[1:]
        times[0] = 0.0
    return Signal.from_arrays(times, np.array(vals))


def fig16(n: int = 5, step_deg: float = 1.0, joint: int = 5, t_step_s: float = 0.2,
          duration_s: float = 4.0, imbalance_Nm: float = 0.0) -> Scenario:
    """Paper Fig 16: a position step of one joint (default joint 5) with the others at 0.

    Parameters
    ----------
    n : int
        Joints of the spine.
    step_deg : float
        Step amplitude [deg] (the paper: 1, 2, 3, 4).
    joint : int
        Stepped joint, 1-based (joint 5 is the top one).
    t_step_s, duration_s : float
        Step time and simulated time [s].
    imbalance_Nm : float
        Optional constant torque on every joint [N m] standing in for the slight
        spring imbalance of the paper's hardware (which made coil 2 hold the spine at
        0 before the steps); default 0 (the model's springs are balanced).

    Returns
    -------
    Scenario
    """
    if not 1 <= joint <= n:
        raise DataError(f"scenario fig16: joint {joint} outside 1..{n}")
    target = np.zeros(n)
    target[joint - 1] = np.deg2rad(step_deg)
    return Scenario(
        f"fig16-{step_deg:g}deg-j{joint}", duration_s, reference=_ramp(n, target, t_step_s, 0.0),
        torque=Signal.constant(np.full(n, float(imbalance_Nm))) if imbalance_Nm else None,
        description=f"step of joint {joint} to {step_deg:g} deg at {t_step_s:g} s, the other "
        "joints held at 0 (paper Fig 16)",
        meta={"experiment": "fig16", "amplitude_deg": float(step_deg), "joint": int(joint),
              "load_kg": 0.0, "t_step_s": float(t_step_s)})


def fig16_steps(n: int = 5, steps_deg=FIG16_STEPS_DEG, **kw) -> list[Scenario]:
    """The four Fig 16 steps (1, 2, 3, 4 deg of joint 5), one scenario each.

    Parameters
    ----------
    n : int
        Joints of the spine.
    steps_deg : sequence of float
        Step amplitudes [deg].
    **kw
        Further options of :func:`fig16`.

    Returns
    -------
    list of Scenario
    """
    return [fig16(n, step_deg=s, **kw) for s in steps_deg]


def table3(n: int = 5, angle_deg: float = 2.0, load_kg: float = TABLE3_LOAD_KG,
           t_start_s: float = 0.1, ramp_s: float = 0.5, duration_s: float = 12.0) -> Scenario:
    """Paper Table III: every joint to ``angle_deg`` with the tip load.

    The references ramp from the upright over ``ramp_s`` (the hardware moved the
    whole loaded spine gently, not as one step); the steady input power is read
    over the end of the run (:func:`spinectl.metrics.compute`). The default run is
    long because the loaded chain's first sway mode is lightly damped and the
    lower joints' integral action is slow (see the ``[control]`` table).

    Parameters
    ----------
    n : int
        Joints of the spine.
    angle_deg : float
        Angle of every joint [deg].
    load_kg : float
        Tip load [kg] (the paper: 0.458 kg).
    t_start_s, ramp_s, duration_s : float
        Start and length of the ramp, simulated time [s].

    Returns
    -------
    Scenario
    """
    return Scenario(
        f"table3-{angle_deg:g}deg", duration_s,
        reference=_ramp(n, np.deg2rad(angle_deg), t_start_s, ramp_s), load_kg=float(load_kg),
        description=f"all joints to {angle_deg:g} deg with a {load_kg:g} kg tip load "
        "(paper Table III)",
        meta={"experiment": "table3", "amplitude_deg": float(angle_deg), "joint": 0,
              "load_kg": float(load_kg), "t_step_s": float(t_start_s)})


def table3_angles(n: int = 5, angles_deg=TABLE3_ANGLES_DEG, **kw) -> list[Scenario]:
    """The five Table III runs (0, 1, 2, 3, 4 deg on every joint).

    Parameters
    ----------
    n : int
        Joints of the spine.
    angles_deg : sequence of float
        Angles [deg].
    **kw
        Further options of :func:`table3`.

    Returns
    -------
    list of Scenario
    """
    return [table3(n, angle_deg=a, **kw) for a in angles_deg]


def tip_disturbance(n: int = 5, torque_Nm: float = 0.02, angle_deg: float = 2.0,
                    t_on_s: float = 1.0, t_off_s: float = 1.5, duration_s: float = 2.5,
                    load_kg: float = 0.0, ramp_s: float = 0.3) -> Scenario:
    """Hold every joint at ``angle_deg`` and apply a pure torque to the top link.

    A pure torque T [N m] on the top module does virtual work T d(phi_N) with
    phi_N = theta_1 + ... + theta_N, so it is the generalised torque T on every
    joint. It acts from ``t_on_s`` to ``t_off_s``.

    Parameters
    ----------
    n : int
        Joints of the spine.
    torque_Nm : float
        The torque on the top link [N m].
    angle_deg : float
        Angle of every joint [deg].
    t_on_s, t_off_s : float
        When the torque acts [s].
    duration_s : float
        Simulated time [s].
    load_kg : float
        Tip load [kg].
    ramp_s : float
        Length of the reference ramp [s].

    Returns
    -------
    Scenario
    """
    if t_off_s <= t_on_s or t_on_s <= 0:
        raise DataError(f"scenario tip-torque: need 0 < t_on_s < t_off_s, got {t_on_s}, "
                        f"{t_off_s}")
    w = Signal.from_arrays([0.0, t_on_s, t_off_s],
                           np.array([np.zeros(n), np.full(n, float(torque_Nm)), np.zeros(n)]))
    return Scenario(
        f"tip-torque-{torque_Nm:g}Nm", duration_s,
        reference=_ramp(n, np.deg2rad(angle_deg), 0.1, ramp_s), torque=w, load_kg=float(load_kg),
        description=f"every joint at {angle_deg:g} deg, a {torque_Nm:g} N m torque on the top "
        f"link from {t_on_s:g} to {t_off_s:g} s",
        meta={"experiment": "tip-torque", "amplitude_deg": float(angle_deg), "joint": 0,
              "load_kg": float(load_kg), "torque_Nm": float(torque_Nm), "t_step_s": 0.1})


def reference_from_csv(path: str | Path, n: int, name: str | None = None) -> Scenario:
    """Closed-loop scenario from a CSV of joint references (``t_s``, ``ref{j}_rad`` or
    ``ref{j}_deg``, optional ``tau{j}_Nm`` disturbances); see :func:`from_csv`.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    n : int
        Joints of the spine.
    name : str, optional
        Scenario name (default: the file's stem).

    Returns
    -------
    Scenario
    """
    sc = from_csv(path, n, name)
    if sc.reference is None:
        raise DataError(f"{path}: no reference columns (expected ref1_rad.. or ref1_deg..)")
    return Scenario(sc.name, sc.duration_s, reference=sc.reference, torque=sc.torque,
                    description=sc.description,
                    meta={"experiment": "csv", "joint": 0, "load_kg": 0.0})


def _csv_reference(n: int = 5, *, file: str | Path, name: str | None = None,
                   load_kg: float = 0.0, duration_s: float | None = None) -> Scenario:
    """Closed-loop references (and disturbances) from the CSV ``file``
    (:func:`reference_from_csv`) with a tip load [kg] and, optionally, a duration [s]."""
    sc = reference_from_csv(file, n, name)
    ch = {"load_kg": float(load_kg), "meta": {**sc.meta, "load_kg": float(load_kg)}}
    if duration_s is not None:
        ch["duration_s"] = float(duration_s)
    return replace(sc, **ch)


#: The named closed-loop scenarios: kind -> builder ``f(n, **options)`` returning a
#: :class:`Scenario` (or a list of them). The sweep's ``[[scenarios]]`` entries and
#: :func:`closed_loop` pick their builder here.
CLOSED_LOOP = {"fig16": fig16, "table3": table3, "tip-torque": tip_disturbance,
               "csv": _csv_reference}
#: Options every kind accepts: applied to the built scenario (and named in it) when
#: its builder has no such argument.
GENERIC_OPTIONS = ("load_kg", "duration_s")


def options(kind: str) -> tuple[list[str], bool]:
    """The options a scenario kind accepts.

    Parameters
    ----------
    kind : str
        A key of :data:`CLOSED_LOOP`.

    Returns
    -------
    names : list of str
        Its builder's keyword arguments (``n`` excluded) and the generic options it
        lacks (:data:`GENERIC_OPTIONS`).
    any_option : bool
        True when the builder takes ``**kwargs`` (any option is accepted).
    """
    params = inspect.signature(CLOSED_LOOP[kind]).parameters
    any_option = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    names = [k for k, p in params.items()
             if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and k not in ("n", "params")]
    return names + [g for g in GENERIC_OPTIONS if g not in params], any_option


def build(kind: str, n: int, **opts) -> list[Scenario]:
    """The scenarios of one kind with the given options.

    Parameters
    ----------
    kind : str
        A key of :data:`CLOSED_LOOP`.
    n : int
        Joints of the spine.
    **opts
        The builder's options; a generic option (:data:`GENERIC_OPTIONS`) the builder
        lacks is applied to every built scenario (and named in it).

    Returns
    -------
    list of Scenario
    """
    fn = CLOSED_LOOP[kind]
    sig = inspect.signature(fn).parameters
    generic = {k: opts.pop(k) for k in GENERIC_OPTIONS if k in opts and k not in sig}
    if "n" in sig:
        opts["n"] = n
    res = fn(**opts)
    scs = list(res) if isinstance(res, list | tuple) else [res]
    return [_with_overrides(sc, generic) for sc in scs] if generic else scs


def _with_overrides(sc: Scenario, generic: dict) -> Scenario:
    """``sc`` with the tip load ``load_kg`` [kg] and/or the duration ``duration_s`` [s]
    replaced, named after what changed (``NAME-0.5kg``, ``NAME-2s``)."""
    ch, name = {}, sc.name
    if "load_kg" in generic:
        ch["load_kg"] = float(generic["load_kg"])
        ch["meta"] = {**sc.meta, "load_kg": float(generic["load_kg"])}
        name += f"-{float(generic['load_kg']):g}kg"
    if "duration_s" in generic:
        ch["duration_s"] = float(generic["duration_s"])
        name += f"-{float(generic['duration_s']):g}s"
    return replace(sc, name=name, **ch)


def closed_loop(name: str, n: int = 5, **kw) -> Scenario:
    """A closed-loop scenario by name: ``fig16`` (``step_deg``, ``joint``), ``table3``
    (``angle_deg``, ``load_kg``), ``tip-torque`` (``torque_Nm``, ``angle_deg``), or a
    path ending in ``.csv`` (references).

    Parameters
    ----------
    name : str
        A kind of :data:`CLOSED_LOOP` other than ``csv``, or the path of a CSV file.
    n : int
        Joints of the spine.
    **kw
        The builder's options.

    Returns
    -------
    Scenario
    """
    builders = {k: f for k, f in CLOSED_LOOP.items() if k != "csv"}
    if name in builders:
        return builders[name](n, **kw)
    if str(name).endswith(".csv"):
        return reference_from_csv(name, n)
    raise DataError(f"scenario: unknown closed-loop scenario {name!r} (expected "
                    f"{', '.join(builders)} or a CSV file)")
