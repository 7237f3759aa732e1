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
from ._certificate import Requirements, certify, serial_blas
from ._check import _pool_map, check, situations
from ._coupled import closed_loop, coupled_points
from ._design import design_inner, design_outer
from ._joint import tune_load
from ._loops import loop_models
from ._pigains import PIGains
from ._report import CERT_COLUMNS, certificate_figure
from ._ss import _bandwidth, _modal, _step_info
from ._targets import GainTargets, split_arch

_COLUMNS = ["joint", "load_kg", "theta_rad", "theta_deg", "coil", "current_A", "torque_Nm",
            "inner_kp", "inner_ki", "inner_crossover_radps", "inner_phase_margin_deg",
            "inner_gain_margin_db", "inner_bandwidth_radps", "inner_met",
            "outer_kp", "outer_ki", "outer_kd", "outer_crossover_target_radps",
            "outer_crossover_radps", "outer_phase_margin_deg",
            "outer_gain_margin_db", "outer_bandwidth_radps", "rise_time_s", "settling_time_s",
            "overshoot_pct", "slowest_pole_per_s", "stable", "outer_met", "spec_met",
            "certified", "binding", "note"]


@dataclass
class GainSchedule:
    """Gains and margins of one architecture over a grid of joint angles and tip loads.

    Attributes
    ----------
    arch : str
        Inner loop: ``"current"`` or ``"torque"``.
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
        The coupled-spine certificate on the check grid, columns
        :data:`spinectl.gains._report.CERT_COLUMNS` (None for a schedule read from a file
        without one).
    rate : bool
        PIDF position loops (``outer_kd`` in the table) instead of PI.
    envelope : pandas.DataFrame or None
        The certified envelope (:data:`spinectl.gains._check.ENVELOPE_COLUMNS`).
    """

    arch: str
    theta_grid_rad: np.ndarray
    table: pd.DataFrame
    targets: GainTargets
    wall_s: float = 0.0
    certificate: pd.DataFrame | None = None
    rate: bool = False
    envelope: pd.DataFrame | None = None

    @property
    def name(self) -> str:
        """The architecture's full name: ``pi-current``, ``pi-torque``, ``pid-current``
        or ``pid-torque``."""
        return f"{'pid' if self.rate else 'pi'}-{self.arch}"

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

        kd = arr("outer_kd") if self.rate else None
        tf = self.targets.derivative_filter_s if self.targets is not None else 5e-3
        return (PIGains(arr("outer_kp"), arr("outer_ki"), g, kd=kd, filter_s=tf),
                PIGains(arr("inner_kp"), arr("inner_ki"), g))

    def summary(self) -> str:
        """A few lines per joint and load: gain ranges, margins, targets met, certified."""
        t = self.table
        lines = [f"gain schedule {self.name}: {t['joint'].nunique()} joints x "
                 f"{self.theta_grid_rad.size} angles x {len(self.loads_kg)} loads "
                 f"({len(t)} designs, {self.wall_s:.2f} s)"]
        for (j, load), g in t.groupby(["joint", "load_kg"]):
            lines.append(
                f"  joint {j} load {load:g} kg: outer kp {g.outer_kp.min():.3g}..."
                f"{g.outer_kp.max():.3g} N m/rad, ki {g.outer_ki.min():.3g}..."
                f"{g.outer_ki.max():.3g}"
                + (f", kd {g.outer_kd.min():.3g}...{g.outer_kd.max():.3g}" if self.rate else "")
                + f"; inner kp {g.inner_kp.min():.3g}...{g.inner_kp.max():.3g}"
                f"; outer PM >= {g.outer_phase_margin_deg.min():.1f} deg, bandwidth "
                f"{g.outer_bandwidth_radps.min():.3g}...{g.outer_bandwidth_radps.max():.3g} "
                f"rad/s; margins met at {int(g.outer_met.sum() + 0)}/{len(g)} (outer), "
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
            if self.envelope is not None:
                lines.append("  certified envelope (every check point inside passes):")
                for load, g in self.envelope.groupby("load_kg"):
                    kind = "design load" if g.design_load.iloc[0] else "check load"
                    per = ", ".join(f"{'all' if r.joint == 0 else 'j' + str(r.joint)} "
                                    f"{r.situation} +-{r.envelope_deg:.2f}"
                                    for r in g.itertuples())
                    lines.append(f"    {load:g} kg ({kind}): +-{g.envelope_deg.min():.2f} deg "
                                 f"[{per}]")
            outside = bad if self.envelope is None else self._failing_inside()
            for _, r in outside.head(10).iterrows():
                lines.append(f"  FAILS: load {r.load_kg:g} kg, {r.situation}, joint "
                             f"{r.joint}, {r.theta_deg:.3f} deg: {r.failures}")
        return "\n".join(lines)

    def envelope_deg(self, load_kg: float) -> float:
        """The least certified envelope over every joint and situation at a load.

        Parameters
        ----------
        load_kg : float
            A load of the certificate [kg].

        Returns
        -------
        float
            The envelope [deg].
        """
        env = self.envelope
        if env is None:
            raise DomainError("gain schedule: no envelope (not certified)")
        rows = env[np.isclose(env["load_kg"], load_kg)]
        if not len(rows):
            raise DomainError(f"gain schedule: no envelope at {load_kg:g} kg")
        return float(rows["envelope_deg"].min())

    def _failing_inside(self) -> pd.DataFrame:
        """The failing certificate rows of the design loads whose |theta| is inside the
        reach the design grid asked for (what an envelope short of the grid cost)."""
        bad = self.failing()
        return bad[np.isin(bad["load_kg"], self.loads_kg)]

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

        pos = ("kp e + ki int e - kd s/(filter_s s + 1) theta" if self.rate else
               "kp e + ki int e")
        out = [f"# gain schedule {self.name} (spinectl gains)",
               f"# outer: tau* [N m] = {pos}, e [rad]; inner: duty = kp e + ki int e,",
               "# e in " + ("A (current loop)" if self.arch == "current" else
                            "N m (torque loop on |tau*| - tau_lookup i^2)"),
               f'arch = "{self.arch}"', f"rate = {'true' if self.rate else 'false'}",
               f"theta_grid_rad = {arr(self.theta_grid_rad)}", ""]
        t = self.targets
        out += ["[targets]", f"inner_bandwidth_radps = {t.inner_bandwidth_radps:g}",
                f"outer_crossover_radps = {arr(t.outer_crossover_radps)}",
                f"outer_phase_margin_deg = {t.outer_phase_margin_deg:g}",
                f"derivative_filter_s = {t.derivative_filter_s:g}", ""]
        for k, load in enumerate(self.loads_kg):
            tab = self.table[np.isclose(self.table["load_kg"], load)]
            for j, g in tab.groupby("joint"):
                g = g.sort_values("theta_rad")
                out += [f"[[schedule]]  # load {k + 1}, joint {j}", f"load_kg = {load:g}",
                        f"joint = {j}", f"theta_grid_rad = {arr(g['theta_rad'].to_numpy())}"]
                cols = ("outer_kp", "outer_ki") + (("outer_kd",) if self.rate else ()) + (
                    "inner_kp", "inner_ki", "outer_phase_margin_deg", "outer_bandwidth_radps",
                    "inner_phase_margin_deg")
                for col in cols:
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
                  ("outer_kd", "outer kd [N m s/rad]") if self.rate else
                  ("outer_bandwidth_radps", "outer closed-loop bandwidth [rad/s]")]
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
        fig.suptitle(f"Gain schedule {self.name}, tip load {load:g} kg")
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
        floor = Requirements.from_targets(self.targets, self.rate).min_decay_per_s
        return certificate_figure(self.certificate, load, self.targets,
                                  f"Certificate on the coupled spine, {self.name}, "
                                  f"tip load {load:g} kg", floor)


