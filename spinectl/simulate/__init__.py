"""Simulation: the plant step, sensors and a controller rolled over time.

Everything that happens in one plant sample — sensors, controller, coil and joint
dynamics, contacts — is one CasADi Function (:func:`loop_step`). A run rolls it
over time with ``mapaccum`` in compiled chunks (:data:`CHUNK` samples per call),
so there is no per-sample Python work. A controller that cannot be written in
CasADi (NMPC) implements :class:`PyController` and steps the same plant chunk
Function from Python at its own sample time (:func:`run_python`). Both kinds satisfy
the :class:`ControllerProtocol`, and :func:`run` takes either.

Open-loop runs use :class:`OpenLoop`, a controller that passes the scenario's duty
cycles through.

Modules: :mod:`._controllers` (the protocol and the two kinds of controller),
:mod:`._rolled` (the rolled run), :mod:`._python` (the Python-side run) and
:mod:`._signals` (sensors, signals and the result they share).
"""

from __future__ import annotations

from ..errors import SimulationError
from ..model import Spine
from ..params import SpineParams
from ..scenarios import Scenario
from ._controllers import Controller, ControllerProtocol, OpenLoop, PyController, RolledController
from ._python import run_python
from ._rolled import CHUNK, chunk_function, loop_step, run_rolled
from ._signals import _IDEAL, Sensors, SimResult

__all__ = ["CHUNK", "Controller", "ControllerProtocol", "OpenLoop", "PyController",
           "RolledController", "Sensors", "SimResult", "chunk_function", "loop_step", "run",
           "run_python", "run_rolled"]


def run(model: Spine, scenario: Scenario, controller: ControllerProtocol | None = None,
        params: SpineParams | None = None, sensors: Sensors = _IDEAL,
        native: bool = True, dt_s: float | None = None, progress: bool = False
        ) -> SimResult:
    """Run a scenario with any controller (default: open loop).

    A :class:`RolledController` runs with the plant in compiled chunks
    (:func:`run_rolled`), a :class:`PyController` steps the plant from Python
    (:func:`run_python`).

    Parameters
    ----------
    model : Spine
        The plant model.
    scenario : Scenario
        References or duties, disturbance torques, initial angles, tip load.
    controller : ControllerProtocol, optional
        Default :class:`OpenLoop` (the scenario's duty cycles).
    params : SpineParams, optional
        Numeric parameters (default the model's); same N and flux degree.
    sensors : Sensors
        Encoder resolution and current noise (seeded).
    native : bool
        Compile to C when a compiler is present (else the CasADi VM).
    dt_s : float, optional
        Plant sample time [s] (default ``params.timing.plant_dt_s``).
    progress : bool
        Show a progress bar over the calls of a Python-side controller.

    Returns
    -------
    SimResult

    Raises
    ------
    SimulationError
        If ``controller`` is neither kind.

    Examples
    --------
    >>> from spinectl import Spine, controllers, load_params, scenarios, simulate
    >>> p = load_params()
    >>> res = simulate.run(Spine(p), scenarios.fig16(p.n, step_deg=1.0, duration_s=1.0),
    ...                    controllers.make("pi-current", p))    # Fig 16: joint 5 to 1 deg
    >>> print(res)                                  # doctest: +ELLIPSIS +NORMALIZE_WHITESPACE
    SimResult(pi-current on fig16-1deg-j5: 10000 samples of 0.0001 s,
              final angles [0.00, 0.00, 0.00, 0.01, 0.81] deg, wall ... s)
    >>> res.data[["t_s", "theta5_rad"]].shape                  # one row per plant sample
    (10000, 2)
    """
    if controller is None:
        controller = OpenLoop()
    if isinstance(controller, PyController):
        return run_python(model, scenario, controller, params, sensors, native, dt_s,
                          progress=progress)
    if not isinstance(controller, RolledController):
        raise SimulationError(f"controller {getattr(controller, 'name', controller)!r}: a "
                              f"{type(controller).__name__} is neither a RolledController nor "
                              "a PyController")
    return run_rolled(model, scenario, controller, params, sensors, native, dt_s)
