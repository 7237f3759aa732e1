"""Design targets of the ``[gains]`` table (the record lives with the parameter file's
schema, :class:`spinectl.params.GainTargets`) and the two architectures."""

from __future__ import annotations

from ..errors import ConfigError
from ..params import GainTargets

#: The inner loops: PI current (Fig 13) or PI torque (Fig 14).
ARCHS = ("current", "torque")
#: The cascades by name: a PI or a PIDF position loop over either inner loop.
NAMES = ("pi-current", "pi-torque", "pid-current", "pid-torque")

__all__ = ["ARCHS", "NAMES", "GainTargets", "split_arch"]


def split_arch(arch: str) -> tuple[str, bool]:
    """(inner loop, PIDF) of an architecture name.

    Parameters
    ----------
    arch : str
        One of :data:`NAMES` (``-sched`` may follow), or an inner loop of :data:`ARCHS`
        (a PI position loop).

    Returns
    -------
    (str, bool)
        ``"current"`` or ``"torque"``, and whether the position loop is a PIDF.

    Examples
    --------
    >>> split_arch("pid-torque-sched")
    ('torque', True)
    """
    a = arch.removesuffix("-sched")
    if a in ARCHS:
        return a, False
    for prefix, rate in (("pid-", True), ("pi-", False)):
        if a.startswith(prefix) and a[len(prefix):] in ARCHS:
            return a[len(prefix):], rate
    raise ConfigError(f"architecture: expected one of {', '.join(NAMES)}, got {arch!r}")
