"""The reference governor of the scheduled controllers: each joint's reference limited to
the certified envelope and its changes shaped into ramps (applied by
:class:`spinectl.cascaded.CascadedPI`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError


@dataclass(frozen=True)
class ReferenceGovernor:
    """What the scheduled controllers do to a reference before the position loop.

    Each joint's reference is limited to the certified envelope ``+-envelope_rad[j]`` and
    every change of the limited reference is shaped into a ramp of ``ramp_s`` seconds
    (from where the shaped reference is to the new target), so a step does not excite
    the loaded chain's sway mode beyond what the certificate covers.

    Parameters
    ----------
    envelope_rad : tuple of float
        Largest |reference| per joint [rad] (> 0).
    ramp_s : float
        Duration of the ramp a reference change is shaped into [s] (> 0).

    Examples
    --------
    >>> ReferenceGovernor((0.06, 0.06), 0.7)
    ReferenceGovernor(envelope +-[3.438, 3.438] deg, ramp 0.7 s)
    """

    envelope_rad: tuple
    ramp_s: float

    def __post_init__(self):
        env = tuple(float(v) for v in np.atleast_1d(self.envelope_rad))
        if not env or not all(np.isfinite(v) and v > 0 for v in env):
            raise ConfigError(f"reference governor: envelope_rad must be > 0 rad per joint, "
                              f"got {env}")
        if not (np.isfinite(self.ramp_s) and self.ramp_s > 0):
            raise ConfigError(f"reference governor: ramp_s must be > 0 s, got {self.ramp_s!r}")
        object.__setattr__(self, "envelope_rad", env)
        object.__setattr__(self, "ramp_s", float(self.ramp_s))

    def __repr__(self):
        deg = ", ".join(f"{np.rad2deg(v):.3f}" for v in self.envelope_rad)
        return f"ReferenceGovernor(envelope +-[{deg}] deg, ramp {self.ramp_s:g} s)"
