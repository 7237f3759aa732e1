"""Operating points (trim) and linear models of the spine from exact CasADi Jacobians.

Trim: for target joint angles theta* and a tip load, the steady state of the full
model has omega = 0, zero joint acceleration and constant flux. With the spine at
rest the joint balance (eq 14, reconstructed) reads::

    tau_e(theta*, i) = g(theta*) + K theta* - tau_ext

(spring + gravity + load, and any external torque), and a constant flux needs
v = R i, i.e. the duty cycle d = R i / V_dc of the averaged buck converter (eq 17).
Each coil pulls one way only, so the coil whose torque has the sign of the needed
torque conducts and the other one is off. The current is found with CasADi's
Newton rootfinder on the model's own torque output (:attr:`Spine.outputs`), so no
equation is written twice.

Linearization: :func:`linearize` returns the Jacobians of :attr:`Spine.ode` and
:attr:`Spine.outputs` at an operating point as a :class:`control.StateSpace` with
named states, inputs and outputs (deviations from the operating point). Contact is
excluded (interior points only). :func:`joint_plant` condenses them into the
single-joint plants the cascaded loops see (the other joints held at their
operating point): duty -> coil current at fixed angle, torque -> position at fixed
current, and the full three-state joint (angle, velocity, flux).

Modules: :mod:`._trim` (operating points), :mod:`._linear` (Jacobians and state-space
models), :mod:`._joint` (single-joint plants), :mod:`._files` (saving a model) and
:mod:`._model` (the per-model symbolic helpers they share). The ``trim`` and
``linearize`` commands are :mod:`spinectl.cli.linearize`.
"""

from __future__ import annotations

from ._files import save_statespace
from ._joint import JointPlant, joint_plant, joint_plants
from ._linear import IDLE_FLUX_WB, jacobians, linearize, output_names
from ._model import _as_model as _as_model  # the model of a Spine or SpineParams (gains)
from ._model import model_for
from ._trim import TRIM_TOL, OperatingPoint, holding_torque, steady_duty, trim, trim_many

__all__ = ["IDLE_FLUX_WB", "TRIM_TOL", "JointPlant", "OperatingPoint", "holding_torque",
           "jacobians", "joint_plant", "joint_plants", "linearize", "model_for", "output_names",
           "save_statespace", "steady_duty", "trim", "trim_many"]
