"""Figures of a fit: the paper's Fig 10 (flux vs current per angle, data and fit), the
residuals, and Fig 15 (normalised torque at 1 A vs angle).

Matplotlib's object API with the Agg canvas (no pyplot, no display needed).
Figures are rendered to PNG bytes so that a command writes them atomically
together with its other outputs.
"""

from __future__ import annotations

import io as _io

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from spinectl import flux as fx

from .data import distinct_angles
from .fit import FitResult
from .table import TableResult


def png_bytes(fig: Figure, dpi: int = 120) -> bytes:
    """The figure as PNG bytes.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    dpi : int
        Resolution [dots per inch].

    Returns
    -------
    bytes
    """
    FigureCanvasAgg(fig)
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _angle_colours(theta):
    norm = Normalize(np.rad2deg(np.min(theta)), np.rad2deg(np.max(theta)) + 1e-12)
    cmap = colormaps["viridis"]
    return norm, cmap


def fit_figure(fit: FitResult, title: str | None = None) -> Figure:
    """Three panels: Fig 10 (data and fit per angle), residuals vs current, Fig 15 from
    the fitted model (eq 19 at 1 A) over the data's angle range.

    Parameters
    ----------
    fit : FitResult
        The flux fit and its data.
    title : str, optional
        Title of the figure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    d = fit.data
    c = fit.coeffs
    fig = Figure(figsize=(15, 4.8), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(1, 3)
    angles, gid = distinct_angles(d.theta_rad)
    norm, cmap = _angle_colours(angles)
    # at most ~12 curves in Fig 10 so that it stays readable
    show = np.unique(np.round(np.linspace(0, angles.size - 1, min(angles.size, 12))).astype(int))
    i_fine = np.linspace(0.0, float(d.current_A.max()), 120)
    for g in show:
        th = angles[g]
        col = cmap(norm(np.rad2deg(th)))
        sel = gid == g
        ax1.plot(d.current_A[sel], d.flux_Wb[sel], "o", ms=3, color=col, alpha=0.7)
        ax1.plot(i_fine, fx.flux_linkage(th, i_fine, c, check="off"), "-", color=col, lw=1.3)
    ax1.set(xlabel="coil current i [A]", ylabel="flux linkage λ [Wb]",
            title="flux linkage per angle: data (dots), fit (lines)")
    fig.colorbar(ScalarMappable(norm, cmap), ax=ax1, label="joint angle θ [deg]")
    ax1.grid(alpha=0.3)

    ax2.scatter(d.current_A, fit.residuals_Wb * 1e3, s=5,
                c=np.rad2deg(d.theta_rad), cmap=cmap, norm=norm)
    ax2.axhline(0, color="k", lw=0.8)
    ax2.set(xlabel="coil current i [A]", ylabel="residual, model − data [mWb]",
            title=f"residuals: RMSE {fit.rmse_Wb * 1e3:.3g} mWb, R² {fit.r2:.5f}")
    ax2.grid(alpha=0.3)

    t0, t1 = c.theta_range_rad
    th = np.linspace(t0, t1, 200)
    tau = fx.torque(th, 1.0, c, check="off")
    ax3.plot(np.rad2deg(th), tau, "-", color="C3", label="fitted model, eq 19 at 1 A")
    ax3.set(xlabel="joint angle θ [deg]", ylabel="τ(θ, 1 A) / (1 A)² [N·m/A²]",
            title="normalised torque at 1 A (left coil)")
    ax3.legend()
    ax3.grid(alpha=0.3)
    fig.suptitle(title or f"flux-linkage fit (eq 16), degree {fit.degree}: {d.source}",
                 fontsize=10)
    return fig


def table_figure(res: TableResult, title: str | None = None) -> Figure:
    """Fig 15: the table's normalised torque at 1 A vs angle (points and the linear
    interpolation the controllers use), with tau / i^2 of the data at every current
    (the i^2 law's spread) or eq 19 of the flux model.

    Parameters
    ----------
    res : TableResult
        The torque table [N m/A^2] and the data or coefficients it was made from.
    title : str, optional
        Title of the figure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    t = res.table
    th = np.asarray(t.theta_rad)
    fig = Figure(figsize=(7, 4.8), layout="constrained")
    ax = fig.subplots()
    if res.data is not None and res.data.n:
        dd = res.data
        pos = dd.current_A > 0
        sc = ax.scatter(np.rad2deg(dd.theta_rad[pos]), dd.torque_Nm[pos] / dd.current_A[pos] ** 2,
                        s=8, c=dd.current_A[pos], cmap="coolwarm", alpha=0.6,
                        label="data: τ / i² at every current")
        fig.colorbar(sc, ax=ax, label="current i [A]")
    if res.coeffs is not None:
        fine = np.linspace(th[0], th[-1], 200)
        ax.plot(np.rad2deg(fine), fx.torque(fine, 1.0, res.coeffs, check="off"), "-",
                color="0.6", lw=3, alpha=0.6, label="eq 19 at 1 A")
    fine = np.linspace(th[0], th[-1], 400)
    ax.plot(np.rad2deg(fine), t(fine), "-", color="k", lw=1.2, label="table, linear interpolation")
    ax.plot(np.rad2deg(th), t.torque_Nm_per_A2, "o", color="k", ms=4, label="table points")
    ax.set(xlabel="joint angle θ [deg]", ylabel="τ_lookup(θ, 1 A) [N·m/A²]",
           title=title or "normalised torque at 1 A, left coil (eq 20)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig
