"""Geometry file of `spinectl fea`: schema, the parts at a joint angle, and their checks.

The file (``data/geometry_p1.toml`` is the shipped P1) has the tables ``[geometry]``,
``[coil]``, ``[material]``, ``[mesh]`` and ``[solver]``; every value is in SI units and
radians and carries a comment saying whether it is sourced, derived or assumed. The
derived gap is recomputed from eq 5 (:func:`spinectl.design.nominal_gap`) and a file whose
gap disagrees is refused.

Parts (polygons, counter-clockwise, metres) of the E-I actuator at joint angle theta:
the E-core (yoke and three limbs, fixed), the armature (I-core, rotated by theta about
the pivot (0, g0)), and four coil sides: each coil is wound around its outer limb, with
its *go* side (+N i) in its slot and its *return* side (-N i) outside the core. The left
coil closes its gap toward +theta (coil 1 of :mod:`spinectl.flux`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from spinectl import io
from spinectl.design import nominal_gap
from spinectl.errors import ConfigError

MU0 = 4e-7 * math.pi
#: Relative tolerance of a derived value against the equation it comes from.
DERIVED_RTOL = 1e-4

_SCHEMA = {
    "geometry": ("topology", "length_m", "depth_m", "limb_m", "flexibility_rad", "gap_m",
                 "centre_limb_m", "limb_height_m", "yoke_m", "armature_length_m",
                 "armature_thickness_m", "theta_max_rad"),
    "coil": ("turns", "width_m", "height_m", "clearance_m"),
    "material": ("name", "B_T", "H_A_per_m"),
    "mesh": ("order", "max_size_m", "iron_size_m", "pole_size_m", "gap_layers", "min_size_m",
             "min_clearance_m", "air_margin_m"),
    "solver": ("newton_tol", "max_newton"),
}
_STRINGS = {"topology", "name"}
_LISTS = {"B_T", "H_A_per_m"}
_INTEGERS = {"turns", "order", "max_newton"}


@dataclass(frozen=True)
class Geometry:
    """One E-I actuator for the 2D planar field model (SI units, radians).

    Attributes are the keys of the geometry file (see ``data/geometry_p1.toml``):
    ``length_m`` L, ``depth_m`` D (stack depth), ``limb_m`` a, ``gap_m`` g0 at theta = 0,
    the coil's ``turns`` N and its window, the B-H curve (``B_T``, ``H_A_per_m``), the
    mesh sizes and the Newton settings. ``source`` is the file and ``sha256`` the hash of
    the values (:func:`values_sha256`).
    """

    topology: str
    length_m: float
    depth_m: float
    limb_m: float
    flexibility_rad: float
    gap_m: float
    centre_limb_m: float
    limb_height_m: float
    yoke_m: float
    armature_length_m: float
    armature_thickness_m: float
    theta_max_rad: float
    turns: int
    width_m: float
    height_m: float
    clearance_m: float
    name: str
    B_T: tuple
    H_A_per_m: tuple
    order: int
    max_size_m: float
    iron_size_m: float
    pole_size_m: float
    gap_layers: float
    min_size_m: float
    min_clearance_m: float
    air_margin_m: float
    newton_tol: float
    max_newton: int
    source: str = ""
    sha256: str = ""

    @property
    def slot_m(self) -> float:
        """Slot width between an outer limb and the centre limb [m]."""
        return (self.length_m - 2 * self.limb_m - self.centre_limb_m) / 2

    @property
    def coil_area_m2(self) -> float:
        """Cross-section of one coil side [m^2]."""
        return self.width_m * self.height_m

    @property
    def pivot(self) -> tuple[float, float]:
        """Centre of the armature's rotation (the middle of its pole face at theta = 0) [m]."""
        return (0.0, self.gap_m)

    def replace(self, **kw) -> Geometry:
        """A copy with some values changed (tests and convergence studies).

        Parameters
        ----------
        **kw
            Fields of :class:`Geometry` and their new values (SI units, radians).

        Returns
        -------
        Geometry
        """
        d = asdict(self)
        d.update(kw)
        return Geometry(**d)

    def header_lines(self) -> list[str]:
        """``key = value`` lines of every setting, for the header of an output file."""
        out = []
        for k, v in asdict(self).items():
            if k in ("source", "sha256"):
                continue
            out.append(f"{k} = {list(v) if isinstance(v, tuple) else v}")
        return out


