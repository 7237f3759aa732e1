"""The one qualification rule of the report: whether a run may be ranked at all.

A run qualifies in its scenario only when it ran to its end (status ``ok``) and

* no joint raises a flag (chattering, limit cycle, growing envelope);
* it touched no end stop (unless its reference reaches the stop: a scenario meant to
  drive a joint onto it);
* every joint settled, judged from the run's own series
  (:func:`spinectl.metrics.hold_check`): inside the settling band over the final
  max(0.5 s, 10 % of the run), moving at most 0.1 deg peak-to-peak over the last second,
  and not growing;
* every joint is on target (steady-state error within the spec's ``tolerance_deg``);
* no reference governor limited its reference to the certified envelope.

Each failed criterion is a *reason* ``(criterion, words)``; :data:`CRITERIA` orders
the criteria, most severe first (the summary's tag is the first that holds). "Steady"
quantities (:data:`STEADY`) are shown only for runs that settled.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .. import metrics as mx

#: The criteria a run can fail, most severe first (the summary cell's tag).
CRITERIA = ("not run", "failed", "flagged", "stop contact", "did not settle", "off target",
            "limited")
#: Quantities read over the final part of a run: shown only where the run settled.
STEADY = ("steady_power_W", "run_steady_power_W", "steady_state_error_rad")
#: Per-joint flags (column -> words).
FLAG_COLS = {"chattering": "chattering", "limit_cycle": "limit cycle",
             "growing_envelope": "growing envelope"}
#: Words of the mark of a run whose reference a governor limited (``reference_limited``).
LIMITED_WORDS = "reference limited to the certified envelope"


def joints_text(js) -> str:
    """``joint 5`` or ``joints 1, 2, 3``.

    Parameters
    ----------
    js : iterable of int

    Returns
    -------
    str
    """
    js = sorted(int(j) for j in js)
    return f"joint{'s' if len(js) > 1 else ''} {', '.join(map(str, js))}"


def _deg(x: float) -> str:
    return f"{np.rad2deg(x):.2g}°"


def _settle_reason(hc: pd.DataFrame, length: float) -> str:
    """The words of "did not settle" from a hold check ("" when every joint settled)."""
    bad = hc[~hc["settled"] | ~hc["still"] | hc["growing"]]
    if not len(bad):
        return ""
    dwell = float(hc["dwell_s"].iloc[0])
    if length < dwell - 1e-12:
        return (f"did not settle (a {length:.2g} s run is shorter than the {dwell:.2g} s "
                "settling dwell)")
    parts = []
    dev = bad["final_dev_rad"].to_numpy(dtype=float)
    if np.isfinite(dev).any():
        parts.append(f"up to {_deg(np.nanmax(dev))} off over the last {dwell:.2g} s")
    p2p = bad["last_p2p_rad"].to_numpy(dtype=float)
    if np.isfinite(p2p).any() and np.nanmax(p2p) > mx.HOLD_P2P_RAD:
        parts.append(f"{_deg(np.nanmax(p2p))} p2p in the last {mx.HOLD_WINDOW_S:g} s")
    if bad["growing"].any():
        parts.append(f"growing on {joints_text(bad.loc[bad['growing'], 'joint'])}")
    return f"did not settle ({joints_text(bad['joint'])}: {', '.join(parts)})"


def _settle_fallback(g: pd.DataFrame) -> str:
    """"did not settle" from the per-joint metrics alone (no series): the stepped
    joints' settling, and every joint's error and peak-to-peak over the final part."""
    band = np.maximum(0.02 * np.abs(g["step_rad"].to_numpy(dtype=float)), mx.SETTLE_ABS_RAD) \
        if "step_rad" in g else np.full(len(g), mx.SETTLE_ABS_RAD)
    bad = np.zeros(len(g), bool)
    if "did_not_settle" in g:
        bad |= g["did_not_settle"].astype(bool).to_numpy()
    if "held_error_max_rad" in g:
        bad |= np.nan_to_num(g["held_error_max_rad"].to_numpy(dtype=float)) > band
    if "oscillation_p2p_rad" in g:
        bad |= np.nan_to_num(g["oscillation_p2p_rad"].to_numpy(dtype=float)) > mx.HOLD_P2P_RAD
    if not bad.any():
        return ""
    return f"did not settle ({joints_text(g.loc[bad, 'joint'])})"


def judge_run(g: pd.DataFrame, series: pd.DataFrame | None = None,
              duration_s: float | None = None, stop_rad: float | None = None,
              tolerance_deg: float = 0.1) -> dict:
    """The reasons one run (that ran to its end) does not qualify.

    Parameters
    ----------
    g : DataFrame
        The run's per-joint metrics (one row per joint, ``joint`` 1-based).
    series : DataFrame, optional
        Its time series (the min/max envelope keeps the peaks); without it the settling
        is judged from the per-joint metrics.
    duration_s : float, optional
        The run's length [s].
    stop_rad : float, optional
        The end stops' angle [rad] (a joint whose reference reaches it may touch it).
    tolerance_deg : float
        The largest steady-state error on target [deg].

    Returns
    -------
    dict
        ``reasons`` (list of ``(criterion, words)``), ``qualifies``, ``why_not`` (the
        words joined; "" when it qualifies), ``criterion`` (the most severe, "" when it
        qualifies), ``settled``, ``hold_p2p_max_rad`` (the largest peak-to-peak of any
        joint over the last second; NaN without a series) and ``hold_dev_max_rad``.
    """
    reasons: list[tuple[str, str]] = []
    for c, words in FLAG_COLS.items():
        if c in g:
            js = g.loc[g[c].astype(bool), "joint"]
            if len(js):
                reasons.append(("flagged", f"{words} ({joints_text(js)})"))
    hc = None
    if series is not None and len(series) and "t_s" in series:
        hc = mx.hold_check(series, duration_s)
    if "stop_contacts" in g:
        n = pd.to_numeric(g["stop_contacts"], errors="coerce").fillna(0).to_numpy()
        if hc is not None:
            target = np.abs(hc.set_index("joint")["ref_final_rad"].reindex(g["joint"])
                            .to_numpy(dtype=float))
        else:
            target = np.abs(g["step_rad"].to_numpy(dtype=float)) if "step_rad" in g \
                else np.zeros(len(g))
        meant = (np.nan_to_num(target) >= stop_rad - mx.SETTLE_ABS_RAD) if stop_rad \
            else np.zeros(len(g), bool)
        hit = (n > 0) & ~meant
        if hit.any():
            reasons.append(("stop contact", f"stop contact ({joints_text(g.loc[hit, 'joint'])}:"
                                            f" {int(n[hit].sum())}×)"))
    length = float(duration_s) if duration_s else np.nan
    settle = _settle_reason(hc, length) if hc is not None else _settle_fallback(g)
    if settle:
        reasons.append(("did not settle", settle))
    if "steady_state_error_rad" in g:
        e = np.abs(g["steady_state_error_rad"].to_numpy(dtype=float))
        if np.isfinite(e).any() and np.nanmax(e) > np.deg2rad(tolerance_deg):
            k = int(np.nanargmax(e))
            reasons.append(("off target", f"off target ({_deg(e[k])} steady-state error, "
                                          f"joint {int(g['joint'].iloc[k])})"))
    limited, words = limited_mark(g)
    if limited:
        reasons.append(("limited", words))
    return outcome(reasons) | {
        "settled": not settle,
        "hold_p2p_max_rad": float(hc["last_p2p_rad"].max()) if hc is not None else np.nan,
        "hold_dev_max_rad": float(hc["final_dev_rad"].max()) if hc is not None else np.nan}


def outcome(reasons: list) -> dict:
    """``qualifies``, ``why_not``, ``criterion`` and ``reasons`` of a list of reasons.

    Parameters
    ----------
    reasons : list of tuple
        ``(criterion, words)``.

    Returns
    -------
    dict
    """
    reasons = list(dict.fromkeys(reasons))
    first = min((CRITERIA.index(c) for c, _ in reasons), default=None)
    return {"reasons": reasons, "qualifies": not reasons,
            "why_not": "; ".join(w for _, w in reasons),
            "criterion": CRITERIA[first] if first is not None else ""}


def _truthy(values: pd.Series) -> np.ndarray:
    """Booleans of a column that may hold NaN (a run from before the column): NaN is
    false."""
    return pd.to_numeric(values, errors="coerce").fillna(0).to_numpy(dtype=float) > 0.5


def limited_mark(g: pd.DataFrame) -> tuple[bool, str]:
    """(limited, words with the joints) of one run's rows (one per joint).

    Parameters
    ----------
    g : DataFrame
        The run's per-joint metrics.

    Returns
    -------
    tuple
        ``(True, "reference limited to the certified envelope (joint 5)")`` or
        ``(False, "")``.
    """
    if "reference_limited_frac" in g:
        frac = pd.to_numeric(g["reference_limited_frac"], errors="coerce").fillna(0.0)
        js = [int(j) for j in g.loc[frac.to_numpy() > 0, "joint"]]
    else:
        js = []
    limited = bool(js) or ("reference_limited" in g and bool(_truthy(g["reference_limited"])
                                                               .any()))
    if not limited:
        return False, ""
    return True, LIMITED_WORDS + (f" ({joints_text(js)})" if js else "")


def steady_hidden(name: str, settled: bool) -> bool:
    """Whether a metric's value is held back: a steady quantity of a run that did not
    settle (its cell says "not settled" instead).

    Parameters
    ----------
    name : str
        The metric.
    settled : bool
        Whether the run settled.

    Returns
    -------
    bool
    """
    return name in STEADY and not settled
