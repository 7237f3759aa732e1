"""Reading and checking identification data (CSV, with pandas).

Three kinds of file, all with units in the column names:

* **flux** data (an FEA sweep or bench points): ``theta_rad`` or ``theta_deg``,
  ``current_A``, ``flux_Wb``; optional ``coil`` (``left``/``right``, default
  left) and ``weight`` (>= 0, default 1).
* **torque** data: ``theta_rad`` or ``theta_deg``, ``current_A``, ``torque_Nm``;
  optional ``coil``.
* **voltage steps** (blocked-rotor experiments): ``experiment`` (any label),
  ``t_s``, ``voltage_V``, ``current_A``, ``theta_rad`` or ``theta_deg``;
  optional ``coil``.

Lines starting with ``#`` are comments (the shipped sample files say there that
they are synthetic); read them with ``pandas.read_csv(path, comment="#")``.
Other columns are ignored. A few scaled units are accepted (``current_mA``,
``flux_mWb``, ``torque_mNm``); any other unit is refused.

Every problem is a :class:`spinectl.errors.DataError` with one line naming the
file, the row (the line number in the file, the header being the first
non-comment line) and the column.

Right-coil rows are turned into the left coil's frame with the model's mirror
(:func:`spinectl.flux.mirror`): lambda_R(theta, i) = lambda_L(-theta, i) and
tau_R(theta, i) = -tau_L(-theta, i), so every fit is of the left coil (coil 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from spinectl import flux as fx
from spinectl.errors import DataError
from spinectl.io import Table as _Table
from spinectl.io import cell_problem as _cell_problem
from spinectl.io import open_table as _open

#: Accepted units per quantity: unit suffix -> factor to SI.
UNITS = {
    "theta": {"rad": 1.0, "deg": np.pi / 180.0},
    "current": {"A": 1.0, "mA": 1e-3},
    "flux": {"Wb": 1.0, "mWb": 1e-3},
    "torque": {"Nm": 1.0, "mNm": 1e-3},
    "voltage": {"V": 1.0, "mV": 1e-3},
    "t": {"s": 1.0, "ms": 1e-3},
}
#: Voltage-step files: currents down to -this x the peak |current| are sensor noise.
NEGATIVE_NOISE_FRACTION = 0.02
#: Angles closer than this are the same angle of a sweep [rad].
ANGLE_TOL_RAD = 1e-7


def _column(t: _Table, quantity: str, required: bool = True) -> tuple[str, float] | None:
    """Find the column of ``quantity`` (e.g. ``theta`` -> ``theta_deg``) and its SI factor."""
    units = UNITS[quantity]
    cands = [c for c in t.columns if c == quantity or c.startswith(quantity + "_")]
    known = [c for c in cands if c[len(quantity) + 1:] in units]
    expected = " or ".join(f"'{quantity}_{u}'" for u in units)
    if len(known) > 1:
        t.fail(f"columns {known} give the same quantity twice; keep one")
    if known:
        return known[0], units[known[0][len(quantity) + 1:]]
    if cands:
        c = cands[0]
        unit = c[len(quantity) + 1:]
        what = f"unknown unit '{unit}'" if unit else "no unit in the column name"
        t.fail(f"{what} (expected {expected})", column=c)
    if required:
        t.fail(f"missing column {expected} (columns are {list(t.columns)})")
    return None


def _numbers(t: _Table, col: str, factor: float = 1.0) -> np.ndarray:
    """A loaded column in SI units (scaled in place); a non-finite value names its row."""
    v = t.numbers[col]
    bad = ~np.isfinite(v)
    if bad.any():  # e.g. 1e999: parsed, but not finite
        k = int(np.argmax(bad))
        cell = t.cell(k, col)
        t.fail(_cell_problem(cell) or f"expected a finite number, got {cell!r}", k, col)
    if factor != 1.0:
        v *= factor
    return v


def _nonnegative(t: _Table, col: str, v: np.ndarray, what: str) -> None:
    if np.any(v < 0):
        k = int(np.argmax(v < 0))
        t.fail(f"{what} must be >= 0, got {t.cell(k, col)}", k, col)


_COIL_ALIAS = {"1": "left", "l": "left", "coil1": "left", "2": "right", "r": "right",
               "coil2": "right"}


def _coil_sign(t: _Table) -> tuple[np.ndarray, np.ndarray]:
    """Coil names and mirror signs per row (default: all left, sign a scalar 1)."""
    if "coil" not in t.text:
        names = np.empty(t.n, dtype=object)
        names.fill("left")  # one shared str (np.full would make one object per row)
        return names, np.float64(1.0)
    cat = t.text["coil"]
    names = [_COIL_ALIAS.get(c.lower(), c.lower()) for c in cat.categories]
    codes = np.asarray(cat.codes)
    bad = np.flatnonzero(~np.isin(names, fx.COILS))
    if bad.size and np.isin(codes, bad).any():
        k = int(np.argmax(np.isin(codes, bad)))
        t.fail(f"expected 'left' or 'right', got {cat[k]!r}", k, "coil")
    sign = np.array([fx.mirror(c) for c in names], dtype=float)
    return np.array(names, dtype=object)[codes], sign[codes]


def _mirrored(v: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """``sign * v`` in place (no copy when every row is of the left coil)."""
    if np.any(sign != 1.0):
        v *= sign
    return v


def distinct_angles(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct angles of a sweep (within :data:`ANGLE_TOL_RAD`) and each row's group index.

    Parameters
    ----------
    theta : ndarray
        Angles [rad].

    Returns
    -------
    (ndarray, ndarray)
        The distinct angles [rad], increasing, and each row's index into them.
    """
    theta = np.asarray(theta, dtype=float)
    if theta.size == 0:
        return np.zeros(0), np.zeros(0, dtype=int)
    order = np.argsort(theta, kind="stable")
    ts = theta[order]
    new = np.concatenate([[True], np.diff(ts) > ANGLE_TOL_RAD])
    gid_sorted = np.cumsum(new) - 1
    gid = np.empty_like(gid_sorted)
    gid[order] = gid_sorted
    centres = np.bincount(gid_sorted, weights=ts) / np.bincount(gid_sorted)
    return centres, gid


