"""Closed-loop performance metrics per run and joint.

:func:`compute` reads a :class:`spinectl.simulate.SimResult` (its time series
carries the references, angles, coil currents, duties, the copper loss and the
DC-bus input power) and returns one :class:`JointMetrics` per joint;
:func:`table` stacks many runs into a DataFrame (one row per run x joint) with
the units in the column names.

Definitions (``t0`` = the time the joint's reference starts to change, ``r0`` /
``r1`` the reference before and at the end of the run, ``step = r1 - r0``):

* rise time: from the first 10 % to the first 90 % crossing of the step [s];
* settling time: from ``t0`` until the angle enters, for good, the band
  max(2 % |step|, ``settle_abs_rad``) of ``r1`` [s]. It counts only when the angle
  then dwells inside the band to the end of the run for at least
  max(``settle_dwell_s``, ``settle_dwell_fraction`` x the run's length); otherwise
  the joint *did not settle* (``did_not_settle`` true, settling time NaN): a trace
  that crosses into the band in its last few samples has not settled;
* overshoot: largest excursion past ``r1`` in the step's direction, in % of |step|;
* steady-state error: mean of ``ref - theta`` over the final part of the run
  (the last ``tail_fraction`` of it) [rad];
* peak and RMS coil current (both coils of the joint; RMS of sqrt(i_L^2 + i_R^2)) [A];
* copper-loss energy R (i_L^2 + i_R^2) integrated over the run [J];
* steady input power: mean DC-bus input power V_dc (d_L i_L + d_R i_R) over the
  final part [W] (the run's total, the mean of ``power_W``, is the sum over joints);
* duty-saturation fraction: share of samples with a coil's duty at 1;
* stop contacts: number of times the joint reaches an end stop;
* oscillation: peak-to-peak angle over the final part [rad] (a residual limit cycle
  shows here even when it is too small to count as chattering);
* held-joint error: max |ref - theta| over the final part [rad] (every joint, stepped
  or held: the "held joints" column of the report reads it on the joints whose
  reference does not change);
* limit cycle: a sustained oscillation of ref - theta over the final part that does
  not fit in the settling band (peak-to-peak above ``lc_tol_rad``, at least
  ``osc_crossings`` crossings of its mean) and does not decay (the last quarter of
  the final part keeps at least 80 % of the peak-to-peak of its first quarter);
* growing envelope: the peak-to-peak of ref - theta, in four equal windows over the
  second half of the time after the last reference change, grows (the last window
  above ``growth_ratio`` x the first and above ``lc_tol_rad``, and at least two of
  the three window-to-window changes are increases);
* chattering: repeated stop-to-stop contact (the joint alternates between the
  two stops at least ``chatter_alternations`` times) or a sustained oscillation
  (over the final part, peak-to-peak above ``osc_tol_rad`` with at least
  ``osc_crossings`` crossings of its mean, or stop contacts there).

Rise, settling and overshoot are NaN (undefined, not "did not settle") for a joint
whose reference does not change.

Hold check (:func:`hold_check`, from a run's series, every joint, held ones too):
settled (inside the settling band above over the whole final dwell), still (peak-to-peak
angle within ``HOLD_P2P_RAD`` over the last ``HOLD_WINDOW_S``) and growing (that
peak-to-peak above ``GROWTH_RATIO`` x the one of the window before).

Reference limited: a controller with a reference governor (the scheduled controllers,
:class:`spinectl.gains.ReferenceGovernor`) logs ``ref_limited{j}`` (1 where the
requested reference lies outside the certified envelope) and ``ref_shaped{j}_rad`` (the
limited, ramp-shaped reference its position loop tracks). ``reference_limited`` is the
run's flag (the same on every joint: any ``ref_limited{j}`` above 0.5 at any sample;
False for a controller that does not log them) and ``reference_limited_frac`` the
joint's share of samples limited. A joint that was limited has every tracking metric
above (step, rise, settling, overshoot, steady-state and held error, limit cycle,
growing envelope) taken against ``ref_shaped{j}_rad``, the reference the controller
could reach, not against the unreachable requested one: "on target" then means on the
envelope, and the run's ``reference_limited`` flag says the requested step was not
made (the report marks such a run and never ranks it best). A joint that was never
limited keeps the requested reference ``ref{j}_rad`` (the governor's ramp counts as
part of the controller's response).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
import pandas as pd

from .errors import DataError

#: Defaults of the metric definitions (see the module docstring).
TAIL_FRACTION = 0.25
SETTLE_ABS_RAD = float(np.deg2rad(0.05))
OSC_TOL_RAD = float(np.deg2rad(0.5))
OSC_CROSSINGS = 6
CHATTER_ALTERNATIONS = 2
SETTLE_DWELL_S = 0.5
SETTLE_DWELL_FRACTION = 0.1
LC_TOL_RAD = float(np.deg2rad(0.1))
GROWTH_RATIO = 1.5
#: The hold check (:func:`hold_check`): the last window of a run [s] whose peak-to-peak
#: angle a held joint must keep within :data:`HOLD_P2P_RAD` [rad].
HOLD_WINDOW_S = 1.0
HOLD_P2P_RAD = float(np.deg2rad(0.1))


@dataclass(frozen=True)
class JointMetrics:
    """Metrics of one joint in one run (SI units; the field names carry them).

    See the module docstring for the definitions; how each combines over the joints
    of a run is :data:`JOINT_AGGREGATION`.

    Parameters
    ----------
    scenario, controller : str
        Names of the run.
    joint : int
        1-based.
    step_rad : float
        Reference change over the run [rad].
    rise_time_s, settling_time_s : float
        [s]; NaN when undefined or (settling) when the joint did not settle.
    overshoot_pct : float
        [% of the step].
    steady_state_error_rad : float
        Mean ref - theta over the final part [rad].
    peak_current_A, rms_current_A : float
        Both coils of the joint [A].
    copper_energy_J : float
        Copper loss integrated over the run [J].
    steady_power_W : float
        Mean DC-bus input power over the final part [W].
    duty_saturation_frac : float
        Share of samples with a coil's duty at 1.
    stop_contacts : int
        Arrivals at an end stop.
    oscillation_p2p_rad : float
        Peak-to-peak angle over the final part [rad].
    chattering : bool
    did_not_settle : bool
    held_error_max_rad : float
        Max |ref - theta| over the final part [rad].
    limit_cycle : bool
    growing_envelope : bool
    reference_limited : bool
        The run's requested reference left the certified envelope on some joint (the
        same on every joint of the run).
    reference_limited_frac : float
        Share of samples at which this joint's reference was limited.
    """

    scenario: str
    controller: str
    joint: int
    step_rad: float
    rise_time_s: float
    settling_time_s: float
    overshoot_pct: float
    steady_state_error_rad: float
    peak_current_A: float
    rms_current_A: float
    copper_energy_J: float
    steady_power_W: float
    duty_saturation_frac: float
    stop_contacts: int
    oscillation_p2p_rad: float
    chattering: bool
    did_not_settle: bool = False
    held_error_max_rad: float = float("nan")
    limit_cycle: bool = False
    growing_envelope: bool = False
    reference_limited: bool = False
    reference_limited_frac: float = 0.0

    @property
    def flags(self) -> list[str]:
        """Names of the raised flags (chattering, limit cycle, growing envelope)."""
        return [n for n, v in (("chattering", self.chattering), ("limit cycle", self.limit_cycle),
                               ("growing envelope", self.growing_envelope)) if v]

    def __str__(self):
        def f(v, scale=1.0, fmt=".3g"):
            return "  -  " if not np.isfinite(v) else format(v * scale, fmt)
        return (f"{self.controller} / {self.scenario} joint {self.joint}: "
                f"step {np.rad2deg(self.step_rad):.3g} deg, rise {f(self.rise_time_s, 1e3)} ms, "
                f"settle {f(self.settling_time_s, 1e3)} ms, overshoot {f(self.overshoot_pct)} %, "
                f"ss error {f(self.steady_state_error_rad, 180 / np.pi)} deg, "
                f"i peak {self.peak_current_A:.3g} A rms {self.rms_current_A:.3g} A, "
                f"copper {self.copper_energy_J:.3g} J, P {self.steady_power_W:.3g} W, "
                f"sat {100 * self.duty_saturation_frac:.2g} %, contacts {self.stop_contacts}, "
                f"p2p {np.rad2deg(self.oscillation_p2p_rad):.2g} deg"
                + (", did not settle" if self.did_not_settle else "")
                + "".join(f", {f.upper()}" for f in self.flags)
                + (f", reference limited {100 * self.reference_limited_frac:.3g} % of the time"
                   if self.reference_limited_frac > 0 else ""))

    def as_dict(self) -> dict:
        """The fields as a dict.

        Returns
        -------
        dict
        """
        return asdict(self)


#: How each metric combines over the joints of a run, for a scenario that moves every
#: joint (one value per run): "any" for flags, "sum" for energies, powers and counts
#: (the run's total), "first" for run-level values (the same on every joint),
#: "max_abs" for signed errors (the value of the largest magnitude), "max" for times,
#: peaks and fractions (the worst joint). One entry per metric of
#: :class:`JointMetrics` and of :func:`table`.
JOINT_AGGREGATION = {
    "step_rad": "first",
    "rise_time_s": "max",
    "settling_time_s": "max",
    "overshoot_pct": "max",
    "steady_state_error_rad": "max_abs",
    "peak_current_A": "max",
    "rms_current_A": "max",
    "copper_energy_J": "sum",
    "steady_power_W": "sum",
    "duty_saturation_frac": "max",
    "stop_contacts": "sum",
    "oscillation_p2p_rad": "max",
    "chattering": "any",
    "did_not_settle": "any",
    "held_error_max_rad": "max_abs",
    "limit_cycle": "any",
    "growing_envelope": "any",
    "reference_limited": "any",
    "reference_limited_frac": "max",
    "run_steady_power_W": "first",
}


def aggregate_joints(name: str, values: pd.Series):
    """One metric of a run combined over its joints, by :data:`JOINT_AGGREGATION`.

    Parameters
    ----------
    name : str
        The metric (a column of :func:`table`); one not in the table combines as
        "any" when it holds booleans, else as "max".
    values : pandas.Series
        Its value on every joint of the run (NaN where undefined).

    Returns
    -------
    bool or float
        The flag of any joint, the sum, the first value, the signed value of the
        largest magnitude or the largest value (NaN skipped; NaN when none is
        defined).
    """
    how = JOINT_AGGREGATION.get(name, "any" if values.dtype == bool else "max")
    if how == "any":
        return bool(values.astype(bool).any())
    if how == "first":
        return values.iloc[0]
    if how == "sum":
        return float(values.sum())
    if how == "max_abs":
        v = values.to_numpy(dtype=float)
        return float(v[np.nanargmax(np.abs(v))]) if np.isfinite(v).any() else np.nan
    return float(values.max()) if len(values) else np.nan


def _first_crossing(t, y, level, direction):
    idx = np.nonzero(direction * (y - level) >= 0)[0]
    return t[idx[0]] if idx.size else np.nan


def _contacts(c: np.ndarray) -> tuple[int, int]:
    """(number of stop arrivals, number of stop-to-stop alternations) of a contact
    state series in {-1, 0, +1}."""
    c = np.asarray(c).astype(int)
    arrivals = int(np.sum((c[1:] != 0) & (c[1:] != c[:-1])))
    if c.size and c[0] != 0:
        arrivals += 1
    seq = c[c != 0]
    if seq.size == 0:
        return arrivals, 0
    changes = seq[1:] != seq[:-1]
    return arrivals, int(np.sum(changes))


def _limit_cycle(e: np.ndarray, tol: float, crossings: int) -> bool:
    """A sustained, non-decaying oscillation of the error ``e`` over the final part."""
    if e.size < 8 or np.ptp(e) <= tol:
        return False
    if int(np.sum(np.diff(np.sign(e - e.mean())) != 0)) < crossings:
        return False
    q = e.size // 4
    return bool(np.ptp(e[-q:]) >= 0.8 * np.ptp(e[:q]))


def _growing(t, e, ref, tol: float, ratio: float) -> bool:
    """The peak-to-peak of ``e`` grows over four windows covering the second half of
    the time after the last reference change."""
    k_last = 0
    if ref is not None:
        ch = np.nonzero(np.diff(ref) != 0)[0]
        k_last = int(ch[-1]) + 1 if ch.size else 0
    start = t[k_last] + 0.5 * (t[-1] - t[k_last])
    w = e[t >= start]
    if w.size < 16:
        return False
    a = np.array([np.ptp(p) for p in np.array_split(w, 4)])
    return bool(a[-1] > ratio * a[0] and a[-1] > tol and np.sum(np.diff(a) > 0) >= 2)


def _limited(d: pd.DataFrame, n: int) -> tuple[np.ndarray, list]:
    """Per joint: the share of samples its reference was limited (0 without the governor's
    ``ref_limited{j}``) and the reference its tracking metrics are taken against
    (``ref_shaped{j}_rad`` where it was limited, else ``ref{j}_rad``; None without one)."""
    frac = np.zeros(n)
    refs = []
    for j in range(1, n + 1):
        ref = d[f"ref{j}_rad"].to_numpy() if f"ref{j}_rad" in d.columns else None
        if f"ref_limited{j}" in d.columns:
            lim = d[f"ref_limited{j}"].to_numpy(dtype=float) > 0.5
            frac[j - 1] = float(lim.mean()) if lim.size else 0.0
            if lim.any() and f"ref_shaped{j}_rad" in d.columns:
                ref = d[f"ref_shaped{j}_rad"].to_numpy(dtype=float)
        refs.append(ref)
    return frac, refs


def _per_joint_power(d: pd.DataFrame, n: int):
    """Coil currents [A] and duties (left, right: samples x joints) and the logged copper
    loss and bus power apportioned to the joints [W]: copper by R (iL^2 + iR^2), bus power
    by V (dL iL + dR iR)."""
    il = np.column_stack([d[f"i_left{j}_A"].to_numpy() for j in range(1, n + 1)])
    ir = np.column_stack([d[f"i_right{j}_A"].to_numpy() for j in range(1, n + 1)])
    dl = np.column_stack([d[f"duty_left{j}"].to_numpy() for j in range(1, n + 1)])
    dr = np.column_stack([d[f"duty_right{j}"].to_numpy() for j in range(1, n + 1)])
    sq = il**2 + ir**2
    share_cu = sq / np.where(sq.sum(1, keepdims=True) > 0, sq.sum(1, keepdims=True), 1.0)
    di = dl * il + dr * ir
    share_p = di / np.where(di.sum(1, keepdims=True) > 0, di.sum(1, keepdims=True), 1.0)
    return (il, ir, dl, dr, share_cu * d["copper_W"].to_numpy()[:, None],
            share_p * d["power_W"].to_numpy()[:, None])


def _step_response(t, th, ref, dt: float, dwell: float, settle_abs_rad: float):
    """(step [rad], 10-90 % rise time [s], settling time [s], overshoot [%], did not
    settle) of one joint's response to its reference's change (NaN where it has none)."""
    r0, r1 = ref[0], ref[-1]
    step = r1 - r0
    rise = settle = over = np.nan
    unsettled = False
    moved = np.nonzero(ref != r0)[0]
    if moved.size and abs(step) > 0:
        k0 = moved[0]
        tt, yy = t[k0:], th[k0:]
        sgn = np.sign(step)
        t10 = _first_crossing(tt, yy, r0 + 0.1 * step, sgn)
        t90 = _first_crossing(tt, yy, r0 + 0.9 * step, sgn)
        rise = t90 - t10
        band = max(0.02 * abs(step), settle_abs_rad)
        outside = np.nonzero(np.abs(yy - r1) > band)[0]
        k_in = 0 if outside.size == 0 else outside[-1] + 1  # enters for good
        if k_in < yy.size and t[-1] + dt - tt[k_in] >= dwell - 1e-12:
            settle = tt[k_in] - t[k0]
        else:
            unsettled = True
        over = max(0.0, float(np.max(sgn * (yy - r1)))) / abs(step) * 100.0
    return step, rise, settle, over, unsettled


def _joints(result, params) -> int:
    """The run's number of joints (its theta columns), checked against ``params``."""
    d = result.data
    n = sum(1 for c in d.columns if c.startswith("theta") and c.endswith("_rad"))
    if n == 0:
        raise DataError(f"result {result.scenario}: no theta columns to compute metrics from")
    if params is not None and params.n != n:
        raise DataError(f"result {result.scenario}: {n} joints, parameters have {params.n}")
    return n


