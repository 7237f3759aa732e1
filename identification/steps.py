"""Flux linkage from blocked-rotor voltage-step experiments.

The standard bench measurement of a reluctance machine's flux linkage: hold the
rotor at an angle, step the coil voltage, log v(t) and i(t) until the current
has settled, switch off and log the decay. With the rotor blocked eq 17 reduces
to d lambda / dt = v - R i, so

    lambda(t) = int_0^t (v - R i) dt

once R is known, and every sample becomes a point (theta, i(t), lambda(t)) for
the fit of :mod:`identification.fit`.

Coil resistance, per experiment:

* **flux return** (preferred): an experiment that starts and ends de-energised
  (i = 0) starts and ends at lambda = 0, so int v dt = R int i dt over the whole
  record: R = int v dt / int i dt.
* **steady state**: otherwise, from the settled tail, R = mean(v) / mean(i) over
  the last 10 % of the samples (:func:`tail_trend`). The current has settled when a
  straight line i = a + b t fitted over the later half of the step changes by at
  most 1 % of the current plus three standard errors over it, the noise being
  estimated from the data (the median absolute deviation of the line's residuals):
  noisy data that have settled pass, a current still rising (or decaying) by more
  than the noise can hide is refused.

The pooled estimate is sum(int v) / sum(int i) over the flux-return experiments
(else the mean of the steady-state ones); its standard error is the spread of the
per-experiment values over sqrt(count). A known resistance can be passed instead.

Integration: the voltage is held from each sample to the next (zero-order hold,
how a digital drive applies its duty cycle; ``voltage_hold="linear"`` uses the
trapezoidal rule instead); the current is integrated with the trapezoidal rule.

Note: lambda(t) is an integral, so its errors are correlated in time; the fit's
standard errors assume independent residuals and are optimistic for this route.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from spinectl.errors import DataError, option

from .data import FluxData, StepsData, read_steps_csv
from .fit import FitResult, fit_flux

#: A current below this fraction of an experiment's peak counts as de-energised (at the
#: start, plus SETTLED_SIGMAS x the noise of the tail: a single sample is noisy).
ZERO_CURRENT_FRACTION = 0.02
#: Fraction of the samples that form the settled tail (steady-state method) ...
TAIL_FRACTION = 0.10
#: ... and the fewest samples it has.
TAIL_MIN_SAMPLES = 5
#: Whether the current has settled is judged over this later fraction of the step.
SETTLE_WINDOW_FRACTION = 0.5
#: The current has settled when the trend fitted over that window changes it by at most
#: this fraction of the tail's mean current ...
SETTLED_DRIFT_FRACTION = 0.01
#: ... plus this many standard errors of that change (noise estimated from the window).
SETTLED_SIGMAS = 3.0
HOLDS = ("zoh", "linear")
#: Samples below this fraction of their experiment's peak current are not used as
#: flux points: there the current noise is a large fraction of the current, and as an
#: error in the regressor it biases the fit (the R estimate still uses every sample).
MIN_CURRENT_FRACTION = 0.05


@dataclass
class StepsResult:
    """Coil resistance, flux points and (optionally) the flux fit from voltage steps.

    Attributes
    ----------
    resistance_ohm, resistance_se_ohm : float
        Pooled coil resistance [ohm] and its standard error (NaN with one experiment).
    resistance_method : str
        "given", "flux-return" or "steady-state".
    experiments : pandas.DataFrame
        Per experiment: experiment, theta_rad, coil, samples, i_max_A, i_end_A,
        R_ohm, method ("flux-return", "steady-state" or "none"), tail_mean_A,
        tail_drift_A, tail_noise_A (the settled-tail test, :func:`tail_trend`), note
        (why no R came from it), end_flux_Wb (lambda left at the end with the pooled R).
    points : FluxData
        (theta, i, lambda) points, one per sample with i >= min_current_fraction x peak.
    fit : FitResult or None
    """

    resistance_ohm: float
    resistance_se_ohm: float
    resistance_method: str
    experiments: pd.DataFrame
    points: FluxData
    voltage_hold: str = "zoh"
    source: str = ""
    sha256: str = ""
    fit: FitResult | None = field(default=None)

    def __str__(self) -> str:
        se = (f" +- {self.resistance_se_ohm:.3g}" if np.isfinite(self.resistance_se_ohm) else "")
        lines = [f"voltage steps from {self.source}: {len(self.experiments)} experiments, "
                 f"{self.points.n} flux points (voltage hold {self.voltage_hold})",
                 f"  coil resistance R = {self.resistance_ohm:.5g}{se} ohm "
                 f"({self.resistance_method})"]
        for _, e in self.experiments.iterrows():
            r = f"{e['R_ohm']:.5g} ohm" if np.isfinite(e["R_ohm"]) else "-"
            lines.append(f"    {str(e['experiment']):<12} theta {e['theta_rad']:+.4f} rad "
                         f"({e['coil']}), i_max {e['i_max_A']:.3g} A, R {r} ({e['method']}), "
                         f"end flux {e['end_flux_Wb']:+.2e} Wb")
            if e["note"]:
                lines.append(f"      no R from it: {e['note']}")
        if self.fit is not None:
            lines.append(str(self.fit))
        return "\n".join(lines)

    def stats(self) -> dict:
        """The resistance estimate [ohm] and its standard error for the coefficient file."""
        return {"coil_resistance_ohm": self.resistance_ohm,
                "coil_resistance_se_ohm": (self.resistance_se_ohm
                                           if np.isfinite(self.resistance_se_ohm) else 0.0),
                "resistance_method": self.resistance_method, "voltage_hold": self.voltage_hold,
                "experiments": len(self.experiments), "csv": self.source,
                "csv_sha256": self.sha256}


@dataclass
class Tail:
    """The end of an experiment: its mean over the tail and its trend over the step.

    Attributes
    ----------
    samples : int
        Samples of the tail (the last :data:`TAIL_FRACTION` of the record).
    mean_A, mean_V : float
        Mean current [A] and voltage [V] over the tail.
    end_A : float
        A straight line's current at the last sample [A] (a smoothed i(t_end)).
    window_samples : int
        Samples of the settling window: the later :data:`SETTLE_WINDOW_FRACTION` of the
        samples since the current first reached half its peak (at least the tail).
    window_s : float
        Its duration [s].
    drift_A, drift_se_A : float
        Change of current over the window of the straight line fitted to it [A], and
        its standard error.
    noise_A : float
        Standard deviation of the current noise about that line [A] (1.4826 x the
        median absolute deviation of the residuals; their standard deviation if that is 0).
    settled : bool
        |drift| <= SETTLED_DRIFT_FRACTION x |mean| + SETTLED_SIGMAS x drift_se.
    """

    samples: int
    mean_A: float
    mean_V: float
    end_A: float
    window_samples: int
    window_s: float
    drift_A: float
    drift_se_A: float
    noise_A: float
    settled: bool

    def describe(self) -> str:
        """How far the current still moves over the window, in words."""
        how = "rises" if self.drift_A > 0 else "falls"
        rel = abs(self.drift_A) / abs(self.mean_A) if self.mean_A else np.inf
        return (f"the current still {how} by {abs(self.drift_A):.3g} A ({rel:.1%}) over the "
                f"last {self.window_s * 1e3:.3g} ms ({self.window_samples} samples, noise "
                f"{self.noise_A:.2g} A; settled allows {SETTLED_DRIFT_FRACTION:.0%} of the "
                f"current + {SETTLED_SIGMAS:g} x {self.drift_se_A:.2g} A)")


def _line(t: np.ndarray, y: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Least-squares line y = mean + slope (t - mean(t)): mean, slope, t - mean(t), residuals."""
    x = t - t.mean()
    mean = float(np.mean(y))
    slope = float(np.sum(x * (y - mean)) / np.sum(x * x))
    return mean, slope, x, y - mean - slope * x


