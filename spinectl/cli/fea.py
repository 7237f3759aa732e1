"""``spinectl fea``: the flux-linkage and torque map of one actuator from its geometry."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..errors import SpinectlError

EPILOG = """\
examples:
  spinectl fea --out p1_fea.csv                       shipped P1 geometry, 9 angles x 10 currents
  spinectl fea data/geometry_p1.toml --angles 3 --currents 3 --out quick.csv
  spinectl fea --out p1_fea.csv --jobs 2              resumes an interrupted run of the same map
  spinectl fit p1_fea.csv --out coeffs.toml           then fit the Froehlich form to it

Angles are spread evenly over +-theta_max of the geometry file (degrees only in
--theta-max-deg). Needs the fea extra: pip install 'spinectl[fea]'.
"""


def add_cli(sub) -> None:
    """Register ``fea`` on spinectl's subparsers.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``spinectl`` command line.
    """
    p = sub.add_parser(
        "fea", help="flux-linkage and torque map of one actuator by 2D nonlinear FEA",
        description="Mesh the E-I actuator of a geometry file at each joint angle (Netgen), "
        "solve 2D planar nonlinear magnetostatics at each current (NGSolve, Newton), and "
        "write theta_rad, current_A, flux_Wb, torque_Nm (virtual work) of the driven left "
        "coil, the other coil's linked flux, the co-energy and solver diagnostics to a CSV.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("geometry", type=Path, nargs="?", metavar="GEOMETRY.toml",
                   help="geometry file (default: the shipped data/geometry_p1.toml)")
    p.add_argument("--out", type=Path, required=True, metavar="MAP.csv", help="CSV to write")
    p.add_argument("--angles", type=int, default=9, help="number of angles (default 9)")
    p.add_argument("--theta-max-deg", type=float, metavar="DEG",
                   help="angles over +-DEG degrees (default: the file's theta_max_rad)")
    p.add_argument("--currents", type=int, default=10,
                   help="number of currents, evenly up to --current-max (default 10)")
    p.add_argument("--current-max", type=float, default=5.0, metavar="A",
                   help="largest current [A] (default 5)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--refine", type=float, default=1.0,
                   help="divide every mesh size by this factor (default 1)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_fea)


def cmd_fea(a) -> int:
    """Run ``spinectl fea``: the flux-linkage and torque map of one actuator by 2D FEA.

    Angles are spaced evenly over [-theta_max, theta_max] (0 alone for one angle),
    currents evenly over (0, current_max].

    Parameters
    ----------
    a : argparse.Namespace
        The parsed arguments (geometry, out, angles, currents, current_max, theta_max_deg,
        refine, jobs, force).

    Returns
    -------
    int
        Exit status 0.

    Raises
    ------
    SpinectlError
        Without NGSolve, or for a bad number of angles or currents or a bad current.
    """
    try:
        import ngsolve  # noqa: F401
    except ImportError:
        raise SpinectlError("fea needs NGSolve: pip install 'spinectl[fea]'") from None
    import numpy as np

    from ..fea.geometry import load_geometry
    from ..fea.sweep import run_map

    g = load_geometry(a.geometry)
    if a.angles < 1 or a.currents < 1:
        raise SpinectlError("--angles and --currents: expected at least 1")
    if not a.current_max > 0:
        raise SpinectlError(f"--current-max: expected a positive current, got {a.current_max}")
    tmax = np.deg2rad(a.theta_max_deg) if a.theta_max_deg is not None else g.theta_max_rad
    thetas = np.linspace(-tmax, tmax, a.angles) if a.angles > 1 else np.array([0.0])
    currents = np.linspace(a.current_max / a.currents, a.current_max, a.currents)
    t0 = time.perf_counter()
    df = run_map(g, thetas, currents, a.out, force=a.force, jobs=a.jobs, refine=a.refine,
                 progress=not getattr(a, "quiet", False))
    print(f"wrote {a.out}: {len(df)} points, {a.angles} angles x {a.currents} currents in "
          f"{time.perf_counter() - t0:.1f} s (Newton iterations <= "
          f"{int(df['newton_iterations'].max())}, elements {int(df['elements'].min())}-"
          f"{int(df['elements'].max())})")
    return 0
