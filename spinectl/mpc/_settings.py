"""NMPC settings: the ``[mpc]`` table of the parameter file, checked field by field."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..params import SpineParams

DEG = np.pi / 180.0
MODES = ("converged", "rti")
INTEGRATORS = ("heun", "rk4")
QP_SOLVERS = ("hpipm-ocp", "hpipm", "osqp", "qrqp")

#: Status codes in the per-call statistics (``info["status"]``).
STATUS = {0: "solved", 1: "solved to acceptable level", 2: "iteration limit",
          3: "infeasible", 4: "solver failure", 5: "exception",
          6: "solved with the angle bounds relaxed"}
_OK = (0, 1, 6)
#: Fallback codes (``info["fallback"]``): 0 none, 1 shifted previous plan, 2 safe duty.
FALLBACK = {0: "none", 1: "shifted previous plan", 2: "safe duty (coils off)"}

_N_WTS = 5  # track, terminal, velocity, copper, rate
_EPS_H = 1e-9  # Hessian regularisation (stage-wise blocks must be positive definite)
#: Scales of the RTI QP's variables (angle, velocity, flux, duty): typical step sizes.
_QP_SCALE = (DEG, 0.1, 0.01, 0.1)
_IPOPT_STATUS = {"Solve_Succeeded": 0, "Solved_To_Acceptable_Level": 1,
                 "Maximum_Iterations_Exceeded": 2, "Maximum_CpuTime_Exceeded": 2,
                 "Maximum_WallTime_Exceeded": 2, "Infeasible_Problem_Detected": 3,
                 "Restoration_Failed": 3}


@dataclass(frozen=True)
class MPCSettings:
    """NMPC settings: horizon, sample time, cost weights, constraints and solver options.

    Defaults are overridden by the ``[mpc]`` table of the parameter file
    (:meth:`from_params`) and then by keyword arguments of :class:`NMPC`.

    Attributes
    ----------
    horizon : int
        Shooting intervals N.
    dt_s : float
        Sample time [s] of the controller and of one shooting interval.
    substeps : int
        Runge-Kutta steps per interval.
    integrator : str
        ``"heun"`` (2nd order) or ``"rk4"``.
    track_weight : float
        Tracking weight [1/(deg^2 s)] per joint.
    terminal_weight : float
        Multiplier of the tracking weight on the last node.
    velocity_weight : float
        Weight on the joint velocities [s/rad^2].
    copper_weight : float
        Weight on the copper loss R i^2 [1/J].
    rate_weight : float
        Weight on the duty change between samples [1 per duty^2].
    current_limit_A : float or None
        Coil current limit [A]; None: ``params.electrical.current_limit_A``.
    current_margin_A : float
        The plan keeps the node currents this far below the limit [A], so that the
        current between nodes stays below it too.
    observer_gain : float
        Velocity observer gain (1: deadbeat).
    linearization_current_A : float
        The RTI linearises the plan with every coil at no less than this current [A]
        (torque ~ i^2 has no slope at 0 A); also lifts IPOPT's warm start.
    omega_bound_radps : float
        Bound on the joint velocities in the RTI QP [rad/s] (HPIPM bounds every state).
    flux_cap_fraction : float
        Bound on the planned coil flux as a fraction of the smallest alpha(theta) over
        the joint range (keeps trial points inside the flux model's domain).
    ipopt_max_iter, ipopt_tol, ipopt_mu_init : int, float, float
        IPOPT options (converged mode).
    ipopt_acceptable_tol : float
        IPOPT stops at this tolerance when five successive iterations meet it but not
        ``ipopt_tol`` (the Gauss-Newton Hessian converges linearly; status 1).
    preview : bool
        True: row k of the reference handed to :meth:`NMPC.step` is the reference k
        samples ahead (the plan sees the reference over its horizon). False (default):
        the controller takes the current reference only and holds it over the horizon,
        as a controller without knowledge of the future reference would.
    qp_solver : str
        QP solver of the RTI: ``hpipm-ocp`` (HPIPM's OCP-QP interface called directly
        with a persistent workspace, :mod:`spinectl.mpc._hpipm`; needs a C compiler,
        else ``hpipm``), ``hpipm`` (the same solver through CasADi's ``conic``),
        ``osqp`` or ``qrqp``.
    qp_mode : str
        HPIPM mode: ``speed_abs``, ``speed``, ``balance`` or ``robust``.
    qp_max_iter : int
        QP iteration limit.
    qp_comp_tol : float
        HPIPM's complementarity tolerance (``res_m_max``): tight, so that coils that
        should be off are off (an interior-point duty of 1e-3 would hold 20 mA).
    qp_mu0 : float
        HPIPM's initial barrier parameter. The QP is scaled and starts at the shifted
        plan, so its solution is near: a small barrier halves the iterations.
    compile : bool
        Compile the CasADi Functions with the C compiler (cached; VM fallback).
    threads : int
        Threads (OpenMP, compiled Functions only) that share the shooting intervals'
        sensitivities: the RTI preparation and IPOPT's constraint Jacobian. Default 1:
        the written-out sensitivities take 0.45 ms on one core, and waking a second
        thread once a sample costs about what it saves (measured: the same median
        wall time, more CPU time, in the RTI and in IPOPT).
    """

    horizon: int = 20
    dt_s: float = 2e-3
    substeps: int = 3
    integrator: str = "heun"
    track_weight: float = 1.0
    terminal_weight: float = 10.0
    velocity_weight: float = 0.0
    copper_weight: float = 0.01
    rate_weight: float = 1e-3
    current_limit_A: float | None = None
    current_margin_A: float = 0.1
    observer_gain: float = 1.0
    linearization_current_A: float = 0.01
    omega_bound_radps: float = 50.0
    flux_cap_fraction: float = 0.9
    ipopt_max_iter: int = 600
    ipopt_tol: float = 1e-6
    ipopt_mu_init: float = 1e-5
    ipopt_acceptable_tol: float = 1e-4
    preview: bool = False
    qp_solver: str = "hpipm-ocp"
    qp_mode: str = "speed_abs"
    qp_max_iter: int = 30
    qp_comp_tol: float = 1e-9
    qp_mu0: float = 5e-7
    compile: bool = True
    threads: int = 1

    @classmethod
    def from_params(cls, params: SpineParams, **overrides) -> MPCSettings:
        """Defaults, then the ``[mpc]`` table of ``params``, then ``overrides``.

        Raises
        ------
        ConfigError
            An unknown key, a wrong type or an impossible value (one line naming it).
        """
        where = params.source or "parameters"
        table = params.sections.get("mpc", {}) or {}
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: [mpc] must be a table")
        values = {}
        for origin, src in ((f"{where}: field 'mpc.{{}}'", table),
                            ("NMPC: setting '{}'", overrides)):
            for key, val in src.items():
                if val is None and origin.startswith("NMPC"):
                    continue
                values[key] = _typed(origin.format(key), key, val)
        s = cls(**values)
        s._validate(where)
        return s

    def _validate(self, where: str):
        def bad(key, msg):
            raise ConfigError(f"{where}: field 'mpc.{key}': {msg}")

        if self.horizon < 2:
            bad("horizon", f"expected an integer >= 2, got {self.horizon}")
        if self.substeps < 1:
            bad("substeps", f"expected an integer >= 1, got {self.substeps}")
        if not self.dt_s > 0:
            bad("dt_s", f"expected a positive sample time, got {self.dt_s}")
        if self.integrator not in INTEGRATORS:
            bad("integrator", f"expected one of {INTEGRATORS}, got {self.integrator!r}")
        if self.qp_solver not in QP_SOLVERS:
            bad("qp_solver", f"expected one of {QP_SOLVERS}, got {self.qp_solver!r}")
        if self.qp_mode not in ("speed_abs", "speed", "balance", "robust"):
            bad("qp_mode", f"expected speed_abs, speed, balance or robust, got {self.qp_mode!r}")
        if not self.track_weight > 0:
            bad("track_weight", f"expected a positive weight, got {self.track_weight}")
        for key in ("terminal_weight", "velocity_weight", "copper_weight", "rate_weight",
                    "current_margin_A", "linearization_current_A", "observer_gain"):
            if getattr(self, key) < 0:
                bad(key, f"expected a value >= 0, got {getattr(self, key)}")
        if not self.rate_weight > 0 and self.qp_solver.startswith("hpipm"):
            bad("rate_weight", "must be > 0 with hpipm (the input Hessian blocks must be "
                "positive definite)")
        if self.current_limit_A is not None and not self.current_limit_A > self.current_margin_A:
            bad("current_limit_A", f"expected a limit above current_margin_A, got "
                f"{self.current_limit_A}")
        if not 0 < self.flux_cap_fraction < 1:
            bad("flux_cap_fraction", f"expected a value in (0, 1), got {self.flux_cap_fraction}")
        if not self.omega_bound_radps > 0:
            bad("omega_bound_radps", f"expected a positive bound, got {self.omega_bound_radps}")
        if not 1 <= self.threads <= 64:
            bad("threads", f"expected an integer in 1..64, got {self.threads}")
        for key in ("ipopt_max_iter", "qp_max_iter"):
            if getattr(self, key) < 0:
                bad(key, f"expected an integer >= 0, got {getattr(self, key)}")
        if not self.ipopt_tol > 0 or not self.ipopt_mu_init > 0:
            bad("ipopt_tol", "ipopt_tol and ipopt_mu_init must be positive")
        if not self.qp_comp_tol > 0:
            bad("qp_comp_tol", f"expected a positive tolerance, got {self.qp_comp_tol}")
        if not self.qp_mu0 > 0:
            bad("qp_mu0", f"expected a positive barrier parameter, got {self.qp_mu0}")

    def weights(self) -> np.ndarray:
        """The weight vector of the cost, in the order of the compiled Functions."""
        return np.array([self.track_weight, self.terminal_weight, self.velocity_weight,
                         self.copper_weight, self.rate_weight])


_FIELDS = {f.name: f for f in dataclasses.fields(MPCSettings)}
_KINDS = {"horizon": int, "substeps": int, "ipopt_max_iter": int, "qp_max_iter": int,
          "threads": int,
          "integrator": str, "qp_solver": str, "qp_mode": str, "compile": bool, "preview": bool,
          "current_limit_A": "float?"}


def _typed(name: str, key: str, val):
    if key not in _FIELDS:
        raise ConfigError(f"{name}: unknown (expected one of {', '.join(_FIELDS)})")
    kind = _KINDS.get(key, float)
    if kind == "float?":
        if val is None:
            return None
        kind = float
    if kind is bool:
        if not isinstance(val, bool):
            raise ConfigError(f"{name}: expected true or false, got {val!r}")
        return val
    if kind is int:
        if isinstance(val, bool) or not isinstance(val, int | np.integer):
            raise ConfigError(f"{name}: expected an integer, got {val!r}")
        return int(val)
    if kind is str:
        if not isinstance(val, str):
            raise ConfigError(f"{name}: expected a string, got {val!r}")
        return val
    if isinstance(val, bool) or not isinstance(val, int | float | np.integer | np.floating):
        raise ConfigError(f"{name}: expected a number, got {val!r}")
    if not np.isfinite(val):
        raise ConfigError(f"{name}: expected a finite number, got {val!r}")
    return float(val)