def _situation_angles(n: int, grid: np.ndarray) -> np.ndarray:
    """Joint angles [rad] of the Fig 16 situations (joint j at each angle, the others
    upright; joint after joint), then of the Table III ones (every joint at the angle)."""
    return np.array([th for *_, th in situations(n, grid)]).reshape(-1, n)


def _start_gains(params: SpineParams, rate: bool) -> np.ndarray:
    """(R, N) gains the upright tuning starts from: the ``[control]`` position gains, and
    kd = 0.03 N m s/rad for a PIDF."""
    c, n = params.control, params.n
    kp = np.broadcast_to(np.asarray(c.position_kp_Nm_per_rad or [5.0], float), (n,))
    ki = np.broadcast_to(np.asarray(c.position_ki_Nm_per_rads or [1.0], float), (n,))
    rows = [kp, ki] + ([np.full(n, 0.03)] if rate else [])
    return np.array(rows, float)


def _tuned_row(cp, go, gi, j: int, req: Requirements, targets) -> dict:
    """The outer-loop columns of joint j at a Fig 16 design point of a tuned schedule:
    its loop-at-a-time margins, its closed-loop bandwidth and step (theta*_j -> theta_j,
    every loop closed) and the slowest pole."""
    c = certify(cp, go, gi, req, exact_disk=False)
    a, b, cc, d = closed_loop(cp, go, gi)
    siso = (a, b[:, j:j + 1], cc[j:j + 1], d[j:j + 1, j:j + 1])
    mod = _modal(siso)
    st = _step_info(siso, 4.0 * targets.spec_settling_s, mod=mod) if c.stable else {
        "RiseTime": np.nan, "SettlingTime": np.nan, "Overshoot": np.nan}
    return {"outer_kp": go[0, j], "outer_ki": go[1, j],
            "outer_kd": go[2, j] if go.shape[0] == 3 else 0.0,
            "outer_crossover_target_radps": np.nan, "outer_crossover_radps": np.nan,
            "outer_phase_margin_deg": float(c.outer_pm_deg[j]),
            "outer_gain_margin_db": float(c.outer_gm_db[j]),
            "outer_bandwidth_radps": _bandwidth(siso, mod) if c.stable else np.nan,
            "rise_time_s": st["RiseTime"], "settling_time_s": st["SettlingTime"],
            "overshoot_pct": st["Overshoot"], "slowest_pole_per_s": -c.max_real,
            "stable": c.stable,
            "outer_met": bool(c.outer_pm_deg[j] >= req.phase_margin_deg
                              and c.outer_gm_db[j] >= req.gain_margin_db)}


