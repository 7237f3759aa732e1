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

import hashlib
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from spinectl import flux as fx
from spinectl.errors import DataError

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


@dataclass
class _Table:
    """A CSV read as strings, with the file line number of every data row."""

    path: str
    df: pd.DataFrame
    lines: np.ndarray
    sha256: str

    def where(self, k: int | None = None, column: str | None = None) -> str:
        s = self.path
        if k is not None:
            s += f": row {int(self.lines[k])}"
        if column is not None:
            s += f", column '{column}'" if k is not None else f": column '{column}'"
        return s

    def fail(self, msg: str, k: int | None = None, column: str | None = None):
        raise DataError(f"{self.where(k, column)}: {msg}")


def _read(path: str | Path) -> _Table:
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DataError(f"{path}: is a folder, expected a CSV file") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DataError(f"{path}: not a text CSV file (byte {e.start} is not UTF-8)") from None
    content = [k + 1 for k, ln in enumerate(text.splitlines())
               if ln.strip() and not ln.lstrip().startswith("#")]
    if not content:
        raise DataError(f"{path}: empty file (no header row)")
    try:
        df = pd.read_csv(io.StringIO(text), comment="#", dtype=str, keep_default_na=False,
                         skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise DataError(f"{path}: not a readable CSV ({str(e).strip().splitlines()[0]})") from None
    df.columns = [str(c).strip() for c in df.columns]
    lines = np.asarray(content[1:], dtype=int)
    if lines.size != len(df):  # quoted line breaks: fall back to data-row numbers
        lines = np.arange(len(df)) + 2
    if len(df) == 0:
        raise DataError(f"{path}: no data rows after the header")
    return _Table(str(path), df, lines, hashlib.sha256(raw).hexdigest())


def _column(t: _Table, quantity: str, required: bool = True) -> tuple[str, float] | None:
    """Find the column of ``quantity`` (e.g. ``theta`` -> ``theta_deg``) and its SI factor."""
    units = UNITS[quantity]
    cands = [c for c in t.df.columns if c == quantity or c.startswith(quantity + "_")]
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
        t.fail(f"missing column {expected} (columns are {list(t.df.columns)})")
    return None


def _numbers(t: _Table, col: str, factor: float = 1.0, finite: bool = True) -> np.ndarray:
    """Column as floats; a non-numeric, empty, NaN or infinite cell names its row."""
    s = t.df[col].astype(str).str.strip()
    v = pd.to_numeric(s, errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(v) if finite else np.isnan(v)
    if bad.any():
        k = int(np.argmax(bad))
        cell = s.iloc[k]
        if cell == "":
            msg = "empty cell, expected a number"
        elif np.isnan(v[k]) and cell.lower() in ("nan", "na", "n/a", "null", "none"):
            msg = f"expected a number, got {cell!r} (missing value)"
        elif np.isnan(v[k]):
            msg = f"expected a number, got {cell!r}"
        else:
            msg = f"expected a finite number, got {cell!r}"
        t.fail(msg, k, col)
    return v * factor


def _nonnegative(t: _Table, col: str, v: np.ndarray, what: str) -> None:
    if np.any(v < 0):
        k = int(np.argmax(v < 0))
        t.fail(f"{what} must be >= 0, got {t.df[col].iloc[k].strip()}", k, col)


def _coil_sign(t: _Table) -> tuple[np.ndarray, np.ndarray]:
    """Coil names and mirror signs per row (default: all left)."""
    n = len(t.df)
    if "coil" not in t.df.columns:
        return np.full(n, "left", dtype=object), np.ones(n)
    names = t.df["coil"].astype(str).str.strip().str.lower().to_numpy(dtype=object)
    alias = {"1": "left", "l": "left", "coil1": "left", "2": "right", "r": "right",
             "coil2": "right"}
    names = np.array([alias.get(c, c) for c in names], dtype=object)
    bad = ~np.isin(names, fx.COILS)
    if bad.any():
        k = int(np.argmax(bad))
        t.fail(f"expected 'left' or 'right', got {t.df['coil'].iloc[k]!r}", k, "coil")
    return names, np.array([fx.mirror(c) for c in names])


def distinct_angles(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct angles of a sweep (within :data:`ANGLE_TOL_RAD`) and each row's group.

    Parameters
    ----------
    theta : array_like
        Angles [rad].

    Returns
    -------
    angles : numpy.ndarray
        The distinct angles [rad], increasing.
    group : numpy.ndarray
        Index into ``angles`` of every row.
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
        """Distinct angles and each point's group, cached.

        Returns
        -------
        angles, group : numpy.ndarray
            As :func:`distinct_angles`.
        """
        key = hash(np.ascontiguousarray(self.theta_rad).tobytes())
        if self.meta.get("_groups_key") != key:
            self.meta["_groups"] = distinct_angles(self.theta_rad)
            self.meta["_groups_key"] = key
        return self.meta["_groups"]

    @classmethod
    def from_arrays(cls, theta_rad, current_A, flux_Wb, weight=None, coil="left",
                    source: str = "arrays", lines=None) -> FluxData:
        """Points from arrays, checked like a CSV.

        Parameters
        ----------
        theta_rad : array_like
            Joint angles [rad] in the frame of ``coil``.
        current_A, flux_Wb : array_like
            Coil currents [A] and flux linkages [Wb] (broadcast to the angles).
        weight : array_like, optional
            Point weights (default 1).
        coil : {"left", "right"} or array_like
            The measured coil per point.
        source : str
            Name used in errors.
        lines : array_like, optional
            Row numbers used in errors (default 2, 3, ...).

        Returns
        -------
        FluxData

        Raises
        ------
        DataError
            A non-finite value or a negative current or weight.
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
    """
    t = _read(path)
    tcol, tfac = _column(t, "theta")
    icol, ifac = _column(t, "current")
    fcol, ffac = _column(t, "flux")
    theta = _numbers(t, tcol, tfac)
    cur = _numbers(t, icol, ifac)
    lam = _numbers(t, fcol, ffac)
    _nonnegative(t, icol, cur, "current")
    if "weight" in t.df.columns:
        w = _numbers(t, "weight")
        _nonnegative(t, "weight", w, "weight")
        if not np.any(w > 0):
            t.fail("all weights are 0", column="weight")
    else:
        w = np.ones(len(t.df))
    coils, sign = _coil_sign(t)
    return FluxData(sign * theta, cur, lam, w, coils, t.lines, t.path, t.sha256, tcol,
                    meta={"columns": {"theta": tcol, "current": icol, "flux": fcol}})


def check_fit_size(data: FluxData, degree: int) -> None:
    """Check that the data hold enough points and distinct angles for a fit.

    Parameters
    ----------
    data : FluxData
    degree : int
        Polynomial degree of the fit.

    Raises
    ------
    DataError
        One line naming the file and column.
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
        """Number of points."""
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
        Angles and torques in the left coil's frame.
    """
    t = _read(path)
    tcol, tfac = _column(t, "theta")
    icol, ifac = _column(t, "current")
    qcol, qfac = _column(t, "torque")
    theta = _numbers(t, tcol, tfac)
    cur = _numbers(t, icol, ifac)
    tau = _numbers(t, qcol, qfac)
    _nonnegative(t, icol, cur, "current")
    coils, sign = _coil_sign(t)
    # tau_R(theta, i) = -tau_L(-theta, i): both angle and torque flip
    return TorqueData(sign * theta, cur, sign * tau, coils, t.lines, t.path, t.sha256, tcol)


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
        """The experiment labels in file order."""
        return list(dict.fromkeys(self.frame["experiment"]))


def read_steps_csv(path: str | Path) -> StepsData:
    """Read and check a voltage-step CSV: ``experiment``, ``t_s``, ``voltage_V``,
    ``current_A``, ``theta_rad``/``theta_deg``, optional ``coil``.

    Each experiment must have at least 3 samples, strictly increasing times and a
    single coil. Currents slightly below 0 (down to 2 % of the peak) are accepted as
    sensor noise around 0 (dropping them would bias the integral of i); a more
    negative current is an error.

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    StepsData
    """
    t = _read(path)
    if "experiment" not in t.df.columns:
        t.fail(f"missing column 'experiment' (columns are {list(t.df.columns)})")
    tcol, tfac = _column(t, "theta")
    scol, sfac = _column(t, "t")
    vcol, vfac = _column(t, "voltage")
    icol, ifac = _column(t, "current")
    exp = t.df["experiment"].astype(str).str.strip().to_numpy(dtype=object)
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
               f"{t.df[icol].iloc[k].strip()}", k, icol)
    coils, sign = _coil_sign(t)
    frame = pd.DataFrame({"experiment": exp, "t_s": ts, "voltage_V": v, "current_A": cur,
                          "theta_rad": sign * theta, "coil": coils, "line": t.lines,
                          "row": np.arange(len(exp))})
    for name, g in frame.groupby("experiment", sort=False):
        k = g["row"].to_numpy()
        if k.size < 3:
            t.fail(f"experiment {name!r} has {k.size} sample(s); at least 3 needed", k[0],
                   "experiment")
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
