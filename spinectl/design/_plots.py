"""The figures of the analysis (Figs 5-7) as PNG files."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from ._comparison import Crossover


def _figure(nrows=1, ncols=1, size=(7.0, 4.5)):
    from matplotlib.figure import Figure
    fig = Figure(figsize=size, layout="constrained")
    axs = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axs


def plot_fig5(curves: pd.DataFrame, crossovers: Sequence[Crossover], paper_rad: float,
              path: Path) -> None:
    """Fig 5: torque capability vs theta_f (envelope basis) and the ratio for both bases.

    Parameters
    ----------
    curves : DataFrame
        :func:`torque_curves` of both bases, concatenated.
    crossovers : sequence of Crossover
        The crossovers to mark.
    paper_rad : float
        The paper's crossover theta_f [rad] (a vertical line).
    path : Path
        PNG file to write.
    """
    fig, axs = _figure(1, 2, (12.0, 4.8))
    ax, axr = axs[0]
    colors = {}
    env = curves[curves.basis == "envelope"]
    for k, (name, g) in enumerate(env.groupby("motor", sort=False)):
        c = colors.setdefault(name, f"C{k % 10}")
        deg = np.degrees(g.flexibility_rad)
        ax.plot(deg, g.actuator_torque_Nm, color=c, label=f"actuator, envelope of {name}")
        ax.plot(deg, g.motor_torque_Nm, color=c, ls="--", label=f"motor {name}")
        sat = g.saturated.to_numpy()
        if sat.any():
            ax.plot(deg[sat], g.actuator_torque_Nm[sat], color=c, lw=4, alpha=0.25)
    styles = {"envelope": "-", "scaled": ":"}
    for basis, gb in curves.groupby("basis", sort=False):
        for name, g in gb.groupby("motor", sort=False):
            axr.plot(np.degrees(g.flexibility_rad), g.torque_ratio, color=colors.get(name, "k"),
                     ls=styles.get(basis, "-"),
                     label=f"{name} ({basis})" if basis == "envelope" else None)
    for cr in crossovers:
        for p in cr.points:
            if math.isfinite(p.flexibility_rad):
                axr.plot(p.flexibility_deg, 1.0, "o", color=colors.get(p.motor, "k"),
                         mfc="none" if cr.basis == "scaled" else None)
    wide = env.flexibility_rad[env.gap_to_limb >= 1]
    for a in (ax, axr):
        if len(wide):
            a.axvspan(math.degrees(wide.min()), math.degrees(env.flexibility_rad.max()),
                      color="0.9", zorder=0)
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel("angular flexibility theta_f [deg]")
        a.axvline(math.degrees(paper_rad), color="0.5", lw=0.8)
        a.grid(True, which="both", alpha=0.3)
    axr.axhline(1.0, color="k", lw=0.8)
    axr.text(math.degrees(paper_rad), axr.get_ylim()[0], " paper 14 deg", color="0.4",
             va="bottom", fontsize=8)
    ax.set_ylabel("torque capability [N m]")
    axr.set_ylabel("actuator / motor torque")
    ax.set_title("Fig 5: equal volume, equal k_cu B J, envelope basis (thick: B_g above "
                 "saturation; grey: g_nom > a)", fontsize=8)
    axr.set_title("ratio, solid: envelope basis, dotted: scaled reference design; "
                  "markers: crossover", fontsize=8)
    ax.legend(fontsize=6, ncol=2)
    axr.legend(fontsize=7)
    fig.savefig(path, dpi=120)


def plot_fig6(curves: pd.DataFrame, path: Path) -> None:
    """Fig 6: copper loss vs torque, one panel per motor.

    Parameters
    ----------
    curves : DataFrame
        :func:`copper_loss_curves`.
    path : Path
        PNG file to write.
    """
    names = list(dict.fromkeys(curves.motor))
    ncols = min(3, len(names))
    nrows = -(-len(names) // ncols)
    fig, axs = _figure(nrows, ncols, (4.2 * ncols, 3.4 * nrows))
    for k, name in enumerate(names):
        ax = axs[k // ncols][k % ncols]
        g = curves[curves.motor == name]
        mo = g[g.machine == "motor"]
        ax.plot(mo.torque_Nm, mo.copper_loss_W, "k--", label="motor")
        for j, (th, ga) in enumerate(g[g.machine == "actuator"].groupby("flexibility_rad")):
            ax.plot(ga.torque_Nm, ga.copper_loss_W, color=f"C{j}",
                    label=f"actuator, theta_f {math.degrees(th):.0f} deg")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("torque [N m]")
        ax.set_ylabel("copper loss [W]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    for k in range(len(names), nrows * ncols):
        axs[k // ncols][k % ncols].set_visible(False)
    fig.suptitle("Fig 6: copper loss vs torque at equal volume (envelope basis)", fontsize=10)
    fig.savefig(path, dpi=120)


def plot_fig7(curves: pd.DataFrame, path: Path) -> None:
    """Fig 7: acceleration vs copper loss for the reference design's torque.

    Parameters
    ----------
    curves : DataFrame
        :func:`acceleration_curves`.
    path : Path
        PNG file to write.
    """
    fig, axs = _figure(1, 1, (7.0, 4.8))
    ax = axs[0][0]
    for k, (name, g) in enumerate(curves.groupby("name", sort=False)):
        act = g.machine.iloc[0] == "actuator"
        lab = (f"actuator {name} (gearless)" if act
               else f"{name}, gear ratio {g.gear_ratio.iloc[0]:.1f}")
        ax.plot(g.copper_loss_W, g.acceleration_rad_per_s2, color="k" if act else f"C{k}",
                lw=2.5 if act else 1.5, label=lab)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("copper loss [W]")
    ax.set_ylabel("joint acceleration [rad/s^2]")
    ax.set_title("Fig 7: motors geared to the reference torque at 0 deg "
                 "(gear inertia, efficiency ignored)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=120)