def load_geometry(path: str | Path | None = None) -> Geometry:
    """Read and check a geometry file (default: the shipped ``geometry_p1.toml``).

    Parameters
    ----------
    path : str or pathlib.Path, optional
        The geometry TOML file; the shipped P1 geometry by default.

    Returns
    -------
    Geometry

    Raises
    ------
    ConfigError
        A missing table or key, a value of the wrong type or sign, a B-H curve that is not
        increasing, or a derived value that disagrees with its equation (one line naming
        the file and the key).
    """
    if path is None:
        path = Path(__file__).resolve().parents[2] / "data" / "geometry_p1.toml"
        if not path.exists():  # installed package: the data folder is spinectl.data
            from importlib import resources
            path = Path(str(resources.files("spinectl.data") / "geometry_p1.toml"))
    path = Path(path)
    doc = io.read_toml(path, "geometry file")
    vals = {}
    for tab, keys in _SCHEMA.items():
        if tab not in doc or not isinstance(doc[tab], dict):
            raise ConfigError(f"{path}: missing table [{tab}]")
        extra = set(doc[tab]) - set(keys)
        if extra:
            raise ConfigError(f"{path}: [{tab}] unknown key(s) {sorted(extra)} "
                              f"(expected {list(keys)})")
        for k in keys:
            if k not in doc[tab]:
                raise ConfigError(f"{path}: [{tab}] missing key '{k}'")
            vals[k] = _value(path, tab, k, doc[tab][k])
    g = Geometry(**vals, source=str(path))
    g = g.replace(sha256=values_sha256(g))
    validate(g)
    return g


def values_sha256(g: Geometry) -> str:
    """SHA-256 of the geometry's values (not of the file: comments may change).

    Parameters
    ----------
    g : Geometry
        The actuator geometry (lengths in m).

    Returns
    -------
    str
        Hex digest.
    """
    d = {k: v for k, v in asdict(g).items() if k not in ("source", "sha256")}
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def _value(path, tab, k, v):
    where = f"{path}: [{tab}] {k}"
    if k in _STRINGS:
        if not isinstance(v, str):
            raise ConfigError(f"{where}: expected a string, got {v!r}")
        return v
    if k in _LISTS:
        if not (isinstance(v, list) and len(v) >= 3
                and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)):
            raise ConfigError(f"{where}: expected a list of at least 3 numbers, got {v!r}")
        return tuple(float(x) for x in v)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(f"{where}: expected a number, got {v!r}")
    if k in _INTEGERS:
        if int(v) != v or v < 1:
            raise ConfigError(f"{where}: expected a positive integer, got {v!r}")
        return int(v)
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(f"{where}: expected a positive number, got {v!r}")
    return float(v)


def validate(g: Geometry) -> None:
    """Checks that do not depend on the angle: derived values, B-H curve, dimensions.

    Parameters
    ----------
    g : Geometry
        The actuator geometry (lengths in m).

    Raises
    ------
    ConfigError
        A value that fails a check (one line naming the source and the key).
    """
    src = g.source or "geometry"
    if g.topology != "E-I":
        raise ConfigError(f"{src}: [geometry] topology: only 'E-I' is modelled, got "
                          f"{g.topology!r}")
    g_eq5 = nominal_gap(g.length_m, g.flexibility_rad)
    if abs(g.gap_m - g_eq5) > DERIVED_RTOL * g_eq5:
        raise ConfigError(f"{src}: [geometry] gap_m = {g.gap_m:.6g} m disagrees with eq 5, "
                          f"L tan(theta_f / 4) = {g_eq5:.6g} m")
    if abs(g.theta_max_rad - g.flexibility_rad / 2) > DERIVED_RTOL * g.theta_max_rad:
        raise ConfigError(f"{src}: [geometry] theta_max_rad = {g.theta_max_rad:.6g} rad "
                          f"disagrees with theta_f / 2 = {g.flexibility_rad / 2:.6g} rad")
    if g.slot_m <= 0:
        raise ConfigError(f"{src}: [geometry] no slot left: L - 2 a - centre limb = "
                          f"{2 * g.slot_m:.4g} m")
    b, h = np.asarray(g.B_T), np.asarray(g.H_A_per_m)
    if b.size != h.size:
        raise ConfigError(f"{src}: [material] B_T has {b.size} and H_A_per_m {h.size} values")
    if b[0] != 0 or h[0] != 0:
        raise ConfigError(f"{src}: [material] the B-H curve must start at (0, 0)")
    if np.any(np.diff(b) <= 0) or np.any(np.diff(h) <= 0):
        raise ConfigError(f"{src}: [material] B_T and H_A_per_m must increase strictly")
    if np.any(np.diff(b) / np.diff(h) < MU0 * (1 - 1e-9)):
        k = int(np.argmax(np.diff(b) / np.diff(h) < MU0 * (1 - 1e-9)))
        raise ConfigError(f"{src}: [material] the B-H slope between points {k + 1} and {k + 2}"
                          " is below mu0 (iron cannot be less permeable than air)")
    if g.order > 4:
        raise ConfigError(f"{src}: [mesh] order: expected 1..4, got {g.order}")
    if g.min_size_m > g.pole_size_m or g.pole_size_m > g.iron_size_m \
            or g.iron_size_m > g.max_size_m:
        raise ConfigError(f"{src}: [mesh] sizes must grow: min_size_m <= pole_size_m <= "
                          "iron_size_m <= max_size_m")