def _designed_row(out) -> dict:
    """The outer-loop columns of a per-joint design (:class:`PIDesign`)."""
    st = out.step
    return {"outer_kp": out.kp, "outer_ki": out.ki, "outer_kd": 0.0,
            "outer_crossover_target_radps": out.target_crossover_radps,
            "outer_crossover_radps": out.crossover_radps,
            "outer_phase_margin_deg": out.phase_margin_deg,
            "outer_gain_margin_db": out.gain_margin_db,
            "outer_bandwidth_radps": out.bandwidth_radps, "rise_time_s": st["RiseTime"],
            "settling_time_s": st["SettlingTime"], "overshoot_pct": st["Overshoot"],
            "slowest_pole_per_s": np.nan, "stable": out.stable, "outer_met": out.met}


@serial_blas
def _one_load(args, tick=None) -> list:
    """Schedule rows of one tip load (see :func:`schedule`)."""
    params, arch, rate, targets, grid, upright, load, keep, table, coupled = args
    req = Requirements.from_targets(targets, rate)
    model = lz.model_for(params)
    n, m = params.n, grid.size
    mids = 0.5 * (grid[:-1] + grid[1:])
    theta = np.vstack([_situation_angles(n, grid), _situation_angles(n, mids)
                       if coupled else np.zeros((0, n))])
    ops = lz.trim_many(model, theta, load, params=params)
    f_ops = ops[:n * m]
    lms_flat = loop_models(model, f_ops, [j for j in range(n) for _ in range(m)], arch,
                           targets, table, params)
    lms = [lms_flat[j * m:(j + 1) * m] for j in range(n)]
    inner = [[design_inner(lm, targets) for lm in row] for row in lms]
    gi = np.array([[[inner[j][k].kp for k in range(m)] for j in range(n)],
                   [[inner[j][k].ki for k in range(m)] for j in range(n)]])
    outer_cols = {}
    if coupled:
        cps = coupled_points(model, ops, arch, targets, table, params)
        fig16 = [cps[j * m:(j + 1) * m] for j in range(n)]
        q, mm = (n + 1) * m, m - 1  # the midpoints' models follow the design angles'
        mid = ([cps[q + j * mm:q + (j + 1) * mm] for j in range(n)], cps[q + n * mm:])
        goal = targets.pid_tune_decay_goal_per_s if rate else targets.tune_decay_goal_per_s
        tu = tune_load(fig16, cps[n * m:(n + 1) * m], upright, gi, _start_gains(params, rate),
                       req, goal, tick, mid=mid,
                       mirror=bool(np.allclose(grid, -grid[::-1], rtol=0, atol=1e-12)))
        for j in keep:
            for k in range(m):
                g_in = gi[:, :, upright].copy()
                g_in[:, j] = gi[:, j, k]
                outer_cols[j, k] = _tuned_row(fig16[j][k], tu.gains(k, upright, j), g_in, j,
                                              req, targets)
                outer_cols[j, k]["binding"] = (f"tuned jointly (least slack "
                                               f"{tu.slack[k]:+.3f})")
    else:
        for j in keep:
            for k in range(m):
                outer_cols[j, k] = _designed_row(design_outer(lms[j][k], inner[j][k], targets))
                outer_cols[j, k]["binding"] = "not certified (per-joint design)"
        if tick:
            tick(n * m)
    rows = []
    for j in keep:
        for k, th in enumerate(grid):
            op, lm, inn, oc = f_ops[j * m + k], lms[j][k], inner[j][k], outer_cols[j, k]
            spec = bool(oc["stable"] and oc["settling_time_s"] <= targets.spec_settling_s
                        and oc["overshoot_pct"] <= targets.spec_overshoot_pct)
            binding = oc.pop("binding")
            rows.append({
                "joint": j + 1, "load_kg": load, "theta_rad": th,
                "theta_deg": np.rad2deg(th), "coil": lm.plant.coil,
                "current_A": op.current_A[j], "torque_Nm": op.torque_Nm[j],
                "inner_kp": inn.kp, "inner_ki": inn.ki,
                "inner_crossover_radps": inn.crossover_radps,
                "inner_phase_margin_deg": inn.phase_margin_deg,
                "inner_gain_margin_db": inn.gain_margin_db,
                "inner_bandwidth_radps": inn.bandwidth_radps, "inner_met": inn.met, **oc,
                "spec_met": spec, "certified": False, "binding": binding,
                "note": "; ".join(x for x in (inn.note, oc.get("note", "")) if x)})
    return rows