def tail_trend(t: np.ndarray, i: np.ndarray, v: np.ndarray) -> Tail:
    """The tail's mean and whether the current has settled (see :class:`Tail`).

    The mean comes from the last :data:`TAIL_FRACTION` of the samples (at least
    :data:`TAIL_MIN_SAMPLES`). Whether the current has settled is judged over a longer
    window, the later half of the step (the samples since the current first reached
    half its peak): its straight-line trend must change the current by at most
    :data:`SETTLED_DRIFT_FRACTION` of the mean plus :data:`SETTLED_SIGMAS` standard
    errors, the noise being estimated from the window's residuals. A window that long
    sees a first-order rise that a short tail would hide: the current still to come at
    the end of a rise is then at most about the change over the window.

    Parameters
    ----------
    t, i, v : ndarray
        Time [s], current [A], voltage [V] of one experiment, times increasing.
    """
    n = t.size
    m = min(n, max(TAIL_MIN_SAMPLES, int(np.ceil(TAIL_FRACTION * n))))
    mean, slope, x, _ = _line(t[-m:], i[-m:])
    end = mean + slope * float(x[-1])
    k0 = int(np.argmax(i >= 0.5 * i.max()))
    w = min(n, max(m, int(np.ceil(SETTLE_WINDOW_FRACTION * (n - k0)))))
    tw = t[-w:]
    _, slope_w, xw, r = _line(tw, i[-w:])
    noise = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    if noise == 0.0 and w > 2:  # e.g. a quantised clean signal
        noise = float(np.sqrt(np.sum(r * r) / (w - 2)))
    dur = float(tw[-1] - tw[0])
    drift = slope_w * dur
    drift_se = noise * dur / float(np.sqrt(np.sum(xw * xw)))
    settled = abs(drift) <= SETTLED_DRIFT_FRACTION * abs(mean) + SETTLED_SIGMAS * drift_se
    return Tail(m, mean, float(np.mean(v[-m:])), end, w, dur, drift, drift_se, noise,
                bool(settled))


