"""Gain schedules over joint angle and tip load: design, files, the default schedule."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .. import linearize as lz
from ..controllers import PIGains
from ..errors import ConfigError, DataError, DomainError
from ..io import numeric_column, read_csv, read_toml
from ..lookup import TorqueTable
from ..params import SpineParams
from ._design import design_inner, design_outer
from ._loops import loop_models
from ._targets import ARCHS, GainTargets

_COLUMNS = ["joint", "load_kg", "theta_rad", "theta_deg", "coil", "current_A", "torque_Nm",
            "inner_kp", "inner_ki", "inner_crossover_radps", "inner_phase_margin_deg",
            "inner_gain_margin_db", "inner_bandwidth_radps", "inner_met",
            "outer_kp", "outer_ki", "outer_crossover_radps", "outer_phase_margin_deg",
            "outer_gain_margin_db", "outer_bandwidth_radps", "rise_time_s", "settling_time_s",
            "overshoot_pct", "stable", "outer_met", "spec_met", "note"]


@dataclass
class GainSchedule:
    """Gains and margins of one architecture over a grid of joint angles and tip loads.

    Attributes
    ----------
    arch : str
    theta_grid_rad : ndarray (m,)
    table : pandas.DataFrame
        One row per (joint, load, angle), columns :data:`_COLUMNS` (units in the names;
        inner gains in duty per A or per N m, outer gains in N m per rad).
    targets : GainTargets
    wall_s : float
        Time the design took [s].
    """

    arch: str
    theta_grid_rad: np.ndarray
    table: pd.DataFrame
    targets: GainTargets
    wall_s: float = 0.0

    @property
    def loads_kg(self) -> list[float]:
        return sorted(set(self.table["load_kg"]))

    def gains(self, load_kg: float | None = None) -> tuple[PIGains, PIGains]:
        """(outer, inner) :class:`PIGains` scheduled over ``theta_grid_rad`` at one load."""
        load = self.loads_kg[0] if load_kg is None else load_kg
        tab = self.table[np.isclose(self.table["load_kg"], load)]
        if tab.empty:
            raise DomainError(f"gain schedule: no designs for load {load} kg "
                              f"(have {self.loads_kg})")
        n = int(tab["joint"].max())
        m = self.theta_grid_rad.size

        def arr(col):
            a = np.zeros((n, m))
            for j in range(n):
                a[j] = tab[tab["joint"] == j + 1].sort_values("theta_rad")[col].to_numpy()
            return a

        g = self.theta_grid_rad
        return (PIGains(arr("outer_kp"), arr("outer_ki"), g),
                PIGains(arr("inner_kp"), arr("inner_ki"), g))

    def summary(self) -> str:
        t = self.table
        lines = [f"gain schedule, architecture {self.arch}: {t['joint'].nunique()} joints x "
                 f"{self.theta_grid_rad.size} angles x {len(self.loads_kg)} loads "
                 f"({len(t)} designs, {self.wall_s:.2f} s)"]
        for (j, load), g in t.groupby(["joint", "load_kg"]):
            lines.append(
                f"  joint {j} load {load:g} kg: outer kp {g.outer_kp.min():.3g}..."
                f"{g.outer_kp.max():.3g} N m/rad, ki {g.outer_ki.min():.3g}..."
                f"{g.outer_ki.max():.3g}; inner kp {g.inner_kp.min():.3g}...{g.inner_kp.max():.3g}"
                f"; outer PM >= {g.outer_phase_margin_deg.min():.1f} deg, crossover "
                f"{g.outer_crossover_radps.min():.3g}...{g.outer_crossover_radps.max():.3g} rad/s;"
                f" targets met at {int(g.outer_met.sum() + 0)}/{len(g)} (outer), "
                f"{int(g.inner_met.sum())}/{len(g)} (inner)")
        return "\n".join(lines)

    __str__ = summary

    def __repr__(self):
        return (f"GainSchedule(arch={self.arch!r}, {self.theta_grid_rad.size} angles, "
                f"{len(self.table)} designs)")

    # ---- files
    def to_csv(self, path) -> None:
        self.table.to_csv(path, index=False)

    def to_toml(self) -> str:
        """The schedule as TOML: per load and joint the grid and the gain arrays."""
        def arr(v):
            return "[" + ", ".join(f"{x:.10g}" for x in v) + "]"

        out = [f"# PI gain schedule, architecture {self.arch} (spinectl gains)",
               "# outer: tau* [N m] = kp e + ki int e, e [rad]; inner: duty = kp e + ki int e,",
               "# e in " + ("A (current loop)" if self.arch == "current" else
                            "N m (torque loop on |tau*| - tau_lookup i^2)"),
               f'arch = "{self.arch}"', f"theta_grid_rad = {arr(self.theta_grid_rad)}", ""]
        t = self.targets
        out += ["[targets]", f"inner_bandwidth_radps = {t.inner_bandwidth_radps:g}",
                f"outer_crossover_radps = {arr(t.outer_crossover_radps)}",
                f"outer_phase_margin_deg = {t.outer_phase_margin_deg:g}", ""]
        for k, load in enumerate(self.loads_kg):
            tab = self.table[np.isclose(self.table["load_kg"], load)]
            for j, g in tab.groupby("joint"):
                g = g.sort_values("theta_rad")
                out += [f"[[schedule]]  # load {k + 1}, joint {j}", f"load_kg = {load:g}",
                        f"joint = {j}"]
                for col in ("outer_kp", "outer_ki", "inner_kp", "inner_ki",
                            "outer_phase_margin_deg", "outer_crossover_radps",
                            "inner_phase_margin_deg"):
                    out.append(f"{col} = {arr(g[col].to_numpy())}")
                out.append("")
        return "\n".join(out)

    def plot(self, path, load_kg: float | None = None) -> None:
        """Gains and margins vs angle per joint (PNG)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        load = self.loads_kg[0] if load_kg is None else load_kg
        tab = self.table[np.isclose(self.table["load_kg"], load)]
        fig, ax = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
        panels = [("outer_kp", "outer kp [N m/rad]"), ("outer_ki", "outer ki [N m/(rad s)]"),
                  ("inner_kp", "inner kp [1/A]" if self.arch == "current" else
                   "inner kp [1/(N m)]"),
                  ("inner_ki", "inner ki [1/(A s)]" if self.arch == "current" else
                   "inner ki [1/(N m s)]"),
                  ("outer_phase_margin_deg", "outer phase margin [deg]"),
                  ("outer_crossover_radps", "outer crossover [rad/s]")]
        for a, (col, label) in zip(ax.ravel(), panels, strict=True):
            for j, g in tab.groupby("joint"):
                g = g.sort_values("theta_rad")
                a.plot(g.theta_deg, g[col], label=f"joint {j}")
            a.set_ylabel(label)
            a.grid(True, alpha=0.3)
            if col in ("inner_kp", "inner_ki", "outer_ki"):
                a.set_yscale("log")
        ax[2, 0].axhline(self.targets.outer_phase_margin_deg, color="k", ls="--", lw=0.8)
        for a in ax[-1]:
            a.set_xlabel("joint angle [deg]")
        ax[0, 0].legend(fontsize=8)
        fig.suptitle(f"PI gain schedule, architecture {self.arch}, tip load {load:g} kg")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)


