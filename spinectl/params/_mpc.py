"""The ``[mpc]`` table: settings of the nonlinear MPC (:mod:`spinectl.mpc`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..config import check, parse, setting
from ..errors import ConfigError

#: Modes of the NMPC.
MODES = ("converged", "rti")
#: Integrators of the shooting intervals.
INTEGRATORS = ("heun", "rk4")
#: QP solvers of the RTI.
QP_SOLVERS = ("hpipm-ocp", "hpipm", "osqp", "qrqp")
#: HPIPM modes.
QP_MODES = ("speed_abs", "speed", "balance", "robust")
#: Solvers of the converged mode.
CONVERGED_SOLVERS = ("sqp", "ipopt")
#: What the RTI's feedback phase does between the measurement and the duty.
FEEDBACKS = ("qp", "sensitivity")


class _Spine(Protocol):
    """What the settings read of a spine (:class:`~spinectl.params.SpineParams` has it):
    typed by its shape, so that this module does not import the one that builds spines."""

    @property
    def source(self) -> str: ...

    @property
    def mpc(self) -> MPCSettings | None: ...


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
    angle_margin_rad : float
        The plan's angle bounds lie this far inside the stops [rad]; they are soft (an
        exact L1 penalty with slack variables), so that no QP is infeasible on their
        account; references are clipped to them.
    soft_l1_weight : float
        Linear penalty per node on an angle past its soft bound [1/rad]: far above the
        bound's multipliers, so the penalty is exact (the bound holds wherever it can).
    soft_l2_weight : float
        Curvature of the quadratic penalty per node, ``1/2 soft_l2_weight s^2`` [1/rad^2].
    shape_reference : bool
        Track an internal reference moved towards the given one at no more than
        ``reference_rate_radps`` and ``reference_accel_radps2`` (and predicted over the
        horizon by the same law): a reference the prediction can reach. False: the given
        reference as it is.
    reference_rate_radps : float
        Rate limit of the internal reference [rad/s].
    reference_accel_radps2 : float
        Acceleration limit of the internal reference [rad/s^2].
    converged_solver : str
        Solver of the converged mode: ``sqp`` (default: Gauss-Newton SQP with HPIPM to
        ``sqp_tol`` on the RTI's compiled calls, full steps (``sqp_watchdog``),
        IPOPT in the samples it does not converge in, ``sqp_fallback_ipopt``; needs the
        ``hpipm-ocp`` path, else IPOPT) or ``ipopt``.
    rti_startup : bool
        The RTI's first sample (``mode = "rti"``, the direct HPIPM path): the plan from
        rest iterated to convergence by the converged NMPC's SQP (at most
        ``sqp_max_iter`` iterations, no IPOPT) and the first QP prepared around it, as a
        controller is started before its loop runs; its time is logged apart
        (``startup_time_s``), not in the first sample's. Without
        it the RTI linearises the torque at no flux and builds the coils' flux up over
        several samples (the loaded hold with preview then costs 1.16x the converged
        NMPC's; with it 1.00x).
    sqp_max_iter : int
        SQP iterations per sample at most (a sample that stops there applies its plan,
        status 1).
    sqp_tol : float
        The SQP stops when the NLP's KKT (stationarity) residual, in the QP's scaled
        variables (1 deg, 0.1 rad/s, 10 mWb, 0.1 duty), is below this ...
    sqp_gap_tol : float
        ... and the shooting gaps, in the same scaled variables, below this.
    sqp_line_search_steps : int
        Halvings of the step the line search tries at most.
    sqp_watchdog : int
        Full steps the SQP takes although the L1 merit rejects them, in a row, before it
        returns to where the merit last fell and searches along that step (the
        watchdog; 0: a monotone line search). The default, as many as ``sqp_max_iter``,
        never returns within a sample: a full-step SQP, with IPOPT as its safeguard
        (``sqp_fallback_ipopt``). The merit has no term for the current limit, active
        at the loaded hold's base joint and wherever a coil starts at its limit, and
        near the optimum a full step raises it where the gaps are strongly nonlinear
        (the Maratos effect); there the line search's steps are too short to converge
        (``benchmarks/experiments/sqp_watchdog.py``: over the loaded hold's first 0.1 s
        a median of 6 SQP iterations and 3 samples to IPOPT with the monotone search,
        4 and none with full steps, the same cost).
    sqp_fallback_ipopt : bool
        A sample whose SQP has not converged in ``sqp_max_iter`` iterations is solved by
        IPOPT from the same warm start (default True: every sample of the converged NMPC
        converged; ``NMPC.stats["ipopt_fallbacks"]`` counts them). The Gauss-Newton QP
        linearises the torque at the plan's flux, where a coil that is off has none to
        give: far from the optimum (a reference that sets off a step, a coil that must
        come on from zero flux) its steps are short, and IPOPT's interior point gets
        there in fewer iterations. False: the SQP's last iterate, status 1.
    sqp_fallback_obj_scale : float
        IPOPT's objective scaling in those samples (``obj_scaling_factor``): IPOPT's
        tolerances are absolute and the cost is of order 1e-3, so unscaled its solution
        is 1-4 % dearer than the optimum, a plan the SQP's next sample does not converge
        from in ``sqp_max_iter`` (and IPOPT solves that one too); scaled by 1e3 it is the
        optimum to 1e-4 and the SQP goes on from it.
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
    feedback : str
        The RTI's feedback phase, measurement to duty. ``sensitivity`` (default, with
        ``qp_solver = "hpipm-ocp"``; other QP solvers feed back as ``qp``): an advanced
        step. The preparation solves the QP at the predicted state, and the feedback
        moves its first duty by the solution's gain on the estimate's departure from
        that prediction (HPIPM's Riccati factorisation at the solution): one compiled
        call. Where the reference is not the one the preparation foresaw (without
        preview: a reference that changes) or the QP ahead failed, the feedback solves
        the QP as ``qp`` does (``NMPC.stats["qp_in_feedback"]`` counts them). ``qp``:
        the prepared QP is corrected for the estimated state and solved between the
        measurement and the duty.
    predict_reference_rad : float
        With ``feedback = "sensitivity"``: a reference that differs from the one the QP
        solved ahead was built for by at most this much (any row, any joint) [rad] is
        not solved for again in the feedback: HPIPM predicts that QP's solution for the
        new reference and the estimated state by one Newton step from the solution ahead
        (exact while the active bounds stay; without preview, a ramping reference moves
        by a few hundredths of a degree a sample). 0: every such QP solved again.
    qp_mode : str
        HPIPM mode: ``speed_abs``, ``speed``, ``balance`` or ``robust``.
    qp_max_iter : int
        QP iteration limit.
    qp_soft_max_iter : int
        Iteration limit of a QP solved with the soft angle bounds (HPIPM's slacks take
        three to five times the iterations; it is solved only where the QP with them hard
        failed).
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

    horizon: int = setting(20, ge=2)
    dt_s: float = setting(2e-3, unit="s", gt=0)
    substeps: int = setting(3, ge=1)
    integrator: str = setting("heun", choices=INTEGRATORS)
    track_weight: float = setting(1.0, unit="1/(deg^2 s)", gt=0)
    terminal_weight: float = setting(10.0, ge=0)
    velocity_weight: float = setting(0.0, unit="s/rad^2", ge=0)
    copper_weight: float = setting(0.01, unit="1/J", ge=0)
    rate_weight: float = setting(1e-3, ge=0)
    current_limit_A: float | None = setting(None, unit="A", gt=0)
    current_margin_A: float = setting(0.1, unit="A", ge=0)
    observer_gain: float = setting(1.0, ge=0)
    linearization_current_A: float = setting(0.01, unit="A", ge=0)
    omega_bound_radps: float = setting(50.0, unit="rad/s", gt=0)
    flux_cap_fraction: float = setting(0.9, gt=0, lt=1)
    angle_margin_rad: float = setting(0.25 * np.pi / 180, unit="rad", ge=0)
    soft_l1_weight: float = setting(1e3, unit="1/rad", gt=0)
    soft_l2_weight: float = setting(1e5, unit="1/rad^2", ge=0)
    shape_reference: bool = setting(True)
    reference_rate_radps: float = setting(3.0, unit="rad/s", gt=0)
    reference_accel_radps2: float = setting(200.0, unit="rad/s^2", gt=0)
    converged_solver: str = setting("sqp", choices=CONVERGED_SOLVERS)
    rti_startup: bool = setting(True)
    sqp_max_iter: int = setting(20, ge=1)
    sqp_tol: float = setting(1e-4, gt=0)
    sqp_gap_tol: float = setting(1e-3, gt=0)
    sqp_line_search_steps: int = setting(8, ge=0)
    sqp_watchdog: int = setting(20, ge=0)
    sqp_fallback_ipopt: bool = setting(True)
    sqp_fallback_obj_scale: float = setting(1e3, gt=0)
    ipopt_max_iter: int = setting(600, ge=0)
    ipopt_tol: float = setting(1e-6, gt=0)
    ipopt_mu_init: float = setting(1e-5, gt=0)
    ipopt_acceptable_tol: float = setting(1e-4, gt=0)
    preview: bool = setting(False)
    qp_solver: str = setting("hpipm-ocp", choices=QP_SOLVERS)
    feedback: str = setting("sensitivity", choices=FEEDBACKS)
    predict_reference_rad: float = setting(0.2 * np.pi / 180, unit="rad", ge=0)
    qp_mode: str = setting("speed_abs", choices=QP_MODES)
    qp_max_iter: int = setting(30, ge=0)
    qp_soft_max_iter: int = setting(80, ge=0)
    qp_comp_tol: float = setting(1e-9, gt=0)
    qp_mu0: float = setting(5e-7, gt=0)
    compile: bool = setting(True)
    threads: int = setting(1, ge=1, le=64)

    def __post_init__(self):
        check(self, "mpc")  # the schema's types and ranges, as the file loader's

    @classmethod
    def from_params(cls, params: _Spine, **overrides) -> MPCSettings:
        """Defaults, then the ``[mpc]`` table of ``params``, then ``overrides``.

        Parameters
        ----------
        params : SpineParams
            The spine parameters (their ``[mpc]`` table was checked when loaded).
        **overrides
            Settings by name; ``None`` values are ignored.

        Returns
        -------
        MPCSettings

        Raises
        ------
        ConfigError
            An unknown key, a wrong type or an impossible value (one line naming it).
        """
        base = params.mpc if params.mpc is not None else cls()
        given = {k: v for k, v in overrides.items() if v is not None}
        s = parse(cls, given, "NMPC keyword arguments", "mpc", base=base) if given else base
        s.check(params.source or "parameters")
        return s

    def check(self, where: str) -> None:
        """Raise :class:`ConfigError` on the first setting that contradicts another.

        Parameters
        ----------
        where : str
            The file or object the settings come from (named in the message).
        """
        def bad(key, msg):
            raise ConfigError(f"{where}: field 'mpc.{key}': {msg}")

        if not self.rate_weight > 0 and self.qp_solver.startswith("hpipm"):
            bad("rate_weight", "must be > 0 with hpipm (the input Hessian blocks must be "
                "positive definite)")
        if self.current_limit_A is not None and not self.current_limit_A > self.current_margin_A:
            bad("current_limit_A", f"expected a limit above current_margin_A, got "
                f"{self.current_limit_A}")

    def weights(self) -> np.ndarray:
        """The weight vector of the cost, in the order of the compiled Functions."""
        return np.array([self.track_weight, self.terminal_weight, self.velocity_weight,
                         self.copper_weight, self.rate_weight])