def _integrals(t, v, i, hold):
    dt = np.diff(t)
    v_int = v[:-1] * dt if hold == "zoh" else 0.5 * (v[:-1] + v[1:]) * dt
    i_int = 0.5 * (i[:-1] + i[1:]) * dt
    return (np.concatenate([[0.0], np.cumsum(v_int)]),
            np.concatenate([[0.0], np.cumsum(i_int)]))


def _resistance(ex: pd.DataFrame, resistance: float | None, src: str):
    """(R [ohm], its standard error, how it was found): given, else from the experiments
    that return to i = 0 (their summed flux integrals), else from the steady-state ones."""
    if resistance is not None:
        return float(resistance), np.nan, "given"
    fr = ex[ex["method"] == "flux-return"]
    ss = ex[ex["method"] == "steady-state"]
    if len(fr):
        r = float(fr["q_v"].sum() / fr["q_i"].sum())
        vals, how = fr["R_ohm"].to_numpy(), "flux-return"
    elif len(ss):
        vals, how = ss["R_ohm"].to_numpy(), "steady-state"
        r = float(np.mean(vals))
    else:
        e = ex.iloc[0]
        more = f" (and {len(ex) - 1} more experiment(s) like it)" if len(ex) > 1 else ""
        raise DataError(
            f"{src}: rows {e['tail_rows'][0]}-{e['tail_rows'][1]}, column 'current_A': "
            f"experiment {e['experiment']!r} has not settled: {e['note']}; it does not "
            f"return to i = 0 either{more}, so the coil resistance cannot be estimated; "
            "log until the current settles, or pass the resistance "
            f"({option('resistance', 'OHM')})")
    r_se = float(np.std(vals, ddof=1) / np.sqrt(vals.size)) if vals.size > 1 else np.nan
    if not r > 0:
        raise DataError(f"{src}: column 'voltage_V': the estimated coil resistance is "
                        f"{r:.3g} ohm (not positive); check the sign of voltage and current")
    return r, r_se, how


