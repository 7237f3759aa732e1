"""Nonlinear model predictive control (NMPC) of the spine on the full electromechanical model.

Two modes share one formulation:

* ``mode="converged"`` (controller name ``nmpc``): every sample, IPOPT solves the
  optimal control problem to its tolerance, warm started from the previous
  solution shifted by one sample (primal and dual variables).
* ``mode="rti"`` (controller name ``nmpc-rti``): the real-time iteration. Every
  sample takes ONE Gauss-Newton SQP step: a structure-exploiting QP (HPIPM through
  CasADi's ``conic`` interface) built around the shifted previous plan. The work is
  split into a *feedback* phase (from the measurement to the duty cycles: one
  compiled call for the state estimate and the first-order correction of the
  prepared QP for the new initial state and reference, then one QP solve) and a
  *preparation* phase done right after the duty cycles are known, for the next
  sample (shift the plan, predict the next initial state, linearise the model and
  build the QP: one compiled call, whose shooting sensitivities can run on
  ``threads`` OpenMP threads). The QP's data pass between the calls as CasADi
  matrices, never through numpy.

Formulation (both modes)
------------------------
Direct multiple shooting over ``horizon`` samples of ``dt_s`` (defaults in the
``[mpc]`` table of the parameter file). States: the model's x = (theta, omega,
lam_L, lam_R) (4N). Inputs: the buck duty cycles d in [0, 1] (2N), held over a
sample (zero-order hold, exactly what the simulator applies). Duty cycles and not
current references: the controller then *knows* the coil dynamics, the bus-voltage
limit and the back-emf, needs no inner loop to tune, and the current limit is a
constraint of the plan instead of a saturation of an inner loop; the price is a
sample time short enough for the electrical time constants (L/R of 2-40 ms here,
2 ms default sample, 40 ms horizon).

The prediction model is the SAME CasADi expression as the simulator's plant:
:attr:`spinectl.model.Spine.ode` (free joints), integrated over a sample with an
explicit Runge-Kutta scheme (Heun, 3 substeps of 0.67 ms by default; ``rk4``
optional); :meth:`NMPC.reset` checks that the steps are stable for every mode of the
model's Jacobian (the fastest, an overdamped alternating-velocity mode of the chain,
is near 1500 1/s) and names ``mpc.substeps`` otherwise. The
plant's contact model (Fig 8) is not smooth; as DESIGN.md 2.6 says, the
optimisation replaces it with the box constraint ``|theta| <= theta_max`` on every
node. Two guards keep trial points inside the flux model's domain: the model is
evaluated at ``min(lam, FLUX_CAP alpha(theta))`` (the plant's own guard, inactive
below about 5 A), and the plan's flux is bounded by ``flux_cap_fraction`` times the
smallest alpha over the joint range.

Constraints: ``|theta_k| <= theta_max``, ``0 <= i_k <= current_limit_A -
current_margin_A`` at the nodes k = 1..N (lam >= 0 is i >= 0), ``0 <= d <= 1``.
References beyond the joint range are clipped to it (the plan then holds the stop
instead of pressing against a constraint it cannot meet).

Cost (least squares, per sample of ``dt_s``)::

    sum_k dt [ w_track m_k sum_j ((theta_jk - r_jk) / 1 deg)^2 + w_vel |omega_k|^2
               + w_cu R (|i_L,k|^2 + |i_R,k|^2) ]  +  w_rate sum_k |d_k - d_k-1|^2

with m_k = 1, and ``terminal_weight`` on the last node; d_-1 is the duty applied
at the previous sample. The reference may vary over the horizon: row k of the
preview handed to :meth:`NMPC.step` is the reference k samples ahead. The copper
loss R i^2 is the model's own output (:attr:`Spine.outputs`).

Hessian: Gauss-Newton (J^T J of the residuals above) in both modes; IPOPT gets it
with the coupling of successive inputs, the RTI QP without that coupling (HPIPM
needs stage-wise blocks; the gradient stays exact, so both converge to the same
optimum). Two details make the RTI work with a reluctance actuator: the torque is
quadratic in the coil flux, so a linearisation at zero flux sees no control
authority; the preparation therefore lifts the plan's coil flux to at least that
of ``linearization_current_A`` before linearising (and IPOPT's warm start gets the
same lift). The current limit enters the QP as a bound on each node's flux, the
flux of the limit current at the node's planned angle (cheaper than a general
constraint; it drops the limit's angle dependence, so where the limit is active
the RTI's fixed point differs slightly from the NLP's optimum). The initial state is
eliminated from the QP (HPIPM's first stage has no state), so no equality bounds,
and the QP's variables are scaled to their typical step sizes (1 deg, 0.1 rad/s,
10 mWb, 0.1 duty), which halves HPIPM's iterations.

State estimate (every sample): theta is the measured angle; the coil flux follows
from the measured currents (clipped at 0) through eq 16, the expression of
:meth:`Spine.flux_for_current`; omega comes from a predictor-corrector observer,
omega = omega_pred + observer_gain (theta_meas - theta_pred) / dt, where the
prediction integrates the model over the last sample with the applied duty
(gain 1: the finite difference of the measured angles corrected by the model's
acceleration); a predicted angle past a stop is put at the stop, at rest, as the
plant's inelastic contact does.

Robustness: a solver failure (not converged, infeasible, NaN, an exception) never
stops the loop. A problem the solver cannot solve is first solved again with the
angle bounds relaxed halfway to the edge of the flux model's domain (typically the
spine heading into a stop faster than the coils can brake it; status 6, recorded as
an event). If that fails too, the controller applies the previous successful plan
shifted by the samples since it was computed; once that is used up, the safe duty
0 (coils off).
Every failure is appended to :attr:`NMPC.events`; every call returns statistics
(``solve_time_s``: wall time of the whole call; ``feedback_time_s``: from the
measurement to the duty cycles; ``prep_time_s``: the RTI preparation;
``cpu_time_s``; ``iterations``; ``status`` code, see :data:`STATUS`; ``success``;
``fallback`` code, see :data:`FALLBACK`; ``cost``: the plan's objective) that
:func:`spinectl.simulate.run_python` collects in ``SimResult.stats``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .codegen import compile_enabled, compiled, parallel_map
from .errors import ConfigError
from .model import Spine
from .params import SpineParams
from .simulate import PyController, SimResult

DEG = np.pi / 180.0
MODES = ("converged", "rti")
INTEGRATORS = ("heun", "rk4")
QP_SOLVERS = ("hpipm", "osqp", "qrqp")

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


# --------------------------------------------------------------------------- settings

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
    qp_solver : str
        QP solver of the RTI: ``hpipm`` (structure exploiting), ``osqp`` or ``qrqp``.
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
    qp_solver: str = "hpipm"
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
        if not self.rate_weight > 0 and self.qp_solver == "hpipm":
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
          "integrator": str, "qp_solver": str, "qp_mode": str, "compile": bool,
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


# --------------------------------------------------------------------------- the OCP

def _on_nonzeros(sp: ca.Sparsity, value) -> ca.DM:
    """A constant with the sparsity ``sp``: ``value(rows, cols)`` at its nonzeros."""
    return ca.DM(sp, value(np.array(sp.row()), np.array(sp.get_col())))


def _integrators(ode, ode_s, nx, nu, npar, substeps, method):
    """``(x, u, p, dt) -> x_next`` and ``-> (x_next, A, B)`` by an explicit Runge-Kutta
    scheme with forward sensitivities: ``ode_s(x, u, p, S) -> (xdot, dS)`` propagates
    S = d x / d (x_0, u) = [A B] through the stages."""
    x = ca.MX.sym("x", nx)
    u = ca.MX.sym("u", nu)
    p = ca.MX.sym("p", npar)
    dt = ca.MX.sym("dt")
    h = dt / substeps
    if method == "rk4":
        a_rows, b_w = ([], [0.5], [0, 0.5], [0, 0, 1]), (1 / 6, 1 / 3, 1 / 3, 1 / 6)
    else:  # heun: explicit trapezoidal rule
        a_rows, b_w = ([], [1.0]), (0.5, 0.5)
    xk = x
    for _ in range(substeps):
        ks = []
        for row in a_rows:
            xi = xk
            for c, k in zip(row, ks, strict=False):
                if c:
                    xi = xi + h * c * k
            ks.append(ode(xi, u, p))
        for b, k in zip(b_w, ks, strict=True):
            xk = xk + h * b * k
    f_val = ca.Function("mpc_F", [x, u, p, dt], [xk], ["x", "u", "p", "dt"], ["x_next"])
    xk = x
    sk = ca.MX(ca.DM(np.hstack([np.eye(nx), np.zeros((nx, nu))])))
    for _ in range(substeps):
        ks, dks = [], []
        for row in a_rows:
            xi, si = xk, sk
            for c, k, dk in zip(row, ks, dks, strict=False):
                if c:
                    xi = xi + h * c * k
                    si = si + h * c * dk
            fk, dk = ode_s(xi, u, p, si)
            ks.append(fk)
            dks.append(dk)
        for b, k, dk in zip(b_w, ks, dks, strict=True):
            xk = xk + h * b * k
            sk = sk + h * b * dk
    f_sens = ca.Function("mpc_F_sens", [x, u, p, dt], [xk, sk[:, :nx], sk[:, nx:]],
                         ["x", "u", "p", "dt"], ["x_next", "A", "B"])
    return f_val, f_sens


class _OCP:
    """Multiple-shooting structure for one (joints, flux degree, horizon, integrator).

    Plan vector ``w = [u_0, x_1, u_1, ..., x_N-1, u_N-1, x_N]`` (x_0 is a parameter).
    Parameter vector ``prm = [x_0, u_prev, p, dt, weights, ref (N+1 rows), i_max, i_lin]``.
    Every numeric value (model parameters, weights, sample time, limits) is an input,
    so one compiled set serves every perturbation and tuning.
    """

    def __init__(self, model: Spine, horizon: int, substeps: int, method: str,
                 threads: int = 1):
        lay = model.layout
        self.n, self.nx, self.nu, self.N = n, nx, nu, _ = model.n, lay.nx, lay.nu, horizon
        # the intervals' sensitivities on several threads (compiled code only: CasADi's VM
        # has no OpenMP)
        self.threads = threads if compile_enabled() else 1
        self.npar = npar = lay.np
        pn = lay.p_names()
        self.i_res = pn.index("coil_resistance_ohm")
        self.i_lim = pn.index("joint_limit_rad")
        self.i_load = pn.index("load_kg")
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", nu)
        p = ca.SX.sym("p", npar)
        dt = ca.SX.sym("dt")
        th = x[:n]
        # the plant's flux guard lam <= FLUX_CAP alpha(theta) (inactive in normal operation)
        cap_l, cap_r = model.flux_cap(th, p)
        xg = ca.vertcat(x[:2 * n], ca.fmin(x[2 * n:3 * n], cap_l), ca.fmin(x[3 * n:], cap_r))
        # the model's free dynamics (no contact), common subexpressions shared
        xdot = ca.cse(model.ode(xg, u, ca.DM.zeros(n), p))
        ode = ca.Function("mpc_ode", [x, u, p], [xdot])
        jx, ju = ca.jacobian(xdot, x), ca.jacobian(xdot, u)
        self.ode_j = ca.Function("mpc_ode_jac", [x, u, p], ca.cse([xdot, jx, ju]))
        # a stage's sensitivity: d xdot / d (x_0, u) = J_x S + [0 J_u] for S = d x / d (x_0, u),
        # with the product written out on the Jacobian's nonzeros (a third faster than a
        # sparse product at run time)
        sens = ca.SX.sym("S", nx, nx + nu)
        ode_s = ca.Function("mpc_ode_sens", [x, u, p, sens],
                            ca.cse([xdot, ca.mtimes(jx, sens) + ca.horzcat(ca.SX(nx, nx), ju)]))
        self.substeps = substeps
        self.F, self.F_sens = _integrators(ode, ode_s, nx, nu, npar, substeps, method)
        i_l, i_r, *_ = model.outputs(x, u, p)
        cur = ca.vertcat(i_l, i_r)
        self.node_cur = ca.Function("mpc_cur", [x, p], [cur, ca.jacobian(cur, x)])
        ref = ca.SX.sym("ref", n)
        wts = ca.SX.sym("wts", _N_WTS)
        mult = ca.SX.sym("mult")
        res = ca.vertcat(ca.sqrt(dt * wts[0] * mult) * (th - ref) / DEG,
                         ca.sqrt(dt * wts[2]) * x[n:2 * n],
                         ca.sqrt(dt * wts[3] * p[self.i_res]) * cur)
        jr = ca.jacobian(res, x)
        grad_node = 2 * ca.mtimes(jr.T, res)
        self.node_cost = ca.Function(
            "mpc_node_cost", [x, ref, p, dt, wts, mult],
            [ca.sumsqr(res), grad_node, 2 * ca.mtimes(jr.T, jr)])
        # how the node's Gauss-Newton gradient moves with its reference (linear in it: a
        # change dref is exact)
        dref = ca.SX.sym("dref", n)
        self.node_grad_ref = ca.Function(
            "mpc_grad_ref", [x, ref, p, dt, wts, mult, dref],
            [ca.jtimes(grad_node, ref, dref)])
        # coil flux at a given current and the node's angle (eq 16; right coil mirrored)
        icur = ca.SX.sym("i")
        ones = ca.DM.ones(n)
        lam_at = ca.vertcat(*model.flux_of_current(th, icur * ones, icur * ones, p))
        self.node_flux_at = ca.Function("mpc_flux_at", [x, p, icur], [lam_at])
        self.node_lift = ca.Function("mpc_lift", [x, p, icur],
                                     [ca.vertcat(x[:2 * n], ca.fmax(x[2 * n:], lam_at))])
        self._indices()
        self._assemble()
        self._estimator(model)
        self._feedback()
        self._compiled = {}

    def _indices(self):
        nx, nu, N = self.nx, self.nu, self.N
        self.nw = N * (nx + nu)
        self.iu = np.array([np.arange(nu) if k == 0 else nu + (k - 1) * (nx + nu) + nx
                            + np.arange(nu) for k in range(N)])
        self.ix = np.array([nu + (k - 1) * (nx + nu) + np.arange(nx) for k in range(1, N + 1)])
        self.prm_sizes = [nx, nu, self.npar, 1, _N_WTS, self.n * (N + 1), 1, 1]
        self.nprm = int(sum(self.prm_sizes))
        self.ng = N * nx + N * 2 * self.n
        # QP variable scaling dw = S dz: typical sizes of the steps (fewer HPIPM iterations)
        n = self.n
        self.scale = np.empty(self.nw)
        self.scale[self.iu] = _QP_SCALE[3]
        for j, sl in enumerate((slice(0, n), slice(n, 2 * n), slice(2 * n, nx))):
            self.scale[self.ix[:, sl]] = _QP_SCALE[j]

    def _assemble(self):
        n, nx, nu, N, nw = self.n, self.nx, self.nu, self.N, self.nw
        W = ca.MX.sym("w", nw)
        PRM = ca.MX.sym("prm", self.nprm)
        X0, UPREV, P, DT, WTS, REF, IMAX, ILIN = ca.vertsplit(
            PRM, np.cumsum([0] + self.prm_sizes).tolist())
        REF = ca.reshape(REF, n, N + 1)
        U = ca.horzcat(*[W[self.iu[k].tolist()] for k in range(N)])
        X = ca.horzcat(*[W[self.ix[k].tolist()] for k in range(N)])
        XS = ca.horzcat(X0, X[:, :N - 1])  # shooting start of intervals 0..N-1
        mult = (ca.MX(ca.DM(np.r_[np.ones(N - 1), 0.0]).T)
                + ca.MX(ca.DM(np.r_[np.zeros(N - 1), 1.0]).T) * WTS[1])
        # objective and constraints: gaps F(x_k, u_k) - x_k+1 = 0, node currents <= i_max
        gaps = self.F.map(N)(XS, U, P, DT) - X
        cur, cjac = self.node_cur.map(N)(X, P)
        lc, gc, hc = self.node_cost.map(N)(X, REF[:, 1:], P, DT, WTS, mult)
        rate = ca.horzcat(U[:, 0] - UPREV, U[:, 1:] - U[:, :N - 1])
        f = ca.sum2(lc) + WTS[4] * ca.sumsqr(rate)
        self.fg = ca.Function("mpc_fg", [W, PRM], [f, ca.vertcat(ca.vec(gaps), ca.vec(cur))],
                              ["x", "p"], ["f", "g"])
        # exact gradient (d rate^2 / d u_k = 2 (r_k - r_k+1))
        du = ca.horzcat(rate[:, :N - 1] - rate[:, 1:], rate[:, N - 1]) * (2 * WTS[4])
        parts = [du[:, 0]]
        for k in range(1, N):
            parts += [gc[:, k - 1], du[:, k]]
        parts.append(gc[:, N - 1])
        grad = ca.vertcat(*parts)
        self.grad_f = ca.Function("mpc_grad_f", [W, PRM], [f, grad], ["x", "p"], ["f", "grad"])
        # Gauss-Newton Hessian: stage-wise blocks (QP) + the input coupling (IPOPT)
        hb = ca.horzsplit(hc, nx)
        eye_u = ca.MX(ca.DM.eye(nu))
        eye_x = ca.MX(ca.DM.eye(nx))
        blocks = [2 * WTS[4] * 2 * eye_u]
        for k in range(1, N):
            blocks += [hb[k - 1] + _EPS_H * eye_x, 2 * WTS[4] * (2 if k < N - 1 else 1) * eye_u]
        blocks.append(hb[N - 1] + _EPS_H * eye_x)
        h_qp = ca.diagcat(*blocks)
        coup = np.zeros((nw, nw))
        for k in range(N - 1):
            coup[self.iu[k], self.iu[k + 1]] = -1.0
            coup[self.iu[k + 1], self.iu[k]] = -1.0
        h_full = h_qp + 2 * WTS[4] * ca.MX(ca.sparsify(ca.DM(coup)))
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", self.ng)
        self.hess_l = ca.Function("mpc_hess_l", [W, PRM, lam_f, lam_g],
                                  [lam_f * ca.triu(h_full)],
                                  ["x", "p", "lam_f", "lam_g"], ["hess"])
        # constraint Jacobian; the dynamics rows in HPIPM's order (x_0 eliminated)
        xn, a_s, b_s = parallel_map(self.F_sens, N, self.threads)(XS, U, P, DT)
        ab, bb = ca.horzsplit(a_s, nx), ca.horzsplit(b_s, nu)
        minus_i = ca.MX(-ca.DM.eye(nx))
        rows = [ca.horzcat(bb[0], minus_i, ca.MX(nx, nw - nu - nx))]
        for k in range(1, N):
            c0 = nu + (k - 1) * (nx + nu)
            rows.append(ca.horzcat(ca.MX(nx, c0), ab[k], bb[k], minus_i,
                                   ca.MX(nx, nw - c0 - 2 * nx - nu)))
        a_dyn = ca.vertcat(*rows)
        gaps_s = ca.vec(xn - X)
        cb = ca.horzsplit(cjac, nx)
        crows = []
        for k in range(1, N + 1):
            c0 = nu + (k - 1) * (nx + nu)
            crows.append(ca.horzcat(ca.MX(2 * n, c0), cb[k - 1], ca.MX(2 * n, nw - c0 - nx)))
        self.jac_g = ca.Function("mpc_jac_g", [W, PRM],
                                 [ca.vertcat(gaps_s, ca.vec(cur)),
                                  ca.vertcat(a_dyn, ca.vertcat(*crows))],
                                 ["x", "p"], ["g", "jac"])
        # warm start: shift the plan by one sample (the new last node integrated), then lift
        # the coil flux to that of the linearisation current
        SHIFT = ca.MX.sym("shift")
        x_end = self.F(X[:, N - 1], U[:, N - 1], P, DT)
        Us = ca.if_else(SHIFT, ca.horzcat(U[:, 1:], U[:, N - 1]), U)
        Xs = ca.if_else(SHIFT, ca.horzcat(X[:, 1:], x_end), X)
        Xl = self.node_lift.map(N)(Xs, P, ILIN)
        wl = [Us[:, 0]]
        for k in range(1, N):
            wl += [Xl[:, k - 1], Us[:, k]]
        wl.append(Xl[:, N - 1])
        w_lift = ca.vertcat(*wl)
        self.warm = ca.Function("mpc_warm", [W, PRM, SHIFT], [w_lift],
                                ["w", "p", "shift"], ["w0"])
        # RTI preparation: the plan after the last QP step (w_lin + S dz), x0 = prediction of
        # the next state, shifted and lifted plan, QP. The numeric inputs come as one vector
        # [prm, shift] with u_prev = the duty applied now.
        sc = ca.DM(self.scale)
        WLIN = ca.MX.sym("w_lin", nw)
        DZ = ca.MX.sym("dz", nw)
        XHAT = ca.MX.sym("x_hat", nx)
        NUM = ca.MX.sym("num", self.nprm + 1)
        prm, shift = NUM[:self.nprm], NUM[self.nprm]
        _, unow, *rest = ca.vertsplit(prm, np.cumsum([0] + self.prm_sizes).tolist())
        x0n = ca.if_else(shift, self.F(XHAT, unow, rest[0], rest[1]), XHAT)
        prm_n = ca.vertcat(x0n, unow, *rest)
        wlin = self.warm(WLIN + sc * DZ, prm_n, shift)
        hq, gq, aq, bq, a0, lmax, fq = ca.Function(
            "mpc_qp_at", [W, PRM],
            [h_qp, grad, a_dyn, gaps_s, ab[0], self.node_flux_at.map(N)(X, P, IMAX), f])(
                wlin, prm_n)
        # the QP in scaled variables: S H S and A S, elementwise on the nonzeros
        hq = hq * _on_nonzeros(hq.sparsity(), lambda r, c: self.scale[r] * self.scale[c])
        gq = gq * sc
        aq = aq * _on_nonzeros(aq.sparsity(), lambda r, c: self.scale[c])
        self.prepare = ca.Function(
            "mpc_prepare", [WLIN, DZ, XHAT, NUM],
            [x0n, wlin, hq, gq, aq, bq, a0, lmax, fq],
            ["w", "dz", "x_hat", "num"],
            ["x0", "w_lin", "H", "grad", "A", "gaps", "A0", "flux_max", "f"])
        self.H_sp = hq.sparsity()
        self.A_sp = aq.sparsity()
        self.hpipm_struct = {"N": N, "nx": [0] + [nx] * N, "nu": [nu] * N + [0],
                             "ng": [0] * (N + 1)}

    def _estimator(self, model: Spine):
        """``(meas, x_prev, u_prev, p, dt, gain, first) -> (x_hat, x_pred)``."""
        n, nx, nu = self.n, self.nx, self.nu
        meas = ca.MX.sym("meas", 3 * n)
        xp = ca.MX.sym("x_prev", nx)
        up = ca.MX.sym("u_prev", nu)
        p = ca.MX.sym("p", self.npar)
        dt = ca.MX.sym("dt")
        gain = ca.MX.sym("gain")
        first = ca.MX.sym("first")
        x_pred = ca.if_else(first, xp, self.F(xp, up, p, dt))
        th = meas[:n]
        i_l = ca.fmax(meas[n:2 * n], 0)
        i_r = ca.fmax(meas[2 * n:], 0)
        # coil flux from the measured currents (eq 16, the model's own Function)
        lam_l, lam_r = model.flux_of_current(th, i_l, i_r, p)
        # a predicted angle past a stop is at the stop, at rest (the plant's inelastic contact)
        lim = p[self.i_lim]
        th_p = x_pred[:n]
        past = ca.fabs(th_p) >= lim
        th_p = ca.fmin(ca.fmax(th_p, -lim), lim)
        om_p = ca.if_else(past, 0, x_pred[n:2 * n])
        om = om_p + gain * (th - th_p) / dt
        x_hat = ca.vertcat(th, om, lam_l, lam_r)
        self.estimate = ca.Function("mpc_estimate", [meas, xp, up, p, dt, gain, first],
                                    [x_hat, x_pred],
                                    ["meas", "x_prev", "u_prev", "p", "dt", "gain", "first"],
                                    ["x_hat", "x_pred"])

    def _feedback(self):
        """The RTI's feedback phase up to the QP: the state estimate (from the measurement,
        or a given state), the first-order correction of the prepared QP for the actual
        initial state and reference, and the scaled bounds with the current limit.

        Inputs: ``num`` = [meas, u_prev, first, use_given, x_given, ref, prep_ref] (the
        references as N+1 rows of joint angles, row after row; ``prep_ref`` is the one the
        preparation was built for), ``x_prev``, the prepared ``x0, w_lin, grad, gaps, A0,
        flux_max``, and ``const`` = [lbw, ubw, theta_relaxed, p, dt, gain, weights]
        (the plan's bounds, the relaxed angle bound and the model's numbers). Outputs:
        ``x_hat``, the QP's ``g``, ``ba`` (its equality bounds), ``lbx, ubx`` and the same
        with the angle bounds relaxed.
        """
        n, N, nx, nu, nw = self.n, self.N, self.nx, self.nu, self.nw
        sc = ca.DM(self.scale)
        nref = n * (N + 1)
        num = ca.MX.sym("num", 3 * n + nu + 2 + nx + 2 * nref)
        meas, u_prev, first, use_given, x_given, ref, ref_q = ca.vertsplit(
            num, np.cumsum([0, 3 * n, nu, 1, 1, nx, nref, nref]).tolist())
        x_prev = ca.MX.sym("x_prev", nx)
        x0q = ca.MX.sym("x0", nx)
        wq = ca.MX.sym("w_lin", nw)
        gq = ca.MX.sym("grad", nw)
        bq = ca.MX.sym("gaps", N * nx)
        a0 = ca.MX.sym("A0", nx, nx)
        fmax = ca.MX.sym("flux_max", 2 * n, N)
        const = ca.MX.sym("const", 2 * nw + 1 + self.npar + 2 + _N_WTS)
        lbw, ubw, relaxed, p, dt, gain, wts = ca.vertsplit(
            const, np.cumsum([0, nw, nw, 1, self.npar, 1, 1, _N_WTS]).tolist())
        est, _ = self.estimate(meas, x_prev, u_prev, p, dt, gain, first)
        x_hat = ca.if_else(use_given, x_given, est)
        # initial state: the gaps of the first interval move with A0 (x0 is eliminated)
        ba = -ca.vertcat(bq[:nx] + ca.mtimes(a0, x_hat - x0q), bq[nx:])
        # reference: the nodes' gradients move with it (node_grad_ref), in scaled variables
        mult = ca.horzcat(ca.DM.ones(1, N - 1), wts[1])  # the terminal weight, as in the cost
        refs = ca.reshape(ref_q, n, N + 1)[:, 1:]
        dref = ca.reshape(ref - ref_q, n, N + 1)[:, 1:]
        xs = ca.horzcat(*[wq[self.ix[k].tolist()] for k in range(N)])
        dgrad = self.node_grad_ref.map(N)(xs, refs, p, dt, wts, mult, dref)  # (nx, N)
        rows = self.ix  # (N, nx): node k, state i; vec(dgrad) holds it at k nx + i
        sel = ca.DM.triplet(rows.ravel().tolist(), np.arange(N * nx).tolist(),
                            self.scale[rows].ravel().tolist(), nw, N * nx)
        g = gq + ca.mtimes(sel, ca.vec(dgrad))
        # current limit: the node flux at most that of the limit current at the planned angle
        rows = self.ix[:, 2 * n:]  # (N, 2n); vec of the (2n, N) flux_max holds it at k 2n + i
        sel = ca.DM.triplet(rows.ravel().tolist(), np.arange(2 * n * N).tolist(),
                            [1.0] * rows.size, nw, 2 * n * N)
        ub_f = ca.mtimes(sel.T, ubw)
        ub = ubw + ca.mtimes(sel, ca.fmin(ub_f, ca.vec(fmax)) - ub_f)
        # the angle bounds relaxed (infeasible QPs)
        th = np.zeros(nw)
        th[self.ix[:, :n]] = 1.0
        th = ca.DM(th)
        lb_r = lbw * (1 - th) - relaxed * th
        ub_r = ub * (1 - th) + relaxed * th
        self.feedback = ca.Function(
            "mpc_feedback", [num, x_prev, x0q, wq, gq, bq, a0, fmax, const],
            [x_hat, g, ba, (lbw - wq) / sc, (ub - wq) / sc, (lb_r - wq) / sc, (ub_r - wq) / sc],
            ["num", "x_prev", "x0", "w_lin", "grad", "gaps", "A0", "flux_max", "const"],
            ["x_hat", "g", "ba", "lbx", "ubx", "lbx_relaxed", "ubx_relaxed"])

    def function(self, name: str, native: bool) -> ca.Function:
        """One of the Functions, compiled (cached) when ``native``."""
        key = (name, native)
        if key not in self._compiled:
            f = getattr(self, name)
            self._compiled[key] = compiled(f, threads=self.threads) if native else f
        return self._compiled[key]

    # ------------------------------------------------------------------ layout helpers
    def split(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Plan vector -> (U of shape (N, 2N_joints), X of nodes 1..N, shape (N, 4N_joints))."""
        w = np.asarray(w, dtype=float).ravel()
        return w[self.iu], w[self.ix]

    def join(self, u, x) -> np.ndarray:
        w = np.empty(self.nw)
        w[self.iu] = u
        w[self.ix] = x
        return w


