"""``spinectl fit``, ``spinectl fit-steps`` and ``spinectl table`` (:mod:`identification`).

Each command checks that its outputs may be written (``--force`` to overwrite),
does its work in memory, then writes every output atomically; a bad input is a
one-line error (exit code 2) and leaves no file behind.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ..errors import DataError

FIT_EPILOG = """\
input CSV columns (units in the names; lines starting with # are comments):
  theta_rad or theta_deg, current_A, flux_Wb   required
  coil (left/right, default left), weight (>= 0)  optional

examples:
  spinectl fit data/sample_flux_fea.csv --out coeffs.toml --plot fit.png
  spinectl fit fea.csv --out coeffs.toml --degree 3 --loss huber --force
  spinectl fit data/p1_fea_flux.csv --model fluxmap --out p1_map.toml
      flux-map model; prints both forms' held-out flux error and torque at 1 A
  # then, in a spine parameter file:   [flux]   file = "coeffs.toml"
"""

STEPS_EPILOG = """\
input CSV columns, one row per sample of a blocked-rotor experiment:
  experiment, t_s, voltage_V, current_A, theta_rad or theta_deg   required
  coil (left/right, default left)                                optional
Each experiment starts de-energised (i = 0). R comes from experiments that return to
i = 0 (R = int v dt / int i dt) or else from a settled tail (R = v / i); then
lambda(t) = int (v - R i) dt gives the (theta, i, lambda) points that are fitted.

examples:
  spinectl fit-steps data/sample_voltage_steps.csv --out coeffs.toml --plot steps.png
  spinectl fit-steps bench.csv --out coeffs.toml --resistance 2.47 --points-out points.csv
"""

TABLE_EPILOG = """\
torque CSV columns: theta_rad or theta_deg, current_A, torque_Nm (optional coil).
Per angle the table holds tau / i^2 at 1 A (interpolated between the currents that
bracket 1 A, or at the nearest current within --current-tol). The output has the
columns theta_rad, torque_Nm_per_A2 (spinectl.lookup.TorqueTable, linear interpolation).

examples:
  spinectl table data/sample_torque_fea.csv --out table.csv --plot fig15.png
  spinectl table --from coeffs.toml --out table.csv --points 37
  spinectl table --from data/spine_p1.toml --theta-max-deg 4.5 --out table.csv
"""


def _degree(text: str) -> int:
    try:
        d = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if d < 0:
        raise argparse.ArgumentTypeError(f"expected a degree >= 0, got {d}")
    return d


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _fit_options(p):
    p.add_argument("--degree", type=_degree, default=2,
                   help="polynomial degree of alpha(theta) and beta(theta) (default 2)")
    p.add_argument("--loss", choices=("linear", "huber", "cauchy"), default="linear",
                   help="linear: least squares (default); huber/cauchy: robust to outliers")
    p.add_argument("--f-scale", type=_positive, metavar="SCALE",
                   help="residual scale of the robust loss [Wb, or relative with "
                   "--relative] (default: from the residuals' MAD)")
    p.add_argument("--relative", action="store_true",
                   help="weight by 1/lambda^2 (equal relative error on every point)")
    p.add_argument("--plot", type=Path, metavar="FIG.png",
                   help="write Fig 10 (flux per angle), residuals and Fig 15 (torque at 1 A)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")


def add_cli(sub) -> None:
    """Register ``spinectl fit``, ``fit-steps`` and ``table``.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subcommands of the ``spinectl`` parser.
    """
    fmt = argparse.RawDescriptionHelpFormatter
    p = sub.add_parser(
        "fit", help="fit the flux-linkage coefficients alpha(theta), beta(theta) to a CSV",
        description="Fit eq 16, lambda = alpha(theta) i / (beta(theta) + i), with alpha and "
        "beta polynomials in theta, to flux-linkage points (FEA sweep or measurements): "
        "per-angle Fröhlich fits for starting values, then one joint Levenberg-Marquardt fit "
        "with exact CasADi derivatives. Prints coefficients, standard errors, 95 % intervals, "
        "RMSE, R^2, the worst residual and whether alpha, beta > 0 on the data range; writes "
        "a coefficient TOML that spine parameter files can reference.",
        epilog=FIT_EPILOG, formatter_class=fmt)
    p.add_argument("csv", type=Path, metavar="FLUX.csv", help="flux-linkage data")
    p.add_argument("--out", type=Path, required=True, metavar="COEFFS.toml",
                   help="coefficient file (froehlich) or flux-map file (fluxmap) to write")
    p.add_argument("--model", choices=("froehlich", "fluxmap"), default="froehlich",
                   help="froehlich: eq 16 with polynomial alpha, beta (default); fluxmap: a "
                   "co-energy B-spline through a full angle x current grid "
                   "(spinectl.fluxmap). On a grid both forms' held-out errors are reported")
    _fit_options(p)
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser(
        "fit-steps", help="coil resistance and flux coefficients from blocked-rotor voltage steps",
        description="Estimate the coil resistance from blocked-rotor voltage-step experiments, "
        "integrate lambda(t) = int (v - R i) dt per experiment and fit eq 16 to the resulting "
        "(theta, i, lambda) points (as `spinectl fit`).",
        epilog=STEPS_EPILOG, formatter_class=fmt)
    p.add_argument("csv", type=Path, metavar="STEPS.csv", help="voltage-step samples")
    p.add_argument("--out", type=Path, required=True, metavar="COEFFS.toml",
                   help="coefficient file to write (with a [steps] table: R per experiment)")
    p.add_argument("--resistance", type=_positive, metavar="OHM",
                   help="known coil resistance [ohm] instead of estimating it")
    p.add_argument("--voltage-hold", choices=("zoh", "linear"), default="zoh",
                   help="voltage between samples: held (zoh, a digital drive; default) or "
                   "linear (trapezoidal rule)")
    p.add_argument("--min-current-fraction", type=float, default=0.05, metavar="F",
                   help="drop samples below F x the experiment's peak current from the fit "
                   "(default 0.05: current noise there biases the fit)")
    p.add_argument("--points-out", type=Path, metavar="POINTS.csv",
                   help="also write the (theta_rad, current_A, flux_Wb) points, left-coil frame")
    _fit_options(p)
    p.set_defaults(func=cmd_fit_steps)

    p = sub.add_parser(
        "table", help="torque lookup table at 1 A (eq 20) from torque data or a flux model",
        description="Build the normalised torque table tau_lookup(theta, 1 A) of eq 20 that "
        "the controllers interpolate: from torque data (tau / i^2 at 1 A per angle) or from "
        "a flux model (eq 19 at 1 A, or a flux map's torque at 1 A where the file names one).",
        epilog=TABLE_EPILOG, formatter_class=fmt)
    p.add_argument("csv", type=Path, nargs="?", metavar="TORQUE.csv", help="torque data")
    p.add_argument("--from", dest="coeffs", type=Path, metavar="COEFFS.toml",
                   help="a coefficient file (or any TOML with a [flux] table) instead of data; "
                   "where its [flux] names a flux map (map = ...), the map's torque, as the "
                   "controllers read it")
    p.add_argument("--out", type=Path, required=True, metavar="TABLE.csv", help="table to write")
    p.add_argument("--points", type=int, default=37,
                   help="--from: number of angles (default 37)")
    p.add_argument("--theta-max-deg", type=_positive, metavar="DEG",
                   help="--from: table over +-DEG degrees (default: the coefficients' data "
                   "range, else the default spine's joint limit)")
    p.add_argument("--current-tol", type=_positive, default=0.25, metavar="A",
                   help="data: accept the nearest current within A of 1 A when 1 A is not "
                   "bracketed (default 0.25)")
    p.add_argument("--model", type=Path, metavar="COEFFS.toml",
                   help="data: also draw eq 19 of this flux model in the plot")
    p.add_argument("--plot", type=Path, metavar="FIG.png", help="write a Fig 15-style plot")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=cmd_table)


# --------------------------------------------------------------------------- helpers

def _check_outputs(paths, force: bool, inputs=()) -> list[Path]:
    """The outputs checked before any work: distinct, writable, none of them an input."""
    from .. import io

    paths = [Path(p) for p in paths if p is not None]
    resolved = [p.resolve() for p in paths]
    if len(set(resolved)) != len(resolved):
        raise DataError(f"outputs: the same file is given twice ({', '.join(map(str, paths))})")
    for p in paths:
        io.check_writable(p, force, inputs=inputs)
    return paths


def _write_all(outputs: list[tuple[Path, object]], force: bool) -> None:
    """Write (path, bytes | str | callable(tmp_path)) pairs atomically; if one fails, the
    files this call created are removed again."""
    from .. import io

    created = []
    try:
        for path, content in outputs:
            existed = Path(path).exists()
            if callable(content):
                io.atomic_write(path, content, force)
            elif isinstance(content, bytes):
                io.atomic_write(path, lambda p, c=content: p.write_bytes(c), force)
            else:
                io.write_text(path, content, force)
            if not existed:
                created.append(Path(path))
            print(f"wrote {path}")
    except BaseException:
        for p in created:
            p.unlink(missing_ok=True)
        raise


def _fit_kw(a) -> dict:
    return {"loss": a.loss, "f_scale": a.f_scale,
            "weighting": "relative" if a.relative else "uniform"}


#: Flux data whose lambda / i lies this far outside the shipped spine's range are warned
#: about as a possible unit error (mWb under a flux_Wb header).
UNIT_FACTOR = 100.0


def _inductance_range() -> tuple[float, float]:
    """The shipped spine's range of lambda / i = alpha / (beta + i) [H] over its joint
    range and currents up to its current limit."""
    import numpy as np

    from ..params import load_params

    p = load_params()
    th = np.linspace(-p.mechanics.joint_limit_rad, p.mechanics.joint_limit_rad, 41)[:, None]
    cur = np.linspace(0.0, p.electrical.current_limit_A, 21)[None, :]
    ratio = np.polyval(p.flux.alpha, th) / (np.polyval(p.flux.beta, th) + cur)
    return float(ratio.min()), float(ratio.max())


def _unit_warning(csv) -> None:
    """Warn when the data's median lambda / i is over :data:`UNIT_FACTOR` times outside
    the shipped spine's inductance range (a flux in mWb or uWb, a current in mA)."""
    import numpy as np

    from .. import io

    try:
        t = io.read_table(csv, numeric=["current_A", "flux_Wb"])
    except DataError:
        return  # the fit names what is wrong with the file
    i, lam = t.numbers["current_A"], t.numbers["flux_Wb"]
    use = np.abs(i) > 1e-9
    if not use.any():
        return
    med = float(np.median(np.abs(lam[use] / i[use])))
    lo, hi = _inductance_range()
    if med > UNIT_FACTOR * hi or med < lo / UNIT_FACTOR:
        print(f"warning: {csv}: column 'flux_Wb': the median flux linkage per ampere is "
              f"{med:.4g} H, over {UNIT_FACTOR:g}x outside the shipped spine's "
              f"{lo * 1e3:.3g}-{hi * 1e3:.3g} mH; a unit error (mWb, mA)?", file=sys.stderr)


def _domain_warning(fit) -> None:
    if not fit.positive:
        print("warning: alpha(theta) > 0 and beta(theta) > 0 do not hold on the whole data "
              "range; the model will refuse angles where they fail", file=sys.stderr)


# --------------------------------------------------------------------------- commands

def cmd_fit(a) -> int:
    """Run ``spinectl fit``.

    Parameters
    ----------
    a : argparse.Namespace
        The parsed arguments.

    Returns
    -------
    int
        Exit status.
    """
    from identification.coeffile import coefficient_text
    from identification.fit import fit_flux

    _check_outputs([a.out, a.plot], a.force, inputs=[a.csv])
    _unit_warning(a.csv)
    comparison = _compare(a.csv, a.degree, required=a.model == "fluxmap")
    if a.model == "fluxmap":
        if a.plot:
            raise DataError("--plot: only for --model froehlich")
        fmap = comparison.fluxmap
        s = comparison.scores["fluxmap"]
        fmap.stats.update({"heldout_max_rel": s.heldout_max_rel,
                           "heldout_rms_rel": s.heldout_rms_rel, "csv": str(a.csv)})
        print(comparison)
        _write_all([(a.out, fmap.to_toml())], a.force)
        return 0
    fit = fit_flux(a.csv, degree=a.degree, **_fit_kw(a))
    print(fit)
    _domain_warning(fit)
    if comparison is not None:
        print(comparison)
    outputs = [(a.out, coefficient_text(fit))]
    if a.plot:
        from identification.plots import fit_figure, png_bytes  # matplotlib: with --plot only
        outputs.append((a.plot, png_bytes(fit_figure(fit))))
    _write_all(outputs, a.force)
    return 0


def _compare(csv, degree: int, required: bool):
    """Both forms' held-out scores (identification.forms), or None when the data are not
    a full grid (then only an error if the flux map was asked for)."""
    from identification.forms import compare_forms

    try:
        return compare_forms(csv, degree=degree)
    except DataError as e:
        if required:
            raise
        print(f"(no comparison of the model forms: {e})")
        return None


def cmd_fit_steps(a) -> int:
    """Run ``spinectl fit-steps``.

    Parameters
    ----------
    a : argparse.Namespace
        The parsed arguments.

    Returns
    -------
    int
        Exit status.
    """
    import pandas as pd

    from identification.coeffile import coefficient_text
    from identification.steps import fit_steps

    _check_outputs([a.out, a.plot, a.points_out], a.force, inputs=[a.csv])
    res = fit_steps(a.csv, degree=a.degree, resistance=a.resistance,
                    voltage_hold=a.voltage_hold, min_current_fraction=a.min_current_fraction,
                    **_fit_kw(a))
    print(res)
    _domain_warning(res.fit)
    outputs = [(a.out, coefficient_text(res.fit, res))]
    if a.plot:
        from identification.plots import fit_figure, png_bytes  # matplotlib: with --plot only
        title = (f"voltage steps {res.source}: R = {res.resistance_ohm:.4g} ohm "
                 f"({res.resistance_method}); flux fit degree {res.fit.degree}")
        outputs.append((a.plot, png_bytes(fit_figure(res.fit, title))))
    if a.points_out:
        pts = res.points
        df = pd.DataFrame({"theta_rad": pts.theta_rad, "current_A": pts.current_A,
                           "flux_Wb": pts.flux_Wb})
        outputs.append((a.points_out, lambda p: df.to_csv(p, index=False, float_format="%.10g")))
    _write_all(outputs, a.force)
    return 0


def _map_spine(path: Path, theta_max_deg: float | None):
    """The spine whose coil model a ``--from`` file gives when its ``[flux]`` names a flux
    map: the file itself when it is a spine file, else the default spine with the file's
    coefficients and map (over ``theta_max_deg`` when given); None without a map."""
    from ..io import read_toml
    from ..params import load_coeffs, load_params

    doc = read_toml(path, "coefficient file")
    if not isinstance(doc.get("flux"), dict) or "map" not in doc["flux"]:
        return None
    if "mechanics" in doc:
        spine = load_params(path)
    else:
        from ..fluxmap import FluxMap

        spine = load_params().with_(flux=load_coeffs(path),
                                    flux_map=FluxMap.from_toml(path.parent / doc["flux"]["map"]))
    if theta_max_deg:
        spine = spine.with_(joint_limit_rad=math.radians(theta_max_deg))
    return spine


def cmd_table(a) -> int:
    """Run ``spinectl table``.

    Parameters
    ----------
    a : argparse.Namespace
        The parsed arguments.

    Returns
    -------
    int
        Exit status.
    """
    from identification.table import table_from_coeffs, table_from_spine, table_from_torque

    from ..params import load_coeffs

    if (a.csv is None) == (a.coeffs is None):
        raise DataError("table: give either a torque CSV or --from COEFFS.toml (exactly one)")
    _check_outputs([a.out, a.plot], a.force, inputs=[a.csv, a.coeffs, a.model])
    if a.csv is not None:
        res = table_from_torque(a.csv, current_tol_A=a.current_tol)
        if a.model is not None:
            res.coeffs = load_coeffs(a.model)
    elif (spine := _map_spine(a.coeffs, a.theta_max_deg)) is not None:
        res = table_from_spine(spine, a.points)  # the coil model the controllers read
    else:
        theta_max = math.radians(a.theta_max_deg) if a.theta_max_deg else None
        res = table_from_coeffs(load_coeffs(a.coeffs), theta_max, a.points)
    print(res)
    outputs = [(a.out, res.table.to_csv)]
    if a.plot:
        from identification.plots import png_bytes, table_figure  # matplotlib: --plot only
        outputs.append((a.plot, png_bytes(table_figure(res))))
    _write_all(outputs, a.force)
    return 0
