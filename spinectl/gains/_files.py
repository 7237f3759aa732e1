"""Gain-schedule files: reading a schedule (TOML or CSV), writing a schedule folder,
the design key of a default schedule, its cache folder and the shipped copy."""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from ..codegen import cache_dir
from ..errors import ConfigError, DataError
from ..fingerprint import hash_code
from ..io import read_table, read_toml
from ..params import ControlSettings, SpineParams, data_path
from ._check import ENVELOPE_COLUMNS, joint_envelope
from ._governor import ReferenceGovernor
from ._report import CERT_COLUMNS
from ._schedule import _COLUMNS, GainSchedule
from ._targets import GainTargets, split_arch


def _first_grid(tab: pd.DataFrame) -> np.ndarray:
    """The angles [rad] of the least load's rows of a schedule table."""
    return np.sort(tab.loc[tab["load_kg"] == tab["load_kg"].min(), "theta_rad"].unique())


_SCHED_COLS = ("joint", "load_kg", "theta_rad", "outer_kp", "outer_ki", "inner_kp", "inner_ki")


def read_schedule(path: str | Path, arch: str) -> tuple[GainSchedule, Path]:
    """Read a schedule written by ``spinectl gains``.

    Parameters
    ----------
    path : str or Path
        Its output folder (gains from ``schedule.csv``, exact, and the architecture
        from ``schedule.toml``), a ``schedule.toml`` (gains to 10 digits) or a
        ``schedule.csv``.
    arch : {"current", "torque"}
        The architecture the schedule must be for (checked against the TOML's ``arch``).

    Returns
    -------
    schedule : GainSchedule
    source : Path
        The file the gains came from.

    Raises
    ------
    ConfigError
        Missing file, or a schedule for the other architecture.
    DataError
        A malformed schedule file.
    """
    path, toml_path = _schedule_paths(Path(path))
    doc = read_toml(toml_path, "schedule file") if toml_path is not None else {}
    file_arch = doc.get("arch")
    if path.suffix == ".toml":
        df = _toml_rows(doc, path)
    else:
        df = read_table(path, _SCHED_COLS, rest=True).frame(infer=True)
    if file_arch is not None and file_arch != arch:
        raise ConfigError(f"gain schedule {path}: a schedule for architecture {file_arch!r} "
                          f"(field 'arch' of {toml_path.name}), "
                          f"not {arch!r} (the inner-loop gains differ in units)")
    df["joint"] = df["joint"].astype(int)
    rate = _rate_of(doc.get("rate"), df, path)
    env_path = (toml_path or path).parent / "envelope.csv"
    env = read_envelope(env_path) if env_path.exists() else None
    return GainSchedule(file_arch or arch, _first_grid(df), df, None, rate=rate,
                        envelope=env), path


def _schedule_paths(path: Path) -> tuple[Path, Path | None]:
    """(the file the gains come from, the schedule.toml that names the architecture) of
    a schedule folder or file."""
    toml_path = None
    if path.is_dir():
        toml_path = path / "schedule.toml" if (path / "schedule.toml").exists() else None
        if (path / "schedule.csv").exists():
            path = path / "schedule.csv"
        elif toml_path is not None:
            path = toml_path
        else:
            raise ConfigError(f"gain schedule {path}: no schedule.toml or schedule.csv in the "
                              "folder")
    elif path.suffix == ".toml":
        toml_path = path
    if not path.exists():
        raise ConfigError(f"gain schedule {path}: no such file or folder")
    return path, toml_path


