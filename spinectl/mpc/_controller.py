"""The NMPC controller: set-up, one sample, fallbacks and inspection (both modes)."""

from __future__ import annotations

import time
import warnings

import numpy as np

from ..errors import ConfigError
from ..model import Spine
from ..params import SpineParams
from ..simulate import PyController
from . import _hpipm
from ._converged import _Converged
from ._ocp import _OCP, _ocp
from ._reference import ReferenceShaper
from ._results import LOG_FIELDS, latency_summary
from ._rti import _RTI
from ._settings import _OK, MODES, STATUS, MPCSettings
from ._sqp import _SQP


class NMPC(_Converged, _SQP, _RTI, PyController):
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
    preview : Preview
        Whether the plan sees the reference over its horizon (``settings.preview``):
        ``bool(preview)``. As an integer it is the number of reference rows
        :meth:`step` wants (horizon + 2 with preview: now to N samples ahead for this
        sample's QP, and one more for the next one, prepared now; else 1), which is what
        :func:`spinectl.simulate.run_python` hands over.
    qp_path : str
        The RTI's QP path in use (``settings.qp_solver``, or ``hpipm`` where
        ``hpipm-ocp`` cannot be built); set at :meth:`reset`.
    feedback_path : str
        The RTI's feedback in use: ``settings.feedback`` on the ``hpipm-ocp`` path, else
        ``qp``; set at :meth:`reset`.
    stats : dict
        Latency and solver counts since :meth:`reset`, see :func:`latency_summary`.
    events : list of dict
        Recorded failures: ``t_s``, ``status`` (code), ``solver_status``, ``fallback``,
        ``message``.
    settings : MPCSettings

    Examples
    --------
    >>> import numpy as np
    >>> from spinectl import Spine, load_params, scenarios, simulate
    >>> from spinectl.mpc import NMPC
    >>> p = load_params()
    >>> ctrl = NMPC(p, mode="rti", horizon=10)     # a short horizon keeps the build quick
    >>> ctrl
    NMPC(nmpc-rti: N = 10, dt = 2 ms, heun x3, HPIPM-OCP, preview off)
    >>> res = simulate.run(Spine(p), scenarios.fig16(p.n, step_deg=1.0, duration_s=0.6), ctrl)
    >>> round(float(np.degrees(res.data["theta5_rad"].iloc[-1])), 1), ctrl.stats["failures"]
    (1.0, 0)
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
        self.preview = Preview(self.settings.horizon + 2 if self.settings.preview else 1,
                               self.settings.preview)
        conv = self.settings.converged_solver
        self.qp_path = conv if mode == "converged" else self.settings.qp_solver
        self.feedback_path = conv if mode == "converged" else self.settings.feedback
        self._log: dict[str, list] = {k: [] for k in LOG_FIELDS}
        self.events: list[dict] = []
        self._ocp: _OCP | None = None

    def __repr__(self):
        s = self.settings
        return (f"NMPC({self.name}: N = {s.horizon}, dt = {s.dt_s * 1e3:g} ms, {s.integrator} x"
                f"{s.substeps}, {self.qp_path.upper()}, "
                f"preview {'on' if s.preview else 'off'})")

    # ------------------------------------------------------------------ set-up
    def reset(self, model: Spine, x0: np.ndarray, p: np.ndarray) -> None:
        """Build (or fetch the cached) problem for ``model`` and start from rest at ``x0``.

        Parameters
        ----------
        model : Spine
            The plant model of the run.
        x0 : ndarray
            Initial plant state.
        p : ndarray
            The plant's parameter vector (tip load, ...).
        """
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
        self.theta_soft = lim - s.angle_margin_rad
        if not self.theta_soft > 0:
            raise ConfigError(f"{self.params.source or 'parameters'}: field "
                              f"'mpc.angle_margin_rad': {s.angle_margin_rad} leaves no joint "
                              f"range inside the stops at {lim} rad")
        self._check_stability(model, x0)
        self._lbw, self._ubw = self._plan_bounds(lim)
        self._shaper = None
        if s.shape_reference:
            self._shaper = ReferenceShaper(n, N + 2, s.reference_rate_radps,
                                           s.reference_accel_radps2, s.dt_s)
            self._shaper.reset(np.asarray(x0, dtype=float).ravel()[:n])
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
        self._log = {k: [] for k in LOG_FIELDS}
        self.cost = np.nan
        self._startup, self._startup_info = False, {}
        self._setup_solver(native)

    def _plan_bounds(self, lim: float) -> tuple[np.ndarray, np.ndarray]:
        """The plan's bounds: duties in [0, 1], angles within the stops ``lim`` [rad], the
        flux below a fraction of saturation; sets :attr:`theta_relaxed` (the angle bound
        of an infeasible QP's retry) on the way."""
        ocp, s, n = self._ocp, self.settings, self._ocp.n
        c, fmap = self.params.flux, self.params.flux_map
        grid = np.linspace(-lim, lim, 201)
        # relaxed angle bound (infeasible QPs): halfway to the edge of the flux model's
        # domain; the flux bound: a fraction of the saturation flux alpha (eq 16), or of
        # the flux map's flux at its largest current
        if fmap is None:
            dom = c.domain_half_width(4 * lim)
            sat = min(c.alpha_at(grid).min(), c.alpha_at(-grid).min())
        else:
            dom = min(-fmap.theta_range_rad[0], fmap.theta_range_rad[1])
            sat = float(fmap.flux_linkage(np.r_[grid, -grid], fmap.current_A[-1]).min())
        self.theta_relaxed = lim + 0.5 * max(dom - lim, 0.0)
        cap = s.flux_cap_fraction * sat
        lbw = np.full(ocp.nw, -np.inf)
        ubw = np.full(ocp.nw, np.inf)
        lbw[ocp.iu], ubw[ocp.iu] = 0.0, 1.0
        lbw[ocp.ix[:, :n]], ubw[ocp.ix[:, :n]] = -lim, lim
        lbw[ocp.ix[:, 2 * n:]], ubw[ocp.ix[:, 2 * n:]] = 0.0, cap
        return lbw, ubw

    def _setup_solver(self, native: bool) -> None:
        """The mode's solver: the RTI, the converged SQP (where HPIPM's OCP interface can
        be built) or IPOPT."""
        s = self.settings
        if self.mode == "rti":
            self._setup_rti(native)
            self._startup = s.rti_startup and self._direct is not None
            if self._startup:  # the first sample's plan, to convergence
                self._setup_sqp(native, fallback=False)
        elif s.converged_solver == "sqp" and native and _hpipm.available():
            self._setup_sqp(native, s.sqp_fallback_ipopt)
            self.qp_path = self.feedback_path = "sqp"
        else:
            if s.converged_solver == "sqp":
                warnings.warn("NMPC: converged_solver 'sqp' needs a C compiler and the CasADi "
                              "wheel's HPIPM; using IPOPT", stacklevel=2)
            self._setup_ipopt(native)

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


    def _feedback_converged(self, x_hat, ref):
        """The converged mode's solve: the SQP or IPOPT (``self.qp_path``)."""
        if self.qp_path == "sqp":
            return self._feedback_sqp(x_hat, ref)
        return self._feedback_ipopt(x_hat, ref)

    def _prm(self, x0, u_prev, ref) -> np.ndarray:
        return np.concatenate([x0, u_prev, self.p, [self.dt_s], self.wts, ref.ravel(),
                               [self.i_max], [self.settings.linearization_current_A]])

    # ------------------------------------------------------------------ one sample
    def step(self, t: float, meas: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, dict]:
        """Duty cycles (2N) for the next sample from the measurement ``[theta, i_L, i_R]``
        and the reference preview (rows: now, 1, ..., N + 1 samples ahead; columns:
        joints; fewer rows are held at the last one).

        Parameters
        ----------
        t : float
            Time of the sample [s].
        meas : ndarray (3N,)
            Measured joint angles [rad], left and right coil currents [A].
        ref : ndarray
            Reference joint angles [rad] (rows: now, 1, ..., N + 1 samples ahead; row
            N + 1 is the next sample's horizon end, for the QP prepared now).

        Returns
        -------
        (ndarray, dict)
            Duty cycles (2N) and the sample's statistics.
        """
        if self._ocp is None:
            raise RuntimeError("NMPC.step called before reset()")
        t0 = time.perf_counter()
        c0 = time.process_time()
        ocp = self._ocp
        ref = np.atleast_2d(np.asarray(ref, dtype=float))
        if not self.preview:  # the current reference, held over the horizon
            ref = ref[:1]
        rows = ocp.N + 2  # this sample's QP and the next one's (prepared after the duty)
        if ref.shape[0] < rows:  # past the end of a scenario (or no preview): hold the last
            ref = np.vstack([ref, np.repeat(ref[-1:], rows - ref.shape[0], axis=0)])
        ref = np.minimum(np.maximum(ref[:rows], -self.theta_soft), self.theta_soft)
        if self._shaper is not None:  # the reference the prediction can reach
            ref = self._shaper(ref)
        ref_next = ref[1:]
        ref = ref[:-1]
        meas = np.asarray(meas, dtype=float)
        x_hat = None
        self._dz = None  # the QP step of this sample, once there is one
        try:
            if self.mode == "converged":
                x_hat = np.array(self._estimate_from(meas).nonzeros())
                u, info = self._feedback_converged(x_hat, ref)
            else:
                u, info, x_hat = self._feedback_rti(meas, ref)
        except Exception as e:  # a solver crash must not stop the loop
            u, info = None, {"iterations": 0, "status": 5, "message": _line(e)}
        if x_hat is None:  # the call that failed also held the state estimate
            x_hat = self._estimate_from(meas)
        u, info = self._apply(t, u, info)
        if self._first and self._startup_info:  # the start-up is not the sample's: apart
            info.update(self._startup_info)
            t0 += self._startup_info["startup_time_s"]
            c0 += self._startup_info["startup_cpu_s"]
        t_fb = time.perf_counter() - t0
        self.x_hat = x_hat
        self.u_prev = u
        t1 = time.perf_counter()
        if self.mode == "rti":
            try:
                self._prepare(x_hat, u, ref_next, shift=True, dz=self._dz)
            except Exception as e:
                self._prep = None
                self.events.append({"t_s": float(t), "status": 5, "solver_status": "prepare",
                                    "fallback": 0, "message": _line(e)})
        t_prep = time.perf_counter() - t1
        self._first = False
        self._k += 1
        info.update(feedback_time_s=t_fb, prep_time_s=t_prep,
                    solve_time_s=time.perf_counter() - t0, cpu_time_s=time.process_time() - c0)
        for k, v in self._log.items():
            v.append(info.get(k, 0))
        return u, info

    @property
    def stats(self) -> dict:
        """Latency and solver counts of the samples since :meth:`reset` (see
        :func:`spinectl.mpc.latency_summary` for the fields)."""
        return latency_summary(self._log, self.dt_s, self.qp_path)

    def _estimate_from(self, meas):
        x_hat, _ = self._estimate(meas, self.x_hat, self.u_prev, self.p, self.dt_s,
                                  self.settings.observer_gain, float(self._first))
        return x_hat

    def _apply(self, t, u, info) -> tuple[np.ndarray, dict]:
        """Accept a solution or fall back; keep the statistics numeric."""
        status = int(info.get("status", 4))
        ok = u is not None and status in _OK and bool(np.isfinite(u).all())
        fallback = 0
        if ok:
            u = np.minimum(np.maximum(u, 0.0), 1.0)  # np.clip costs 2x more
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
               "cost": float(info.get("cost", np.nan)),
               "qp_time_s": float(info.get("qp_time_s", 0.0)),
               "qp_status": int(info.get("qp_status", 0)),
               "qp_retry": int(info.get("qp_retry", 0)),
               "qp_in_feedback": int(info.get("qp_in_feedback", 0)),
               "ipopt_fallback": int(info.get("ipopt_fallback", 0))}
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
            if isinstance(w_lin, np.ndarray):
                return w_lin + self._ocp.scale * dz
            return np.array(w_lin.nonzeros()) + self._ocp.scale * np.array(dz.nonzeros())
        return plan

    @property
    def _ok_plan(self) -> np.ndarray | None:
        """Inputs (N, 2N) of the last successful plan (None before the first)."""
        return None if self._ok_w is None else self._ocp.split(self._vector(self._ok_w))[0]


    # ------------------------------------------------------------------ inspection
    def solve(self, x_hat, ref, sqp_iterations: int = 1) -> tuple[np.ndarray, dict]:
        """Solve the OCP once from the state ``x_hat`` (4N) for the reference preview
        ``ref`` (N+1 rows), starting from the current plan without shifting it: IPOPT
        in converged mode, ``sqp_iterations`` Gauss-Newton SQP steps (each one QP) in
        RTI mode. Returns the planned inputs (N, 2N) and the last step's statistics;
        :meth:`plan` gives the states. Open-loop use (plots, tests); after
        :meth:`reset`.

        Parameters
        ----------
        x_hat : ndarray
            Estimated state (angles [rad], velocities [rad/s], coil fluxes [Wb]).
        ref : ndarray (N+1, N)
            Reference joint angles [rad], one row per node.
        sqp_iterations : int
            Gauss-Newton SQP steps in RTI mode (default 1).
        """
        x_hat = np.asarray(x_hat, dtype=float).ravel()
        ref = np.clip(np.atleast_2d(np.asarray(ref, dtype=float)), -self.theta_soft,
                      self.theta_soft)
        self.x_hat = x_hat
        if self.mode == "converged":
            _, info = self._feedback_converged(x_hat, ref)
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


class Preview(int):
    """The reference rows an NMPC wants (an int, for the simulator) that is truthy only
    when the plan previews the reference over its horizon (``settings.preview``)."""

    def __new__(cls, rows: int, enabled: bool):
        obj = super().__new__(cls, rows)
        obj.enabled = bool(enabled)
        return obj

    def __bool__(self):
        return self.enabled

    def __repr__(self):
        return f"Preview({int(self)} rows, {'on' if self.enabled else 'off'})"

    __str__ = __repr__

    def __reduce__(self):
        return (Preview, (int(self), self.enabled))


def _line(e: BaseException) -> str:
    msg = str(e).strip().splitlines()
    return f"{type(e).__name__}: {msg[-1] if msg else ''}"[:300]

