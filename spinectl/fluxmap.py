"""A flux-map model of one coil beside the Fröhlich form (eq 16): a smooth co-energy surface.

Where eq 16 does not describe a field solution (the FEA map of the P1 geometry, near
the stop), the coil is described by its data instead: the co-energy W'(theta, i) on
the data's (angle x current) grid, interpolated by a tensor-product cubic B-spline
(CasADi ``interpolant``, "bspline"). Every other quantity is a derivative of that one
surface, as in :mod:`spinectl.flux`:

    lambda = dW'/di,  dlambda/di = d2W'/di2,  dlambda/dtheta = d2W'/di dtheta,
    tau = dW'/dtheta (eq 19)

so flux and torque are consistent (the coil stores and returns the same energy). The
grid values of W' come from the data's flux linkage: per angle, lambda(i) through
(0, 0) and the data points by a monotone cubic (PCHIP), integrated exactly (eq 18,
W' = int_0^i lambda di); where the data carry the torque as well (an FEA map), W' is
interpolated in theta through its values and its derivative tau (cubic Hermite) first.

:meth:`FluxMap.coil_function` and :meth:`FluxMap.current_function` have the inputs and
outputs of :func:`spinectl.flux.coil_function` and :func:`spinectl.flux.current_function`
without the alpha, beta inputs (the map is built into the Function). The map is of the
left coil; the right coil is its mirror, as in :mod:`spinectl.flux`.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.interpolate import CubicHermiteSpline, PchipInterpolator

from . import io
from .errors import ConfigError, DataError
from .flux import mirror

#: Newton steps of the current inverse i(lambda, theta) after its tabulated start.
INVERSE_ITERATIONS = 2
#: Angles of the tabulated inverse per angle of the map, and its flux fractions.
INVERSE_ANGLES = 4
INVERSE_FRACTIONS = 41
#: At most this many angles in the tabulated inverse (it is only Newton's start).
INVERSE_MAX_ANGLES = 129
#: The plant's coil table (:meth:`FluxMap.state_function`): angles per cell of the map (at
#: most :data:`STATE_MAX_ANGLES`), flux fractions, and the exponent of their spacing,
#: s -> 1 - (1 - s)^p, denser towards the flux at the largest current, where saturation
#: bends i(lambda) most.
STATE_CELL_ANGLES = 16
STATE_MAX_ANGLES = 161
STATE_FRACTIONS = 121
STATE_SPACING = 1.5
#: Degree of the table's B-spline in angle and flux fraction: quadratic is as accurate on
#: that fine grid as cubic (C1: continuous Jacobians), and costs 30 % less to evaluate.
STATE_DEGREE = 2
#: Degree of the Chebyshev polynomial in the angle that normalises the table's flux (a
#: polynomial costs far less than a spline in a model's expressions).
STATE_END_DEGREE = 8


@dataclass(frozen=True)
class FluxMap:
    """Co-energy of the left coil on an (angle x current) grid.

    Parameters
    ----------
    theta_rad : tuple of float
        Increasing joint angles [rad] (at least 4 for a cubic spline).
    current_A : tuple of float
        Increasing currents [A], starting at 0 (at least 4).
    coenergy_J : tuple of tuple of float
        W'(theta_k, i_j) [J], one row per angle.
    source : str
    """

    theta_rad: tuple
    current_A: tuple
    coenergy_J: tuple
    source: str = ""
    stats: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        th = np.asarray(self.theta_rad, float)
        cur = np.asarray(self.current_A, float)
        w = np.asarray(self.coenergy_J, float)
        what = f"flux map {self.source}".strip()
        if th.ndim != 1 or cur.ndim != 1 or th.size < 4 or cur.size < 4:
            raise DataError(f"{what}: needs at least 4 angles and 4 currents (a cubic spline)")
        if np.any(np.diff(th) <= 0) or np.any(np.diff(cur) <= 0) or cur[0] != 0:
            raise DataError(f"{what}: angles and currents must increase, currents from 0 A")
        if w.shape != (th.size, cur.size) or not np.all(np.isfinite(w)):
            raise DataError(f"{what}: coenergy_J must be finite, {th.size} x {cur.size}")
        object.__setattr__(self, "theta_rad", tuple(map(float, th)))
        object.__setattr__(self, "current_A", tuple(map(float, cur)))
        object.__setattr__(self, "coenergy_J", tuple(tuple(map(float, r)) for r in w))

    @property
    def theta_range_rad(self) -> tuple[float, float]:
        return self.theta_rad[0], self.theta_rad[-1]

    @property
    def current_valid_A(self) -> float:
        return self.current_A[-1]

    @classmethod
    def from_grid(cls, theta_rad, current_A, flux_Wb, torque_Nm=None, source: str = "",
                  subdivide: int = 32) -> FluxMap:
        """From flux linkage on a grid: ``flux_Wb[k, j]`` at ``theta_rad[k]``,
        ``current_A[j]`` (> 0; the point (0, 0) is added). W' per angle by eq 18.

        With ``torque_Nm`` on the same grid (FEA gives it: tau = dW'/dtheta, eq 19), W' is
        also interpolated in theta by cubic Hermite pieces through the values *and* their
        theta-derivatives (in 1 / W', which follows the gap about linearly, as a magnetic
        circuit's reluctance does), on a grid ``subdivide`` times finer in theta, so that the map's
        torque follows the data's between and at the angles (the torque grows steeply
        toward the stop, which W' values alone resolve poorly).

        Parameters
        ----------
        theta_rad : array_like
            Increasing joint angles [rad], one per row of ``flux_Wb``.
        current_A : array_like
            Increasing currents [A], one per column; a leading 0 A column is added when the
            first current is > 0.
        flux_Wb : array_like
            Flux linkage [Wb] of the left coil, shape (angles, currents).
        torque_Nm : array_like, optional
            Torque [N m] on the same grid; when given (and ``subdivide`` > 1), W' is refined in
            theta with it as described above.
        source : str
            Where the data come from (kept in the map and its file).
        subdivide : int
            Number of sub-intervals per data angle interval of the refined theta grid.

        Returns
        -------
        FluxMap
        """
        th = np.asarray(theta_rad, float)
        cur = np.asarray(current_A, float)
        lam = np.asarray(flux_Wb, float)
        tq = None if torque_Nm is None else np.asarray(torque_Nm, float)
        if cur[0] > 0:
            cur = np.concatenate([[0.0], cur])
            lam = np.column_stack([np.zeros(th.size), lam])
            if tq is not None:
                tq = np.column_stack([np.zeros(th.size), tq])
        w = np.empty_like(lam)
        for k in range(th.size):
            w[k] = PchipInterpolator(cur, lam[k]).antiderivative()(cur)  # eq 18
        if tq is not None and subdivide > 1:
            fine = np.concatenate([np.linspace(th[k], th[k + 1], subdivide + 1)[:-1]
                                   for k in range(th.size - 1)] + [th[-1:]])
            cols = [np.zeros(fine.size)]  # W' = 0 at i = 0
            for j in range(1, cur.size):  # in 1 / W', about the magnetic circuit's
                # reluctance, which grows about linearly with the gap (W' itself grows
                # steeply toward a stop): d(1/W')/dtheta = -tau / W'^2
                hs = CubicHermiteSpline(th, 1.0 / w[:, j], -tq[:, j] / w[:, j] ** 2)
                cols.append(1.0 / hs(fine))
            w = np.column_stack(cols)
            th = fine
        return cls(tuple(th), tuple(cur), tuple(map(tuple, w)), source=source)

    @classmethod
    def from_data(cls, data, torque_Nm=None, source: str | None = None) -> FluxMap:
        """From :class:`identification.data.FluxData` on a full (angle x current) grid;
        ``torque_Nm`` (one per point, optional) as in :meth:`from_grid`.

        Parameters
        ----------
        data : identification.data.FluxData
            Flux-linkage measurements (or FEA results) with the same currents at every angle.
        torque_Nm : array_like, optional
            Torque [N m], one value per data point, in the order of ``data``.
        source : str, optional
            Source text of the map; by default "flux map of <data source>".

        Returns
        -------
        FluxMap

        Raises
        ------
        DataError
            When the currents differ between angles (not a full grid).
        """
        angles, gid = data.groups()
        cur_sets = [np.unique(np.round(data.current_A[gid == k], 12)) for k in range(angles.size)]
        cur = cur_sets[0]
        if any(c.size != cur.size or np.any(c != cur) for c in cur_sets):
            raise DataError(f"{data.source}: the flux-map model needs the same currents at every "
                            "angle (a full angle x current grid)")
        lam = np.full((angles.size, cur.size), np.nan)
        tq = None if torque_Nm is None else np.full((angles.size, cur.size), np.nan)
        for k in range(angles.size):
            sel = gid == k
            j = np.searchsorted(cur, np.round(data.current_A[sel], 12))
            lam[k, j] = data.flux_Wb[sel]
            if tq is not None:
                tq[k, j] = np.asarray(torque_Nm, float)[sel]
        keep = cur > 0
        return cls.from_grid(angles, cur[keep], lam[:, keep],
                             None if tq is None else tq[:, keep],
                             source=source or f"flux map of {data.source}")

    # ------------------------------------------------------------ CasADi
    def _interp(self) -> ca.Function:
        return _interpolant(self.theta_rad, self.current_A, self.coenergy_J)

    def coil_function(self) -> ca.Function:
        """CasADi Function ``(theta, i) -> (flux, dflux_di, dflux_dtheta, coenergy, torque)``
        of the left coil, the outputs of :func:`spinectl.flux.coil_function`."""
        return _coil_function(self.theta_rad, self.current_A, self.coenergy_J)

    def current_function(self) -> ca.Function:
        """CasADi Function ``(flux, theta) -> i``: the inverse of the flux map.

        A tabulated inverse gives the start: i(theta, lambda / lambda_end(theta)) as a
        cubic B-spline on a grid of angles (:data:`INVERSE_ANGLES` times the map's) and of
        flux fractions of the flux at the map's largest current, inverted from the map
        itself; then :data:`INVERSE_ITERATIONS` Newton steps on the map (kept at i >= 0,
        the last one not: at the root its derivative is 1 / (dflux/di)) make it the
        map's inverse to rounding. Far cheaper in a model's expressions than Newton's
        method from a secant start (what the NMPC's sensitivities are built from).
        """
        coil = self.coil_function()
        inv, lam_end = _inverse(self.theta_rad, self.current_A, self.coenergy_J)
        lam = ca.SX.sym("flux")
        th = ca.SX.sym("theta")
        lam0 = coil(th, 0.0)[0]  # 0 up to rounding (the map is odd in i)
        i = inv(ca.vertcat(th, lam / lam_end(th)))
        for k in range(INVERSE_ITERATIONS):
            f, g = coil(th, i)[:2]
            i = i - (f - lam0 - lam) / g
            if k < INVERSE_ITERATIONS - 1:
                i = ca.fmax(i, 0.0)
        return ca.Function("coil_current", [lam, th], [i], ["flux", "theta"], ["i"])

    def state_function(self) -> ca.Function:
        """CasADi Function ``(flux, theta) -> (i, torque)`` of the left coil: what a plant
        model needs of a coil at its flux state, in one table.

        Current and torque are tabulated on a fine grid of angles and of fractions of
        the flux at the map's largest current (:data:`STATE_CELL_ANGLES`,
        :data:`STATE_FRACTIONS`, :data:`STATE_SPACING`; the flux is normalised by
        :meth:`flux_end_function`) from :meth:`current_function` and
        :meth:`coil_function`, and interpolated by one B-spline (of degree
        :data:`STATE_DEGREE`) with two outputs,
        i / flux and torque / flux^2 (smooth down to no flux). The current is 0 at no
        flux and at negative flux (freewheeling diode); past the largest current the
        table extends at its last ratios. On the P1 FEA map it is within 2.3e-4 A of the
        map's inverse below 4.9 A and within 2.2e-4 of the largest torque of the map's
        torque. Compiled, it costs about 2x eq 16's closed-form inverse and torque, where
        the inverse's Newton steps and the torque after them cost about 9x
        (``benchmarks/bench_fea.py``).
        """
        return _state_table(self.theta_rad, self.current_A, self.coenergy_J)[0]

    def flux_end_function(self) -> ca.Function:
        """CasADi Function ``theta -> flux`` [Wb]: the flux that normalises
        :meth:`state_function`'s table, a polynomial in the angle just below the left
        coil's flux at the map's largest current (within about 1e-3 of it): the flux
        guard of a plant model."""
        return _state_table(self.theta_rad, self.current_A, self.coenergy_J)[1]

    def coil_symbolic(self, theta, i, coil: str = "left"):
        """Symbolic flux, dflux/di, dflux/dtheta, co-energy and torque of one coil, as
        :func:`spinectl.flux.coil_symbolic` (the right coil mirrored, its theta-derivatives
        with the mirror's sign).

        Parameters
        ----------
        theta : casadi.SX or casadi.MX or float
            Joint angle [rad].
        i : casadi.SX or casadi.MX or float
            Coil current [A].
        coil : {"left", "right"}
            Which coil.

        Returns
        -------
        tuple of casadi expressions
            Flux [Wb], dflux/di [H], dflux/dtheta [Wb/rad], co-energy [J], torque [N m].
        """
        sgn = mirror(coil)
        lam, li, lth, w, tau = self.coil_function()(sgn * theta, i)
        return lam, li, sgn * lth, w, sgn * tau

    # ------------------------------------------------------------ numpy
    def evaluate(self, theta, current, coil: str = "left"):
        """flux [Wb], dflux/di [H], dflux/dtheta [Wb/rad], co-energy [J], torque [N m] as
        numpy arrays (broadcast), the right coil mirrored (lambda_R(theta) = lambda_L(-theta)).

        Parameters
        ----------
        theta : float or array_like
            Joint angle [rad] of the module carrying the coil.
        current : float or array_like
            Coil current [A]; broadcast against ``theta``.
        coil : {"left", "right"}
            Which coil; the right coil is the mirror of the left one.

        Returns
        -------
        list of numpy.ndarray
            The five quantities above, each of the broadcast shape.
        """
        s = mirror(coil)
        theta, current = np.broadcast_arrays(np.asarray(theta, float),
                                             np.asarray(current, float))
        f = self.coil_function().map(max(theta.size, 1))
        out = [np.asarray(v).reshape(theta.shape)
               for v in f(s * theta.ravel()[None, :], current.ravel()[None, :])]
        out[2] = s * out[2]
        out[4] = s * out[4]
        return out

    def flux_linkage(self, theta, current, coil="left"):
        """Flux linkage lambda = dW'/di [Wb] of one coil from the map.

        Parameters
        ----------
        theta : float or array_like
            Joint angle [rad] of the module carrying the coil.
        current : float or array_like
            Coil current [A]; broadcast against ``theta``.
        coil : {"left", "right"}
            Which coil; the right coil is the mirror of the left one.

        Returns
        -------
        numpy.ndarray
            Flux linkage [Wb], of the broadcast shape.
        """
        return self.evaluate(theta, current, coil)[0]

    def torque(self, theta, current, coil="left"):
        """Torque tau = dW'/dtheta [N m] of one coil from the map (eq 19).

        Parameters
        ----------
        theta : float or array_like
            Joint angle [rad] of the module carrying the coil.
        current : float or array_like
            Coil current [A]; broadcast against ``theta``.
        coil : {"left", "right"}
            Which coil; the right coil is the mirror of the left one.

        Returns
        -------
        numpy.ndarray
            Torque [N m], of the broadcast shape.
        """
        return self.evaluate(theta, current, coil)[4]

    def monotone(self, points: int = 60) -> bool:
        """dlambda/di > 0 on a fine grid over the map (lambda increases with i).

        Parameters
        ----------
        points : int
            Number of grid points along each of the angle and current ranges.

        Returns
        -------
        bool
        """
        th = np.linspace(*self.theta_range_rad, points)
        cur = np.linspace(0.0, self.current_A[-1], points)
        tt, cc = np.meshgrid(th, cur, indexing="ij")
        return bool(np.all(self.evaluate(tt, cc)[1] > 0))

    # ------------------------------------------------------------ files
    def to_toml(self) -> str:
        """The flux-map file: ``[fluxmap]`` with the grid, W' per angle and the source."""
        lines = ["# Flux-map model of the left coil (spinectl.fluxmap): co-energy W'(theta, i)",
                 "# [J] on the grid below, tensor-product cubic B-spline; lambda = dW'/di,",
                 "# tau = dW'/dtheta. SI units and radians.", "", "[fluxmap]",
                 f"source = {json.dumps(self.source)}",
                 "theta_rad = [" + ", ".join(repr(t) for t in self.theta_rad) + "]",
                 "current_A = [" + ", ".join(repr(c) for c in self.current_A) + "]",
                 "coenergy_J = ["]
        lines += ["  [" + ", ".join(repr(v) for v in row) + "]," for row in self.coenergy_J]
        lines.append("]")
        if self.stats:
            lines += ["", "[fluxmap.stats]"]
            lines += [f"{k} = {json.dumps(v) if isinstance(v, str) else repr(float(v))}"
                      for k, v in self.stats.items()]
        return "\n".join(lines) + "\n"

    @classmethod
    def from_toml(cls, path: str | Path) -> FluxMap:
        """Read a flux-map file written by :meth:`to_toml`.

        Parameters
        ----------
        path : str or pathlib.Path
            The TOML file with a ``[fluxmap]`` table (``theta_rad``, ``current_A``,
            ``coenergy_J``, optional ``source``).

        Returns
        -------
        FluxMap

        Raises
        ------
        ConfigError
            When the table or one of its keys is missing.
        """
        doc = io.read_toml(path, "flux-map file")
        tab = doc.get("fluxmap")
        if not isinstance(tab, dict):
            raise ConfigError(f"{path}: missing table [fluxmap]")
        try:
            return cls(tab["theta_rad"], tab["current_A"], tab["coenergy_J"],
                       source=str(tab.get("source", path)))
        except KeyError as e:
            raise ConfigError(f"{path}: [fluxmap] missing key {e}") from None


@functools.lru_cache(maxsize=16)
def _interpolant(theta, current, coenergy) -> ca.Function:
    # the co-energy is even in the current (the flux odd): the spline is fitted to the
    # grid mirrored to negative currents, so that lambda = dW'/di is 0 at i = 0 exactly
    w = np.asarray(coenergy, float)
    cur = np.asarray(current, float)
    cur = np.r_[-cur[:0:-1], cur]
    w = np.hstack([w[:, :0:-1], w])
    values = w.ravel(order="F")  # first index (theta) fastest
    return ca.interpolant("coenergy_map", "bspline", [list(theta), list(cur)], values)


@functools.lru_cache(maxsize=16)
def _inverse(theta, current, coenergy):
    """(i(theta, lambda / lambda_end(theta)), lambda_end(theta)) as B-splines: the start of
    :meth:`FluxMap.current_function`."""
    coil = _coil_function(theta, current, coenergy)
    th = np.linspace(theta[0], theta[-1], min(INVERSE_ANGLES * (len(theta) - 1) + 1,
                                              INVERSE_MAX_ANGLES))
    fine = np.linspace(0.0, current[-1], 200)
    f = coil.map(th.size * fine.size)
    tt, ii = np.meshgrid(th, fine, indexing="ij")
    lam = np.asarray(f(tt.ravel()[None, :], ii.ravel()[None, :])[0]).reshape(tt.shape)
    lam = lam - lam[:, :1]
    end = lam[:, -1]
    nu = np.linspace(0.0, 1.0, INVERSE_FRACTIONS)
    cur = np.array([np.interp(nu * end[k], lam[k], fine) for k in range(th.size)])
    inv = ca.interpolant("current_map", "bspline", [list(th), list(nu)], cur.ravel(order="F"))
    lam_end = ca.interpolant("flux_end", "bspline", [list(th)], list(end))
    x = ca.SX.sym("x", 2)
    # held at the grid's edges (a hair inside, as the map)
    eps = 1e-9 * (th[-1] - th[0])
    xin = ca.vertcat(ca.fmin(ca.fmax(x[0], th[0] + eps), th[-1] - eps),
                     ca.fmin(ca.fmax(x[1], 0.0), 1.0))
    t1 = ca.SX.sym("t")
    t_in = ca.fmin(ca.fmax(t1, th[0] + eps), th[-1] - eps)
    return (ca.Function("current_map_in", [x], [inv(xin)]),
            ca.Function("flux_end_in", [t1], [lam_end(t_in)]))


@functools.lru_cache(maxsize=16)
def _state_table(theta, current, coenergy):
    """(i, torque)(flux, theta) and flux_end(theta) as B-splines: see
    :meth:`FluxMap.state_function`.

    Tabulated as i = lambda q(theta, nu) and tau = lambda^2 r(theta, nu), with
    nu = lambda / lambda_end(theta): q and r are smooth down to no flux, where they are
    1 / L and L' / (2 L^2) of the coil's inductance L(theta) = dlambda/di at i = 0
    (W' = L i^2 / 2 there), so current and torque are exactly 0 at no flux and keep their
    relative accuracy at small currents. Past the largest current the table extends at
    its last q and r."""
    fmap = FluxMap(theta, current, coenergy)
    coil, inverse = fmap.coil_function(), fmap.current_function()
    th = np.linspace(theta[0], theta[-1], min(STATE_CELL_ANGLES * (len(theta) - 1) + 1,
                                              STATE_MAX_ANGLES))
    nu = 1.0 - (1.0 - np.linspace(0.0, 1.0, STATE_FRACTIONS)) ** STATE_SPACING
    tt, nn = np.meshgrid(th, nu[1:], indexing="ij")
    end_f = _flux_end(theta, current, coenergy)
    end = np.asarray(end_f.map(th.size)(th[None, :]))
    lam = (nn * end.reshape(-1, 1)).ravel()[None, :]
    cur = np.asarray(inverse.map(lam.size)(lam, tt.ravel()[None, :]))
    tau = np.asarray(coil.map(lam.size)(tt.ravel()[None, :], cur)[4])
    q, r = (cur / lam).reshape(tt.shape), (tau / lam**2).reshape(tt.shape)
    t = ca.SX.sym("t")
    ind = coil(t, 0.0)[1]  # L(theta) at no current
    lim = ca.Function("lim", [t], [1 / ind, 0.5 * ca.jacobian(ind, t) / ind**2]).map(th.size)
    q0, r0 = (np.asarray(v).reshape(-1, 1) for v in lim(th[None, :]))
    q, r = np.hstack([q0, q]), np.hstack([r0, r])
    # first index (theta) fastest, the two outputs interleaved at each grid point
    values = np.column_stack([q.ravel(order="F"), r.ravel(order="F")]).ravel()
    table = ca.interpolant("coil_state_map", "bspline", [list(th), list(nu)], values,
                           {"degree": [STATE_DEGREE, STATE_DEGREE]})
    lam_s, th_s = ca.SX.sym("flux"), ca.SX.sym("theta")
    eps = 1e-9 * (th[-1] - th[0])  # a hair inside the grid, as the map
    th_in = ca.fmin(ca.fmax(th_s, th[0] + eps), th[-1] - eps)
    lam_on = ca.fmax(lam_s, 0.0)  # no negative current (freewheeling diode)
    qr = table(ca.vertcat(th_in, ca.fmin(lam_on / end_f(th_s), 1.0)))
    return (ca.Function("coil_state", [lam_s, th_s], [lam_on * qr[0], lam_on**2 * qr[1]],
                        ["flux", "theta"], ["i", "torque"]), end_f)


@functools.lru_cache(maxsize=16)
def _flux_end(theta, current, coenergy) -> ca.Function:
    """theta -> the flux that normalises :func:`_state_table`: a Chebyshev polynomial of
    degree :data:`STATE_END_DEGREE` fitted to the flux at the largest current and moved
    down to lie below it (within about 1e-3 of it on the P1 FEA map), held at the map's
    angle range."""
    coil = FluxMap(theta, current, coenergy).coil_function()
    th = np.linspace(theta[0], theta[-1], 1001)
    end = np.asarray(coil.map(th.size)(th[None, :], np.full((1, th.size), current[-1]))[0])
    end = end.ravel()
    mid, half = 0.5 * (theta[0] + theta[-1]), 0.5 * (theta[-1] - theta[0])
    cheb = np.polynomial.Chebyshev.fit((th - mid) / half, end, STATE_END_DEGREE, domain=[-1, 1])
    gap = float(np.max(cheb((th - mid) / half) - end))
    coef = (cheb - max(gap, 0.0) - 1e-6 * float(end.max())).convert(
        kind=np.polynomial.Polynomial).coef
    t = ca.SX.sym("theta")
    x = (ca.fmin(ca.fmax(t, theta[0]), theta[-1]) - mid) / half
    return ca.Function("coil_flux_end", [t], [ca.polyval(ca.DM(coef[::-1]), x)], ["theta"],
                       ["flux"])


@functools.lru_cache(maxsize=16)
def _coil_function(theta, current, coenergy) -> ca.Function:
    interp = _interpolant(theta, current, coenergy)
    tc = ca.SX.sym("theta_c")
    ic = ca.SX.sym("i_c")
    w = interp(ca.vertcat(tc, ic))  # W'(theta, i), eq 18
    lam = ca.gradient(w, ic)
    torque = ca.gradient(w, tc)  # eq 19: tau = dW'/dtheta at fixed current
    inner = ca.Function("coil_map_inner", [tc, ic],
                        [lam, ca.gradient(lam, ic), ca.gradient(lam, tc), w, torque])
    # outside the grid the map is held at its edge (its derivatives too); a hair inside,
    # since the spline is not defined beyond its knots
    th = ca.SX.sym("theta")
    i = ca.SX.sym("i")
    eps_t = 1e-9 * (theta[-1] - theta[0])
    eps_i = 1e-9 * current[-1]
    th_in = ca.fmin(ca.fmax(th, theta[0] + eps_t), theta[-1] - eps_t)
    i_in = ca.fmin(ca.fmax(i, -current[-1] + eps_i), current[-1] - eps_i)
    return ca.Function("coil_map", [th, i], inner(th_in, i_in),
                       ["theta", "i"], ["flux", "dflux_di", "dflux_dtheta", "coenergy", "torque"])
