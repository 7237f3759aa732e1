"""A Python-side controller (NMPC) stepping the plant chunk Function at its own sample time."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from ..errors import SimulationError
from ..model import Spine
from ..params import SpineParams
from ..scenarios import Scenario
from ._controllers import OpenLoop, PyController
from ._guards import check_currents, check_sample_time
from ._rolled import chunk_function
from ._signals import (
    _IDEAL,
    Sensors,
    SimResult,
    _check_finite,
    _frame,
    _initial,
    _noise,
    _signals,
)


def run_python(model: Spine, scenario: Scenario, controller: PyController,
               params: SpineParams | None = None, sensors: Sensors = _IDEAL,
               native: bool = True, dt_s: float | None = None, progress: bool = False
               ) -> SimResult:
    """Run a scenario with a Python-side controller stepping the same plant.

    Every ``controller.dt_s`` the controller gets the sensed measurement and the
    reference preview and returns duties, held over the next ``dt_s / dt``
    plant samples, which run as one compiled call.

    Parameters
    ----------
    model : Spine
        The plant model.
    scenario : Scenario
        References, disturbance torques, initial angles, tip load.
    controller : PyController
        Reset at the start of the run.
    params : SpineParams, optional
        Numeric parameters (default the model's).
    sensors : Sensors
        Encoder resolution and current noise (seeded).
    native : bool
        Compile the plant chunk to C when a compiler is present.
    dt_s : float, optional
        Plant sample time [s] (default ``params.timing.plant_dt_s``).
    progress : bool
        Show a progress bar over the controller calls.

    Returns
    -------
    SimResult
        With ``stats`` (one row per controller call) and the controller's ``events``.
    """
    par = params or model.params
    dt = dt_s or par.timing.plant_dt_s
    check_sample_time(par, dt)
    ratio = int(round(controller.dt_s / dt))
    if ratio < 1 or abs(ratio * dt - controller.dt_s) > 1e-12:
        raise SimulationError(f"controller {controller.name}: dt_s = {controller.dt_s} s is not a "
                              f"whole multiple of the plant sample time {dt} s")
    steps = int(round(scenario.duration_s / dt))
    steps -= steps % ratio
    t = np.arange(steps) * dt
    ref, w = _signals(model, scenario, t, "reference")
    t_prev = np.arange(steps // ratio + controller.preview) * controller.dt_s
    ref_ctrl = (scenario.reference.sample(t_prev) if scenario.reference is not None
                else np.zeros((t_prev.size, model.n)))
    noise = _noise(model.n, steps, sensors)
    p = model.pvec(par, scenario.load_kg)
    x0, s0 = _initial(model, scenario)
    z = np.concatenate([x0, s0])
    ol = OpenLoop()
    f = chunk_function(model, ol, ratio, native)
    meas_fn = model.outputs
    controller.reset(model, x0, p)
    zs, logs, stats = [], [], []
    sens = [sensors.encoder_rad]
    n = model.n
    t0 = time.perf_counter()
    it = range(0, steps, ratio)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=controller.name, unit="call")
    for c, k0 in enumerate(it):
        x = z[:model.layout.nx]
        i_l, i_r, *_ = meas_fn(x, np.zeros(model.layout.nu), p)
        th = x[:n]
        q = sensors.encoder_rad
        th_m = q * np.floor(th / q + 0.5) if q > 0 else th
        meas = np.concatenate([th_m, np.asarray(i_l).ravel() + noise[k0, :n],
                               np.asarray(i_r).ravel() + noise[k0, n:]])
        tc = time.perf_counter()
        u, info = controller.step(t[k0], meas, ref_ctrl[c:c + controller.preview])
        info = {"t_s": t[k0], "wall_s": time.perf_counter() - tc, **(info or {})}
        stats.append(info)
        u = np.clip(np.asarray(u, dtype=float).ravel(), 0.0, 1.0)
        sl = slice(k0, k0 + ratio)
        zk, lk = f(z, np.broadcast_to(u, (ratio, u.size)), w[sl], noise[sl], p, [], sens, dt)
        zs.append(np.vstack([z[None, :], zk[:-1]]))
        logs.append(lk)
        check_currents(par, np.asarray(lk)[:, :2 * n], t[k0], dt)
        z = zk[-1]
        if not np.isfinite(z).all():
            break
    wall = time.perf_counter() - t0
    zs = np.vstack(zs)
    logs = np.vstack(logs)
    _check_finite(zs, logs, t, model.layout.x_names() + [f"contact{k + 1}" for k in range(n)])

    class _Named(OpenLoop):
        name = controller.name

    df = _frame(model, _Named(), t[: len(zs)], zs, logs, ref, scenario)
    for k in range(n):
        df[f"ref{k + 1}_rad"] = ref[: len(zs), k]
    return SimResult(df, scenario.name, controller.name, dt, wall,
                     meta={"load_kg": scenario.load_kg, "native": native, **scenario.meta},
                     stats=pd.DataFrame(stats), events=list(getattr(controller, "events", [])))