def schedule(params: SpineParams, arch: str = "current", targets: GainTargets | None = None,
             joints=None, grid=None, loads=None, table: TorqueTable | None = None,
             progress: bool = False, coupled: bool = True,
             workers: int | None = None) -> GainSchedule:
    """Tune the position gains of ``arch`` on a grid of joint angles, per tip load, on the
    coupled spine (every joint together, :mod:`spinectl.gains._joint`), then certify the
    schedule on its finer check grid and find the envelope it certifies
    (:func:`check`).

    At grid angle theta_k of joint j the spine is trimmed with joint j at theta_k and the
    other joints upright (the Fig 16 situation), and with every joint at theta_k (Table
    III); all trims and Jacobians are one vectorised CasADi call each.

    Parameters
    ----------
    params : SpineParams
    arch : str
        ``"pi-current"``, ``"pi-torque"``, ``"pid-current"`` or ``"pid-torque"`` (the
        inner loop alone, ``"current"`` or ``"torque"``, means its PI).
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
        Tune on the coupled spine and certify (default). False: each joint's position
        PI designed on its own loop model with the other joints' loops open, and no
        certificate (the fast per-joint design; PI only).
    workers : int, optional
        Processes designing the loads in parallel (default: one per load, up to the
        number of cores; 1 designs them here, one after the other).

    Returns
    -------
    GainSchedule
        With its :attr:`GainSchedule.certificate` and :attr:`GainSchedule.envelope`
        (None when not ``coupled``).

    Examples
    --------
    The fast per-joint design on three angles (the coupled design of the shipped schedules
    takes minutes):

    >>> import numpy as np
    >>> from spinectl import gains, load_params
    >>> p = load_params()
    >>> sched = gains.schedule(p, "pi-current", grid=np.radians([-2.0, 0.0, 2.0]), loads=[0.0],
    ...                        coupled=False, workers=1)
    >>> sched.table.shape[0], sorted(set(sched.table.theta_deg))      # 5 joints x 3 angles
    (15, [-2.0, 0.0, 2.0])
    >>> bool(sched.table.outer_met.all())       # every joint's own loop meets its targets
    True
    """
    inner_arch, rate = split_arch(arch)
    if rate and not coupled:
        raise ConfigError(f"gains: {arch} is tuned on the coupled spine only (drop "
                          "no-certify)")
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
    args = [(params, inner_arch, rate, targets, g, int(np.nonzero(g == 0.0)[0][0]), load,
             keep, table, coupled) for g, load in zip(grids, loads, strict=True)]
    if workers > 1 and len(loads) > 1:
        parts = _pool_map(_one_load, args, workers, bar, n * m)
    else:
        parts = [_one_load(a, bar.update if bar is not None else None) for a in args]
    if bar is not None:
        bar.close()
    tab = pd.DataFrame([r for p in parts for r in p], columns=_COLUMNS)
    sch = GainSchedule(inner_arch, grids[0], tab, targets, 0.0, None, rate)
    if coupled:
        check(params, sch, table, workers, progress)
    sch.wall_s = time.perf_counter() - t0
    return sch


def _with_zero(grid) -> np.ndarray:
    """``grid`` [rad] sorted, with 0 (where the held joints sit) added if missing."""
    grid = np.asarray(grid, dtype=float)
    grid = np.where(np.abs(grid) < 1e-12, 0.0, grid)  # linspace's middle point is ~1e-18
    return np.unique(np.r_[grid, 0.0])

