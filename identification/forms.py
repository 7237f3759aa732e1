"""Which model form describes a flux map: the Fröhlich form (eq 16) or the flux map.

:func:`compare_forms` fits both forms to the same grid of (theta, i, lambda) points and
reports, for each,

* the **held-out** relative flux error: leave one interior angle out (refit on the rest,
  predict the left-out angle at every current), then leave one interior current out the
  same way; the maximum and rms of |lambda_model / lambda_data - 1| over every held-out
  point (angles and currents at the grid's ends cannot be held out: that would be
  extrapolation);
* the torque at 1 A of the form fitted to all points (eq 19 for Fröhlich, dW'/dtheta for
  the flux map) against the data's ``torque_Nm`` at 1 A, where the CSV has that column;
  relative to the data's torque at each angle, and relative to the largest |torque| at
  1 A (for angles where the torque crosses zero);
* the coupling the data show: ``flux_other_Wb / flux_Wb`` (the undriven coil's linked
  flux over the driven coil's) at 1 A per angle, where the CSV has it. spinectl's
  model (eq 16 per coil) assumes it is zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from spinectl import flux as fx
from spinectl.errors import DataError
from spinectl.fluxmap import FluxMap
from spinectl.io import open_table

from .data import FluxData, read_flux_csv
from .fit import fit_flux

FORMS = ("froehlich", "fluxmap")
#: Relative held-out flux error below which a form "describes the data".
DESCRIBES_REL = 0.02
#: Relative torque error at 1 A below which a form's torque "matches the data".
TORQUE_REL = 0.03


@dataclass
class FormScore:
    """Held-out and torque figures of one model form on one data set."""

    form: str
    heldout_max_rel: float
    heldout_rms_rel: float
    worst_theta_rad: float
    worst_current_A: float
    torque_max_rel: float | None = None
    torque_max_rel_of_peak: float | None = None
    torque_worst_theta_rad: float | None = None

    @property
    def describes(self) -> bool:
        ok = self.heldout_max_rel <= DESCRIBES_REL
        if self.torque_max_rel_of_peak is not None:
            ok = ok and self.torque_max_rel_of_peak <= TORQUE_REL
        return ok


@dataclass
class FormComparison:
    """Both forms' scores and the coupling the data show."""

    source: str
    scores: dict[str, FormScore]
    coupling: pd.DataFrame | None = None
    folds: int = 0
    fluxmap: FluxMap | None = field(default=None, repr=False)

    def verdict(self) -> str:
        """One sentence: which forms describe the data (held-out flux error and, with torque
        data, the torque at 1 A within their limits) and which has the smaller error.

        Returns
        -------
        str
        """
        good = [f for f in FORMS if self.scores[f].describes]
        best = min(FORMS, key=lambda f: self.scores[f].heldout_max_rel)
        if good:
            return (f"{' and '.join(good)} describe{'s' if len(good) == 1 else ''} the data "
                    f"(held-out flux error <= {DESCRIBES_REL:.0%}"
                    + (f", torque at 1 A within {TORQUE_REL:.0%}" if self._has_torque() else "")
                    + f"); the smaller held-out error is {best}'s")
        return (f"neither form describes the data within {DESCRIBES_REL:.0%}; {best} comes "
                "closest")

    def _has_torque(self) -> bool:
        return any(s.torque_max_rel is not None for s in self.scores.values())

    def __str__(self):
        lines = [f"model forms on {self.source} ({self.folds} held-out folds: each interior "
                 "angle, then each interior current, left out and predicted)",
                 f"  {'form':<10} {'held-out flux error':>26} {'worst at':>22}"
                 f" {'torque at 1 A':>30}"]
        for f in FORMS:
            s = self.scores[f]
            tq = ("-" if s.torque_max_rel is None else
                  f"max {s.torque_max_rel:6.1%} ({s.torque_max_rel_of_peak:5.1%} of peak)")
            lines.append(f"  {f:<10} max {s.heldout_max_rel:7.2%}, rms {s.heldout_rms_rel:6.2%}"
                         f"   {np.degrees(s.worst_theta_rad):6.2f} deg, "
                         f"{s.worst_current_A:4.2f} A   {tq:>30}")
        lines.append("  " + self.verdict())
        if self.coupling is not None and len(self.coupling):
            c = self.coupling
            lines.append("  coupling of the coils (flux_other_Wb / flux_Wb at "
                         f"{c['current_A'].iloc[0]:g} A): "
                         + ", ".join(f"{np.degrees(t):+.2f} deg {r:.0%}"
                                     for t, r in zip(c["theta_rad"], c["ratio"], strict=True)))
            mx = float(np.max(np.abs(c["ratio"])))
            if mx > 0.03:
                lines.append(f"  the undriven coil links up to {mx:.0%} of the driven coil's "
                             "flux; spinectl's model (eq 16 per coil) neglects this mutual "
                             "coupling")
        return "\n".join(lines)