def _check_options(voltage_hold, resistance, min_current_fraction) -> None:
    """The options of :func:`flux_points`, each named where it is wrong."""
    if voltage_hold not in HOLDS:
        raise DataError(f"voltage_hold: expected one of {HOLDS}, got {voltage_hold!r}")
    if resistance is not None and not (np.isfinite(resistance) and resistance > 0):
        raise DataError(f"resistance: expected a positive number of ohm, got {resistance!r}")
    if not (np.isfinite(min_current_fraction) and 0 <= min_current_fraction < 1):
        raise DataError(f"{option('min_current_fraction', 'F')}: expected 0 <= F < 1, got "
                        f"{min_current_fraction!r}")


def _check_experiment(src, name, tcol, t, v, i, th, ln):
    """One blocked-rotor experiment checked (one angle, increasing times, a current that
    rises from a de-energised start): (peak current [A], the zero-current tolerance [A],
    its tail's trend)."""
    if np.ptp(th) > 0.01:  # blocked rotor: one angle per experiment
        k = int(np.argmax(np.abs(th - th[0]) > 0.01))
        raise DataError(f"{src}: row {ln[k]}, column '{tcol}': experiment {name!r}: the "
                        f"angle moves by {np.ptp(th):.3g} rad; a blocked-rotor experiment "
                        "holds one angle")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0)) + 1
        raise DataError(f"{src}: row {ln[k]}, column 't_s': experiment {name!r}: times must "
                        "increase strictly")
    imax = float(i.max())
    if imax <= 0:
        raise DataError(f"{src}: row {ln[0]}, column 'current_A': experiment {name!r}: the "
                        "current is 0 throughout (no voltage step?)")
    tol = ZERO_CURRENT_FRACTION * imax
    tail = tail_trend(t, i, v)
    # one noisy first sample: allow the noise the tail shows (SETTLED_SIGMAS of it)
    if i[0] > tol + SETTLED_SIGMAS * tail.noise_A:
        raise DataError(f"{src}: row {ln[0]}, column 'current_A': experiment {name!r} starts "
                        f"at {i[0]:.3g} A; the flux integral needs a de-energised start "
                        "(i = 0)")
    return imax, tol, tail