# --------------------------------------------------------------------------- parts

def _rect(x0, y0, x1, y1) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _rotate(pts: np.ndarray, theta: float, centre) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    p = pts - np.asarray(centre)
    return np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]]) + centre


def ecore_pieces(g: Geometry) -> dict[str, np.ndarray]:
    """The E-core as convex pieces (yoke, three limbs), for the clearance checks.

    Parameters
    ----------
    g : Geometry
        The actuator geometry (lengths in m).

    Returns
    -------
    dict of str to numpy.ndarray
        Convex polygons by name, each of shape (k, 2), counter-clockwise [m].
    """
    half, a, ac = g.length_m / 2, g.limb_m, g.centre_limb_m / 2
    yb = -g.limb_height_m
    return {"yoke": _rect(-half, yb - g.yoke_m, half, yb),
            "left limb": _rect(-half, yb, -half + a, 0.0),
            "centre limb": _rect(-ac, yb, ac, 0.0),
            "right limb": _rect(half - a, yb, half, 0.0)}


def ecore_outline(g: Geometry) -> np.ndarray:
    """The E-core's outline, counter-clockwise [m].

    Parameters
    ----------
    g : Geometry
        The actuator geometry (lengths in m).

    Returns
    -------
    numpy.ndarray
        Polygon vertices, shape (k, 2), counter-clockwise [m].
    """
    half, a, ac = g.length_m / 2, g.limb_m, g.centre_limb_m / 2
    yb = -g.limb_height_m
    yy = yb - g.yoke_m
    return np.array([[-half, yy], [half, yy], [half, 0], [half - a, 0], [half - a, yb],
                     [ac, yb], [ac, 0], [-ac, 0], [-ac, yb], [-half + a, yb], [-half + a, 0],
                     [-half, 0]], dtype=float)


def armature(g: Geometry, theta: float) -> np.ndarray:
    """The armature (I-core) at joint angle ``theta`` [rad], counter-clockwise [m].

    Parameters
    ----------
    g : Geometry
        The actuator geometry (lengths in m).
    theta : float
        Joint angle [rad].

    Returns
    -------
    numpy.ndarray
        Polygon vertices, shape (k, 2), counter-clockwise [m].
    """
    hl = g.armature_length_m / 2
    r = _rect(-hl, g.gap_m, hl, g.gap_m + g.armature_thickness_m)
    return _rotate(r, theta, g.pivot)


def coil_sides(g: Geometry) -> dict[str, np.ndarray]:
    """The four coil sides (fixed): ``left_go``, ``left_return``, ``right_go``,
    ``right_return``. A go side carries +N i / area, a return side -N i / area.

    Parameters
    ----------
    g : Geometry
        The actuator geometry (lengths in m).

    Returns
    -------
    dict of str to numpy.ndarray
        Convex polygons by name, each of shape (k, 2), counter-clockwise [m].
    """
    half, a, c = g.length_m / 2, g.limb_m, g.clearance_m
    y1 = -c
    y0 = y1 - g.height_m
    xin = -half + a + c  # left slot, next to the left limb
    xout = -half - c
    sides = {"left_go": _rect(xin, y0, xin + g.width_m, y1),
             "left_return": _rect(xout - g.width_m, y0, xout, y1)}
    for k in ("go", "return"):  # mirror image x -> -x, re-ordered counter-clockwise
        p = sides[f"left_{k}"].copy()
        p[:, 0] = -p[:, 0]
        sides[f"right_{k}"] = p[::-1]
    return sides


def air_box(g: Geometry) -> np.ndarray:
    """The outer boundary (A_z = 0) around every part [m].

    Parameters
    ----------
    g : Geometry
        The actuator geometry (lengths in m).

    Returns
    -------
    numpy.ndarray
        Polygon vertices, shape (k, 2), counter-clockwise [m].
    """
    m = g.air_margin_m
    half = g.length_m / 2 + g.clearance_m + g.width_m + m
    top = g.gap_m + g.armature_thickness_m + g.length_m / 2 * math.sin(g.theta_max_rad) + m
    bottom = -g.limb_height_m - g.yoke_m - m
    return _rect(-half, bottom, half, top)


