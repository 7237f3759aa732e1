"""Gain schedules over joint angle and tip load: the :class:`GainSchedule` and its design
(:func:`schedule`). Files and keys are in :mod:`._files`, the default schedules in
:mod:`._default`."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .. import linearize as lz
from ..errors import ConfigError, DomainError
from ..lookup import TorqueTable
from ..params import SpineParams
from ._certificate import Requirements, serial_blas
from ._coupled import coupled_points
from ._coupled_design import LoadDesign, design_load
from ._design import design_inner, design_outer
from ._loops import loop_models
from ._pigains import PIGains
from ._report import CERT_COLUMNS, certificate_figure, certificate_rows
from ._targets import ARCHS, GainTargets

_COLUMNS = ["joint", "load_kg", "theta_rad", "theta_deg", "coil", "current_A", "torque_Nm",
            "inner_kp", "inner_ki", "inner_crossover_radps", "inner_phase_margin_deg",
            "inner_gain_margin_db", "inner_bandwidth_radps", "inner_met",
            "outer_kp", "outer_ki", "outer_crossover_target_radps", "outer_crossover_radps",
            "outer_phase_margin_deg",
            "outer_gain_margin_db", "outer_bandwidth_radps", "rise_time_s", "settling_time_s",
            "overshoot_pct", "stable", "outer_met", "spec_met", "certified", "binding", "note"]


@dataclass
class GainSchedule:
    """Gains and margins of one architecture over a grid of joint angles and tip loads.

    Attributes
    ----------
    arch : str
    theta_grid_rad : ndarray (m,)
        Joint angles [rad] of the first (least) load's grid; every load has its own
        (:meth:`grid_of`).
    table : pandas.DataFrame
        One row per (joint, load, angle), columns :data:`_COLUMNS` (units in the names;
        inner gains in duty per A or per N m, outer gains in N m per rad).
    targets : GainTargets
    wall_s : float
        Time the design took [s].
    certificate : pandas.DataFrame or None
        The coupled-spine certificate, columns
        :data:`spinectl.gains._report.CERT_COLUMNS` (None for a schedule read from a file
        without one).
    """

    arch: str
    theta_grid_rad: np.ndarray
    table: pd.DataFrame
    targets: GainTargets
    wall_s: float = 0.0
    certificate: pd.DataFrame | None = None

    @property
    def loads_kg(self) -> list[float]:
        """The tip loads designed for [kg], increasing."""
        return sorted(set(self.table["load_kg"]))

    @property
    def certified(self) -> bool | None:
        """Every point of the certificate passed (None: no certificate)."""
        if self.certificate is None:
            return None
        return bool(self.certificate["passed"].astype(bool).all())

    def failing(self) -> pd.DataFrame:
        """The certificate's rows that did not pass."""
        if self.certificate is None:
            return pd.DataFrame(columns=CERT_COLUMNS)
        return self.certificate[~self.certificate["passed"].astype(bool)]

    def grid_of(self, load_kg: float) -> np.ndarray:
        """The grid of joint angles [rad] designed at a tip load [kg] (each load has its
        own span, ``grid_span`` in ``[gains]``).

        Parameters
        ----------
        load_kg : float
            One of :attr:`loads_kg`.

        Returns
        -------
        ndarray (m,)
        """
        tab = self.table[np.isclose(self.table["load_kg"], load_kg)]
        return np.sort(tab["theta_rad"].unique())

    def _arrays(self, load: float, col: str, grid: np.ndarray | None = None) -> np.ndarray:
        """(N, m) values of ``col`` at a designed load, on its grid or interpolated onto
        ``grid`` (held constant beyond the load's own span)."""
        tab = self.table[np.isclose(self.table["load_kg"], load)]
        n = int(tab["joint"].max())
        own = self.grid_of(load)
        grid = own if grid is None else grid
        a = np.zeros((n, grid.size))
        for j in range(n):
            v = tab[tab["joint"] == j + 1].sort_values("theta_rad")[col].to_numpy()
            a[j] = v if grid is own else np.interp(grid, own, v)
        return a

    def gains(self, load_kg: float | None = None) -> tuple[PIGains, PIGains]:
        """(outer, inner) :class:`PIGains` scheduled over ``theta_grid_rad`` at a tip load
        [kg] (default the first): linear interpolation between the two designed loads
        around it; a load outside the designed range is refused.

        Parameters
        ----------
        load_kg : float, optional
            Tip load [kg] (default the first designed load).

        Returns
        -------
        (PIGains, PIGains)
            Outer and inner gains over that load's grid of angles [rad].
        """
        loads = self.loads_kg
        load = loads[0] if load_kg is None else float(load_kg)
        if not loads[0] - 1e-9 <= load <= loads[-1] + 1e-9:
            raise DomainError(f"gain schedule: tip load {load:g} kg is outside the designed "
                              f"loads {loads[0]:g}..{loads[-1]:g} kg (design it with "
                              "'loads_kg' in [gains])")
        k = int(np.clip(np.searchsorted(loads, load, side="right") - 1, 0,
                        max(len(loads) - 2, 0)))
        lo = loads[k]
        hi = loads[min(k + 1, len(loads) - 1)]
        w = 0.0 if hi == lo else min(max((load - lo) / (hi - lo), 0.0), 1.0)

        if w in (0.0, 1.0):  # a designed load: its own grid
            g = self.grid_of(lo if w == 0.0 else hi)

            def arr(col):
                return self._arrays(lo if w == 0.0 else hi, col)
        else:  # between two: both on the wider grid, blended
            g = max(self.grid_of(lo), self.grid_of(hi), key=lambda x: x[-1] - x[0])

            def arr(col):
                return (1 - w) * self._arrays(lo, col, g) + w * self._arrays(hi, col, g)

        return (PIGains(arr("outer_kp"), arr("outer_ki"), g),
                PIGains(arr("inner_kp"), arr("inner_ki"), g))

    def summary(self) -> str:
        """A few lines per joint and load: gain ranges, margins, targets met, certified."""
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
                f"{int(g.inner_met.sum())}/{len(g)} (inner)"
                + (f", certified at {int(g.certified.astype(bool).sum())}/{len(g)}"
                   if "certified" in g else ""))
        if self.certificate is not None:
            bad = self.failing()
            c = self.certificate
            lines.append(
                f"  certificate on the coupled spine: {len(c) - len(bad)}/{len(c)} points pass "
                f"(least damping {c.min_damping.min():.3f}, loop-at-a-time PM >= "
                f"{min(c.outer_pm_deg.min(), c.inner_pm_deg.min()):.1f} deg, GM >= "
                f"{min(c.outer_gm_db.min(), c.inner_gm_db.min()):.1f} dB, disk margin >= "
                f"{c.disk_margin.min():.3f})")
            for _, r in bad.head(10).iterrows():
                lines.append(f"  FAILS: load {r.load_kg:g} kg, {r.situation}, joint "
                             f"{r.joint}, {r.theta_deg:.3f} deg: {r.failures}")
        return "\n".join(lines)

    __str__ = summary

    def __repr__(self):
        return (f"GainSchedule(arch={self.arch!r}, {self.theta_grid_rad.size} angles, "
                f"{len(self.table)} designs)")

    # ---- files
    def to_csv(self, path) -> None:
        """Write :attr:`table` as CSV.

        Parameters
        ----------
        path : str or Path
            The file.
        """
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
                        f"joint = {j}", f"theta_grid_rad = {arr(g['theta_rad'].to_numpy())}"]
                for col in ("outer_kp", "outer_ki", "inner_kp", "inner_ki",
                            "outer_phase_margin_deg", "outer_crossover_radps",
                            "inner_phase_margin_deg"):
                    out.append(f"{col} = {arr(g[col].to_numpy())}")
                out.append("")
        return "\n".join(out)

    def figure(self, load_kg: float | None = None):
        """Gains and margins vs angle per joint at one load (a matplotlib Figure).

        Parameters
        ----------
        load_kg : float, optional
            Tip load [kg] (default the first designed load).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from matplotlib.figure import Figure

        load = self.loads_kg[0] if load_kg is None else load_kg
        tab = self.table[np.isclose(self.table["load_kg"], load)]
        fig = Figure(figsize=(11, 9), layout="constrained")
        ax = fig.subplots(3, 2, sharex=True)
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
            v = tab[col].to_numpy(float)
            if col in ("inner_kp", "inner_ki", "outer_ki") and v.min() > 0 and (
                    v.max() > 10 * v.min()):  # log only over a decade or more (else no ticks)
                a.set_yscale("log")
        ax[2, 0].axhline(self.targets.outer_phase_margin_deg, color="k", ls="--", lw=0.8)
        for a in ax[-1]:
            a.set_xlabel("joint angle [deg]")
        ax[0, 0].legend(fontsize=8)
        fig.suptitle(f"PI gain schedule, architecture {self.arch}, tip load {load:g} kg")
        return fig

    def plot(self, path, load_kg: float | None = None) -> None:
        """:meth:`figure` written to ``path`` (PNG, 150 dpi).

        Parameters
        ----------
        path : str or Path
            The PNG file.
        load_kg : float, optional
            Tip load [kg] (default the first designed load).
        """
        self.figure(load_kg).savefig(path, dpi=150)

    def certificate_figure(self, load_kg: float | None = None):
        """The certificate against angle at one load (a matplotlib Figure).

        Parameters
        ----------
        load_kg : float, optional
            Tip load [kg] (default the first designed load).

        Returns
        -------
        matplotlib.figure.Figure
        """
        if self.certificate is None:
            raise DomainError("gain schedule: no certificate (read from a file without one)")
        load = self.loads_kg[0] if load_kg is None else load_kg
        return certificate_figure(self.certificate, load, self.targets,
                                  f"Certificate on the coupled spine, architecture {self.arch}, "
                                  f"tip load {load:g} kg")


@serial_blas
def _one_load(args, tick=None) -> tuple[list, list]:
    """Schedule rows and certificate rows of one tip load (see :func:`schedule`)."""
    params, arch, targets, grid, upright, load, keep, table, coupled = args
    req = Requirements.from_targets(targets)
    model = lz.model_for(params)
    n, m = params.n, grid.size
    theta = np.zeros((n * m + m, n))
    for j in range(n):
        theta[j * m:(j + 1) * m, j] = grid
    theta[n * m:] = grid[:, None]
    rows, cert_rows = [], []
    ops = lz.trim_many(model, theta, load, params=params)
    f_ops = ops[:n * m]
    lms_flat = loop_models(model, f_ops, [j for j in range(n) for _ in range(m)], arch,
                           targets, table, params)
    lms = [lms_flat[j * m:(j + 1) * m] for j in range(n)]
    inner = [[design_inner(lm, targets) for lm in row] for row in lms]
    if coupled:
        cps = coupled_points(model, ops, arch, targets, table, params)
        fig16 = [cps[j * m:(j + 1) * m] for j in range(n)]
        d = design_load(lms, inner, fig16, cps[n * m:], upright, targets, req,
                        tick=tick)
        cert_rows += certificate_rows(d, grid, load, upright)
    else:
        d = LoadDesign([[design_outer(lms[j][k], inner[j][k], targets) for k in range(m)]
                        for j in range(n)], inner,
                       np.array([[targets.outer_crossover_radps[j]] * m for j in range(n)]))
        d.binding = np.full((n, m), "not certified (per-joint design)", dtype=object)
        if tick:
            tick(n * m)
    for j in keep:
        for k, th in enumerate(grid):
            op, lm, inn, out = f_ops[j * m + k], lms[j][k], d.inner[j][k], d.outer[j][k]
            st = out.step
            spec = bool(out.stable and st["SettlingTime"] <= targets.spec_settling_s
                        and st["Overshoot"] <= targets.spec_overshoot_pct)
            rows.append({
                "joint": j + 1, "load_kg": load, "theta_rad": th,
                "theta_deg": np.rad2deg(th), "coil": lm.plant.coil,
                "current_A": op.current_A[j], "torque_Nm": op.torque_Nm[j],
                "inner_kp": inn.kp, "inner_ki": inn.ki,
                "inner_crossover_radps": inn.crossover_radps,
                "inner_phase_margin_deg": inn.phase_margin_deg,
                "inner_gain_margin_db": inn.gain_margin_db,
                "inner_bandwidth_radps": inn.bandwidth_radps, "inner_met": inn.met,
                "outer_kp": out.kp, "outer_ki": out.ki,
                "outer_crossover_target_radps": d.wc_target[j, k],
                "outer_crossover_radps": out.crossover_radps,
                "outer_phase_margin_deg": out.phase_margin_deg,
                "outer_gain_margin_db": out.gain_margin_db,
                "outer_bandwidth_radps": out.bandwidth_radps,
                "rise_time_s": st["RiseTime"], "settling_time_s": st["SettlingTime"],
                "overshoot_pct": st["Overshoot"], "stable": out.stable,
                "outer_met": out.met, "spec_met": spec,
                "certified": d.certified(j, k) if coupled else False,
                "binding": d.binding[j, k],
                "note": "; ".join(x for x in (inn.note, out.note) if x)})
    return rows, cert_rows


def schedule(params: SpineParams, arch: str = "current", targets: GainTargets | None = None,
             joints=None, grid=None, loads=None, table: TorqueTable | None = None,
             progress: bool = False, coupled: bool = True,
             workers: int | None = None) -> GainSchedule:
    """Design both loops of ``arch`` on a grid of joint angles, per tip load, on the coupled
    spine, and certify every point (:mod:`spinectl.gains._coupled_design`).

    At grid angle theta_k of joint j the spine is trimmed with joint j at theta_k and the
    other joints upright (the Fig 16 situation), and with every joint at theta_k (Table
    III); all trims and Jacobians are one vectorised CasADi call each.

    Parameters
    ----------
    params : SpineParams
    arch : {"current", "torque"}
    targets : GainTargets, optional
        Default from ``[gains]``.
    joints : iterable of int, optional
        0-based joints whose rows the table keeps (default all; every joint is designed,
        since each one's loops act on the others').
    grid : array_like, optional
        Joint angles [rad] (default ``targets.grid(params)``); 0 is added if missing (the
        held joints sit there).
    loads : iterable of float, optional
        Tip loads [kg] (default ``targets.loads_kg``).
    table : TorqueTable, optional
        Eq-20 table of the controllers (default eq 19 at 1 A).
    progress : bool
        Show a progress bar.
    coupled : bool
        Design on the coupled spine and certify (default). False: each joint's position
        loop designed on its own loop model with the other joints' loops open, and no
        certificate (the fast per-joint design).
    workers : int, optional
        Processes designing the loads in parallel (default: one per load, up to the
        number of cores; 1 designs them here, one after the other).

    Returns
    -------
    GainSchedule
        With its :attr:`GainSchedule.certificate` (None when not ``coupled``).
    """
    if arch not in ARCHS:
        raise ConfigError(f"gains: architecture must be one of {ARCHS}, got {arch!r}")
    t0 = time.perf_counter()
    targets = targets or GainTargets.from_params(params)
    n = params.n
    keep = list(range(n)) if joints is None else [int(j) for j in joints]
    loads = list(targets.loads_kg) if loads is None else [float(v) for v in loads]
    if not loads or not all(np.isfinite(v) and v >= 0 for v in loads):
        raise ConfigError(f"loads_kg: expected tip loads >= 0 kg, got {loads}")
    grids = [_with_zero(targets.grid(params, load) if grid is None else grid)
             for load in loads]
    m = grids[0].size
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(loads) * n * m, desc=f"gains {arch}", unit="point")
    workers = min(len(loads), os.cpu_count() or 1) if workers is None else max(1, workers)
    args = [(params, arch, targets, g, int(np.nonzero(g == 0.0)[0][0]), load, keep, table,
             coupled) for g, load in zip(grids, loads, strict=True)]
    rows, cert_rows = [], []
    if workers > 1 and len(loads) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            for r, c in ex.map(_one_load, args):
                rows += r
                cert_rows += c
                if bar is not None:
                    bar.update(n * m)
    else:
        for a in args:
            r, c = _one_load(a, bar.update if bar is not None else None)
            rows += r
            cert_rows += c
    if bar is not None:
        bar.close()
    tab = pd.DataFrame(rows, columns=_COLUMNS)
    cert = pd.DataFrame(cert_rows, columns=CERT_COLUMNS) if coupled else None
    return GainSchedule(arch, grids[0], tab, targets, time.perf_counter() - t0, cert)


def _with_zero(grid) -> np.ndarray:
    """``grid`` [rad] sorted, with 0 (where the held joints sit) added if missing."""
    grid = np.asarray(grid, dtype=float)
    grid = np.where(np.abs(grid) < 1e-12, 0.0, grid)  # linspace's middle point is ~1e-18
    return np.unique(np.r_[grid, 0.0])

