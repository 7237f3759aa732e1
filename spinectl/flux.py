"""Flux linkage, co-energy and torque of one coil (eq 15-19), and the left/right mirror.

The Fröhlich flux model of one coil (eq 16)::

    lambda(theta, i) = alpha(theta) i / (beta(theta) + i)

with alpha, beta polynomials in the joint angle theta [rad] (highest power first,
as in the paper). Every other quantity is derived from this one expression with
CasADi: the incremental inductance d lambda / d i, the motional coefficient
d lambda / d theta, the co-energy W' = int_0^i lambda di (eq 18) and the torque
tau = dW'/d theta (eq 19). The numpy functions below evaluate the same CasADi
Functions, so the fit, the model and the controllers share one formula.

The fitted coil is the *left* coil (coil 1); its gap closes toward +theta, so it
produces positive torque. The right coil is its mirror image:
lambda_R(theta, i) = lambda_L(-theta, i) and tau_R(theta, i) = -tau_L(-theta, i).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .errors import DomainError

COILS = ("left", "right")


@dataclass(frozen=True)
class FluxCoeffs:
    """Coefficients of alpha(theta) [Wb] and beta(theta) [A], highest power first.

    Parameters
    ----------
    alpha, beta : tuple of float
        Polynomial coefficients in theta [rad]; both of the same length (degree + 1).
    current_valid_A : float
        Current up to which the fit is trusted [A].
    alpha_se, beta_se : tuple of float, optional
        Standard errors of the coefficients, where a fit provides them.
    theta_range_rad, current_range_A : tuple of float, optional
        Range of the data the coefficients were fitted on.
    source : str
        Where the coefficients come from (a paper, a fit of a CSV file, ...).
    covariance : tuple of tuple of float, optional
        Covariance of ``[alpha..., beta...]`` (:attr:`vector`), where a fit provides it
        (the robust certificate of a gain schedule samples its confidence set).
    dof : int, optional
        Degrees of freedom of the fit that gave ``covariance`` (data points less
        coefficients).
    """

    alpha: tuple[float, ...]
    beta: tuple[float, ...]
    current_valid_A: float = 5.0
    alpha_se: tuple[float, ...] | None = None
    beta_se: tuple[float, ...] | None = None
    theta_range_rad: tuple[float, float] | None = None
    current_range_A: tuple[float, float] | None = None
    source: str = ""
    stats: dict = field(default_factory=dict, compare=False, repr=False)
    covariance: tuple[tuple[float, ...], ...] | None = field(default=None, compare=False,
                                                             repr=False)
    dof: int | None = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "alpha", tuple(float(a) for a in self.alpha))
        object.__setattr__(self, "beta", tuple(float(b) for b in self.beta))
        if len(self.alpha) != len(self.beta) or len(self.alpha) < 1:
            raise DomainError(
                f"flux coefficients: alpha has {len(self.alpha)} and beta {len(self.beta)} "
                "coefficients; expected the same number (degree + 1)"
            )

    @property
    def degree(self) -> int:
        """Polynomial degree of alpha and beta."""
        return len(self.alpha) - 1

    @property
    def vector(self) -> np.ndarray:
        """``[alpha..., beta...]`` as one array (the order the fit and the model use)."""
        return np.array(self.alpha + self.beta)

    @classmethod
    def from_vector(cls, v, **kw) -> FluxCoeffs:
        """Inverse of :attr:`vector`.

        Parameters
        ----------
        v : array_like
            ``[alpha..., beta...]``: the alpha coefficients [Wb] then the beta coefficients [A],
            each highest power first, of equal length.
        **kw
            Other fields of :class:`FluxCoeffs` (``current_valid_A``, ``source``, ...).

        Returns
        -------
        FluxCoeffs
        """
        v = np.asarray(v, dtype=float).ravel()
        n = v.size // 2
        return cls(alpha=tuple(v[:n]), beta=tuple(v[n:]), **kw)

    def alpha_at(self, theta):
        """alpha(theta) [Wb] (eq 16).

        Parameters
        ----------
        theta : float or array_like
            Joint angle [rad].

        Returns
        -------
        numpy.ndarray or float
            alpha at each angle [Wb].
        """
        return np.polyval(self.alpha, np.asarray(theta, dtype=float))

    def beta_at(self, theta):
        """beta(theta) [A] (eq 16).

        Parameters
        ----------
        theta : float or array_like
            Joint angle [rad].

        Returns
        -------
        numpy.ndarray or float
            beta at each angle [A].
        """
        return np.polyval(self.beta, np.asarray(theta, dtype=float))

    def positive_range(self, lo: float, hi: float) -> bool:
        """True when alpha > 0 and beta > 0 on all of [lo, hi] (and so for both coils
        on [-max(|lo|, |hi|), max(|lo|, |hi|)] when lo = -hi).

        Parameters
        ----------
        lo, hi : float
            Ends of the angle interval [rad], ``lo <= hi``.

        Returns
        -------
        bool
        """
        return _poly_positive(self.alpha, lo, hi) and _poly_positive(self.beta, lo, hi)

    def domain_half_width(self, at_most: float) -> float:
        """Largest a <= ``at_most`` [rad] with alpha > 0 and beta > 0 on all of (-a, a),
        and so for both coils: the smallest |real root| of alpha and beta.

        Parameters
        ----------
        at_most : float
            Upper bound of the half-width [rad] (returned when no real root is closer).

        Returns
        -------
        float
            Half-width of the symmetric angle interval [rad].
        """
        edge = float(at_most)
        for c in (self.alpha, self.beta):
            for r in np.roots(c) if len(c) > 1 else []:
                if abs(r.imag) <= 1e-9 * max(1.0, abs(r)):
                    edge = min(edge, abs(r.real))
        return edge


def _poly_positive(c, lo, hi) -> bool:
    if np.polyval(c, lo) <= 0 or np.polyval(c, hi) <= 0:
        return False
    for r in np.roots(c) if len(c) > 1 else []:
        if abs(r.imag) < 1e-12 and lo <= r.real <= hi:
            return False
    # also guard interior minima that touch zero without a clean real root
    t = np.linspace(lo, hi, 201)
    return bool(np.all(np.polyval(c, t) > 0))


def polyval(c, x):
    """Horner evaluation of a polynomial with coefficients ``c`` (highest power first);
    works for floats, numpy arrays and CasADi expressions alike.

    Parameters
    ----------
    c : sequence
        Coefficients, highest power first (numbers or CasADi expressions).
    x : float, numpy.ndarray or casadi.SX/MX
        Point(s) at which the polynomial is evaluated.

    Returns
    -------
    same type as ``x`` (or the coefficients)
        c[0] x^n + c[1] x^(n-1) + ... + c[n].
    """
    out = c[0] * 1.0
    for ck in c[1:]:
        out = out * x + ck
    return out


@functools.cache
def coil_function(degree: int) -> ca.Function:
    """CasADi Function of one (left) coil for polynomial ``degree``.

    Inputs ``theta`` [rad], ``i`` [A], ``alpha`` (degree+1), ``beta`` (degree+1);
    outputs ``flux`` [Wb], ``dflux_di`` [H], ``dflux_dtheta`` [Wb/rad],
    ``coenergy`` [J], ``torque`` [N m].
    """
    th = ca.SX.sym("theta")
    i = ca.SX.sym("i")
    a_c = ca.SX.sym("alpha", degree + 1)
    b_c = ca.SX.sym("beta", degree + 1)
    a = polyval([a_c[k] for k in range(degree + 1)], th)
    b = polyval([b_c[k] for k in range(degree + 1)], th)
    lam = a * i / (b + i)  # eq 16
    coenergy = a * (i - b * ca.log(1 + i / b))  # eq 18: W' = int_0^i lambda di
    torque = ca.gradient(coenergy, th)  # eq 19: tau = dW'/dtheta at fixed current
    return ca.Function(
        "coil",
        [th, i, a_c, b_c],
        [lam, ca.gradient(lam, i), ca.gradient(lam, th), coenergy, torque],
        ["theta", "i", "alpha", "beta"],
        ["flux", "dflux_di", "dflux_dtheta", "coenergy", "torque"],
    )


@functools.cache
def current_function(degree: int) -> ca.Function:
    """CasADi Function inverting eq 16 for the current: i = beta lambda / (alpha - lambda).

    Inputs ``flux`` [Wb], ``theta`` [rad], ``alpha``, ``beta``; output ``i`` [A].
    """
    lam = ca.SX.sym("flux")
    th = ca.SX.sym("theta")
    a_c = ca.SX.sym("alpha", degree + 1)
    b_c = ca.SX.sym("beta", degree + 1)
    a = polyval([a_c[k] for k in range(degree + 1)], th)
    b = polyval([b_c[k] for k in range(degree + 1)], th)
    return ca.Function(
        "coil_current", [lam, th, a_c, b_c], [b * lam / (a - lam)],
        ["flux", "theta", "alpha", "beta"], ["i"],
    )


def mirror(coil: str) -> float:
    """Sign s with which a coil sees the joint angle: lambda_coil(theta) = lambda_L(s theta).

    Parameters
    ----------
    coil : {"left", "right"}
        Which coil.

    Returns
    -------
    float
        +1.0 for the left coil, -1.0 for the right coil.

    Raises
    ------
    DomainError
        If ``coil`` is not one of :data:`COILS`.
    """
    if coil not in COILS:
        raise DomainError(f"coil: expected one of {COILS}, got {coil!r}")
    return 1.0 if coil == "left" else -1.0


def coil_symbolic(theta, i, alpha, beta, coil: str = "left"):
    """Symbolic (CasADi) flux, dflux/di, dflux/dtheta, co-energy and torque of one coil.

    ``alpha`` and ``beta`` may be numbers or CasADi symbols (the fit uses symbols).
    The derivatives and the torque are with respect to the joint angle, so the
    mirror's chain rule is applied for the right coil.

    Parameters
    ----------
    theta : casadi.SX or casadi.MX or float
        Joint angle [rad].
    i : casadi.SX or casadi.MX or float
        Coil current [A].
    alpha : sequence of float or casadi.SX/MX
        Coefficients of alpha(theta) [Wb], highest power first (eq 16).
    beta : sequence of float or casadi.SX/MX
        Coefficients of beta(theta) [A], highest power first (eq 16).
    coil : {"left", "right"}
        Which coil.

    Returns
    -------
    tuple of casadi expressions
        Flux linkage [Wb] (eq 16), d lambda / d i [H] and d lambda / d theta [Wb/rad]
        (eq 17), co-energy [J] (eq 18) and torque [N m] (eq 19).
    """
    s = mirror(coil)
    deg = (alpha.numel() if hasattr(alpha, "numel") else len(alpha)) - 1
    lam, li, lth, w, tau = coil_function(deg)(s * theta, i, alpha, beta)
    return lam, li, s * lth, w, s * tau


def check_domain(theta, current, coeffs: FluxCoeffs, on_error: str = "raise", what="flux model"):
    """Check that eq 16 is evaluated where it holds.

    alpha > 0 and beta > 0 at every angle and i >= 0 are required (``on_error``
    = "raise" raises :class:`DomainError`, "warn" warns); a current above
    ``coeffs.current_valid_A`` only warns (the fit is not trusted there).

    Parameters
    ----------
    theta : float or array_like
        Angles [rad] at which alpha and beta are evaluated (already mirrored for the
        right coil).
    current : float or array_like
        Coil currents [A].
    coeffs : FluxCoeffs
        Coefficients of alpha(theta) and beta(theta).
    on_error : {"raise", "warn"}
        What to do when alpha, beta or the current is out of its domain.
    what : str
        Name of the caller used in the message.

    Raises
    ------
    DomainError
        When ``on_error`` is "raise" and the inputs are outside the domain.
    """
    theta = np.asarray(theta, dtype=float)
    current = np.asarray(current, dtype=float)
    problems = []
    if np.any(current < 0):
        problems.append(f"current {current.min():.4g} A < 0")
    if theta.size:
        a = coeffs.alpha_at(theta)
        b = coeffs.beta_at(theta)
        if np.any(a <= 0):
            problems.append(f"alpha(theta) <= 0 at theta = {theta.ravel()[np.argmin(a)]:.4g} rad")
        if np.any(b <= 0):
            problems.append(f"beta(theta) <= 0 at theta = {theta.ravel()[np.argmin(b)]:.4g} rad")
    if problems:
        msg = f"{what} outside its domain: " + "; ".join(problems)
        if on_error == "raise":
            raise DomainError(msg)
        warnings.warn(msg, stacklevel=3)
    if current.size and current.max() > coeffs.current_valid_A:
        warnings.warn(
            f"{what}: current {current.max():.3g} A above the fit's validity "
            f"({coeffs.current_valid_A:g} A)", stacklevel=3,
        )


@functools.lru_cache(maxsize=64)
def _mapped(builder, degree: int, n: int) -> ca.Function:
    """``builder(degree)`` mapped over ``n`` points (cached: building a map costs ~0.4 ms)."""
    return builder(degree).map(n)


def _evaluate(theta, current, coeffs: FluxCoeffs, coil: str, out: int, check: str):
    theta, current = np.broadcast_arrays(np.asarray(theta, float), np.asarray(current, float))
    s = mirror(coil)
    if check != "off":
        check_domain(s * theta, current, coeffs, on_error=check)
    n = theta.size
    if n == 0:
        return np.zeros(theta.shape)
    f = _mapped(coil_function, coeffs.degree, n)
    res = f(s * theta.ravel()[None, :], current.ravel()[None, :], coeffs.alpha, coeffs.beta)
    val = np.asarray(res[out]).reshape(theta.shape)
    if out in (2, 4):  # d/dtheta picks up the mirror sign
        val = s * val
    return val if val.ndim else float(val)


def flux_linkage(theta, current, coeffs: FluxCoeffs, coil: str = "left", check: str = "raise"):
    """Flux linkage lambda(theta, i) [Wb] of one coil (eq 16); numpy broadcasting.

    Parameters
    ----------
    theta : float or array_like
        Joint angle [rad] of the module carrying the coil.
    current : float or array_like
        Coil current [A], >= 0; broadcast against ``theta``.
    coeffs : FluxCoeffs
        Coefficients of alpha(theta) and beta(theta) (eq 16).
    coil : {"left", "right"}
        Which coil; the right coil is the mirror image of the left one.
    check : {"raise", "warn", "off"}
        What to do outside the model's domain (see :func:`check_domain`).

    Returns
    -------
    numpy.ndarray or float
        Flux linkage [Wb], of the broadcast shape (a float for scalar inputs).
    """
    return _evaluate(theta, current, coeffs, coil, 0, check)


def incremental_inductance(theta, current, coeffs, coil="left", check="raise"):
    """d lambda / d i [H] at fixed angle (eq 17): alpha beta / (beta + i)^2.

    Parameters
    ----------
    theta : float or array_like
        Joint angle [rad] of the module carrying the coil.
    current : float or array_like
        Coil current [A], >= 0; broadcast against ``theta``.
    coeffs : FluxCoeffs
        Coefficients of alpha(theta) and beta(theta) (eq 16).
    coil : {"left", "right"}
        Which coil; the right coil is the mirror image of the left one.
    check : {"raise", "warn", "off"}
        What to do outside the model's domain (see :func:`check_domain`).

    Returns
    -------
    numpy.ndarray or float
        Incremental inductance [H].
    """
    return _evaluate(theta, current, coeffs, coil, 1, check)


def motional_coefficient(theta, current, coeffs, coil="left", check="raise"):
    """d lambda / d theta [Wb/rad] at fixed current (eq 17, the back-emf per rad/s).

    Parameters
    ----------
    theta : float or array_like
        Joint angle [rad] of the module carrying the coil.
    current : float or array_like
        Coil current [A], >= 0; broadcast against ``theta``.
    coeffs : FluxCoeffs
        Coefficients of alpha(theta) and beta(theta) (eq 16).
    coil : {"left", "right"}
        Which coil; the right coil is the mirror image of the left one.
    check : {"raise", "warn", "off"}
        What to do outside the model's domain (see :func:`check_domain`).

    Returns
    -------
    numpy.ndarray or float
        Motional coefficient [Wb/rad] (equivalently V s/rad).
    """
    return _evaluate(theta, current, coeffs, coil, 2, check)


def coenergy(theta, current, coeffs, coil="left", check="raise"):
    """Magnetic co-energy W'(theta, i) [J] (eq 18).

    Parameters
    ----------
    theta : float or array_like
        Joint angle [rad] of the module carrying the coil.
    current : float or array_like
        Coil current [A], >= 0; broadcast against ``theta``.
    coeffs : FluxCoeffs
        Coefficients of alpha(theta) and beta(theta) (eq 16).
    coil : {"left", "right"}
        Which coil; the right coil is the mirror image of the left one.
    check : {"raise", "warn", "off"}
        What to do outside the model's domain (see :func:`check_domain`).

    Returns
    -------
    numpy.ndarray or float
        Co-energy [J].
    """
    return _evaluate(theta, current, coeffs, coil, 3, check)


def torque(theta, current, coeffs: FluxCoeffs, coil: str = "left", check: str = "raise"):
    """Electromagnetic torque tau(theta, i) = dW'/dtheta [N m] of one coil (eq 19).

    Parameters
    ----------
    theta : float or array_like
        Joint angle [rad] of the module carrying the coil.
    current : float or array_like
        Coil current [A], >= 0; broadcast against ``theta``.
    coeffs : FluxCoeffs
        Coefficients of alpha(theta) and beta(theta) (eq 16).
    coil : {"left", "right"}
        Which coil; the right coil is the mirror image of the left one.
    check : {"raise", "warn", "off"}
        What to do outside the model's domain (see :func:`check_domain`).

    Returns
    -------
    numpy.ndarray or float
        Torque on the joint [N m] (positive for the left coil, negative for the right).
    """
    return _evaluate(theta, current, coeffs, coil, 4, check)


def current_from_flux(flux, theta, coeffs: FluxCoeffs, coil: str = "left"):
    """Coil current i(lambda, theta) [A], the closed-form inverse of eq 16.

    i = beta lambda / (alpha - lambda); no domain check is made.

    Parameters
    ----------
    flux : float or array_like
        Flux linkage [Wb].
    theta : float or array_like
        Joint angle [rad]; broadcast against ``flux``.
    coeffs : FluxCoeffs
        Coefficients of alpha(theta) and beta(theta).
    coil : {"left", "right"}
        Which coil.

    Returns
    -------
    numpy.ndarray or float
        Coil current [A].
    """
    flux, theta = np.broadcast_arrays(np.asarray(flux, float), np.asarray(theta, float))
    s = mirror(coil)
    n = flux.size
    f = _mapped(current_function, coeffs.degree, max(n, 1))
    res = f(flux.ravel()[None, :], s * theta.ravel()[None, :], coeffs.alpha, coeffs.beta)
    val = np.asarray(res).reshape(flux.shape)
    return val if val.ndim else float(val)


def field_energy(theta, current, coeffs, coil="left", check="raise"):
    """Stored magnetic field energy W = lambda i - W' [J].

    Parameters
    ----------
    theta : float or array_like
        Joint angle [rad] of the module carrying the coil.
    current : float or array_like
        Coil current [A], >= 0; broadcast against ``theta``.
    coeffs : FluxCoeffs
        Coefficients of alpha(theta) and beta(theta) (eq 16).
    coil : {"left", "right"}
        Which coil; the right coil is the mirror image of the left one.
    check : {"raise", "warn", "off"}
        What to do outside the model's domain (see :func:`check_domain`).

    Returns
    -------
    numpy.ndarray or float
        Field energy [J].
    """
    return (flux_linkage(theta, current, coeffs, coil, check) * np.asarray(current, float)
            - coenergy(theta, current, coeffs, coil, check))
