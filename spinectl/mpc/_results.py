"""Results of NMPC runs: the closed-loop cost and the per-sample statistics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..simulate import SimResult
from ._settings import DEG, MPCSettings


def closed_loop_cost(result: SimResult, settings: MPCSettings,
                     theta_max_rad: float | None = None) -> float:
    """The NMPC's stage cost summed over a closed-loop run (lower is better).

    Integrated at the plant's sample time: tracking ``w_track ((theta - r) / 1 deg)^2``,
    velocity ``w_vel omega^2`` and copper loss ``w_cu P_cu`` [W], plus ``w_rate`` times
    the squared duty changes (the first one from 0); no terminal weight. With
    ``theta_max_rad`` the references are clipped to the joint range, as the
    controller sees them.

    Parameters
    ----------
    result : SimResult
        The closed-loop run (angles [rad], references [rad], velocities [rad/s], duty
        cycles, copper loss [W] per sample).
    settings : MPCSettings
        The weights of the cost.
    theta_max_rad : float, optional
        Joint limit [rad] to which the references are clipped.

    Returns
    -------
    float
        The cost (the weights' units times seconds).
    """
    df = result.data
    n = sum(c.startswith("theta") and c.endswith("_rad") for c in df.columns)
    th = df[[f"theta{j}_rad" for j in range(1, n + 1)]].to_numpy()
    ref = df[[f"ref{j}_rad" for j in range(1, n + 1)]].to_numpy()
    if theta_max_rad is not None:
        ref = np.clip(ref, -theta_max_rad, theta_max_rad)
    om = df[[f"omega{j}_radps" for j in range(1, n + 1)]].to_numpy()
    duty = df[[c for c in df.columns if c.startswith("duty_")]].to_numpy()
    du = np.diff(np.vstack([np.zeros((1, duty.shape[1])), duty]), axis=0)
    s = settings
    return float(result.dt_s * (s.track_weight * np.sum(((th - ref) / DEG) ** 2)
                                + s.velocity_weight * np.sum(om**2)
                                + s.copper_weight * np.sum(df["copper_W"].to_numpy()))
                 + s.rate_weight * np.sum(du**2))


@dataclass(frozen=True)
class SolveStats:
    """Per-call statistics of an NMPC run (times in seconds)."""

    controller: str
    calls: int
    median_s: float
    p95_s: float
    max_s: float
    mean_iterations: float
    failures: int
    fallbacks: int

    @classmethod
    def of(cls, result: SimResult, column: str = "solve_time_s") -> SolveStats:
        """Solver statistics of a run: calls, median, 95th percentile and maximum time,
        mean iterations, failures and fallbacks.

        Parameters
        ----------
        result : SimResult
            The closed-loop run; its ``stats`` table has one row per controller call.
        column : str
            The time column [s] summarised (``solve_time_s``, ``feedback_time_s``, ...).

        Returns
        -------
        SolveStats
        """
        st = result.stats
        t = st[column].to_numpy()
        return cls(result.controller, len(st), float(np.median(t)), float(np.percentile(t, 95)),
                   float(t.max()), float(st["iterations"].mean()),
                   int((st["success"] == 0).sum()), int((st["fallback"] > 0).sum()))

    def __str__(self):
        return (f"{self.controller}: {self.calls} calls, median {self.median_s * 1e3:.3g} ms, "
                f"p95 {self.p95_s * 1e3:.3g} ms, max {self.max_s * 1e3:.3g} ms, "
                f"{self.mean_iterations:.1f} iterations, {self.failures} failures, "
                f"{self.fallbacks} fallbacks")


#: Per-sample fields :class:`NMPC` keeps for :attr:`NMPC.stats` (the same columns as
#: ``SimResult.stats``).
LOG_FIELDS = ("feedback_time_s", "prep_time_s", "solve_time_s", "cpu_time_s", "qp_time_s",
              "iterations", "success", "fallback", "qp_retry", "status", "qp_in_feedback",
              "ipopt_fallback")


def qp_time_per_iteration(table) -> float:
    """The QP's time per HPIPM iteration over a closed loop's samples: total QP time over
    total iterations, the samples IPOPT solved (``ipopt_fallback``, whose QP time holds
    IPOPT's) left out [s]; NaN without iterations.

    Parameters
    ----------
    table : mapping
        Per-sample columns ``qp_time_s`` and ``iterations`` (``SimResult.stats`` or
        :attr:`NMPC.stats`'s log), optionally ``ipopt_fallback``.

    Returns
    -------
    float

    Examples
    --------
    >>> per = qp_time_per_iteration({"qp_time_s": [0.6e-3, 5e-3], "iterations": [3, 4],
    ...                              "ipopt_fallback": [0, 1]})  # IPOPT solved the second
    >>> round(per * 1e3, 6)  # ms
    0.2
    """
    qp = np.asarray(table["qp_time_s"] if "qp_time_s" in table else [], dtype=float)
    it = np.asarray(table["iterations"] if "iterations" in table else [], dtype=float)
    if "ipopt_fallback" in table and qp.size:
        keep = np.asarray(table["ipopt_fallback"], dtype=float) == 0
        qp, it = qp[keep], it[keep]
    return float(qp.sum() / it.sum()) if it.sum() > 0 else float("nan")


def latency_summary(table, dt_s: float, qp_path: str = "") -> dict:
    """Latency as a control engineer reads it, and the solver's counts.

    Parameters
    ----------
    table : mapping
        Per-sample columns (``SimResult.stats`` or :attr:`NMPC.stats`'s log):
        ``feedback_time_s``, ``prep_time_s``, ``solve_time_s``, ``qp_time_s``,
        ``iterations``, ``success``, ``fallback``, ``qp_retry``.
    dt_s : float
        Sample time [s].
    qp_path : str
        Label of the QP path.

    Returns
    -------
    dict
        ``samples``; for ``feedback`` (measurement -> duty: state estimate, QP, the
        applied duty), ``prep`` (preparation of the next QP, after the duty is out) and
        ``sample`` (both, the controller's whole call) the keys ``{phase}_p50_s``,
        ``_p95_s``, ``_p99_s``, ``_max_s`` [s]; ``over_sample_share``: share of samples
        whose call took longer than ``dt_s``; ``feedback_over_half_share``: share whose
        feedback took longer than half a sample; ``qp_p50_s`` [s], ``qp_iterations_mean``,
        ``qp_time_per_iteration_s`` [s] (:func:`qp_time_per_iteration`);
        ``qp_retries`` (samples solved again with the angle bounds relaxed),
        ``qp_in_feedback`` (samples whose QP was solved between the measurement and the
        duty: all with ``feedback = "qp"``; with ``"sensitivity"`` those whose reference
        changed unforeseen and those whose QP solved ahead failed),
        ``failures`` (samples without a usable solution), ``fallbacks`` (samples that
        applied the shifted previous plan or the safe duty), ``ipopt_fallbacks`` (the
        converged SQP's samples that IPOPT solved: the SQP had not converged in
        ``sqp_max_iter``); ``qp_path``.
    """
    def col(name):
        return np.asarray(table[name], dtype=float) if name in table else np.zeros(0)

    out = {"samples": int(col("solve_time_s").size), "qp_path": qp_path}
    for phase, name in (("feedback", "feedback_time_s"), ("prep", "prep_time_s"),
                        ("sample", "solve_time_s")):
        t = col(name)
        for q in (50, 95, 99):
            out[f"{phase}_p{q}_s"] = float(np.percentile(t, q)) if t.size else np.nan
        out[f"{phase}_max_s"] = float(t.max()) if t.size else np.nan
    t, fb = col("solve_time_s"), col("feedback_time_s")
    out["over_sample_share"] = float(np.mean(t > dt_s)) if t.size else np.nan
    out["feedback_over_half_share"] = float(np.mean(fb > 0.5 * dt_s)) if fb.size else np.nan
    cpu = col("cpu_time_s")
    for q in (50, 99):
        out[f"cpu_p{q}_s"] = float(np.percentile(cpu, q)) if cpu.size else np.nan
    qp, it = col("qp_time_s"), col("iterations")
    out["qp_p50_s"] = float(np.median(qp)) if qp.size else np.nan
    out["qp_iterations_mean"] = float(it.mean()) if it.size else np.nan
    out["qp_time_per_iteration_s"] = qp_time_per_iteration(table)
    out["qp_retries"] = int(col("qp_retry").sum())
    out["qp_in_feedback"] = int(col("qp_in_feedback").sum())
    out["failures"] = int((col("success") == 0).sum())
    out["fallbacks"] = int((col("fallback") > 0).sum())
    out["ipopt_fallbacks"] = int(col("ipopt_fallback").sum())
    return out
