"""Gain design for both cascaded architectures, gain schedules over joint angle and tip
load, their certificate on the coupled spine and the envelope it certifies.

The loops (paper Section IV, Figs 13-14; :mod:`spinectl.controllers`):

* outer position loop per joint: a PI, tau* = kp e + ki int e, e = theta* - theta, or a
  PIDF that adds a filtered derivative of the measured angle, - kd s / (tf s + 1) theta
  (architecture names ``pi-*`` and ``pid-*``);
* architecture 1 (``..-current``): eq 20 torque-to-current conversion
  i* = sqrt(|tau*| / tau_lookup(theta)) and a PI current loop on i* - i -> duty;
* architecture 2 (``..-torque``): eq 20 torque estimate tau_hat = tau_lookup(theta) i^2
  and a PI torque loop on |tau*| - tau_hat -> duty.

The inner loop of each joint is designed on its single-joint small-signal plant
(:func:`design_inner`: the PI zero cancels the coil pole, kp puts the crossover at the
bandwidth target). The position loops of a schedule are tuned with every joint together
on the coupled linearised spine (:mod:`spinectl.gains._joint`): at each design angle, all
joints' gains against the Table III model (every joint at the angle) and the Fig 16
models (one joint at the angle, the others upright), maximising the least normalised
slack of the certificate's requirements (:class:`Requirements`: a decay floor, damping,
loop-at-a-time phase and gain margins, the disk margin, gain ceilings). The schedule is
then certified on a check grid twice as fine as the design grid and at 1.2x the largest
design load (:func:`check`); its *envelope*, the largest |angle| inside which every check
point passes, is what the scheduled controllers limit their references to
(:class:`ReferenceGovernor`, :func:`governor_for`).

The single-joint position design (:func:`design_outer`, checked with python-control's
``stability_margins``, closed-loop poles and ``step_info``) remains as the fast per-joint
schedule (``schedule(..., coupled=False)``). Sampling delays are modelled as first-order
Pade approximations of ``delay_samples`` loop periods.
"""

from __future__ import annotations

from ._certificate import PointCertificate, Requirements, certify
from ._check import ENVELOPE_COLUMNS, certify_schedule, check, check_grid
from ._coupled import CoupledPoint, coupled_points
from ._default import (
    default_gain_schedule,
    default_governor,
    default_schedule,
    default_schedule_info,
)
from ._design import PIDesign, design, design_inner, design_outer
from ._files import governor_for, read_envelope, read_schedule
from ._governor import ReferenceGovernor
from ._loops import LoopModel, loop_model, loop_models, with_current
from ._pigains import PIGains
from ._robust import confidence_points, robust_certificate
from ._schedule import GainSchedule, schedule
from ._targets import ARCHS, NAMES, GainTargets, split_arch

__all__ = ["ARCHS", "ENVELOPE_COLUMNS", "NAMES", "CoupledPoint", "GainSchedule", "GainTargets",
           "LoopModel", "PIDesign", "PIGains", "PointCertificate", "ReferenceGovernor",
           "Requirements", "certify", "certify_schedule", "check", "check_grid",
           "confidence_points", "coupled_points", "default_gain_schedule", "default_governor",
           "default_schedule", "default_schedule_info", "design", "design_inner",
           "design_outer", "governor_for", "loop_model", "loop_models", "read_envelope",
           "read_schedule", "robust_certificate", "schedule", "split_arch", "with_current"]
