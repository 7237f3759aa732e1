"""Controllers: the paper's two cascaded PI position controllers, the registry, a run.

This module gathers what a user of the controllers needs: the cascaded PIs
(:class:`CascadedPI`, :class:`PIGains`, defined in :mod:`spinectl.cascaded` and
:mod:`spinectl.gains`), the controllers by name (:func:`make`, from
:mod:`spinectl.registry`) and :func:`run`, which runs any of them with the
``[control]`` table's sensor models.

The loops, the coil selection and what the model shows with the default gains are
described in :mod:`spinectl.cascaded`.

Examples
--------
>>> from spinectl import controllers, load_params
>>> p = load_params()
>>> controllers.names()[:3]
('open-loop', 'pi-current', 'pi-torque')
>>> c = controllers.make("pi-torque", p)      # architecture 2 (Fig 14), [control] gains
>>> c.name, c.arch
('pi-torque', 'torque')
>>> c.outer                                   # the position PI of every joint
PIGains(kp=[9., 7., 5., 4., 2.], ki=[2.25, 1.75, 1.25, 1.  , 4.  ])
"""

from __future__ import annotations

from .cascaded import (
    ARCHS,
    CascadedPI,
    default_gains,
    default_sensors,
    lookup_mode,
)
from .gains import PIGains
from .params import SpineParams
from .registry import available, make, names, takes_load, uses_hpipm
from .simulate import ControllerProtocol, OpenLoop, PyController, RolledController, Sensors
from .simulate import run as _simulate_run

__all__ = ["ARCHS", "CascadedPI", "ControllerProtocol", "OpenLoop", "PIGains", "PyController",
           "RolledController", "Sensors", "available", "default_gains",
           "default_sensors", "lookup_mode", "make", "names", "run", "takes_load", "uses_hpipm"]


def run(model, scenario, controller: ControllerProtocol, params: SpineParams | None = None,
        sensors: Sensors | None = None, native: bool = True, progress: bool = False):
    """Run a scenario with any controller and the ``[control]`` table's sensors.

    Parameters
    ----------
    model : Spine
        The plant model.
    scenario : Scenario
        The run's references, disturbances, initial angles and tip load.
    controller : ControllerProtocol
        Any controller (:func:`make`).
    params : SpineParams, optional
        The plant's numeric parameters (default the model's).
    sensors : Sensors, optional
        Default: the ``[control]`` table's sensor models (:func:`default_sensors`).
    native : bool
        Compile to C when a compiler is present.
    progress : bool
        Progress bar over the calls of a Python-side controller.

    Returns
    -------
    SimResult
        As :func:`spinectl.simulate.run`.
    """
    par = params or model.params
    sens = sensors if sensors is not None else default_sensors(par)
    return _simulate_run(model, scenario, controller, par, sens, native, progress=progress)