# --------------------------------------------------------------------------- flux data

@dataclass
class FluxData:
    """Flux-linkage points (theta, i, lambda) of the left coil, ready to fit.

    Attributes
    ----------
    theta_rad : ndarray
        Joint angle in the left coil's frame [rad] (right-coil rows mirrored).
    current_A : ndarray
        Coil current [A], >= 0.
    flux_Wb : ndarray
        Flux linkage [Wb].
    weight : ndarray
        Least-squares weight per point (>= 0).
    coil : ndarray of str
        The coil each row was measured on.
    lines : ndarray of int
        Line of each point in its source file (for error messages and the report).
    source : str
        The file (or a description of the arrays).
    sha256 : str
        SHA-256 of the source file ("" for arrays).
    theta_column : str
        The angle column the data came in (``theta_rad`` or ``theta_deg``).
    """

    theta_rad: np.ndarray
    current_A: np.ndarray
    flux_Wb: np.ndarray
    weight: np.ndarray
    coil: np.ndarray
    lines: np.ndarray
    source: str = "arrays"
    sha256: str = ""
    theta_column: str = "theta_rad"
    meta: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of points."""
        return int(self.theta_rad.size)

    def groups(self) -> tuple[np.ndarray, np.ndarray]:
        """Distinct angles and each point's group (:func:`distinct_angles`), cached."""
        key = hash(np.ascontiguousarray(self.theta_rad).tobytes())
        if self.meta.get("_groups_key") != key:
            self.meta["_groups"] = distinct_angles(self.theta_rad)
            self.meta["_groups_key"] = key
        return self.meta["_groups"]

    @classmethod
    def from_arrays(cls, theta_rad, current_A, flux_Wb, weight=None, coil="left",
                    source: str = "arrays", lines=None) -> FluxData:
        """Points from arrays (angles in the frame of ``coil``), checked like a CSV.

        Parameters
        ----------
        theta_rad, current_A, flux_Wb : array_like
            Joint angle [rad], coil current [A] and flux linkage [Wb] per point.
        weight : array_like, optional
            Weight of each point in the fit (default 1).
        coil : {"left", "right"} or array_like
            The coil each point belongs to.
        source : str
            Named in error messages.
        lines : array_like, optional
            Line number of each point in its file (for error messages).

        Returns
        -------
        FluxData
        """
        theta = np.atleast_1d(np.asarray(theta_rad, dtype=float)).ravel()
        n = theta.size
        cur = np.broadcast_to(np.asarray(current_A, dtype=float), (n,)).copy()
        lam = np.broadcast_to(np.asarray(flux_Wb, dtype=float), (n,)).copy()
        w = np.ones(n) if weight is None else np.broadcast_to(
            np.asarray(weight, dtype=float), (n,)).copy()
        coils = np.broadcast_to(np.asarray(coil, dtype=object), (n,)).copy()
        ln = np.arange(n) + 2 if lines is None else np.asarray(lines, dtype=int)
        for name, v in (("theta_rad", theta), ("current_A", cur), ("flux_Wb", lam),
                        ("weight", w)):
            if not np.all(np.isfinite(v)):
                k = int(np.argmax(~np.isfinite(v)))
                raise DataError(f"{source}: row {ln[k]}, column '{name}': expected a finite "
                                f"number, got {v[k]!r}")
        for name, v in (("current_A", cur), ("weight", w)):
            if np.any(v < 0):
                k = int(np.argmax(v < 0))
                raise DataError(f"{source}: row {ln[k]}, column '{name}': must be >= 0, "
                                f"got {v[k]:g}")
        sign = np.array([fx.mirror(str(c)) for c in coils])
        return cls(sign * theta, cur, lam, w, coils, ln, source)