_OCPS: dict = {}


def _ocp(model: Spine, s: MPCSettings) -> _OCP:
    # the model's Functions depend on its structure only (parameters are symbolic inputs)
    key = (type(model), model.n, model.layout.degree, s.horizon, s.substeps, s.integrator,
           s.threads, compile_enabled())
    if key not in _OCPS:
        _OCPS[key] = _OCP(model, s.horizon, s.substeps, s.integrator, s.threads)
    return _OCPS[key]


# --------------------------------------------------------------------------- controller

class NMPC(PyController):
    """Nonlinear MPC of the full electromechanical spine (see the module docstring).

    Parameters
    ----------
    params : SpineParams
        The controller's model parameters (its prediction model); the tip load is
        taken from the plant's parameter vector at :meth:`reset`.
    mode : str
        ``"converged"`` (IPOPT to convergence) or ``"rti"`` (real-time iteration).
    horizon : int, optional
        Shooting intervals (default: the ``[mpc]`` table, else 20).
    dt_s : float, optional
        Sample time [s] (default: the ``[mpc]`` table, else 2 ms).
    **settings
        Any other field of :class:`MPCSettings` (weights, limits, solver options).

    Attributes
    ----------
    name : str
        ``"nmpc"`` or ``"nmpc-rti"``.
    dt_s : float
    preview : int
        Reference rows wanted by :meth:`step` (horizon + 1).
    events : list of dict
        Recorded failures: ``t_s``, ``status`` (code), ``solver_status``, ``fallback``,
        ``message``.
    settings : MPCSettings
    """

    def __init__(self, params: SpineParams, mode: str = "converged", horizon: int | None = None,
                 dt_s: float | None = None, **settings):
        if mode not in MODES:
            raise ConfigError(f"NMPC: mode must be one of {MODES}, got {mode!r}")
        self.params = params
        self.mode = mode
        self.settings = MPCSettings.from_params(params, horizon=horizon, dt_s=dt_s, **settings)
        self.name = "nmpc" if mode == "converged" else "nmpc-rti"
        self.dt_s = self.settings.dt_s
        self.preview = self.settings.horizon + 1
        self.events: list[dict] = []
        self._ocp: _OCP | None = None

    def __repr__(self):
        s = self.settings
        return (f"NMPC({self.name}: N = {s.horizon}, dt = {s.dt_s * 1e3:g} ms, {s.integrator} x"
                f"{s.substeps}, {'IPOPT' if self.mode == 'converged' else s.qp_solver.upper()})")

    # ------------------------------------------------------------------ set-up
    def reset(self, model: Spine, x0: np.ndarray, p: np.ndarray) -> None:
        """Build (or fetch the cached) problem for ``model`` and start from rest at ``x0``."""
        s = self.settings
        if model.n != self.params.n or model.layout.degree != self.params.flux.degree:
            raise ConfigError(f"NMPC: the controller's parameters have {self.params.n} joints / "
                              f"flux degree {self.params.flux.degree}, the model "
                              f"{model.n} / {model.layout.degree}")
        self.model = model
        self._ocp = ocp = _ocp(model, s)
        native = s.compile
        load = float(np.asarray(p, dtype=float)[ocp.i_load])
        self.p = model.pvec(self.params, load_kg=load)
        self.i_max = (s.current_limit_A if s.current_limit_A is not None
                      else self.params.electrical.current_limit_A) - s.current_margin_A
        self.wts = s.weights()
        n, N = ocp.n, ocp.N
        lim = float(self.p[ocp.i_lim])
        self.theta_max = lim
        self._check_stability(model, x0)
        c = self.params.flux
        # relaxed angle bound (infeasible QPs): halfway to the edge of the flux model's domain
        dom = c.domain_half_width(4 * lim)
        self.theta_relaxed = lim + 0.5 * max(dom - lim, 0.0)
        grid = np.linspace(-lim, lim, 201)
        cap = s.flux_cap_fraction * min(c.alpha_at(grid).min(), c.alpha_at(-grid).min())
        lbw = np.full(ocp.nw, -np.inf)
        ubw = np.full(ocp.nw, np.inf)
        lbw[ocp.iu], ubw[ocp.iu] = 0.0, 1.0
        lbw[ocp.ix[:, :n]], ubw[ocp.ix[:, :n]] = -lim, lim
        lbw[ocp.ix[:, 2 * n:]], ubw[ocp.ix[:, 2 * n:]] = 0.0, cap
        self._lbw, self._ubw = lbw, ubw
        self._estimate = ocp.function("estimate", native)
        self._warm = ocp.function("warm", native)
        x0 = np.asarray(x0, dtype=float).ravel()
        self.x_hat = x0.copy()
        self._zeros_x = np.zeros(ocp.nx)
        self.u_prev = np.zeros(ocp.nu)
        self.w = ocp.join(np.zeros((N, ocp.nu)), np.tile(x0, (N, 1)))
        self._ok_w = None  # the last successful plan (see _vector)
        self._age = 0
        self._first = True
        self._k = 0
        self.events = []
        self.cost = np.nan
        if self.mode == "converged":
            self._setup_ipopt(native)
        else:
            self._setup_rti(native)

    def _check_stability(self, model: Spine, x0: np.ndarray):
        """The shooting integrator must be stable for every mode of the model at ``x0``
        (explicit Runge-Kutta: |R(h lambda)| < 1 for the eigenvalues of the Jacobian)."""
        ocp, s = self._ocp, self.settings
        _, jac, _ = ocp.ode_j(x0, np.zeros(ocp.nu), self.p)
        lam = np.linalg.eigvals(np.asarray(jac))
        coef = (1, 1, 1 / 2, 1 / 6, 1 / 24) if s.integrator == "rk4" else (1, 1, 1 / 2)

        def stable(k):
            z = lam * s.dt_s / k
            return np.all(np.abs(sum(c * z**i for i, c in enumerate(coef))) < 1.0)

        if not stable(s.substeps):
            need = next(k for k in range(s.substeps + 1, 10 * s.substeps + 100) if stable(k))
            fast = lam[np.argmax(np.abs(lam))]
            raise ConfigError(
                f"{self.params.source or 'parameters'}: field 'mpc.substeps': {s.substeps} "
                f"{s.integrator} steps per {s.dt_s * 1e3:g} ms sample are unstable for the "
                f"model's fastest mode ({abs(fast):.0f} 1/s); use at least {need}")

    def _setup_ipopt(self, native: bool):
        ocp, s = self._ocp, self.settings
        w = ca.MX.sym("w", ocp.nw)
        prm = ca.MX.sym("prm", ocp.nprm)
        f, g = ocp.function("fg", native)(w, prm)
        nlp = ca.Function("nlp", [w, prm], [f, g], ["x", "p"], ["f", "g"])
        opts = {"ipopt": {"print_level": 0, "sb": "yes", "max_iter": s.ipopt_max_iter,
                          "tol": s.ipopt_tol, "mu_init": s.ipopt_mu_init,
                          "warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
                          "warm_start_mult_bound_push": 1e-6,
                          "acceptable_tol": s.ipopt_acceptable_tol, "acceptable_iter": 5},
                "print_time": False, "error_on_fail": False, "calc_lam_p": False,
                "no_nlp_grad": True, "grad_f": ocp.function("grad_f", native),
                "jac_g": ocp.function("jac_g", native), "hess_lag": ocp.function("hess_l", native)}
        self._solver = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)
        self._lbg = np.zeros(ocp.ng)
        self._ubg = np.zeros(ocp.ng)
        self._lbg[ocp.N * ocp.nx:] = -np.inf
        self._ubg[ocp.N * ocp.nx:] = self.i_max
        self._lam_g = np.zeros(ocp.ng)
        self._lam_x = np.zeros(ocp.nw)

    def _setup_rti(self, native: bool):
        ocp, s = self._ocp, self.settings
        self._prepare_fn = ocp.function("prepare", native)
        if s.qp_solver == "hpipm":
            opts = dict(ocp.hpipm_struct,
                        hpipm={"mode": s.qp_mode, "iter_max": s.qp_max_iter,
                               "res_m_max": s.qp_comp_tol, "mu0": s.qp_mu0})
        elif s.qp_solver == "osqp":
            opts = {"osqp": {"verbose": False, "max_iter": max(s.qp_max_iter, 1) * 100,
                             "eps_abs": 1e-6, "eps_rel": 1e-6}}
        else:
            opts = {"max_iter": max(s.qp_max_iter, 1), "print_iter": False,
                    "print_header": False, "print_info": False}
        self._qp = ca.conic("nmpc_qp", s.qp_solver, {"h": ocp.H_sp, "a": ocp.A_sp},
                            dict(opts, error_on_fail=False))
        n = ocp.n
        lbx = self._lbw.copy()
        ubx = self._ubw.copy()
        lbx[ocp.ix[:, n:2 * n]] = -s.omega_bound_radps
        ubx[ocp.ix[:, n:2 * n]] = s.omega_bound_radps
        self._fb_const = ca.DM(np.concatenate([lbx, ubx, [self.theta_relaxed], self.p,
                                               [self.dt_s, s.observer_gain], self.wts]))
        self._dz0 = ca.DM.zeros(ocp.nw)
        self._fb = ocp.function("feedback", native)
        self._prep = None

    def _prm(self, x0, u_prev, ref) -> np.ndarray:
        return np.concatenate([x0, u_prev, self.p, [self.dt_s], self.wts, ref.ravel(),
                               [self.i_max], [self.settings.linearization_current_A]])

    # ------------------------------------------------------------------ one sample
    def step(self, t: float, meas: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, dict]:
        """Duty cycles (2N) for the next sample from the measurement ``[theta, i_L, i_R]``
        and the reference preview (rows: now, 1, ..., N samples ahead; columns: joints)."""
        if self._ocp is None:
            raise RuntimeError("NMPC.step called before reset()")
        t0 = time.perf_counter()
        c0 = time.process_time()
        ocp = self._ocp
        ref = np.atleast_2d(np.asarray(ref, dtype=float))
        if ref.shape[0] < ocp.N + 1:  # past the end of a scenario: hold the last row
            ref = np.vstack([ref, np.repeat(ref[-1:], ocp.N + 1 - ref.shape[0], axis=0)])
        ref = np.clip(ref[:ocp.N + 1], -self.theta_max, self.theta_max)
        meas = np.asarray(meas, dtype=float)
        x_hat = None
        self._dz = None  # the QP step of this sample, once there is one
        try:
            if self.mode == "converged":
                x_hat = np.array(self._estimate_from(meas).nonzeros())
                u, info = self._feedback_ipopt(x_hat, ref)
            else:
                u, info, x_hat = self._feedback_rti(meas, ref)
        except Exception as e:  # a solver crash must not stop the loop
            u, info = None, {"iterations": 0, "status": 5, "message": _line(e)}
        if x_hat is None:  # the call that failed also held the state estimate
            x_hat = self._estimate_from(meas)
        u, info = self._apply(t, u, info)
        t_fb = time.perf_counter() - t0
        self.x_hat = x_hat
        self.u_prev = u
        t1 = time.perf_counter()
        if self.mode == "rti":
            try:
                self._prepare(x_hat, u, np.vstack([ref[1:], ref[-1:]]), shift=True,
                              dz=self._dz)
            except Exception as e:
                self._prep = None
                self.events.append({"t_s": float(t), "status": 5, "solver_status": "prepare",
                                    "fallback": 0, "message": _line(e)})
        t_prep = time.perf_counter() - t1
        self._first = False
        self._k += 1
        info.update(feedback_time_s=t_fb, prep_time_s=t_prep,
                    solve_time_s=time.perf_counter() - t0, cpu_time_s=time.process_time() - c0)
        return u, info

    def _estimate_from(self, meas):
        x_hat, _ = self._estimate(meas, self.x_hat, self.u_prev, self.p, self.dt_s,
                                  self.settings.observer_gain, float(self._first))
        return x_hat

    def _apply(self, t, u, info) -> tuple[np.ndarray, dict]:
        """Accept a solution or fall back; keep the statistics numeric."""
        status = int(info.get("status", 4))
        ok = u is not None and status in _OK and np.all(np.isfinite(u))
        fallback = 0
        if ok:
            u = np.clip(u, 0.0, 1.0)
            self._ok_w = self._plan_w
            self._age = 0
            if status == 6:
                self.events.append({"t_s": float(t), "status": 6,
                                    "solver_status": str(info.get("solver_status", "")),
                                    "fallback": 0, "message": info.get("message", STATUS[6])})
        else:
            self._age += 1
            plan = self._ok_plan
            if plan is not None and self._age < len(plan):
                u = plan[self._age].copy()
                fallback = 1
            else:
                u = np.zeros(self._ocp.nu)
                fallback = 2
            self.events.append({"t_s": float(t), "status": status if status not in _OK else 4,
                                "solver_status": str(info.get("solver_status", "")),
                                "fallback": fallback,
                                "message": info.get("message", STATUS.get(status, ""))})
        out = {"iterations": int(info.get("iterations", 0)),
               "status": status if ok or status not in _OK else 4,
               "success": int(ok), "fallback": fallback,
               "cost": float(info.get("cost", np.nan))}
        return u, out

    @property
    def w(self) -> np.ndarray:
        """The current plan vector ``[u_0, x_1, u_1, ..., x_N]`` (see :class:`_OCP`)."""
        self._w = self._vector(self._w)
        return self._w

    @w.setter
    def w(self, value):
        self._w = value

    def _vector(self, plan) -> np.ndarray:
        """A plan as a numpy vector: the RTI keeps its plan as the QP left it, the
        linearisation point and the scaled step (CasADi matrices), and converts the 600
        numbers (about 25 us) only when they are asked for."""
        if isinstance(plan, tuple):
            w_lin, dz = plan
            return np.array(w_lin.nonzeros()) + self._ocp.scale * np.array(dz.nonzeros())
        return plan

    @property
    def _ok_plan(self) -> np.ndarray | None:
        """Inputs (N, 2N) of the last successful plan (None before the first)."""
        return None if self._ok_w is None else self._ocp.split(self._vector(self._ok_w))[0]

    # converged: IPOPT --------------------------------------------------
    def _feedback_ipopt(self, x_hat, ref):
        ocp = self._ocp
        prm = self._prm(x_hat, self.u_prev, ref)
        shift = 0.0 if self._first else 1.0
        w0 = np.asarray(self._warm(self.w, prm, shift)).ravel()
        lam_g0, lam_x0 = self._lam_g, self._lam_x
        if shift:
            N, nx = ocp.N, ocp.nx
            gp = lam_g0[:N * nx].reshape(N, nx)
            cu = lam_g0[N * nx:].reshape(N, -1)
            lam_g0 = np.concatenate([np.vstack([gp[1:], gp[-1:]]).ravel(),
                                     np.vstack([cu[1:], cu[-1:]]).ravel()])
            lu, lx = ocp.split(lam_x0)
            lam_x0 = ocp.join(np.vstack([lu[1:], lu[-1:]]), np.vstack([lx[1:], lx[-1:]]))
        args = dict(x0=w0, p=prm, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg,
                    lam_g0=lam_g0, lam_x0=lam_x0)
        sol = self._solver(**args)
        st = self._solver.stats()
        status = _IPOPT_STATUS.get(st.get("return_status", ""), 4)
        info = {"iterations": st.get("iter_count", 0), "status": status,
                "solver_status": st.get("return_status", ""), "cost": float(sol["f"])}
        if status not in (0, 1):
            # infeasible angle bounds (e.g. heading into a stop too fast): relax them
            n = ocp.n
            lbw, ubw = self._lbw.copy(), self._ubw.copy()
            lbw[ocp.ix[:, :n]], ubw[ocp.ix[:, :n]] = -self.theta_relaxed, self.theta_relaxed
            sol2 = self._solver(**dict(args, lbx=lbw, ubx=ubw))
            st2 = self._solver.stats()
            info["iterations"] += st2.get("iter_count", 0)
            if _IPOPT_STATUS.get(st2.get("return_status", ""), 4) in (0, 1):
                sol = sol2
                info.update(status=6, cost=float(sol["f"]),
                            message=f"IPOPT: {st.get('return_status')} with the angle bounds; "
                            "solved with them relaxed")
        w = np.asarray(sol["x"]).ravel()
        if info["status"] in _OK and np.all(np.isfinite(w)):
            self.w = w
            self._lam_g = np.asarray(sol["lam_g"]).ravel()
            self._lam_x = np.asarray(sol["lam_x"]).ravel()
            self._plan_w = w
            self.cost = info["cost"]
            return w[ocp.iu[0]].copy(), info
        self.w = w0  # keep the (shifted) warm start for the next sample
        info["message"] = f"IPOPT: {st.get('return_status', 'failed')}"
        return None, info

    # RTI ---------------------------------------------------------------
    def _prepare(self, x_hat, u_now, ref_next, shift: bool, dz=None):
        """Build the next QP around the plan ``self.w`` (+ the scaled step ``dz``)."""
        num = np.concatenate([self._prm(self._zeros_x, u_now, ref_next), [float(shift)]])
        w = self._w_lin if dz is not None else self.w
        out = self._prepare_fn(w, self._dz0 if dz is None else dz, x_hat, num)
        self._prep = (out, ref_next.ravel())  # the QP's data stay CasADi matrices

    def _feedback_rti(self, meas, ref, x_given=None):
        """One feedback phase: duty cycles, statistics and the state estimate."""
        if self._prep is None:  # first sample (or after a failed preparation)
            x0 = self._estimate_from(meas) if x_given is None else x_given
            self._prepare(x0, self.u_prev, ref, shift=False)
        (x0q, wq, hq, gq, aq, bq, a0, fmax, f), ref_q = self._prep
        given = self._zeros_x if x_given is None else np.asarray(x_given, dtype=float).ravel()
        num = np.concatenate([meas, self.u_prev, [float(self._first), float(x_given is not None)],
                              given, ref.ravel(), ref_q])
        x_hat, g, ba, lbx, ubx, lbx_r, ubx_r = self._fb(num, self.x_hat, x0q, wq, gq, bq, a0,
                                                        fmax, self._fb_const)
        f = float(f)
        dz, ok, rs, iters = self._qp_solve(hq, g, aq, ba, lbx, ubx)
        status = 0 if ok else (2 if rs in (1, "max_iter", "maximum_iterations_reached") else 4)
        info = {"iterations": iters, "status": status, "solver_status": str(rs), "cost": f}
        if not ok:  # infeasible angle bounds (e.g. heading into a stop too fast): relax them
            dz, ok, _, it2 = self._qp_solve(hq, g, aq, ba, lbx_r, ubx_r)
            info["iterations"] += it2
            if ok:
                info.update(status=6, message=f"{self.settings.qp_solver}: return status {rs} "
                            "with the angle bounds; solved with them relaxed")
        self._w_lin = wq
        if ok:
            self._dz = dz
            self.w = self._plan_w = (wq, dz)  # a numpy vector only when asked for
            self.cost = f
            nu = self._ocp.nu  # u_0 leads the plan vector
            u = np.array(wq[:nu].nonzeros()) + self._ocp.scale[:nu] * np.array(dz[:nu].nonzeros())
            return u, info, x_hat
        self._dz = None
        self.w = np.array(wq.nonzeros())  # keep the shifted plan for the next preparation
        info["message"] = f"{self.settings.qp_solver}: return status {rs}"
        return None, info, x_hat

    def _qp_solve(self, h, g, a, ba, lbx, ubx):
        """The QP in scaled variables: (step dz as a DM, success, return status, iterations)."""
        dz = self._qp(h=h, g=g, a=a, lba=ba, uba=ba, lbx=lbx, ubx=ubx)["x"]
        st = self._qp.stats()
        ok = bool(st.get("success", False))  # HPIPM reports NaN in its computations (status 3)
        return dz, ok, st.get("return_status", -1), int(st.get("iter_count", 0))

    # ------------------------------------------------------------------ inspection
    def solve(self, x_hat, ref, sqp_iterations: int = 1) -> tuple[np.ndarray, dict]:
        """Solve the OCP once from the state ``x_hat`` (4N) for the reference preview
        ``ref`` (N+1 rows), starting from the current plan without shifting it: IPOPT
        in converged mode, ``sqp_iterations`` Gauss-Newton SQP steps (each one QP) in
        RTI mode. Returns the planned inputs (N, 2N) and the last step's statistics;
        :meth:`plan` gives the states. Open-loop use (plots, tests); after
        :meth:`reset`.
        """
        x_hat = np.asarray(x_hat, dtype=float).ravel()
        ref = np.clip(np.atleast_2d(np.asarray(ref, dtype=float)), -self.theta_max,
                      self.theta_max)
        self.x_hat = x_hat
        if self.mode == "converged":
            _, info = self._feedback_ipopt(x_hat, ref)
        else:
            meas = np.zeros(3 * self._ocp.n)
            for _ in range(max(1, sqp_iterations)):
                self._prepare(x_hat, self.u_prev, ref, shift=False)
                _, info, _ = self._feedback_rti(meas, ref, x_given=x_hat)
        return self._ocp.split(self.w)[0], info

    def plan(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The current plan: node times [s] from now (0..N), states (N+1, 4N) starting at the
        estimate, inputs (N, 2N)."""
        ocp = self._ocp
        u, x = ocp.split(self.w)
        return (np.arange(ocp.N + 1) * self.dt_s,
                np.vstack([np.asarray(self.x_hat, dtype=float).ravel(), x]), u)


def _line(e: BaseException) -> str:
    msg = str(e).strip().splitlines()
    return f"{type(e).__name__}: {msg[-1] if msg else ''}"[:300]


# --------------------------------------------------------------------------- results

def closed_loop_cost(result: SimResult, settings: MPCSettings,
                     theta_max_rad: float | None = None) -> float:
    """The NMPC's stage cost summed over a closed-loop run (lower is better).

    Integrated at the plant's sample time: tracking ``w_track ((theta - r) / 1 deg)^2``,
    velocity ``w_vel omega^2`` and copper loss ``w_cu P_cu`` [W], plus ``w_rate`` times
    the squared duty changes (the first one from 0); no terminal weight. With
    ``theta_max_rad`` the references are clipped to the joint range, as the
    controller sees them.
    """
    df = result.data
    n = sum(c.startswith("theta") and c.endswith("_rad") for c in df.columns)
    th = df[[f"theta{j}_rad" for j in range(1, n + 1)]].to_numpy()
    ref = df[[f"ref{j}_rad" for j in range(1, n + 1)]].to_numpy()
    if theta_max_rad is not None:
        ref = np.clip(ref, -theta_max_rad, theta_max_rad)
    om = df[[f"omega{j}_radps" for j in range(1, n + 1)]].to_numpy()
    duty = df[[c for c in df.columns if c.startswith("duty_")]].to_numpy()
    du = np.diff(np.vstack([np.zeros((1, duty.shape[1])), duty]), axis=0)
    s = settings
    return float(result.dt_s * (s.track_weight * np.sum(((th - ref) / DEG) ** 2)
                                + s.velocity_weight * np.sum(om**2)
                                + s.copper_weight * np.sum(df["copper_W"].to_numpy()))
                 + s.rate_weight * np.sum(du**2))


@dataclass(frozen=True)
class SolveStats:
    """Per-call statistics of an NMPC run (times in seconds)."""

    controller: str
    calls: int
    median_s: float
    p95_s: float
    max_s: float
    mean_iterations: float
    failures: int
    fallbacks: int

    @classmethod
    def of(cls, result: SimResult, column: str = "solve_time_s") -> SolveStats:
        st = result.stats
        t = st[column].to_numpy()
        return cls(result.controller, len(st), float(np.median(t)), float(np.percentile(t, 95)),
                   float(t.max()), float(st["iterations"].mean()),
                   int((st["success"] == 0).sum()), int((st["fallback"] > 0).sum()))

    def __str__(self):
        return (f"{self.controller}: {self.calls} calls, median {self.median_s * 1e3:.3g} ms, "
                f"p95 {self.p95_s * 1e3:.3g} ms, max {self.max_s * 1e3:.3g} ms, "
                f"{self.mean_iterations:.1f} iterations, {self.failures} failures, "
                f"{self.fallbacks} fallbacks")
