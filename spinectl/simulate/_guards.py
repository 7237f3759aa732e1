"""Physics guards of a run: the plant's sample time checked against the coils' electrical
time constant before it starts, the coil currents against the stall current while it runs.

The coil's flux is updated explicitly, ``lam += dt (v - R i)``. Linearised, that is
stable for ``dt < 2 L/R`` and follows the coil's current for ``dt <= L/R /``
:data:`RESOLVE`, with ``L = dlam/di`` the incremental inductance of eq 16,
``alpha beta / (beta + i)^2``, least over the joint range and currents up to the
current limit. No current can exceed the stall current ``V/R`` of the bus voltage
across the coil for long; one above :data:`STALL_MARGIN` times it means the run has
diverged numerically, and it is stopped as failed.
"""

from __future__ import annotations

import numpy as np

from ..errors import SimulationError

#: The plant sample time must be at most the fastest electrical time constant over this.
RESOLVE = 4.0
#: A coil current above this many times the stall current V/R fails the run.
STALL_MARGIN = 2.0


class RunFailed(SimulationError):
    """A run stopped as failed (a physically impossible state); exit status 1."""

    exit_status = 1


def time_constant(par) -> tuple[float, float, float]:
    """The fastest electrical time constant L/R of the spine's coils.

    Parameters
    ----------
    par : SpineParams

    Returns
    -------
    tuple of float
        ``(tau_s, theta_rad, current_A)``: the time constant and where it is reached.
    """
    f = par.flux
    lim = par.mechanics.joint_limit_rad
    imax = max(par.electrical.current_limit_A, 1e-6)
    th = np.linspace(-lim, lim, 41)
    cur = np.linspace(0.0, imax, 21)
    a = np.polyval(np.asarray(f.alpha, float), th)[:, None]
    b = np.polyval(np.asarray(f.beta, float), th)[:, None]
    with np.errstate(all="ignore"):
        ind = a * b / (b + cur[None, :]) ** 2
    ind = np.where(np.isfinite(ind) & (ind > 0), ind, np.inf)
    k = np.unravel_index(int(np.argmin(ind)), ind.shape)
    return float(ind[k] / par.electrical.coil_resistance_ohm), float(th[k[0]]), float(cur[k[1]])


def check_sample_time(par, dt: float) -> None:
    """Refuse a plant sample time that does not resolve the coils' electrical dynamics.

    Parameters
    ----------
    par : SpineParams
    dt : float
        The plant sample time [s].

    Raises
    ------
    SimulationError
        Naming ``timing.plant_dt_s``, its bound and the time constant (exit status 2).
    """
    if par.flux_map is not None:  # a tabulated coil: no closed-form inductance
        return
    tau, th, cur = time_constant(par)
    if not np.isfinite(tau):
        return
    bound = tau / RESOLVE
    if not dt <= bound * (1 + 1e-9):
        raise SimulationError(
            f"{par.source or 'parameters'}: field 'timing.plant_dt_s': {dt:g} s does not "
            f"resolve the coils' fastest electrical time constant L/R = {tau * 1e3:.3g} ms "
            f"(at {np.degrees(th):.2f} deg, {cur:.3g} A): expected at most L/R / "
            f"{RESOLVE:g} = {bound:.3g} s (the explicit flux update is unstable above "
            f"2 L/R = {2 * tau:.3g} s)")


def stall_current(par) -> float:
    """The stall current V/R [A] of the bus voltage across a coil.

    Parameters
    ----------
    par : SpineParams

    Returns
    -------
    float
    """
    return par.electrical.bus_voltage_V / par.electrical.coil_resistance_ohm


def check_currents(par, currents: np.ndarray, t0: float, dt: float) -> None:
    """Stop the run when a coil current exceeds :data:`STALL_MARGIN` x V/R.

    Parameters
    ----------
    par : SpineParams
    currents : ndarray
        ``(samples, 2N)``: left then right coil currents [A] of consecutive samples.
    t0 : float
        Time of the first of them [s].
    dt : float
        Plant sample time [s].

    Raises
    ------
    RunFailed
        Naming the coil, the current, the bound and the time.
    """
    if currents.size == 0:
        return
    stall = stall_current(par)
    top = STALL_MARGIN * stall
    over = np.abs(np.nan_to_num(currents, nan=0.0)) > top
    if not over.any():
        return
    k, j = np.argwhere(over)[0]
    n = currents.shape[1] // 2
    coil = f"{'left' if j < n else 'right'} coil {j % n + 1}"
    raise RunFailed(f"run failed at t = {t0 + k * dt:.6g} s: the {coil} current "
                    f"{currents[k, j]:.4g} A exceeds {STALL_MARGIN:g} x the stall current "
                    f"V/R = {stall:.3g} A (a numerically unstable run: check "
                    "timing.plant_dt_s and the flux coefficients)")
