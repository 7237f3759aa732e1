"""Nonlinear model predictive control (NMPC) of the spine on the full electromechanical model.

Two modes share one formulation:

* ``mode="converged"`` (controller name ``nmpc``): every sample, the optimal control
  problem is solved to a tolerance, warm started from the previous solution shifted
  by one sample. ``converged_solver = "sqp"`` (default, :mod:`spinectl.mpc._sqp`)
  iterates the RTI's own compiled calls and HPIPM: Gauss-Newton SQP with full steps
  (a watchdog on the L1 merit function, ``sqp_watchdog``), to a KKT tolerance, and
  hands a sample it does not converge in (a step's onset) to IPOPT; ``"ipopt"``: IPOPT
  alone (primal and dual warm start).
* ``mode="rti"`` (controller name ``nmpc-rti``): the real-time iteration. Every
  sample takes ONE Gauss-Newton SQP step: a structure-exploiting QP (HPIPM) built
  around the shifted previous plan. The work is
  split into a *feedback* phase (from the measurement to the duty cycles: one
  compiled call for the state estimate and the first-order correction of the
  prepared QP for the new initial state and reference, then one QP solve) and a
  *preparation* phase done right after the duty cycles are known, for the next
  sample (shift the plan, predict the next initial state, linearise the model and
  build the QP: one compiled call, whose shooting sensitivities can run on
  ``threads`` OpenMP threads). Two implementations (``qp_solver``): ``hpipm-ocp``
  (default) calls the compiled feedback and preparation through ctypes on numpy
  buffers shared between them and solves the QP with HPIPM's OCP-QP interface and a
  persistent workspace (:mod:`spinectl.mpc._hpipm`, :mod:`spinectl.mpc._rti_direct`);
  ``hpipm`` (also ``osqp``, ``qrqp``) calls the CasADi Functions with CasADi matrices
  and the QP through CasADi's ``conic``. Same QP, same numbers to the QP's tolerance.
  The first sample's plan is the converged SQP's (``rti_startup``, ``hpipm-ocp``), and
  HPIPM can run on a faster build than the CasADi wheel's (``spinectl hpipm --fetch``,
  :mod:`spinectl.mpc._hpipm_lib`).

Reference preview (``preview``, default False): without it the controller takes only
the current reference and holds it over the horizon; with it, row k of the reference
is the reference k samples ahead (the plan sees a step coming). Either way the plan
tracks the controller's internal reference (:mod:`spinectl.mpc._reference`,
``shape_reference``): the given one, clipped to the soft angle bounds, followed at no
more than ``reference_rate_radps`` and ``reference_accel_radps2`` and predicted over the
horizon by the same law, so that a step without preview is a reference the prediction
can reach (the same in both modes).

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
plant's contact model (Fig 8) is not smooth; as the model page says (docs/model.md,
"Contact model (Fig 8)"), the
optimisation replaces it with a bound on every node's angles, here soft and
``angle_margin_rad`` inside the stops: ``|theta| <= theta_max - margin + s`` with a
slack s >= 0 priced ``soft_l1_weight s + soft_l2_weight s^2 / 2`` per node (an exact
penalty: the bound holds wherever it can, and no QP is infeasible on its account).
The hard bounds are where physics puts them: the duty in [0, 1] and the current
limit. Two guards keep trial points inside the flux model's domain: the model is
evaluated at ``min(lam, FLUX_CAP alpha(theta))`` (the plant's own guard, inactive
below about 5 A), and the plan's flux is bounded by ``flux_cap_fraction`` times the
smallest alpha over the joint range.

Constraints: ``|theta_k| <= theta_max - angle_margin_rad`` (soft), ``0 <= i_k <=
current_limit_A - current_margin_A`` at the nodes k = 1..N (lam >= 0 is i >= 0),
``0 <= d <= 1``. References beyond the soft bounds are clipped to them (the plan then
holds the bound instead of pressing against it). The RTI's direct QP path solves each
QP with the angle bounds hard first (the same QP wherever that is feasible and the
penalty exact, in a third of HPIPM's iterations) and with HPIPM's slacks where that
fails; CasADi's ``conic`` paths have no slacks and keep the angle bounds hard, at the
stops.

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
stops the loop. A problem the solver cannot solve is solved again with the soft angle
bounds, then with the current limit dropped (status 6, :class:`Status`, recorded as
an event; the conic paths and IPOPT relax the angle bounds halfway to the edge of the
flux model's domain instead of softening them). If that fails too, the controller
applies the previous successful plan shifted by the samples since it was computed;
once that is used up, the safe duty 0 (coils off).
Every failure is appended to :attr:`NMPC.events`; every call returns statistics
(``solve_time_s``: wall time of the whole call; ``feedback_time_s``: from the
measurement to the duty cycles; ``prep_time_s``: the RTI preparation;
``cpu_time_s``; ``iterations``; ``status`` code, see :data:`STATUS`; ``success``;
``fallback`` code, see :data:`FALLBACK`; ``cost``: the plan's objective;
``qp_time_s``: the QP solves of the sample; ``qp_status``: HPIPM's return code of the
first solve (0 solved, 1 iteration limit, 2 minimum step, 3 NaN; the ``conic`` path: 0
solved, 1 not); ``qp_retry``: 1
when the QP was solved again with the angle bounds relaxed) that
:func:`spinectl.simulate.run_python` collects in ``SimResult.stats``.
:attr:`NMPC.stats` summarises them since the last reset: feedback, preparation and
whole-sample latency p50/p95/p99/max, the share of samples over the sample time, the
QP's time per iteration, retries, failures and fallbacks (:func:`latency_summary`).
"""

from ._controller import NMPC, Preview
from ._ocp import _OCP
from ._results import (
    LOG_FIELDS,
    SolveStats,
    closed_loop_cost,
    latency_summary,
    qp_time_per_iteration,
)
from ._settings import (
    FALLBACK,
    INTEGRATORS,
    MODES,
    QP_SOLVERS,
    STATUS,
    Bounds,
    Fallback,
    MPCSettings,
    Status,
)

__all__ = ["FALLBACK", "INTEGRATORS", "LOG_FIELDS", "MODES", "NMPC", "QP_SOLVERS", "STATUS",
           "Bounds", "Fallback", "MPCSettings", "Preview", "SolveStats", "Status",
           "closed_loop_cost", "latency_summary", "qp_time_per_iteration", "_OCP"]
