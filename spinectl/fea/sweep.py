"""The angle x current map of the driven (left) coil as a CSV, one process per angle.

Columns: ``theta_rad, current_A, flux_Wb, torque_Nm`` (driven coil), ``flux_other_Wb``
(the other coil's linked flux, in its own orientation), ``coenergy_J`` and the solver
diagnostics ``newton_iterations, newton_residual, elements, dofs, solve_s``. The header
('#' lines) holds the geometry, its file hash and the versions of the libraries.

Resumable: rows are appended to ``OUT.partial`` as each angle finishes; a new run with the
same geometry and currents skips the angles found there, and the finished file is
renamed onto ``OUT`` at the end (never over an existing ``OUT`` without ``force``).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import platform
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from spinectl import _signals, io
from spinectl.errors import DataError, option

from .geometry import Geometry, check_angles

COLUMNS = ["theta_rad", "current_A", "flux_Wb", "torque_Nm", "flux_other_Wb", "coenergy_J",
           "newton_iterations", "newton_residual", "elements", "dofs", "solve_s"]


def versions() -> dict[str, str]:
    """Versions of spinectl, NGSolve, Netgen, numpy and Python."""
    import netgen
    import ngsolve

    import spinectl
    return {"spinectl": spinectl.__version__, "ngsolve": ngsolve.__version__,
            "netgen": getattr(netgen, "__version__", "?"), "numpy": np.__version__,
            "python": platform.python_version()}


def header(g: Geometry, thetas, currents, note: str = "") -> str:
    """The '#' comment header of a map file.

    Parameters
    ----------
    g : Geometry
        The actuator geometry, with its B-H curve (``B_T``, ``H_A_per_m``).
    thetas : sequence of float
        Joint angles of the map [rad].
    currents : sequence of float
        Currents of the map [A].
    note : str
        An extra line for the header (none when empty).

    Returns
    -------
    str
        The header lines, each starting with "# ".
    """
    lines = ["FEA map: 2D planar nonlinear magnetostatics (spinectl fea), left coil driven.",
             "Assumptions: planar model of depth D (no end windings, no 3D fringing at the",
             "stack ends), B-H curve of [material], coils wound around the outer limbs; see",
             "the geometry file for which values are sourced, derived or assumed.",
             f"geometry file: {Path(g.source).name} (sha256 of its values {g.sha256})",
             "angles_rad = " + ", ".join(f"{t:.12g}" for t in thetas),
             "currents_A = " + ", ".join(f"{c:.12g}" for c in currents),
             "versions: " + ", ".join(f"{k} {v}" for k, v in versions().items())]
    if note:
        lines.append(note)
    lines += ["geometry: " + ln for ln in g.header_lines()]
    return "".join(f"# {ln}\n" for ln in lines)


def _worker(gdict: dict, theta: float, currents: list[float], refine: float):
    import ngsolve

    from .solve import solve_angle
    ngsolve.SetNumThreads(1)
    pts = solve_angle(Geometry(**gdict), theta, currents, refine)
    return theta, [asdict(p) for p in pts]


def _done_angles(partial: Path, head: str) -> set[float]:
    text = partial.read_text()
    if not text.startswith(head):
        raise DataError(f"{partial}: a partial map of another geometry, angle set or version; "
                        f"pass {option('force')} to start afresh")
    t = io.open_table(partial, allow_empty=True)
    return set(t.load(["theta_rad"]).numbers["theta_rad"]) if t.n else set()


def run_map(g: Geometry, thetas, currents, out: str | Path, force: bool = False,
            jobs: int = 1, refine: float = 1.0, progress: bool = True) -> pd.DataFrame:
    """Compute the map at every (angle, current) and write it to ``out``.

    Parameters
    ----------
    g : Geometry
    thetas : sequence of float
        Joint angles [rad]; every one is checked before any meshing.
    currents : sequence of float
        Currents of the driven coil [A], >= 0.
    out : path
        The CSV to write; ``out`` + ``.partial`` collects finished angles.
    force : bool
        Overwrite an existing ``out`` (and discard a partial file).
    jobs : int
        Worker processes (one angle each at a time).
    refine : float
        Divides every mesh size.
    progress : bool
        A tqdm progress bar over angles.

    Returns
    -------
    pandas.DataFrame
        The rows written (sorted by angle, then current).
    """
    from tqdm import tqdm

    out = Path(out)
    io.check_writable(out, force)
    thetas = [float(t) for t in thetas]
    currents = [float(c) for c in currents]
    if min(currents) < 0:
        raise DataError(f"currents: expected >= 0 A, got {min(currents):g}")
    check_angles(g, thetas)
    head = header(g, thetas, currents, f"refine = {refine:g}" if refine != 1 else "")
    partial = out.with_name(out.name + ".partial")
    done: set[float] = set()
    if partial.exists() and not force:
        done = _done_angles(partial, head)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        partial.write_text(head + ",".join(COLUMNS) + "\n")
    todo = [t for t in thetas if not any(abs(t - d) <= 1e-12 for d in done)]
    gdict = asdict(g)
    ctx = mp.get_context("spawn")
    bar = tqdm(total=len(thetas), initial=len(thetas) - len(todo), unit="angle",
               disable=not progress, desc="fea")
    kept = len(thetas) - len(todo)
    try:
        with cf.ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=ctx) as pool:
            futs = [pool.submit(_worker, gdict, t, currents, refine) for t in todo]
            for f in cf.as_completed(futs):
                _, rows = f.result()
                df = pd.DataFrame(rows)[COLUMNS]
                with partial.open("a") as fh:
                    df.to_csv(fh, header=False, index=False, float_format="%.15g")
                    fh.flush()
                    os.fsync(fh.fileno())
                kept += 1
                bar.update(1)
    except (KeyboardInterrupt, _signals.Stopped):
        _signals.note(f"{kept} of {len(thetas)} angles finished are kept in {partial}; run "
                      "the same command again (without --force) to resume")
        raise
    finally:
        bar.close()
    df = io.read_table(partial, COLUMNS, finite=False).frame()
    df = df.sort_values(["theta_rad", "current_A"])
    text = head + df.to_csv(index=False, float_format="%.15g")
    io.write_text(out, text, force)
    partial.unlink()
    return df.reset_index(drop=True)
