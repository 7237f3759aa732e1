"""Plots of closed-loop runs (matplotlib, Agg backend; files written atomically)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .io import atomic_write

#: One colour, line style and marker per controller name, the same in every figure of the
#: report and the notebooks (controllers not listed get the unused colours, in order).
CONTROLLER_STYLES = {
    "pi-current": ("#1f77b4", "-", "o"),
    "pi-torque": ("#d62728", "--", "s"),
    "pi-current-sched": ("#2ca02c", "-.", "^"),
    "pi-torque-sched": ("#ff7f0e", ":", "D"),
    "pid-current-sched": ("#9467bd", "-", "v"),
    "pid-torque-sched": ("#8c564b", "--", "P"),
    "nmpc": ("#e377c2", "-.", "X"),
    "nmpc-rti": ("#17becf", ":", "*"),
    "open-loop": ("#7f7f7f", (0, (5, 1, 1, 1)), "o"),
}
_SPARE = ("#bcbd22", "#000000", "#aec7e8", "#ff9896", "#98df8a", "#c5b0d5")


def controller_styles(names) -> dict:
    """The fixed style of each controller name.

    Parameters
    ----------
    names : iterable of str
        Controller names (any order: a name's style does not depend on it).

    Returns
    -------
    dict
        Name -> ``{"color", "ls", "marker"}``; no two names share a colour while spare
        colours last.

    Examples
    --------
    >>> controller_styles(["nmpc-rti", "pi-current"])["pi-current"]["color"]
    '#1f77b4'
    """
    names = list(dict.fromkeys(names))
    out, k = {}, 0
    for name in names:
        if name in CONTROLLER_STYLES:
            c, ls, m = CONTROLLER_STYLES[name]
        else:
            c, ls, m = _SPARE[k % len(_SPARE)], "-", "o"
            k += 1
        out[name] = {"color": c, "ls": ls, "marker": m}
    return out


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def fig16(result, path: str | Path | None = None, joint: int | None = None,
          joint_limit_rad: float | None = None, force: bool = True):
    """Paper Fig 16-style plot: joint positions with their references (top) and the
    coil currents of the stepped joint with their references (bottom).

    Parameters
    ----------
    result : SimResult
    path : str or Path, optional
        PNG to write (atomically); ``None`` returns the figure without saving.
    joint : int, optional
        Joint whose currents are shown (default the scenario's ``joint`` label, else
        the joint with the largest reference change, else the top joint).
    joint_limit_rad : float, optional
        Draws the end stops.
    force : bool
        Overwrite an existing ``path``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _plt()
    d = result.data
    n = sum(1 for c in d.columns if c.startswith("theta") and c.endswith("_rad"))
    t = d["t_s"].to_numpy()
    if joint is None:
        joint = int((result.meta or {}).get("joint", 0) or 0)
    if not 1 <= joint <= n:
        span = [np.ptp(d[f"ref{j}_rad"]) if f"ref{j}_rad" in d else 0.0 for j in range(1, n + 1)]
        joint = int(np.argmax(span)) + 1 if max(span) > 0 else n
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j in range(1, n + 1):
        c = colors[(j - 1) % len(colors)]
        ax1.plot(t, np.rad2deg(d[f"theta{j}_rad"]), color=c, lw=1.2 if j == joint else 0.8,
                 label=f"joint {j}")
        if f"ref{j}_rad" in d and (j == joint or np.ptp(d[f"ref{j}_rad"]) > 0):
            ax1.plot(t, np.rad2deg(d[f"ref{j}_rad"]), color=c, ls="--", lw=0.8)
    if joint_limit_rad:
        for s in (-1, 1):
            ax1.axhline(s * np.rad2deg(joint_limit_rad), color="0.5", lw=0.6, ls=":")
    ax1.set_ylabel("joint angle [deg]")
    ax1.legend(loc="best", fontsize=7, ncol=min(n, 5))
    ax1.set_title(f"{result.controller} on {result.scenario} (dashed: references)")
    for side, coil, c in (("left", "coil 1 (left)", colors[0]), ("right", "coil 2 (right)",
                                                                  colors[1])):
        ax2.plot(t, d[f"i_{side}{joint}_A"], color=c, lw=1.0, label=f"{coil} current")
        ref = f"i_ref_{side}{joint}_A"
        if ref in d:
            ax2.plot(t, d[ref], color=c, ls="--", lw=0.8, label=f"{coil} reference")
    ax2.set_ylabel(f"joint {joint} coil current [A]")
    ax2.set_xlabel("time [s]")
    ax2.legend(loc="best", fontsize=7)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    if path is not None:
        atomic_write(Path(path), lambda p: fig.savefig(p, dpi=120, format="png"), force)
        plt.close(fig)
    return fig
