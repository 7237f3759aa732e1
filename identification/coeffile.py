"""The coefficient file (TOML) that a fit writes and :func:`spinectl.params.load_coeffs` reads.

Layout::

    [flux]                      # what spinectl reads (alpha, beta highest power first)
    alpha = [...]               # Wb
    beta = [...]                # A
    alpha_se, beta_se           # standard errors
    alpha_ci95, beta_ci95       # 95 % intervals, [low, high] per coefficient
    covariance, dof             # covariance of [alpha, beta] and its degrees of freedom
    theta_range_rad, current_range_A, current_valid_A, degree, source
    [flux.stats]                # fit statistics: rmse_Wb, r2, worst residual, csv_sha256, ...
    [steps]                     # fit-steps only: coil resistance and per-experiment values
    [[steps.experiment]]

A spine parameter file uses it with ``[flux]`` / ``file = "coeffs.toml"`` (the
path relative to the spine file).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from spinectl import io

from .fit import FitResult


def _value(v) -> str:
    if isinstance(v, bool | np.bool_):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string (same escapes)
    if isinstance(v, list | tuple | np.ndarray):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps(doc: dict, comment: str = "") -> str:
    """TOML text of a nested dict (tables, arrays of tables, scalars and arrays).

    Parameters
    ----------
    doc : dict
        The document: nested dicts are tables, lists of dicts arrays of tables.
    comment : str
        Comment written first, each of its lines as ``# line``.

    Returns
    -------
    str
    """
    out = [f"# {ln}".rstrip() for ln in comment.splitlines()] if comment else []

    def table(prefix: str, tab: dict):
        scalars = {k: v for k, v in tab.items() if not isinstance(v, dict)
                   and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
        if prefix:
            out.append("")
            out.append(f"[{prefix}]")
        for k, v in scalars.items():
            out.append(f"{k} = {_value(v)}")
        for k, v in tab.items():
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                table(name, v)
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                for item in v:
                    out.append("")
                    out.append(f"[[{name}]]")
                    for kk, vv in item.items():
                        out.append(f"{kk} = {_value(vv)}")

    table("", doc)
    return "\n".join(out).lstrip("\n") + "\n"


def coefficient_document(fit: FitResult, steps=None) -> dict:
    """The coefficient file's content as a dict (see the module docstring).

    Parameters
    ----------
    fit : FitResult
        The flux fit (coefficients, their errors and statistics).
    steps : StepsResult, optional
        The fit of voltage steps (coil resistance and the experiments), written as the
        ``[steps]`` table when given.

    Returns
    -------
    dict
        ``{"flux": {...}}`` and, with ``steps``, ``"steps"``.
    """
    c = fit.coeffs
    flux = {
        "alpha": list(c.alpha), "beta": list(c.beta),
        "alpha_se": list(c.alpha_se), "beta_se": list(c.beta_se),
        "alpha_ci95": [list(r) for r in fit.alpha_ci95],
        "beta_ci95": [list(r) for r in fit.beta_ci95],
        "covariance": [list(map(float, row)) for row in np.asarray(fit.covariance)],
        "dof": int(fit.dof),
        "theta_range_rad": list(c.theta_range_rad), "current_range_A": list(c.current_range_A),
        "current_valid_A": c.current_valid_A, "degree": c.degree, "source": c.source,
        "stats": {k: v for k, v in c.stats.items() if v is not None},
    }
    doc = {"flux": flux}
    if steps is not None:
        ex = steps.experiments
        doc["steps"] = {
            **{k: v for k, v in steps.stats().items() if k not in ("csv", "csv_sha256")},
            "experiment": [
                {"name": str(e["experiment"]), "theta_rad": float(e["theta_rad"]),
                 "coil": str(e["coil"]), "samples": int(e["samples"]),
                 "i_max_A": float(e["i_max_A"]), "R_ohm": float(e["R_ohm"]),
                 "method": str(e["method"]), "end_flux_Wb": float(e["end_flux_Wb"])}
                for _, e in ex.iterrows()],
        }
    return doc


def coefficient_text(fit: FitResult, steps=None) -> str:
    """TOML text of the coefficient file.

    Parameters
    ----------
    fit : FitResult
        The flux fit (coefficients, their errors and statistics).
    steps : StepsResult, optional
        The fit of voltage steps (coil resistance and the experiments), written as the
        ``[steps]`` table when given.

    Returns
    -------
    str

    Examples
    --------
    >>> import tomllib
    >>> from identification import coefficient_text, fit_flux
    >>> from spinectl.io import data_path
    >>> text = coefficient_text(fit_flux(data_path("sample_flux_fea.csv")))
    >>> doc = tomllib.loads(text)        # a [flux] table a spine file can name
    >>> len(doc["flux"]["alpha"]), len(doc["flux"]["beta"])
    (3, 3)
    """
    d = fit.degree
    comment = (
        "Flux-linkage coefficients of eq 16, lambda(theta, i) = alpha(theta) i / (beta(theta) + "
        "i),\n"
        f"alpha(theta), beta(theta) polynomials of degree {d} in theta [rad], highest power "
        "first;\n"
        f"alpha in Wb, beta in A; for the left coil (coil 1). Fitted from {fit.data.source}.\n"
        "Use it in a spine parameter file as:   [flux]   file = \"<this file>\"")
    return dumps(coefficient_document(fit, steps), comment)


def write_coefficients(path: str | Path, fit: FitResult, steps=None, force: bool = False) -> Path:
    """Write the coefficient file atomically (refuses to overwrite unless ``force``).

    Parameters
    ----------
    path : str or pathlib.Path
        The TOML file to write.
    fit : FitResult
        The flux fit (coefficients, their errors and statistics).
    steps : StepsResult, optional
        The fit of voltage steps (coil resistance and the experiments), written as the
        ``[steps]`` table when given.
    force : bool
        Overwrite an existing file.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    OutputExistsError
        When the file exists and ``force`` is False.
    """
    return io.write_text(path, coefficient_text(fit, steps), force)