def _chatter(th, contact, tail, osc_tol_rad, osc_crossings, chatter_alternations):
    """A joint's stop arrivals, its tail's peak-to-peak [rad] and whether it chatters
    (stop alternations, an oscillating tail or two arrivals in the tail)."""
    arrivals, alternations = _contacts(contact)
    arrivals_tail, _ = _contacts(contact[tail])
    yt = th[tail]
    p2p = float(np.ptp(yt)) if yt.size else 0.0
    crossings = int(np.sum(np.diff(np.sign(yt - yt.mean())) != 0)) if yt.size > 1 else 0
    oscillating = p2p > osc_tol_rad and crossings >= osc_crossings
    return arrivals, p2p, bool(alternations >= chatter_alternations or oscillating
                               or arrivals_tail >= 2)


def compute(result, params=None, tail_fraction: float = TAIL_FRACTION,
            settle_abs_rad: float = SETTLE_ABS_RAD, osc_tol_rad: float = OSC_TOL_RAD,
            osc_crossings: int = OSC_CROSSINGS,
            chatter_alternations: int = CHATTER_ALTERNATIONS,
            settle_dwell_s: float = SETTLE_DWELL_S,
            settle_dwell_fraction: float = SETTLE_DWELL_FRACTION,
            lc_tol_rad: float = LC_TOL_RAD, growth_ratio: float = GROWTH_RATIO
            ) -> list[JointMetrics]:
    """Metrics of every joint of a run.

    Parameters
    ----------
    result : SimResult
        A closed-loop run (columns ``ref{j}_rad`` are needed for the tracking metrics;
        without them those are NaN). Where a reference governor limited a joint
        (``ref_limited{j}``), its tracking metrics are taken against the reference the
        controller could reach, ``ref_shaped{j}_rad`` (see the module docstring), and
        ``reference_limited`` is set on every joint of the run.
    params : SpineParams, optional
        Not needed for the numbers (the copper loss and bus power are apportioned
        from the logged totals ``copper_W`` and ``power_W``); accepted for
        interface symmetry and checked for the number of joints.
    tail_fraction : float
        Share of the run at its end that counts as steady state.
    settle_abs_rad, settle_dwell_s, settle_dwell_fraction : float
        Settling band floor [rad], and the dwell inside the band that settling needs:
        at least max(``settle_dwell_s`` [s], ``settle_dwell_fraction`` x run length).
    osc_tol_rad, osc_crossings, chatter_alternations : float, int, int
        Chattering: tail peak-to-peak [rad] and mean crossings, stop alternations.
    lc_tol_rad, growth_ratio : float
        Limit-cycle / growing-envelope amplitude floor (peak-to-peak [rad]) and the
        growth of the envelope that flags it.

    Returns
    -------
    list of JointMetrics
    """
    d = result.data
    n = _joints(result, params)
    t = d["t_s"].to_numpy()
    dt = result.dt_s
    run_len = t[-1] - t[0] + dt
    tail = t >= t[0] + (1.0 - tail_fraction) * run_len
    dwell = max(settle_dwell_s, settle_dwell_fraction * run_len)
    il, ir, dl, dr, copper_j, power_j = _per_joint_power(d, n)
    sq = il**2 + ir**2
    frac_lim, refs = _limited(d, n)
    out = []
    for j in range(n):
        th = d[f"theta{j + 1}_rad"].to_numpy()
        has_ref = refs[j] is not None
        ref = refs[j] if has_ref else np.full_like(th, np.nan)
        step, rise, settle, over, unsettled = (
            _step_response(t, th, ref, dt, dwell, settle_abs_rad) if has_ref
            else (0.0, np.nan, np.nan, np.nan, False))
        ess = float(np.mean(ref[tail] - th[tail])) if has_ref else np.nan
        arrivals, p2p, chatter = _chatter(th, d[f"contact{j + 1}"].to_numpy(), tail,
                                          osc_tol_rad, osc_crossings, chatter_alternations)
        err = (ref - th) if has_ref else th - th[0]
        held = float(np.max(np.abs(err[tail]))) if has_ref and tail.any() else np.nan
        lc = _limit_cycle(err[tail], lc_tol_rad, osc_crossings)
        grow = _growing(t, err, ref if has_ref else None, lc_tol_rad, growth_ratio)
        out.append(JointMetrics(
            scenario=result.scenario, controller=result.controller, joint=j + 1,
            step_rad=float(step), rise_time_s=float(rise), settling_time_s=float(settle),
            overshoot_pct=float(over), steady_state_error_rad=ess,
            peak_current_A=float(max(il[:, j].max(), ir[:, j].max())),
            rms_current_A=float(np.sqrt(np.mean(sq[:, j]))),
            copper_energy_J=float(np.sum(copper_j[:, j]) * dt),
            steady_power_W=float(np.mean(power_j[tail, j])),
            duty_saturation_frac=float(np.mean((dl[:, j] >= 1 - 1e-12)
                                               | (dr[:, j] >= 1 - 1e-12))),
            stop_contacts=arrivals, oscillation_p2p_rad=p2p, chattering=chatter,
            did_not_settle=unsettled, held_error_max_rad=held, limit_cycle=lc,
            growing_envelope=grow, reference_limited=bool((frac_lim > 0).any()),
            reference_limited_frac=float(frac_lim[j])))
    return out