def _toml_rows(doc: dict, path: Path) -> pd.DataFrame:
    """The schedule table of a schedule.toml's [[schedule]] blocks (one row per joint,
    load and angle; ``outer_kd`` where the blocks carry it)."""
    blocks = doc.get("schedule")
    if not isinstance(doc.get("theta_grid_rad"), list) or not isinstance(blocks, list) \
            or not blocks:
        raise DataError(f"{path}: expected 'theta_grid_rad' and [[schedule]] tables")
    rows = []
    for b, blk in enumerate(blocks, 1):
        grid = blk.get("theta_grid_rad", doc["theta_grid_rad"])  # a load's own grid
        if not isinstance(grid, list):
            raise DataError(f"{path}: [[schedule]] entry {b}, field 'theta_grid_rad': "
                            "expected a list of angles [rad]")
        for key in ("joint", "load_kg", "outer_kp", "outer_ki", "inner_kp", "inner_ki"):
            if key not in blk:
                raise DataError(f"{path}: [[schedule]] entry {b}: missing field '{key}'")
        gains = list(_SCHED_COLS[3:]) + (["outer_kd"] if "outer_kd" in blk else [])
        for key in gains:
            if not isinstance(blk[key], list) or len(blk[key]) != len(grid):
                raise DataError(f"{path}: [[schedule]] entry {b}, field '{key}': expected "
                                f"{len(grid)} numbers (one per theta_grid_rad point)")
        for key in ["load_kg", *gains]:
            vals = blk[key] if isinstance(blk[key], list) else [blk[key]]
            bad = [v for v in vals if isinstance(v, bool)
                   or not isinstance(v, int | float) or not np.isfinite(v)]
            if bad:
                raise DataError(f"{path}: [[schedule]] entry {b}, field '{key}': expected "
                                f"finite numbers, got {bad[0]!r}")
        for k, th in enumerate(grid):
            rows.append({"joint": blk["joint"], "load_kg": blk["load_kg"], "theta_rad": th,
                         **{c: blk[c][k] for c in gains}})
    return pd.DataFrame(rows)


def _rate_of(declared, df: pd.DataFrame, path: Path) -> bool:
    """Whether a schedule is a PIDF one: its TOML's ``rate``, else any ``outer_kd`` > 0;
    a PIDF schedule needs a finite kd >= 0 in every row."""
    rate = declared if isinstance(declared, bool) else (
        "outer_kd" in df and bool((df["outer_kd"].to_numpy(float) > 0).any()))
    if rate:
        kd = df["outer_kd"].to_numpy(float) if "outer_kd" in df else np.array([np.nan])
        if not np.all(np.isfinite(kd)) or np.any(kd < 0):
            raise DataError(f"{path}: a PIDF schedule needs finite 'outer_kd' >= 0 N m s/rad "
                            "in every row")
    return rate


#: Modules of the gains package that do not design: file reading, writing and keys, and the
#: certificate of given gains over the fit's confidence set.
_NOT_DESIGN = ("_files.py", "_ship.py", "_robust.py")
#: Source files a default schedule is designed by (with the parameters and targets, its
#: key): the gains package (less :data:`_NOT_DESIGN`) and the model, trim and
#: linearisation it reads.
_DESIGN_SOURCES = ("linearize", "model.py", "flux.py", "mechanics.py", "lookup.py", "params",
                   "config")
#: Source files under :data:`_DESIGN_SOURCES` that no design reads: the NMPC's settings.
_NOT_DESIGN_SOURCES = ("params/_mpc.py",)


def design_key(params: SpineParams, arch: str, targets: GainTargets) -> str:
    """Hash (24 hex digits) of what a default schedule depends on: the parameters (not
    their file name, nor the tables other than ``[gains]``), the architecture, the
    targets and the code of the design (its docstrings and comments left out:
    :func:`spinectl.fingerprint.hash_code`)."""
    root = Path(__file__).resolve().parent.parent
    # the gains package, less the modules that only read, write and key the files
    files = sorted(f for f in Path(__file__).resolve().parent.glob("*.py")
                   if f.name not in _NOT_DESIGN)
    for name in _DESIGN_SOURCES:
        path = root / name
        if not path.exists():  # a moved module must not drop out of the key silently
            raise FileNotFoundError(f"design source {path} is missing")
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    files = [f for f in files if str(f.relative_to(root)) not in _NOT_DESIGN_SOURCES]
    # the design reads the spine's numbers and the [gains] table, none of the other tables
    # nor where the files are (an installed package reads them from elsewhere)
    par = dataclasses.replace(params, source="", flux=dataclasses.replace(params.flux, source=""),
                              control=ControlSettings())
    read = {f.name: getattr(par, f.name) for f in dataclasses.fields(par) if f.name != "mpc"}
    doc = repr((read, arch, targets, hash_code(files, root)))
    return hashlib.sha256(doc.encode()).hexdigest()[:24]


def _cache_folder(params: SpineParams, arch: str, targets: GainTargets) -> Path:
    """Where the default schedule of (params, arch, targets) is kept between processes:
    ``$SPINECTL_CACHE/schedules/ARCH-KEY`` (:func:`design_key`)."""
    return cache_dir() / "schedules" / f"{arch}-{design_key(params, arch, targets)}"


def shipped_folder(arch: str) -> Path:
    """The default schedule shipped with the package for the default spine
    (``data/schedules/ARCH``: schedule.csv, certificate.csv and key.txt, its
    :func:`design_key`)."""
    return data_path(f"schedules/{arch}")