# --------------------------------------------------------------------------- checks

def _axes(p):
    e = np.diff(np.vstack([p, p[:1]]), axis=0)
    return np.column_stack([-e[:, 1], e[:, 0]])


def _overlap(p, q) -> bool:
    """Separating-axis test of two convex polygons (touching counts as overlap)."""
    for ax in np.vstack([_axes(p), _axes(q)]):
        a, b = p @ ax, q @ ax
        if a.max() < b.min() or b.max() < a.min():
            return False
    return True


def _seg_dist(p, a, b) -> float:
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def clearance(p, q) -> float:
    """Smallest distance between two convex polygons [m]; 0 when they overlap or touch.

    Parameters
    ----------
    p, q : numpy.ndarray
        Convex polygons, shape (k, 2) [m].

    Returns
    -------
    float
        Distance [m].
    """
    if _overlap(p, q):
        return 0.0
    best = math.inf
    for s, t in ((p, q), (q, p)):
        t2 = np.vstack([t, t[:1]])
        for v in s:
            for k in range(len(t)):
                best = min(best, _seg_dist(v, t2[k], t2[k + 1]))
    return best


def parts(g: Geometry, theta: float) -> dict[str, np.ndarray]:
    """Every convex part at ``theta``: E-core pieces, armature, coil sides.

    Parameters
    ----------
    g : Geometry
        The actuator geometry (lengths in m).
    theta : float
        Joint angle [rad].

    Returns
    -------
    dict of str to numpy.ndarray
        Convex polygons by name, each of shape (k, 2), counter-clockwise [m].
    """
    out = dict(ecore_pieces(g))
    out["armature"] = armature(g, theta)
    out.update(coil_sides(g))
    return out


def check_angle(g: Geometry, theta: float) -> float:
    """Check the parts at one joint angle; returns the armature's gap [m].

    Parameters
    ----------
    g : Geometry
        The actuator geometry (lengths in m).
    theta : float
        Joint angle [rad].

    Returns
    -------
    float
        Gap between the armature and the E-core [m].

    Raises
    ------
    ConfigError
        Two parts overlap or come closer than allowed (the armature to the E-core closer
        than ``min_clearance_m``, a coil to the iron closer than half ``clearance_m``), or a
        part leaves the air box; the message names the parts and the angle (in degrees).
    """
    src = g.source or "geometry"
    at = f"at theta = {theta:.6g} rad ({math.degrees(theta):.4g} deg)"
    ps = parts(g, theta)
    iron = [k for k in ps if not k.startswith(("left_", "right_"))]
    coils = [k for k in ps if k.startswith(("left_", "right_"))]
    gap = min(clearance(ps["armature"], ps[k]) for k in iron if k != "armature")
    if gap < g.min_clearance_m:
        worst = min((k for k in iron if k != "armature"),
                    key=lambda k: clearance(ps["armature"], ps[k]))
        what = "overlaps" if gap == 0 else f"is {gap * 1e6:.3g} um from"
        raise ConfigError(f"{src}: the armature {what} the {worst} {at} (needs at least "
                          f"[mesh] min_clearance_m = {g.min_clearance_m:g} m)")
    for c in coils:
        for k in iron:
            d = clearance(ps[c], ps[k])
            if d < 0.5 * g.clearance_m:
                what = "overlaps" if d == 0 else f"is {d * 1e3:.3g} mm from"
                raise ConfigError(f"{src}: coil side {c} {what} the {k} {at} "
                                  "(check [coil] width_m, height_m, clearance_m)")
    for i, c in enumerate(coils):
        for c2 in coils[i + 1:]:
            if clearance(ps[c], ps[c2]) == 0:
                raise ConfigError(f"{src}: coil sides {c} and {c2} overlap")
    box = air_box(g)
    lo, hi = box.min(axis=0), box.max(axis=0)
    for k, p in ps.items():
        if np.any(p.min(axis=0) <= lo) or np.any(p.max(axis=0) >= hi):
            raise ConfigError(f"{src}: the {k} leaves the air box {at} (raise [mesh] "
                              "air_margin_m)")
    return gap


def check_angles(g: Geometry, thetas) -> np.ndarray:
    """:func:`check_angle` at every angle (before any meshing); the gaps [m].

    Parameters
    ----------
    g : Geometry
        The actuator geometry (lengths in m).
    thetas : float or array_like
        Joint angles [rad].

    Returns
    -------
    numpy.ndarray
        Gap at each angle [m].
    """
    return np.array([check_angle(g, float(t)) for t in np.atleast_1d(thetas)])