def read_flux_csv(path: str | Path) -> FluxData:
    """Read and check a flux-linkage CSV (see the module docstring for the columns).

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    FluxData

    Raises
    ------
    DataError
        One line naming the file, row and column of the first problem.

    Examples
    --------
    >>> from identification import read_flux_csv
    >>> from spinectl.io import data_path
    >>> data = read_flux_csv(data_path("sample_flux_fea.csv"))
    >>> data.n, data.theta_column                  # read in degrees, held in radians
    (760, 'theta_deg')
    """
    t = _open(path)
    tcol, tfac = _column(t, "theta")
    icol, ifac = _column(t, "current")
    fcol, ffac = _column(t, "flux")
    has_w = "weight" in t.raw
    t.load([tcol, icol, fcol] + ["weight"] * has_w, ["coil"])
    theta = _numbers(t, tcol, tfac)
    cur = _numbers(t, icol, ifac)
    lam = _numbers(t, fcol, ffac)
    _nonnegative(t, icol, cur, "current")
    if has_w:
        w = _numbers(t, "weight")
        _nonnegative(t, "weight", w, "weight")
        if not np.any(w > 0):
            t.fail("all weights are 0", column="weight")
    else:
        w = np.ones(t.n)
    coils, sign = _coil_sign(t)
    return FluxData(_mirrored(theta, sign), cur, lam, w, coils, t.lines, t.path, t.sha256, tcol,
                    meta={"columns": {"theta": tcol, "current": icol, "flux": fcol}})


def check_fit_size(data: FluxData, degree: int) -> None:
    """Enough points and distinct angles for a fit of ``degree``; else a one-line DataError.

    Parameters
    ----------
    data : FluxData
        The points.
    degree : int
        Polynomial degree of the fit.
    """
    npar = 2 * (degree + 1)
    tcol = data.theta_column
    if degree < 0:
        raise DataError(f"{data.source}: degree must be >= 0, got {degree}")
    angles, _ = data.groups()
    if angles.size < degree + 1:
        raise DataError(
            f"{data.source}: column '{tcol}': {angles.size} distinct angle(s); a degree-{degree} "
            f"fit needs at least {degree + 1}")
    used = int(np.count_nonzero((data.weight > 0) & (data.current_A > 0)))
    if used <= npar:
        lo, hi = int(data.lines.min()), int(data.lines.max())
        raise DataError(
            f"{data.source}: rows {lo}-{hi}, column 'current_A': {used} point(s) with current "
            f"> 0 and weight > 0; a degree-{degree} fit of {npar} coefficients needs at least "
            f"{npar + 1}")


# --------------------------------------------------------------------------- torque data

@dataclass
class TorqueData:
    """Torque points (theta, i, tau) of the left coil (right-coil rows mirrored)."""

    theta_rad: np.ndarray
    current_A: np.ndarray
    torque_Nm: np.ndarray
    coil: np.ndarray
    lines: np.ndarray
    source: str = "arrays"
    sha256: str = ""
    theta_column: str = "theta_rad"

    @property
    def n(self) -> int:
        return int(self.theta_rad.size)


def read_torque_csv(path: str | Path) -> TorqueData:
    """Read and check a torque CSV: ``theta_rad``/``theta_deg``, ``current_A``,
    ``torque_Nm``, optional ``coil``.

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    TorqueData
    """
    t = _open(path)
    tcol, tfac = _column(t, "theta")
    icol, ifac = _column(t, "current")
    qcol, qfac = _column(t, "torque")
    t.load([tcol, icol, qcol], ["coil"])
    theta = _numbers(t, tcol, tfac)
    cur = _numbers(t, icol, ifac)
    tau = _numbers(t, qcol, qfac)
    _nonnegative(t, icol, cur, "current")
    coils, sign = _coil_sign(t)
    # tau_R(theta, i) = -tau_L(-theta, i): both angle and torque flip
    return TorqueData(_mirrored(theta, sign), cur, _mirrored(tau, sign), coils, t.lines, t.path,
                      t.sha256, tcol)


# --------------------------------------------------------------------------- voltage steps