def _subset(data: FluxData, keep: np.ndarray) -> FluxData:
    return FluxData.from_arrays(data.theta_rad[keep], data.current_A[keep], data.flux_Wb[keep],
                                source=data.source)


def _predict(form: str, train: FluxData, tq, theta, current, degree: int):
    if form == "froehlich":
        c = fit_flux(train, degree=degree).coeffs
        return fx.flux_linkage(theta, current, c, check="off")
    return FluxMap.from_data(train, tq).flux_linkage(theta, current)


def _torque_at(form: str, data: FluxData, tq, theta, degree: int, current: float = 1.0):
    if form == "froehlich":
        return fx.torque(theta, current, fit_flux(data, degree=degree).coeffs, check="off")
    return FluxMap.from_data(data, tq).torque(theta, current)


def compare_forms(path: str | Path, degree: int = 2) -> FormComparison:
    """Fit both forms to a flux CSV on a full grid and score them (see the module
    docstring). Raises :class:`DataError` when the data are not a grid of at least
    5 angles x 4 currents > 0 (the held-out folds leave out each inner angle).

    Parameters
    ----------
    path : str or pathlib.Path
        The flux CSV (angle, current [A], flux [Wb]; optionally torque [N m]).
    degree : int
        Polynomial degree of alpha and beta of the Froehlich form (eq 16).

    Returns
    -------
    FormComparison
    """
    data = read_flux_csv(path)
    angles, gid = data.groups()
    cur = data.current_A
    levels = np.unique(np.round(cur[cur > 0], 12))
    if angles.size < 5 or levels.size < 4:
        raise DataError(f"{data.source}: comparing the forms needs a grid of at least 5 angles "
                        f"and 4 currents > 0, got {angles.size} x {levels.size}")
    FluxMap.from_data(data)  # refuses a data set that is not a full grid
    t = open_table(path)
    cols = [c for c in ("theta_rad", "current_A", "flux_Wb", "torque_Nm", "flux_other_Wb")
            if c in t.columns]
    df = t.load(cols, finite=True).frame()
    tq = None
    if "torque_Nm" in df.columns and len(df) == data.n and np.all(data.coil == "left"):
        tq = df["torque_Nm"].to_numpy(float)  # row k of the file is point k of the data
    folds = [gid != k for k in range(1, angles.size - 1)]
    folds += [~np.isclose(cur, c) for c in levels[:-1]]
    scores = {}
    for form in FORMS:
        errs, where = [], []
        for keep in folds:
            out = ~keep & (cur > 0)
            pred = _predict(form, _subset(data, keep), None if tq is None else tq[keep],
                            data.theta_rad[out], cur[out], degree)
            errs.append(np.abs(pred / data.flux_Wb[out] - 1))
            where.append(np.flatnonzero(out))
        e, w = np.concatenate(errs), np.concatenate(where)
        k = int(np.argmax(e))
        scores[form] = FormScore(form, float(e.max()), float(np.sqrt(np.mean(e**2))),
                                 float(data.theta_rad[w[k]]), float(cur[w[k]]))
    if tq is not None and np.any(np.isclose(df["current_A"], 1.0)):
        at1 = df[np.isclose(df["current_A"], 1.0)].sort_values("theta_rad")
        th1, tq1 = at1["theta_rad"].to_numpy(float), at1["torque_Nm"].to_numpy(float)
        peak = float(np.max(np.abs(tq1)))
        for form in FORMS:
            model = np.asarray(_torque_at(form, data, tq, th1, degree))
            rel = np.abs(model / tq1 - 1)
            s = scores[form]
            s.torque_max_rel = float(rel.max())
            s.torque_max_rel_of_peak = float(np.max(np.abs(model - tq1)) / peak)
            s.torque_worst_theta_rad = float(th1[int(np.argmax(rel))])
    coupling = None
    if "flux_other_Wb" in df.columns:
        c0 = 1.0 if np.any(np.isclose(df["current_A"], 1.0)) else float(levels[0])
        sel = df[np.isclose(df["current_A"], c0)].sort_values("theta_rad")
        coupling = pd.DataFrame({"theta_rad": sel["theta_rad"].to_numpy(float),
                                 "current_A": c0,
                                 "ratio": (sel["flux_other_Wb"] / sel["flux_Wb"]).to_numpy()})
    return FormComparison(data.source, scores, coupling, len(folds),
                          FluxMap.from_data(data, tq))
