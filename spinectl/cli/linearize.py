"""``spinectl trim`` and ``spinectl linearize``: operating points and linear models."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import DomainError

if TYPE_CHECKING:
    import numpy as np

    from ..params import SpineParams


def _numbers(text: str, n: int, what: str) -> np.ndarray:
    import numpy as np

    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise DomainError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    bad = [v for v in vals if not (math.isfinite(v) and abs(v) <= 1e6)]
    if bad:
        raise DomainError(f"{what}: expected finite angles, got {bad[0]:g}")
    if len(vals) == 1:
        vals = vals * n
    if len(vals) != n:
        raise DomainError(f"{what}: expected 1 or {n} values, got {len(vals)}")
    return np.array(vals)


def _common(p):
    p.add_argument("--params", type=Path, help="spine parameter file (default: shipped P1)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--at-deg", metavar="DEG[,DEG...]",
                   help="target joint angles in degrees: one value for all joints or N values "
                   "(default 0)")
    g.add_argument("--at-rad", metavar="RAD[,RAD...]", help="the same in radians")
    p.add_argument("--load-kg", type=float, default=0.0, help="tip load [kg] (default 0)")


def _target_angles(a, par: SpineParams) -> np.ndarray:
    import numpy as np

    if a.at_rad is not None:
        return _numbers(a.at_rad, par.n, "--at-rad")
    return np.deg2rad(_numbers(a.at_deg or "0", par.n, "--at-deg"))


def _cmd_trim(a) -> int:
    from .. import io
    from ..linearize import trim
    from ..params import load_params

    par = load_params(a.params)
    op = trim(par, _target_angles(a, par), a.load_kg)
    print(op)
    if a.out is not None:
        io.write_text(a.out, json.dumps(op.to_dict(), indent=1), a.force)
        print(f"wrote {a.out}")
    return 0


def _cmd_linearize(a) -> int:
    import numpy as np

    from ..linearize import linearize, save_statespace, trim
    from ..params import load_params

    par = load_params(a.params)
    op = trim(par, _target_angles(a, par), a.load_kg)
    sys = linearize(par, op)
    poles = np.linalg.eigvals(sys.A)
    print(op)
    print(f"linear model: {sys.nstates} states, {sys.ninputs} inputs, {sys.noutputs} outputs; "
          f"slowest / fastest pole {np.min(np.abs(poles)):.3g} / {np.max(np.abs(poles)):.3g} "
          f"rad/s, max real part {np.max(poles.real):.3g} 1/s")
    if a.out is not None:
        try:
            save_statespace(sys, a.out, op, a.force)
        except DomainError as e:
            raise DomainError(f"--out: {e}") from None
        print(f"wrote {a.out}")
    return 0


def add_cli(sub) -> None:
    """Register ``spinectl trim`` and ``spinectl linearize``.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subcommands of the ``spinectl`` parser.
    """
    p = sub.add_parser(
        "trim", help="steady coil currents and duties that hold target joint angles",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Solve the balance tau_e(theta, i) = g(theta) + K theta (spring, gravity, tip "
        "load) for the current of the coil that pulls the right way, and the steady duty cycle "
        "d = R i / V_dc. Targets at a stop, or beyond what the coil gives at the current limit, "
        "are refused.",
        epilog="examples:\n  spinectl trim --at-deg 2                 all joints at 2 deg\n"
        "  spinectl trim --at-deg 0,0,0,0,3 --load-kg 0.458 --out op.json\n")
    _common(p)
    p.add_argument("--out", type=Path, help="write the operating point as JSON")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=_cmd_trim)

    q = sub.add_parser(
        "linearize", help="linear state-space model of the spine at an operating point",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Trim the spine at the target angles and linearize the full nonlinear model "
        "there with exact CasADi Jacobians (contact excluded). The model maps deviations of the "
        "duty cycles and external joint torques to deviations of the angles, velocities and "
        "coil fluxes; outputs are angles, coil currents and joint torques.",
        epilog="examples:\n  spinectl linearize --at-deg 0,0,0,0,2 --out ss.npz\n"
        "  spinectl linearize --at-deg 1 --load-kg 0.458 --out ss.json\n")
    _common(q)
    q.add_argument("--out", type=Path, help="output file: .npz (numpy arrays) or .json")
    q.add_argument("--force", action="store_true", help="overwrite an existing --out")
    q.set_defaults(func=_cmd_linearize)
