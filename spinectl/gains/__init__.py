"""PI gain design for both cascaded architectures, and gain schedules over joint angle.

The loops (paper Section IV, Figs 13-14; :mod:`spinectl.controllers`):

* outer position PI per joint: tau* = kp e + ki int e, e = theta* - theta;
* architecture 1 (``arch="current"``): eq 20 torque-to-current conversion
  i* = sqrt(|tau*| / tau_lookup(theta)) and a PI current loop on i* - i -> duty;
* architecture 2 (``arch="torque"``): eq 20 torque estimate tau_hat = tau_lookup(theta) i^2
  and a PI torque loop on |tau*| - tau_hat -> duty.

Each loop is designed on the small-signal plant of :mod:`spinectl.linearize` at an
operating point (trim), the other joints held there:

* inner loop (duty -> current, or duty -> torque estimate, at fixed angle): the
  first-order plant b / (s + R/L) from the incremental inductance L and R; the PI
  zero cancels the coil pole (ki / kp = R / L) and kp puts the crossover at the
  bandwidth target, so the loop is w_bw / s times the sampling delay;
* outer loop: the plant tau* -> theta with the inner loop, the lookup conversion (and
  its angle feedback) and the sampling delays closed; the PI zero and gain place the
  crossover at the target with at least the requested phase margin at *every* gain
  crossing (the joints are lightly damped, so a resonance can add crossings). When the
  target cannot be met the crossover is lowered and the design says so, with the best
  margins it achieved.

Every design is checked with python-control (``stability_margins``, closed-loop
poles, ``step_info``); those numbers are what the reports show. Sampling delays are
modelled as first-order Pade approximations of ``delay_samples`` loop periods.

A schedule repeats the design on a grid of joint angles (and tip loads) per joint and
gives :class:`PIGains` scheduled over the measured angle.
"""

from __future__ import annotations

from ._certificate import PointCertificate, Requirements, certify
from ._check import ENVELOPE_COLUMNS, certify_schedule, check, check_grid, governor_for
from ._coupled import CoupledPoint, coupled_points
from ._default import (
    default_gain_schedule,
    default_governor,
    default_schedule,
    default_schedule_info,
)
from ._design import PIDesign, design, design_inner, design_outer
from ._files import read_schedule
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
           "design_outer", "governor_for", "loop_model", "loop_models", "read_schedule",
           "robust_certificate", "schedule", "split_arch", "with_current"]
