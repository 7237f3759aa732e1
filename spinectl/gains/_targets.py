"""Design targets of the ``[gains]`` table (the record lives with the parameter file's
schema, :class:`spinectl.params.GainTargets`) and the two architectures."""

from __future__ import annotations

from ..params import GainTargets

#: The cascaded architectures: PI position over PI current (Fig 13) or over PI torque (Fig 14).
ARCHS = ("current", "torque")

__all__ = ["ARCHS", "GainTargets"]
