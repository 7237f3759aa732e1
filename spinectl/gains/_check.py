"""A schedule's certificate on its check grid, the envelope it certifies and the reference
governor built from that envelope.

The check grid is finer than the design grid (``check_refine`` intervals per design
interval, so that the gains interpolated between design angles are checked too) and
reaches past the design loads (``check_load_factor`` times the largest, with that load's
gains). At every check angle the spine is trimmed in both situations the schedules are
used in (one joint at the angle, the others upright: Fig 16; every joint at it: Table
III) and certified with the schedule's gains at the measured angles.

The *envelope* of a load, situation and joint is the largest |theta| inside which every
check point passes. The scheduled controllers limit each joint's reference to the least
envelope of its joint over both situations and the design loads around the tip load
(:func:`joint_envelope`, :func:`spinectl.gains.governor_for`).
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from .. import linearize as lz
from ..errors import DataError, DomainError, SolverError
from ..lookup import TorqueTable
from ..params import GainTargets, SpineParams
from ._certificate import Requirements, certify, serial_blas
from ._coupled import coupled_points
from ._report import CERT_COLUMNS, _row

#: Columns of ``envelope.csv``: per load, situation and joint (0: every joint, Table III)
#: the largest |theta| [rad] inside which every check point passes, and whether the
#: load is one the schedule was designed for.
ENVELOPE_COLUMNS = ["load_kg", "joint", "situation", "envelope_rad", "envelope_deg",
                    "design_load"]


def situations(n: int, grid: np.ndarray):
    """(situation, joint, angle, joint angles) of every certified point of a grid:
    "fig16" (joint j at the angle, the others upright) for each joint, then "table3"
    (every joint at the angle, joint 0)."""
    for j in range(n):
        for th in grid:
            theta = np.zeros(n)
            theta[j] = th
            yield "fig16", j + 1, th, theta
    for th in grid:
        yield "table3", 0, th, np.full(n, th)


def check_grid(design_grid: np.ndarray, refine: int) -> np.ndarray:
    """The design grid with ``refine - 1`` angles added evenly inside every interval.

    Parameters
    ----------
    design_grid : array_like
        Increasing design angles [rad].
    refine : int
        Intervals of the check grid per design interval (>= 1).

    Returns
    -------
    numpy.ndarray
        The check angles [rad], the design angles among them.

    Examples
    --------
    >>> check_grid([-1.0, 0.0, 1.0], 2).tolist()
    [-1.0, -0.5, 0.0, 0.5, 1.0]
    """
    g = np.asarray(design_grid, float)
    parts = [np.linspace(a, b, refine + 1)[:-1] for a, b in zip(g[:-1], g[1:], strict=True)]
    out = np.r_[np.concatenate(parts), g[-1]]
    return np.where(np.abs(out) < 1e-12, 0.0, out)


def _trims(model, thetas, load_kg, params):
    """Operating points of every row of ``thetas``, None where none exists (a pose the
    coils cannot hold at this load)."""
    try:
        return lz.trim_many(model, thetas, load_kg, params=params)
    except (DomainError, SolverError):
        out = []
        for th in thetas:
            try:
                out.append(lz.trim_many(model, th[None], load_kg, params=params)[0])
            except (DomainError, SolverError):
                out.append(None)
        return out


@serial_blas
def certify_schedule(params: SpineParams, sched, load_kg: float, flux=None,
                     table: TorqueTable | None = None, grid=None,
                     gains_load_kg: float | None = None) -> pd.DataFrame:
    """The certificate of a schedule's gains at one load.

    Parameters
    ----------
    params : SpineParams
        The spine the schedule was designed for (nominal coefficients).
    sched : GainSchedule
        The schedule.
    load_kg : float
        Tip load of the plant [kg].
    flux : FluxCoeffs, optional
        The plant's coefficients (default: the nominal ones).
    table : TorqueTable, optional
        The controllers' eq-20 table (default: of the nominal coefficients).
    grid : array_like, optional
        Angles [rad] (default: the schedule's grid of ``gains_load_kg``).
    gains_load_kg : float, optional
        Load whose gains the controllers use [kg] (default ``load_kg``).

    Returns
    -------
    pandas.DataFrame
        One row per situation, angle and joint, the columns of ``certificate.csv``; a pose
        no trim holds fails with "no trim".

    Examples
    --------
    The shipped ``pi-current`` schedule passes at Table III's load; a per-joint design, fine
    joint by joint, fails on the coupled spine (its first sway mode grows):

    >>> import numpy as np
    >>> from spinectl import gains, load_params
    >>> from spinectl.io import data_path
    >>> p = load_params()
    >>> folder = data_path("schedules/pi-current")
    >>> shipped, _ = gains.read_schedule(folder / "schedule.csv", "current")
    >>> cert = gains.certify_schedule(p, shipped, 0.458, grid=np.radians([0.0, 2.0]))
    >>> len(cert), int(cert.passed.sum())      # Fig 16 (each joint) and Table III, 2 angles
    (12, 12)
    >>> per_joint = gains.schedule(p, "pi-current", grid=np.radians([-2.0, 0.0, 2.0]),
    ...                            loads=[0.0], coupled=False, workers=1)
    >>> cert = gains.certify_schedule(p, per_joint, 0.0)
    >>> int(cert.passed.sum()), round(float(cert.min_damping.min()), 3)
    (0, -0.017)
    """
    targets = sched.targets or GainTargets.from_params(params)
    req = Requirements.from_targets(targets, sched.rate)
    table = table or TorqueTable.for_params(params)
    plant = params if flux is None else params.with_(flux=flux)
    model = lz.model_for(plant)
    gl = load_kg if gains_load_kg is None else gains_load_kg
    outer, inner = sched.gains(gl)
    grid = sched.grid_of(gl) if grid is None else np.asarray(grid, float)
    sits = list(situations(params.n, grid))
    ops = _trims(model, np.array([th for *_, th in sits]), load_kg, plant)
    held = [op for op in ops if op is not None]
    cps = iter(coupled_points(model, held, sched.arch, targets, table, plant) if held else [])
    rows = []
    for (sit, joint, th, theta), op in zip(sits, ops, strict=True):
        if op is None:
            rows.append(_no_trim(load_kg, sit, joint, th))
            continue
        c = certify(next(cps), outer.matrix_at(theta), np.array(inner.at(theta)), req)
        rows.append(_row(c, load_kg, sit, joint, th, np.nan, np.nan, ""))
    return pd.DataFrame(rows, columns=CERT_COLUMNS)


def _no_trim(load, sit, joint, th) -> dict:
    row = dict.fromkeys(CERT_COLUMNS, np.nan)
    row.update(load_kg=load, situation=sit, joint=joint, theta_rad=th, theta_deg=np.rad2deg(th),
               stable=False, passed=False, binding="",
               failures="no trim: the coils cannot hold this pose at this load")
    return row


def check_loads(targets: GainTargets, loads) -> list[float]:
    """The design loads and ``check_load_factor`` times the largest [kg]."""
    loads = sorted(float(v) for v in loads)
    extra = loads[-1] * targets.check_load_factor
    return loads + ([extra] if extra > loads[-1] * (1 + 1e-9) else [])


def envelope(cert: pd.DataFrame, design_loads) -> pd.DataFrame:
    """The envelope of every load, situation and joint of a check certificate.

    Parameters
    ----------
    cert : pandas.DataFrame
        Certificate rows (:data:`CERT_COLUMNS`) on a grid containing 0.
    design_loads : sequence of float
        The loads the schedule was designed for [kg].

    Returns
    -------
    pandas.DataFrame
        :data:`ENVELOPE_COLUMNS`.
    """
    rows = []
    for (load, sit, joint), g in cert.groupby(["load_kg", "situation", "joint"], sort=True):
        th = g["theta_rad"].to_numpy(float)
        bad = np.abs(th[~g["passed"].astype(bool).to_numpy()])
        env = 0.0
        if bad.size == 0:
            env = float(np.max(np.abs(th)))
        else:
            inside = np.abs(th)[np.abs(th) < bad.min()]
            env = float(inside.max()) if inside.size else 0.0
        rows.append({"load_kg": load, "joint": int(joint), "situation": sit,
                     "envelope_rad": env, "envelope_deg": np.rad2deg(env),
                     "design_load": bool(np.any(np.isclose(load, list(design_loads))))})
    return pd.DataFrame(rows, columns=ENVELOPE_COLUMNS)


def joint_envelope(env: pd.DataFrame, n: int, load_kg: float) -> np.ndarray:
    """Per joint, the least envelope [rad] over both situations at the design loads
    around ``load_kg`` (the one it equals, or the two it lies between)."""
    design = env[env["design_load"].astype(bool)]
    loads = np.sort(design["load_kg"].unique())
    if not loads.size:
        raise DataError("envelope: no design load in the table")
    lo = loads[loads <= load_kg + 1e-9]
    hi = loads[loads >= load_kg - 1e-9]
    near = {float(lo.max()) if lo.size else float(loads[0]),
            float(hi.min()) if hi.size else float(loads[-1])}
    sel = design[np.isin(design["load_kg"], list(near))]
    out = np.zeros(n)
    for j in range(n):
        rows = sel[(sel["joint"] == j + 1) | (sel["joint"] == 0)]
        out[j] = rows["envelope_rad"].min() if len(rows) else 0.0
    return out


def _check_one(args) -> pd.DataFrame:
    params, sch, load, gains_load, grid, table = args
    return certify_schedule(params, sch, load, table=table, grid=grid, gains_load_kg=gains_load)


def _pool_map(fn, args, workers: int, bar=None, step: int = 1) -> list:
    """``[fn(a) for a in args]``, in ``workers`` spawned processes when more than one."""
    out = []
    if workers > 1 and len(args) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            for r in ex.map(fn, args):
                out.append(r)
                if bar is not None:
                    bar.update(step)
    else:
        for a in args:
            out.append(fn(a))
            if bar is not None:
                bar.update(step)
    return out


def check(params: SpineParams, sch, table: TorqueTable | None = None,
          workers: int | None = None, progress: bool = False):
    """Certify a schedule on its check grid and loads and find its envelope
    (:mod:`spinectl.gains._check`); the schedule's ``certificate``, ``envelope`` and
    ``certified`` column are set from it.

    Parameters
    ----------
    params : SpineParams
    sch : GainSchedule
        A designed schedule (its targets give ``check_refine`` and
        ``check_load_factor``).
    table : TorqueTable, optional
        The controllers' eq-20 table (default eq 19 at 1 A).
    workers : int, optional
        Processes (default one per check load, up to the cores).
    progress : bool
        Show a progress bar.

    Returns
    -------
    GainSchedule
        ``sch``, completed.
    """
    t = sch.targets
    design = sch.loads_kg
    loads = check_loads(t, design)
    args = [(params, sch, load, min(load, design[-1]),
             check_grid(sch.grid_of(min(load, design[-1])), t.check_refine), table)
            for load in loads]
    workers = min(len(loads), os.cpu_count() or 1) if workers is None else max(1, workers)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(loads), desc=f"certificate {sch.name}", unit="load")
    certs = _pool_map(_check_one, args, workers, bar)
    if bar is not None:
        bar.close()
    cert = pd.concat(certs, ignore_index=True)
    sch.certificate = cert
    sch.envelope = envelope(cert, design)
    ok = {(round(r.load_kg, 9), r.situation, int(r.joint), round(r.theta_rad, 12)): bool(r.passed)
          for r in cert.itertuples()}
    tab = sch.table
    sch.table["certified"] = [
        ok.get((round(ld, 9), "fig16", int(j), round(th, 12)), False)
        and ok.get((round(ld, 9), "table3", 0, round(th, 12)), False)
        for j, ld, th in zip(tab["joint"], tab["load_kg"], tab["theta_rad"], strict=True)]
    return sch