def schedule(params: SpineParams, arch: str = "current", targets: GainTargets | None = None,
             joints=None, grid=None, loads=None, table: TorqueTable | None = None,
             progress: bool = False) -> GainSchedule:
    """Design both loops of ``arch`` on a grid of joint angles (and loads), per joint.

    At grid angle theta_k of joint j the spine is trimmed with joint j at theta_k and the
    other joints upright (the Fig 16 situation); all trims and Jacobians of a load are one
    vectorised CasADi call.

    Parameters
    ----------
    params : SpineParams
    arch : {"current", "torque"}
    targets : GainTargets, optional
        Default from ``[gains]``.
    joints : iterable of int, optional
        0-based joints (default all).
    grid : array_like, optional
        Joint angles [rad] (default ``targets.grid(params)``).
    loads : iterable of float, optional
        Tip loads [kg] (default ``targets.loads_kg``).
    table : TorqueTable, optional
        Eq-20 table of the controllers (default eq 19 at 1 A).
    progress : bool
        Show a progress bar.

    Returns
    -------
    GainSchedule
    """
    if arch not in ARCHS:
        raise ConfigError(f"gains: architecture must be one of {ARCHS}, got {arch!r}")
    t0 = time.perf_counter()
    targets = targets or GainTargets.from_params(params)
    model = lz.model_for(params)
    n = params.n
    joints = list(range(n)) if joints is None else [int(j) for j in joints]
    grid = targets.grid(params) if grid is None else np.asarray(grid, dtype=float)
    loads = list(targets.loads_kg) if loads is None else [float(v) for v in loads]
    jobs = [(load, j, th) for load in loads for j in joints for th in grid]
    theta = np.zeros((len(jobs), n))
    for k, (_, j, th) in enumerate(jobs):
        theta[k, j] = th
    ops = lz.trim_many(model, theta, [load for load, _, _ in jobs], params=params)
    lms = loop_models(model, ops, [j for _, j, _ in jobs], arch, targets, table, params)
    rows = []
    it = zip(jobs, ops, lms, strict=True)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, total=len(jobs), desc=f"gains {arch}", unit="design")
    for (load, j, th), op, lm in it:
        inner = design_inner(lm, targets)
        outer = design_outer(lm, inner, targets)
        st = outer.step
        spec = bool(outer.stable and st["SettlingTime"] <= targets.spec_settling_s
                    and st["Overshoot"] <= targets.spec_overshoot_pct)
        rows.append({
            "joint": j + 1, "load_kg": load, "theta_rad": th, "theta_deg": np.rad2deg(th),
            "coil": lm.plant.coil, "current_A": op.current_A[j], "torque_Nm": op.torque_Nm[j],
            "inner_kp": inner.kp, "inner_ki": inner.ki,
            "inner_crossover_radps": inner.crossover_radps,
            "inner_phase_margin_deg": inner.phase_margin_deg,
            "inner_gain_margin_db": inner.gain_margin_db,
            "inner_bandwidth_radps": inner.bandwidth_radps, "inner_met": inner.met,
            "outer_kp": outer.kp, "outer_ki": outer.ki,
            "outer_crossover_radps": outer.crossover_radps,
            "outer_phase_margin_deg": outer.phase_margin_deg,
            "outer_gain_margin_db": outer.gain_margin_db,
            "outer_bandwidth_radps": outer.bandwidth_radps, "rise_time_s": st["RiseTime"],
            "settling_time_s": st["SettlingTime"], "overshoot_pct": st["Overshoot"],
            "stable": outer.stable, "outer_met": outer.met, "spec_met": spec,
            "note": "; ".join(x for x in (inner.note, outer.note) if x)})
    tab = pd.DataFrame(rows, columns=_COLUMNS)
    return GainSchedule(arch, np.asarray(grid, float), tab, targets, time.perf_counter() - t0)


