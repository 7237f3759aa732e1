"""The whole Section II analysis: read the inputs, compute every figure's data, write the
CSVs, the plots and the summary to one folder (atomically)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .. import io
from ..errors import ConfigError
from ._comparison import (
    Crossover,
    acceleration_curves,
    copper_loss_curves,
    design_table,
    find_crossover,
    motor_table,
    torque_curves,
)
from ._files import load_designs, load_motors, load_settings
from ._machines import BASES
from ._plots import plot_fig5, plot_fig6, plot_fig7


@dataclass(frozen=True)
class DesignReport:
    """What :func:`run_design` wrote and found.

    Parameters
    ----------
    out : Path
        The output folder.
    files : tuple of str
        Names of the files written.
    crossover, crossover_scaled : Crossover
        Crossovers in the envelope and the scaled basis.
    reference : str
        Name of the reference design.
    motors : tuple of str
        Names of the motors compared.
    """

    out: Path
    files: tuple[str, ...]
    crossover: Crossover
    crossover_scaled: Crossover
    reference: str
    motors: tuple[str, ...] = field(default=())

    def __str__(self):
        return "\n".join([
            f"Section II sizing analysis: {len(self.motors)} motors against the actuator "
            f"(reference design {self.reference})",
            str(self.crossover), str(self.crossover_scaled),
            f"wrote {len(self.files)} files to {self.out}: {', '.join(self.files)}"])


def run_design(out: str | Path, motors: str | Path | None = None,
               designs: str | Path | None = None, force: bool = False,
               settings: str | Path | None = None) -> DesignReport:
    """Run the Section II analysis and write plots and one CSV per figure to ``out``.

    Files: ``table1_derived.csv``, ``motors_derived.csv``, ``fig5_torque_vs_flexibility
    .csv/.png``, ``crossover.csv``, ``fig6_copper_loss_vs_torque.csv/.png``,
    ``fig7_acceleration_vs_copper_loss.csv/.png`` and ``summary.txt``. The folder is
    written atomically and not overwritten without ``force``.

    Parameters
    ----------
    out : path
        Output folder.
    motors : path, optional
        Motor CSV (default: the shipped ``motors.csv``).
    designs : path, optional
        Actuator design CSV (default: Table I).
    force : bool
        Replace an existing ``out``.
    settings : path, optional
        Settings TOML (default: the shipped ``design.toml``).

    Returns
    -------
    DesignReport
        What was written and found.
    """
    out = io.check_writable(out, force)
    cfg = load_settings(settings)
    mots = load_motors(motors)
    des = load_designs(designs, cfg.fill_factor)
    byname = {d.name: d for d in des}
    if cfg.reference_design not in byname:
        raise ConfigError(f"{cfg.source}: [comparison] reference_design "
                          f"{cfg.reference_design!r} is not a design of the table "
                          f"({', '.join(byname)})")
    ref = byname[cfg.reference_design]
    grid = np.geomspace(cfg.flexibility_min_rad, cfg.flexibility_max_rad, cfg.flexibility_points)
    search = (cfg.flexibility_min_rad, cfg.flexibility_max_rad)
    cross = {b: find_crossover(mots, b, ref, search, cfg.flexibility_points,
                               cfg.paper_crossover_rad) for b in BASES}
    fig5 = pd.concat([torque_curves(mots, grid, b, ref, cfg.saturation_T) for b in BASES],
                     ignore_index=True)
    flex = sorted({d.flexibility_rad for d in des})
    fig6 = copper_loss_curves(mots, flex, cfg.resistivity_ohm_m, cfg.torque_points,
                              cfg.saturation_T)
    fig7 = acceleration_curves(mots, ref, cfg.resistivity_ohm_m, cfg.torque_points)
    tables = {
        "table1_derived.csv": design_table(des, cfg.resistivity_ohm_m, cfg.saturation_T),
        "motors_derived.csv": motor_table(mots, ref, cfg.resistivity_ohm_m),
        "fig5_torque_vs_flexibility.csv": fig5,
        "crossover.csv": pd.concat([c.to_frame() for c in cross.values()], ignore_index=True),
        "fig6_copper_loss_vs_torque.csv": fig6,
        "fig7_acceleration_vs_copper_loss.csv": fig7,
    }
    with io.output_dir(out, force) as tmp:
        for name, df in tables.items():
            df.to_csv(tmp / name, index=False, float_format="%.10g")
        plot_fig5(fig5, list(cross.values()), cfg.paper_crossover_rad,
                  tmp / "fig5_torque_vs_flexibility.png")
        plot_fig6(fig6, tmp / "fig6_copper_loss_vs_torque.png")
        plot_fig7(fig7, tmp / "fig7_acceleration_vs_copper_loss.png")
        files = sorted(p.name for p in tmp.iterdir()) + ["summary.txt"]
        report = DesignReport(out, tuple(sorted(files)), cross["envelope"], cross["scaled"],
                              ref.name, tuple(m.name for m in mots))
        (tmp / "summary.txt").write_text(str(report) + "\n")
    return report