def write_schedule_files(sch: GainSchedule, folder: Path, key: str) -> None:
    """schedule.csv, certificate.csv and key.txt of a schedule into ``folder`` (atomic:
    written beside it and moved in place)."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=".tmp-"))
    try:
        sch.table.to_csv(tmp / "schedule.csv", index=False)
        sch.certificate.to_csv(tmp / "certificate.csv", index=False)
        if sch.envelope is not None:
            sch.envelope.to_csv(tmp / "envelope.csv", index=False)
        (tmp / "key.txt").write_text(key + "\n")
        shutil.rmtree(folder, ignore_errors=True)
        os.replace(tmp, folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _load_cached(folder: Path, arch: str, targets: GainTargets,
                 key: str | None = None) -> GainSchedule | None:
    inner, rate = split_arch(arch)
    try:
        tab = pd.read_csv(folder / "schedule.csv")
        cert = pd.read_csv(folder / "certificate.csv")
        env = pd.read_csv(folder / "envelope.csv")
    except (OSError, ValueError, pd.errors.ParserError):
        return None
    for df, cols in ((tab, ("coil", "binding", "note")), (cert, ("situation", "binding",
                                                                 "failures"))):
        for c in cols:
            if c in df:
                df[c] = df[c].astype(object).where(df[c].notna(), "").astype(str)  # NaN: ""
    if list(tab.columns) != _COLUMNS or list(cert.columns) != CERT_COLUMNS:
        return None
    if key is not None:
        try:
            if (folder / "key.txt").read_text().strip() != key:
                return None
        except OSError:
            return None
    return GainSchedule(inner, _first_grid(tab), tab, targets, 0.0, cert, rate, env)


def read_envelope(path: Path) -> pd.DataFrame:
    """An ``envelope.csv`` written by ``spinectl gains`` (columns
    :data:`spinectl.gains._check.ENVELOPE_COLUMNS`; ``design_load`` may be absent: every
    load is then a design load).

    Parameters
    ----------
    path : Path
        The file.

    Returns
    -------
    pandas.DataFrame
    """
    env = read_table(path, ["load_kg", "joint", "envelope_rad"], rest=True).frame(infer=True)
    if "situation" not in env:
        raise DataError(f"{path}: missing column 'situation' (expected "
                        f"{', '.join(ENVELOPE_COLUMNS)})")
    if "design_load" not in env:
        env["design_load"] = True
    env["design_load"] = env["design_load"].astype(str).str.lower().isin(("true", "1"))
    env["envelope_deg"] = np.rad2deg(env["envelope_rad"].to_numpy(float))
    return env


def governor_for(schedule, load_kg: float | None = None, ramp_s: float | None = None,
                 n: int | None = None) -> ReferenceGovernor | None:
    """The reference governor of a schedule at a tip load: each joint limited to its
    certified envelope, reference changes ramped over ``governor_ramp_s``.

    Parameters
    ----------
    schedule : GainSchedule or path
        A schedule with its envelope, a folder holding ``envelope.csv`` or that file.
    load_kg : float, optional
        Tip load [kg] (default: the least design load).
    ramp_s : float, optional
        Ramp duration [s] (default: the schedule's ``governor_ramp_s``, else 0.75 s).
    n : int, optional
        Number of joints (default: from the envelope table).

    Returns
    -------
    ReferenceGovernor or None
        None when the schedule has no envelope.
    """
    if isinstance(schedule, str | Path):
        path = Path(schedule)
        path = path / "envelope.csv" if path.is_dir() else path.parent / "envelope.csv"
        if not path.exists():
            return None
        env = read_envelope(path)
        ramp = 0.75 if ramp_s is None else ramp_s
    else:
        env = schedule.envelope
        if env is None:
            return None
        t = schedule.targets
        ramp = ramp_s if ramp_s is not None else (t.governor_ramp_s if t else 0.75)
    n = n or int(env["joint"].max())
    load = float(env.loc[env["design_load"].astype(bool), "load_kg"].min()
                 if load_kg is None else load_kg)
    e = joint_envelope(env, n, load)
    if np.any(e <= 0):
        j = int(np.argmin(e))
        raise ConfigError(f"envelope: joint {j + 1} has no certified envelope at "
                          f"{load:g} kg (its upright point fails the certificate)")
    return ReferenceGovernor(tuple(e), ramp)