_SCHEDULES: dict = {}


_SCHED_COLS = ("joint", "load_kg", "theta_rad", "outer_kp", "outer_ki", "inner_kp", "inner_ki")


def read_schedule(path: str | Path, arch: str) -> tuple[GainSchedule, Path]:
    """Read a schedule written by ``spinectl gains``: its output folder (gains from
    ``schedule.csv``, exact, and the architecture from ``schedule.toml``), a
    ``schedule.toml`` (checked against ``arch``; gains to 10 digits) or a
    ``schedule.csv``. Returns the schedule and the file the gains came from."""
    path = Path(path)
    toml_path = None
    if path.is_dir():
        toml_path = path / "schedule.toml" if (path / "schedule.toml").exists() else None
        if (path / "schedule.csv").exists():
            path = path / "schedule.csv"
        elif toml_path is not None:
            path = toml_path
        else:
            raise ConfigError(f"--gains: {path}: no schedule.toml or schedule.csv in the folder")
    elif path.suffix == ".toml":
        toml_path = path
    if not path.exists():
        raise ConfigError(f"--gains: {path}: no such file or folder")
    file_arch = None
    if toml_path is not None:
        doc = read_toml(toml_path, "schedule file")
        file_arch = doc.get("arch")
    if path.suffix == ".toml":
        grid = doc.get("theta_grid_rad")
        blocks = doc.get("schedule")
        if not isinstance(grid, list) or not isinstance(blocks, list) or not blocks:
            raise DataError(f"{path}: expected 'theta_grid_rad' and [[schedule]] tables")
        rows = []
        for b, blk in enumerate(blocks, 1):
            for key in ("joint", "load_kg", "outer_kp", "outer_ki", "inner_kp", "inner_ki"):
                if key not in blk:
                    raise DataError(f"{path}: [[schedule]] entry {b}: missing field '{key}'")
            for key in ("outer_kp", "outer_ki", "inner_kp", "inner_ki"):
                if not isinstance(blk[key], list) or len(blk[key]) != len(grid):
                    raise DataError(f"{path}: [[schedule]] entry {b}, field '{key}': expected "
                                    f"{len(grid)} numbers (one per theta_grid_rad point)")
            for k, th in enumerate(grid):
                rows.append({"joint": blk["joint"], "load_kg": blk["load_kg"], "theta_rad": th,
                             **{c: blk[c][k] for c in _SCHED_COLS[3:]}})
        df = pd.DataFrame(rows)
    else:
        df = read_csv(path)
    for col in _SCHED_COLS:
        df[col] = numeric_column(df, col, path)
    if file_arch is not None and file_arch != arch:
        raise ConfigError(f"--gains: {path} is a schedule for architecture {file_arch!r}, "
                          f"not {arch!r} (the inner-loop gains differ in units)")
    df["joint"] = df["joint"].astype(int)
    return GainSchedule(file_arch or arch, np.sort(df["theta_rad"].unique()), df, None), path


def default_schedule(params: SpineParams, arch: str = "current") -> tuple[PIGains, PIGains]:
    """(outer, inner) gains scheduled over the measured angle for the controllers
    ``pi-current-sched`` / ``pi-torque-sched``: the ``[gains]`` targets, the schedule
    load, every joint; computed once per parameter set and architecture (cached)."""
    if arch.startswith("pi-"):
        arch = arch[3:].removesuffix("-sched")
    targets = GainTargets.from_params(params)
    key = (params, arch, targets)
    if key not in _SCHEDULES:
        s = schedule(params, arch, targets, loads=[targets.schedule_load_kg])
        _SCHEDULES[key] = s.gains(targets.schedule_load_kg)
    return _SCHEDULES[key]
