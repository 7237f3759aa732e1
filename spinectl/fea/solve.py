"""Nonlinear 2D planar magnetostatics of the actuator and its post-processing.

Unknown: the vector potential A_z in H1 (order ``[mesh] order``), A_z = 0 on the outer
boundary, B = (dA/dy, -dA/dx). The solution minimises the energy functional

    Pi(A) = int w(|B|) dx - int J A dx,   w(B) = int_0^B H(b) db

(w = B^2 / (2 mu0) in air and coils, the B-H curve's energy density in the iron), by
Newton's method with a backtracking line search on Pi (the functional is convex, so
the Newton matrix is symmetric positive definite and sparse Cholesky solves it).

Per solve (depth D, N turns, coil side area S, driven coil left):

* flux linkage of a coil: lambda = N D / S (int_go A - int_return A) [Wb], for the
  driven coil and the other one (its own orientation, the mirror image);
* co-energy W' = D int (B.H - w(B)) dx [J] (eq 18's field form, W' = int_0^i lambda di);
* torque by virtual work (Coulomb's method): the armature's rigid rotation moves the
  mesh nodes of the armature only, so the derivative of the discrete co-energy is
  tau = -D int_air (sigma grad s) . v dx, with sigma = (B B^T - |B|^2 I / 2) / mu0 the
  Maxwell stress, s the piecewise-linear function equal to 1 on the armature's nodes and
  0 elsewhere, and v = e_z x (x - pivot) the rotation's velocity field [N m];
* diagnostics: Newton iterations, the last step's relative energy decrease, elements
  and degrees of freedom.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from spinectl.errors import SolverError

from .geometry import MU0, Geometry
from .mesh import build_mesh

IRON = "ecore|armature"
NONIRON = "air|left_go|left_return|right_go|right_return"
#: Relative Newton decrement below which the full Newton step is taken without a line search
#: (the quadrature of the energy is then too coarse to rank the trial points).
LINE_SEARCH_BELOW = 1e-3


def reluctivity_knots(g: Geometry) -> tuple[np.ndarray, np.ndarray, float]:
    """The reluctivity nu(B^2) = H / B [m/H] at the B-H points, as knots in s = B^2 [T^2].

    Between the points nu is linear in s (so H(B) = nu(B^2) B is continuous and, for the
    shipped curve, increasing); at B = 0 it takes the first segment's H / B. Beyond the
    last point H = H_last + (B - B_last) / mu0 (saturated iron), i.e.
    nu = 1 / mu0 + c / sqrt(s) with c = H_last - B_last / mu0 (returned third).

    Parameters
    ----------
    g : Geometry
        The actuator geometry, with its B-H curve (``B_T``, ``H_A_per_m``).

    Returns
    -------
    tuple of (numpy.ndarray, numpy.ndarray, float)
        The knots s = B^2 [T^2], nu at the knots [m/H] and c [A/m].
    """
    b, h = np.asarray(g.B_T), np.asarray(g.H_A_per_m)
    nu = np.empty_like(b)
    nu[1:] = h[1:] / b[1:]
    nu[0] = nu[1]
    return b**2, nu, float(h[-1] - b[-1] / MU0)


def reluctivity(g: Geometry, s):
    """nu(s) [m/H], int_0^s nu ds' and dnu/ds at s = B^2, as NGSolve CoefficientFunctions
    of the CoefficientFunction ``s`` (see :func:`reluctivity_knots`). The energy density
    of the iron is w(B) = int_0^{B^2} nu ds' / 2, so that dw/dB = nu B = H.

    Parameters
    ----------
    g : Geometry
        The actuator geometry, with its B-H curve (``B_T``, ``H_A_per_m``).
    s : ngsolve.CoefficientFunction
        The squared flux density B^2 [T^2].

    Returns
    -------
    tuple of ngsolve.CoefficientFunction
        nu [m/H], int_0^s nu ds' [J/m^3] (twice the energy density) and dnu/ds
        [m/(H T^2)].
    """
    import ngsolve as ng

    sk, nk, c = reluctivity_knots(g)
    slope = np.diff(nk) / np.diff(sk)
    ck = np.diff(np.concatenate([[0.0], slope]))  # slope changes at the knots
    nu, nint, dnu = nk[0] + 0.0 * s, nk[0] * s, 0.0 * s
    for k in range(len(sk) - 1):
        r = ng.IfPos(s - sk[k], s - sk[k], 0.0)
        nu = nu + ck[k] * r
        nint = nint + 0.5 * ck[k] * r * r
        dnu = dnu + ck[k] * ng.IfPos(s - sk[k], 1.0, 0.0)
    s_end = float(sk[-1])
    int_end = float(nk[0] * s_end + sum(0.5 * ck[k] * (s_end - sk[k]) ** 2
                                        for k in range(len(sk) - 1)))
    root = ng.sqrt(ng.IfPos(s - s_end, s, s_end))
    tail_nu = 1 / MU0 + c / root
    tail_int = int_end + 2 * c * (root - np.sqrt(s_end)) + (s - s_end) / MU0
    tail_dnu = -0.5 * c / (root * root * root)
    return (ng.IfPos(s - s_end, tail_nu, nu), ng.IfPos(s - s_end, tail_int, nint),
            ng.IfPos(s - s_end, tail_dnu, dnu))


@dataclass
class Point:
    """One field solution: driven (left) coil at ``current_A``, joint angle ``theta_rad``."""

    theta_rad: float
    current_A: float
    flux_Wb: float
    flux_other_Wb: float
    coenergy_J: float
    torque_Nm: float
    newton_iterations: int
    newton_residual: float
    elements: int
    dofs: int
    solve_s: float


class FieldModel:
    """The meshed actuator at one angle; :meth:`solve` for each current.

    Solutions are reused as Newton starting values (the secant through the last two
    solutions, or the last one scaled to the new current), so a sweep over increasing
    currents needs few iterations each.
    """

    def __init__(self, g: Geometry, theta: float, refine: float = 1.0):
        import ngsolve as ng

        self.g, self.theta = g, float(theta)
        t0 = time.perf_counter()
        self.mesh = mesh = build_mesh(g, self.theta, refine)
        self.mesh_s = time.perf_counter() - t0
        self.fes = fes = ng.H1(mesh, order=g.order, dirichlet="outer")
        self.gfu = ng.GridFunction(fes)
        u = fes.TrialFunction()
        b2 = ng.grad(u) * ng.grad(u)
        self.j = ng.Parameter(0.0)  # go-side current density N i / S [A/m^2]
        # energy functional Pi(A); Newton's gradient and matrix by NGSolve's differentiation
        a = ng.BilinearForm(fes, symmetric=True)
        a += ng.Variation((0.5 / MU0 * b2).Compile() * ng.dx(NONIRON)
                          + (0.5 * reluctivity(g, b2)[1]).Compile() * ng.dx(IRON)
                          - self.j * u * ng.dx("left_go") + self.j * u * ng.dx("left_return"))
        self.a = a
        gb2 = ng.grad(self.gfu) * ng.grad(self.gfu)
        nu_cf, nuint_cf, _ = reluctivity(g, gb2)
        self._coenergy_cf = (0.5 / MU0 * gb2, nu_cf * gb2 - 0.5 * nuint_cf)
        self._last_i = 0.0
        self._prev = None  # (current, solution) before the last one: the secant predictor
        # virtual-work shell: s = 1 on the armature's nodes
        self._s = ng.GridFunction(ng.H1(mesh, order=1))
        self._s.Set(1.0, definedon=mesh.Materials("armature"))

    @property
    def elements(self) -> int:
        """Number of triangles of the mesh."""
        return self.mesh.ne

    def _newton(self):
        import ngsolve as ng

        g, vec = self.g, self.gfu.vec
        res, du, old = vec.CreateVector(), vec.CreateVector(), vec.CreateVector()
        free = self.fes.FreeDofs()
        energy = self.a.Energy(vec)
        rel = math.inf
        for it in range(1, g.max_newton + 1):
            self.a.Apply(vec, res)
            self.a.AssembleLinearization(vec)
            du.data = self.a.mat.Inverse(free, inverse="sparsecholesky") * res
            decrease = ng.InnerProduct(du, res)  # squared Newton decrement
            rel = abs(decrease) / max(abs(energy), 1e-300)
            old.data = vec
            t = 1.0
            for _ in range(30):  # backtracking on the energy functional (far from the
                vec.data = old - t * du  # solution; near it the full step is taken)
                if rel <= LINE_SEARCH_BELOW:
                    break
                e_new = self.a.Energy(vec)
                if e_new <= energy - 0.25 * t * decrease:
                    energy = e_new
                    break
                t *= 0.5
            if rel <= g.newton_tol:
                return it, rel
        raise SolverError(f"fea: Newton did not converge at theta = {self.theta:.6g} rad, "
                          f"i = {self._last_i:.4g} A in {g.max_newton} iterations (relative "
                          f"decrement {rel:.3g}); refine the mesh or raise [solver] max_newton")

    def solve(self, current_A: float) -> Point:
        """Solve at ``current_A`` [A] in the left coil and post-process.

        Parameters
        ----------
        current_A : float
            Current of the driven (left) coil [A].

        Returns
        -------
        Point
            Flux linkages [Wb], co-energy [J], torque [N m] and solver diagnostics.

        Raises
        ------
        SolverError
            When Newton's method does not converge.
        """
        import ngsolve as ng

        g = self.g
        t0 = time.perf_counter()
        i = float(current_A)
        last = self.gfu.vec.CreateVector()
        last.data = self.gfu.vec
        if self._prev is not None and i > self._last_i > self._prev[0]:
            # secant through the last two solutions (follows the saturation)
            c = (i - self._last_i) / (self._last_i - self._prev[0])
            self.gfu.vec.data = (1 + c) * last - c * self._prev[1]
        elif self._last_i > 0 and i > 0:
            self.gfu.vec.data = (i / self._last_i) * last
        elif i == 0:
            self.gfu.vec[:] = 0.0
        self._prev = (self._last_i, last)
        self.j.Set(g.turns * i / g.coil_area_m2)
        self._last_i = i
        its, rel = (0, 0.0) if i == 0 else self._newton()
        mesh, u = self.mesh, self.gfu
        k = g.turns * g.depth_m / g.coil_area_m2

        def mean(name):
            return ng.Integrate(u, mesh, definedon=mesh.Materials(name))

        lam = k * (mean("left_go") - mean("left_return"))
        lam_o = k * (mean("right_go") - mean("right_return"))
        w_co = ng.Integrate(self._coenergy_cf[0], mesh, definedon=mesh.Materials(NONIRON)) \
            + ng.Integrate(self._coenergy_cf[1], mesh, definedon=mesh.Materials(IRON))
        torque = self._virtual_work()
        return Point(self.theta, i, float(lam), float(lam_o), float(g.depth_m * w_co),
                     float(torque), its, float(rel), mesh.ne, self.fes.ndof,
                     time.perf_counter() - t0)

    def _virtual_work(self) -> float:
        import ngsolve as ng

        gu = ng.grad(self.gfu)
        bvec = ng.CF((gu[1], -gu[0]))
        px, py = self.g.pivot
        v = ng.CF((-(ng.y - py), ng.x - px))
        gs = ng.grad(self._s)
        b2 = bvec * bvec
        # (sigma grad s) . v with sigma = (B B^T - |B|^2 I / 2) / mu0
        integrand = ((bvec * gs) * (bvec * v) - 0.5 * b2 * (gs * v)) / MU0
        val = ng.Integrate(integrand, self.mesh, definedon=self.mesh.Materials(NONIRON))
        return -self.g.depth_m * float(val)


def solve_angle(g: Geometry, theta: float, currents, refine: float = 1.0) -> list[Point]:
    """Mesh once at ``theta`` [rad] and solve at every current [A] (ascending order).

    Parameters
    ----------
    g : Geometry
        The actuator geometry, with its B-H curve (``B_T``, ``H_A_per_m``).
    theta : float
        Joint angle [rad].
    currents : sequence of float
        Currents of the driven (left) coil [A], in any order.
    refine : float
        Mesh refinement factor: divides every mesh size; 1 = the file's sizes.

    Returns
    -------
    list of Point
        One solution per current, in the order of ``currents``.
    """
    fm = FieldModel(g, theta, refine)
    order = np.argsort(np.asarray(currents, dtype=float), kind="stable")
    out = [None] * len(order)
    for k in order:
        out[k] = fm.solve(float(currents[k]))
    return out