@dataclass
class StepsData:
    """Blocked-rotor voltage-step experiments, one row per sample.

    ``frame`` has the columns ``experiment``, ``t_s``, ``voltage_V``, ``current_A``,
    ``theta_rad`` (left coil's frame), ``coil`` and ``line`` (line in the file).
    """

    frame: pd.DataFrame
    source: str = "arrays"
    sha256: str = ""
    theta_column: str = "theta_rad"

    @property
    def experiments(self) -> list:
        return list(dict.fromkeys(self.frame["experiment"]))


def read_steps_csv(path: str | Path) -> StepsData:
    """Read and check a voltage-step CSV: ``experiment``, ``t_s``, ``voltage_V``,
    ``current_A``, ``theta_rad``/``theta_deg``, optional ``coil``.

    Each experiment must have at least 3 samples, strictly increasing times, a single
    coil and contiguous rows. Currents slightly below 0 (down to 2 % of the peak) are
    accepted as sensor noise around 0 (dropping them would bias the integral of i); a
    more negative current is an error.

    A repeated time stamp within an experiment is an error naming both rows: an
    identical row (the same sample logged twice) as well as a row with other values at
    the same time. Neither is dropped silently: which copy is right, or whether a whole
    block was appended twice, is for the person who logged the data to say.

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    StepsData
    """
    t = _open(path)
    if "experiment" not in t.raw:
        t.fail(f"missing column 'experiment' (columns are {list(t.columns)})")
    tcol, tfac = _column(t, "theta")
    scol, sfac = _column(t, "t")
    vcol, vfac = _column(t, "voltage")
    icol, ifac = _column(t, "current")
    t.load([tcol, scol, vcol, icol], ["experiment", "coil"])
    exp = np.asarray(t.text["experiment"], dtype=object)
    if np.any(exp == ""):
        t.fail("empty experiment label", int(np.argmax(exp == "")), "experiment")
    theta = _numbers(t, tcol, tfac)
    ts = _numbers(t, scol, sfac)
    v = _numbers(t, vcol, vfac)
    cur = _numbers(t, icol, ifac)
    # sensor noise dips slightly below 0 with the coil off and must be kept (dropping or
    # clipping it biases int i dt); a clearly negative current is a sign or wiring error
    floor = -NEGATIVE_NOISE_FRACTION * max(float(np.max(np.abs(cur))), 0.0)
    if np.any(cur < floor):
        k = int(np.argmax(cur < floor))
        t.fail(f"current must be >= 0 (sensor noise down to {floor:.3g} A is accepted), got "
               f"{t.cell(k, icol)}", k, icol)
    coils, sign = _coil_sign(t)
    frame = pd.DataFrame({"experiment": exp, "t_s": ts, "voltage_V": v, "current_A": cur,
                          "theta_rad": _mirrored(theta, sign), "coil": coils, "line": t.lines,
                          "row": np.arange(len(exp))})
    for name, g in frame.groupby("experiment", sort=False):
        k = g["row"].to_numpy()
        if k.size < 3:
            t.fail(f"experiment {name!r} has {k.size} sample(s); at least 3 needed", k[0],
                   "experiment")
        _check_duplicates(t, name, g, scol)
        dt = np.diff(g["t_s"].to_numpy())
        if np.any(dt <= 0):
            j = int(np.argmax(dt <= 0)) + 1
            t.fail(f"experiment {name!r}: times must increase strictly", k[j], scol)
        if g["coil"].nunique() > 1:
            t.fail(f"experiment {name!r} mixes coils", k[0], "coil")
        if np.any(np.diff(k) != 1):
            j = int(np.argmax(np.diff(k) != 1)) + 1
            t.fail(f"experiment {name!r}: its rows must be contiguous", k[j], "experiment")
    return StepsData(frame.drop(columns="row"), t.path, t.sha256, tcol)


def _check_duplicates(t: _Table, name, g: pd.DataFrame, scol: str) -> None:
    """A time stamp that occurs twice in one experiment: a DataError naming the later
    row and the earlier one, saying whether the rows are identical."""
    ts = g["t_s"].to_numpy()
    order = np.argsort(ts, kind="stable")
    same = np.flatnonzero(np.diff(ts[order]) == 0)
    if same.size == 0:
        return
    later = order[same + 1]  # stable sort: the later row of each equal pair
    j = int(np.argmin(later))
    a, b = int(order[same[j]]), int(later[j])
    cols = ["t_s", "voltage_V", "current_A", "theta_rad", "coil"]
    rows = g.iloc[[a, b]][cols]
    k = g["row"].to_numpy()
    first = int(t.lines[k[a]])
    if rows.iloc[0].equals(rows.iloc[1]):
        what = f"duplicate of row {first} (an identical row: the same sample logged twice)"
    else:
        what = (f"the time stamp {float(ts[b]):.9g} s of row {first} again, with other values "
                "(a duplicate time stamp)")
    t.fail(f"experiment {name!r}: {what}; times must increase strictly", k[b], scol)