def hold_check(data: pd.DataFrame, duration_s: float | None = None,
               settle_abs_rad: float = SETTLE_ABS_RAD, settle_dwell_s: float = SETTLE_DWELL_S,
               settle_dwell_fraction: float = SETTLE_DWELL_FRACTION,
               window_s: float = HOLD_WINDOW_S, hold_p2p_rad: float = HOLD_P2P_RAD,
               growth_ratio: float = GROWTH_RATIO) -> pd.DataFrame:
    """Whether every joint of a run ends settled and still, judged from its time series.

    A joint *settled* when ``theta`` stays inside the settling band of its reference,
    max(2 % |step|, ``settle_abs_rad``) around the reference (the one its tracking
    metrics use: ``ref_shaped{j}_rad`` where a governor limited it), over the whole final
    max(``settle_dwell_s``, ``settle_dwell_fraction`` x the run's length), the band and
    the dwell of :func:`compute`'s settling time; here every joint counts, held ones
    too. It is *still* when its peak-to-peak angle over the last ``window_s`` is at most
    ``hold_p2p_rad``, and *growing* when that peak-to-peak exceeds ``growth_ratio`` x the
    one of the window before it (and a quarter of ``hold_p2p_rad``).

    Parameters
    ----------
    data : DataFrame
        A run's series: ``t_s``, ``theta{j}_rad`` and ``ref{j}_rad`` (a full-rate series,
        or its min/max envelope, :func:`spinectl.sweep.envelope`, which keeps the peaks).
    duration_s : float, optional
        The run's length [s] (default: the span of ``t_s``).
    settle_abs_rad, settle_dwell_s, settle_dwell_fraction : float
        Settling band floor [rad] and dwell (as :func:`compute`).
    window_s, hold_p2p_rad, growth_ratio : float
        The last window [s], its largest peak-to-peak [rad] and the growth that counts.

    Returns
    -------
    DataFrame
        One row per joint: ``joint`` (1-based), ``band_rad``, ``dwell_s``,
        ``final_dev_rad`` (max |theta - ref| over the dwell; NaN when the run is shorter
        than the dwell or has no reference), ``settled``, ``last_p2p_rad`` and
        ``prev_p2p_rad`` (peak-to-peak over the last window and the one before; NaN
        when the run is too short), ``still``, ``growing`` and ``ref_final_rad``.
    """
    n = sum(1 for c in data.columns if c.startswith("theta") and c.endswith("_rad"))
    t = data["t_s"].to_numpy(dtype=float)
    length = float(duration_s) if duration_s else float(t[-1] - t[0]) if t.size else 0.0
    dwell = max(settle_dwell_s, settle_dwell_fraction * length)
    end = t[0] + length if t.size else 0.0
    in_dwell = t >= end - dwell - 1e-12
    last = t >= end - window_s - 1e-12
    prev = (t >= end - 2 * window_s - 1e-12) & ~last
    short = length < dwell - 1e-12
    _, refs = _limited(data, n)
    rows = []
    for j in range(1, n + 1):
        th = data[f"theta{j}_rad"].to_numpy(dtype=float)
        ref = refs[j - 1]
        band, dev, r1 = settle_abs_rad, np.nan, np.nan
        if ref is not None and th.size:
            r1 = float(ref[-1])
            band = max(0.02 * abs(r1 - float(ref[0])), settle_abs_rad)
            if not short and in_dwell.any():
                dev = float(np.max(np.abs(th[in_dwell] - ref[in_dwell])))
        p_last = float(np.ptp(th[last])) if last.sum() >= 2 else np.nan
        full = length >= 2 * window_s - 1e-12 and prev.sum() >= 2
        p_prev = float(np.ptp(th[prev])) if full else np.nan
        grow = bool(np.isfinite(p_prev) and p_last > growth_ratio * p_prev
                    and p_last > 0.25 * hold_p2p_rad)
        rows.append({"joint": j, "band_rad": band, "dwell_s": dwell, "final_dev_rad": dev,
                     "settled": bool(np.isfinite(dev) and dev <= band),
                     "last_p2p_rad": p_last, "prev_p2p_rad": p_prev,
                     "still": bool(np.isfinite(p_last) and p_last <= hold_p2p_rad and not short),
                     "growing": grow, "ref_final_rad": r1})
    return pd.DataFrame(rows)


