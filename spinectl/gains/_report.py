"""The certificate of a schedule as a table and a figure."""

from __future__ import annotations

import numpy as np
import pandas as pd

#: Columns of ``certificate.csv``: one row per (load, situation, angle, joint). Situation
#: "fig16": that joint at the angle, the others upright; "table3": every joint at the
#: angle (joint 0). Margins are the least over every joint's loops of that system.
CERT_COLUMNS = ["load_kg", "situation", "joint", "theta_rad", "theta_deg", "stable",
                "max_real_per_s", "min_damping", "damping_hz", "outer_pm_deg",
                "outer_pm_joint", "outer_gm_db", "inner_pm_deg", "inner_gm_db",
                "disk_margin", "disk_hz", "bandwidth_radps", "crossover_target_radps",
                "passed", "binding", "failures"]


def _row(c, load, situation, joint, th, bw, wc, binding):
    return {"load_kg": load, "situation": situation, "joint": joint, "theta_rad": th,
            "theta_deg": np.rad2deg(th), "stable": c.stable, "max_real_per_s": c.max_real,
            "min_damping": c.min_damping, "damping_hz": c.damping_hz,
            "outer_pm_deg": float(np.min(c.outer_pm_deg)),
            "outer_pm_joint": int(np.argmin(c.outer_pm_deg)) + 1,
            "outer_gm_db": float(np.min(c.outer_gm_db)),
            "inner_pm_deg": float(np.min(c.inner_pm_deg)),
            "inner_gm_db": float(np.min(c.inner_gm_db)), "disk_margin": c.disk_margin,
            "disk_hz": c.disk_hz, "bandwidth_radps": bw, "crossover_target_radps": wc,
            "passed": c.passed, "binding": binding, "failures": "; ".join(c.failures)}


def certificate_figure(cert: pd.DataFrame, load: float, targets, title: str,
                       decay_floor: float = 0.0):
    """Figure of the certificate of one load against angle: least damping, the slowest
    pole's decay (its floor ``decay_floor`` [1/s]), loop-at-a-time phase and gain margins
    and disk margin, per joint (Fig 16 situation) and for every joint at the angle (Table
    III), with the requirements dashed."""
    from matplotlib.figure import Figure

    tab = cert[np.isclose(cert["load_kg"], load)].assign(
        decay_per_s=lambda t: -t["max_real_per_s"])
    fig = Figure(figsize=(11, 11), layout="constrained")
    ax = fig.subplots(3, 2, sharex=True)
    panels = [("min_damping", "least damping ratio", targets.cert_min_damping),
              ("decay_per_s", "slowest pole's decay rate -Re [1/s]", decay_floor),
              ("outer_pm_deg", "least phase margin, position loops [deg]",
               targets.cert_phase_margin_deg),
              ("outer_gm_db", "least gain margin, position loops [dB]",
               targets.cert_gain_margin_db),
              ("disk_margin", "disk margin, position loops", targets.cert_disk_margin),
              ("inner_pm_deg", "least phase margin, inner loops [deg]",
               targets.cert_phase_margin_deg)]
    for a, (col, label, lim) in zip(ax.ravel(), panels, strict=True):
        for j, g in tab[tab["situation"] == "fig16"].groupby("joint"):
            a.plot(g.theta_deg, g[col], lw=1.2, label=f"joint {j} at the angle, others at 0")
        g = tab[tab["situation"] == "table3"]
        a.plot(g.theta_deg, g[col], "k.-", lw=1.8, label="every joint at the angle")
        bad = tab[~tab["passed"].astype(bool)]
        if len(bad):
            a.plot(bad.theta_deg, bad[col], "rx", ms=8, label="not certified")
        a.axhline(lim, color="k", ls="--", lw=0.8)
        a.set_ylabel(label)
        a.grid(True, alpha=0.3)
    for a in ax[-1]:
        a.set_xlabel("joint angle [deg]")
    ax[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    return fig
