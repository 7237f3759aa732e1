"""Typed parameter set of an N-joint spine, loaded from TOML.

The shipped default is ``data/spine_p1.toml``: every value there says whether it is
sourced from the paper, derived or assumed. Each table of the file has one record
(:class:`Mechanics`, :class:`Load`, :class:`Electrical`, :class:`Geometry`,
:class:`Timing`, :class:`ControlSettings`, :class:`GainTargets`, :class:`MPCSettings`)
whose fields declare their type, unit and range; :func:`load_params` checks a file
against them and names the field that is wrong in one line (unknown keys included,
with the closest valid name).
"""

from ._gains import GainTargets
from ._load import (
           DEFAULT_SPINE,
           SpineParams,
           damping,
           data_path,
           load_coeffs,
           load_params,
           validate,
)
from ._mpc import FEEDBACKS, INTEGRATORS, MODES, QP_MODES, QP_SOLVERS, MPCSettings
from ._records import ControlSettings, Electrical, Geometry, Load, Mechanics, Timing

__all__ = ["DEFAULT_SPINE", "FEEDBACKS", "INTEGRATORS", "MODES", "QP_MODES", "QP_SOLVERS",
           "ControlSettings", "Electrical", "GainTargets", "Geometry", "Load",
           "MPCSettings", "Mechanics", "SpineParams", "Timing", "damping", "data_path",
           "load_coeffs", "load_params", "validate"]