def steady_power(result, tail_fraction: float = TAIL_FRACTION) -> float:
    """The run's steady DC-bus input power: mean of ``power_W`` over the final part.

    Parameters
    ----------
    result : SimResult
    tail_fraction : float
        Share of the run at its end that counts as steady state.

    Returns
    -------
    float
        [W]
    """
    d = result.data
    t = d["t_s"].to_numpy()
    tail = t >= t[0] + (1.0 - tail_fraction) * (t[-1] - t[0] + result.dt_s)
    return float(d["power_W"].to_numpy()[tail].mean())


def table(results, params=None, **kw) -> pd.DataFrame:
    """One row per run x joint.

    Parameters
    ----------
    results : iterable
        SimResults (metrics computed here with ``kw``) or lists of JointMetrics.
    params : SpineParams, optional
        Passed to :func:`compute`.
    **kw
        Options of :func:`compute` (``tail_fraction``, ...).

    Returns
    -------
    DataFrame
        The :class:`JointMetrics` fields plus the run-level ``run_steady_power_W``
        (mean of the total ``power_W`` over the final part) and, from the
        scenario's labels, ``amplitude_deg`` and ``load_kg`` where present.
    """
    rows = []
    for r in results:
        if isinstance(r, list | tuple):
            ms, run_p, meta = list(r), np.nan, {}
        else:
            ms = compute(r, params, **kw)
            run_p = steady_power(r, kw.get("tail_fraction", TAIL_FRACTION))
            meta = r.meta or {}
        for m in ms:
            row = m.as_dict()
            row["run_steady_power_W"] = run_p
            for key in ("amplitude_deg", "load_kg"):
                if key in meta:
                    row[key] = meta[key]
            rows.append(row)
    cols = [f.name for f in fields(JointMetrics)] + ["run_steady_power_W"]
    df = pd.DataFrame(rows)
    if df.empty:
        return pd.DataFrame(columns=cols)
    return df