def flux_points(steps: StepsData | str | Path, resistance: float | None = None,
                voltage_hold: str = "zoh", min_current_fraction: float = MIN_CURRENT_FRACTION,
                ) -> StepsResult:
    """Estimate R and turn every experiment into (theta, i, lambda) points.

    Parameters
    ----------
    steps : StepsData or path
    resistance : float, optional
        Known coil resistance [ohm]; estimated from the data when omitted.
    voltage_hold : {"zoh", "linear"}
    min_current_fraction : float
        Points with a current below this fraction of the experiment's peak are dropped.

    Raises
    ------
    DataError
        An experiment with no current, one that does not start de-energised, or no
        experiment from which R can be estimated (one line naming file, row, column).
    """
    if not isinstance(steps, StepsData):
        steps = read_steps_csv(steps)
    _check_options(voltage_hold, resistance, min_current_fraction)
    src = steps.source
    rows, series = [], []
    for name, g in steps.frame.groupby("experiment", sort=False):
        t, v, i = (g[c].to_numpy(dtype=float) for c in ("t_s", "voltage_V", "current_A"))
        th = g["theta_rad"].to_numpy(dtype=float)
        ln = g["line"].to_numpy()
        imax, tol, tail = _check_experiment(src, name, steps.theta_column, t, v, i, th, ln)
        qv, qi = _integrals(t, v, i, voltage_hold)
        r_k, method, note = np.nan, "none", ""
        if tail.end_A <= tol:  # de-energised at the end (the line: robust to noise)
            r_k, method = qv[-1] / qi[-1], "flux-return"
        elif tail.settled and tail.mean_A > tol:
            r_k, method = tail.mean_V / tail.mean_A, "steady-state"
        else:
            note = tail.describe()
        rows.append({"experiment": name, "theta_rad": float(np.mean(th)),
                     "coil": g["coil"].iloc[0], "samples": int(t.size), "i_max_A": imax,
                     "i_end_A": float(i[-1]), "R_ohm": float(r_k), "method": method,
                     "tail_mean_A": tail.mean_A, "tail_drift_A": tail.drift_A,
                     "tail_noise_A": tail.noise_A, "note": note,
                     "q_v": qv[-1], "q_i": qi[-1], "first_row": int(ln[0]),
                     "tail_rows": (int(ln[-tail.window_samples]), int(ln[-1]))})
        series.append((name, th, i, qv, qi, ln, g["coil"].to_numpy()))
    ex = pd.DataFrame(rows)
    r, r_se, how = _resistance(ex, resistance, src)
    th_all, i_all, lam_all, ln_all, coil_all = [], [], [], [], []
    end_flux = []
    for _name, th, i, qv, qi, ln, coil in series:
        lam = qv - r * qi  # eq 17 at blocked rotor: lambda = int (v - R i) dt
        end_flux.append(float(lam[-1]))
        keep = i >= min_current_fraction * i.max()
        th_all.append(th[keep])
        i_all.append(i[keep])
        lam_all.append(lam[keep])
        ln_all.append(ln[keep])
        coil_all.append(coil[keep])
    ex["end_flux_Wb"] = end_flux
    ex = ex.drop(columns=["q_v", "q_i", "tail_rows"])
    # angles are in the left coil's frame already; keep the coil names for the record
    points = FluxData.from_arrays(np.concatenate(th_all), np.concatenate(i_all),
                                  np.concatenate(lam_all), source=src,
                                  lines=np.concatenate(ln_all))
    points.coil = np.concatenate(coil_all)
    points.sha256 = steps.sha256
    points.theta_column = steps.theta_column
    return StepsResult(r, r_se, how, ex, points, voltage_hold, src, steps.sha256)


def fit_steps(steps: StepsData | str | Path, degree: int = 2, resistance: float | None = None,
              voltage_hold: str = "zoh", min_current_fraction: float = MIN_CURRENT_FRACTION,
              **fit_options) -> StepsResult:
    """Voltage steps -> R and flux points (:func:`flux_points`) -> flux fit
    (:func:`identification.fit.fit_flux`, keyword options passed on).

    Parameters
    ----------
    steps : StepsData or path
        The voltage steps, or the CSV file to read them from.
    degree : int
        Polynomial degree of alpha(theta) and beta(theta).
    resistance : float, optional
        Coil resistance [ohm]; default: estimated from the settled tails.
    voltage_hold : {"zoh", "linear"}
        How the logged voltage holds between samples.
    min_current_fraction : float
        Flux points are kept where the current exceeds this fraction of the peak.
    **fit_options
        Passed to :func:`identification.fit.fit_flux` (loss, f_scale, relative, ...).

    Returns
    -------
    StepsResult
        With ``fit`` set; its coefficient statistics include the resistance.

    Examples
    --------
    >>> from identification import fit_steps
    >>> from spinectl.io import data_path
    >>> res = fit_steps(data_path("sample_voltage_steps.csv"))   # synthetic, R = 2.5 ohm
    >>> len(res.experiments), round(res.resistance_ohm, 3)
    (9, 2.5)
    >>> [round(b, 1) for b in res.fit.coeffs.beta]               # the paper's 375.9, -123.4, 8.234
    [362.4, -122.3, 8.2]
    """
    res = flux_points(steps, resistance, voltage_hold, min_current_fraction)
    res.fit = fit_flux(res.points, degree=degree, **fit_options)
    res.fit.coeffs.stats.update({k: v for k, v in res.stats().items()
                                 if k.startswith("coil_resistance") or k == "resistance_method"})
    return res
