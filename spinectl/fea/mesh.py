"""Meshing of the E-I actuator at one joint angle (Netgen's 2D mesher, ``netgen.geom2d``).

Every part is a polygon of its own domain inside the air (the checks of
:mod:`spinectl.fea.geometry` guarantee that no two touch). The pole faces are split into
short pieces whose mesh size follows the local gap width (``gap_layers`` elements across
it, never below ``min_size_m``), so a nearly closed gap at the end-stop is resolved.
Materials: ``air``, ``ecore``, ``armature``, ``left_go``, ``left_return``, ``right_go``,
``right_return``; the outer boundary is ``outer``.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import Geometry, air_box, armature, check_angle, coil_sides, ecore_outline

#: Longest piece of a pole face (its mesh size is set per piece) [m].
PIECE_M = 0.0005


def _dist_to_polygon(p: np.ndarray, poly: np.ndarray) -> float:
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    q = a + t[:, None] * ab
    return float(np.min(np.linalg.norm(p - q, axis=1)))


def _polygon(geo, pts, domain, default_h, other=None, g: Geometry | None = None,
             bc="interface"):
    """Append a closed polygon (counter-clockwise, ``domain`` on its left, air on its right).
    Edges within reach of ``other`` are split into pieces sized by the local gap."""
    reach = None if g is None else 4 * g.gap_m + g.pole_size_m
    ids = []
    hs = []
    n = len(pts)
    for k in range(n):
        a, b = pts[k], pts[(k + 1) % n]
        length = float(np.linalg.norm(b - a))
        near = other is not None and min(
            _dist_to_polygon(a, other), _dist_to_polygon(b, other),
            _dist_to_polygon(0.5 * (a + b), other)) < reach
        m = max(1, math.ceil(length / PIECE_M)) if near else 1
        for j in range(m):
            p0 = a + (b - a) * (j / m)
            ids.append(geo.AppendPoint(float(p0[0]), float(p0[1])))
            if near:
                p1 = a + (b - a) * ((j + 1) / m)
                gap = min(_dist_to_polygon(q, other) for q in (p0, 0.5 * (p0 + p1), p1))
                h = min(g.pole_size_m, max(g.min_size_m, gap / g.gap_layers))
            else:
                h = default_h
            hs.append(h)
    for k in range(len(ids)):
        geo.Append(["line", ids[k], ids[(k + 1) % len(ids)]], leftdomain=domain,
                   rightdomain=1, bc=bc, maxh=hs[k])


def build_mesh(g: Geometry, theta: float, refine: float = 1.0):
    """Netgen mesh of the actuator at ``theta`` [rad] (checked first).

    Parameters
    ----------
    g : Geometry
    theta : float
        Joint angle [rad].
    refine : float
        Divides every mesh size (convergence studies; 1 = the file's sizes).

    Returns
    -------
    ngsolve.Mesh
    """
    import ngsolve
    from netgen.geom2d import SplineGeometry

    check_angle(g, theta)
    if refine != 1.0:
        g = g.replace(max_size_m=g.max_size_m / refine, iron_size_m=g.iron_size_m / refine,
                      pole_size_m=g.pole_size_m / refine, min_size_m=g.min_size_m / refine)
    geo = SplineGeometry()
    box = air_box(g)
    ids = [geo.AppendPoint(float(x), float(y)) for x, y in box]
    for k in range(4):
        geo.Append(["line", ids[k], ids[(k + 1) % 4]], leftdomain=1, rightdomain=0,
                   bc="outer", maxh=g.max_size_m)
    core = ecore_outline(g)
    arm = armature(g, theta)
    _polygon(geo, core, 2, g.iron_size_m, other=arm, g=g)
    _polygon(geo, arm, 3, g.iron_size_m, other=core, g=g)
    names = ["air", "ecore", "armature"]
    for dom, (name, pts) in enumerate(coil_sides(g).items(), start=4):
        _polygon(geo, pts, dom, g.iron_size_m)
        names.append(name)
    for dom, name in enumerate(names, start=1):
        geo.SetMaterial(dom, name)
        if dom > 1:
            geo.SetDomainMaxH(dom, g.iron_size_m)
    geo.SetDomainMaxH(1, g.max_size_m)
    return ngsolve.Mesh(geo.GenerateMesh(maxh=g.max_size_m))
