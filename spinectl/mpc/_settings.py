"""NMPC settings (the ``[mpc]`` table's record lives with the parameter file's schema,
:class:`spinectl.params.MPCSettings`) and the constants of the solvers' statistics."""

from __future__ import annotations

import numpy as np

from ..params import INTEGRATORS, MODES, QP_SOLVERS, MPCSettings

DEG = np.pi / 180.0

#: Status codes in the per-call statistics (``info["status"]``).
STATUS = {0: "solved", 1: "solved to acceptable level", 2: "iteration limit",
          3: "infeasible", 4: "solver failure", 5: "exception",
          6: "solved with the angle bounds relaxed"}
_OK = (0, 1, 6)
#: Fallback codes (``info["fallback"]``): 0 none, 1 shifted previous plan, 2 safe duty.
FALLBACK = {0: "none", 1: "shifted previous plan", 2: "safe duty (coils off)"}

_N_WTS = 5  # track, terminal, velocity, copper, rate
_EPS_H = 1e-9  # Hessian regularisation (stage-wise blocks must be positive definite)
#: Scales of the RTI QP's variables (angle, velocity, flux, duty): typical step sizes.
_QP_SCALE = (DEG, 0.1, 0.01, 0.1)
_IPOPT_STATUS = {"Solve_Succeeded": 0, "Solved_To_Acceptable_Level": 1,
                 "Maximum_Iterations_Exceeded": 2, "Maximum_CpuTime_Exceeded": 2,
                 "Maximum_WallTime_Exceeded": 2, "Infeasible_Problem_Detected": 3,
                 "Restoration_Failed": 3}

__all__ = ["DEG", "FALLBACK", "INTEGRATORS", "MODES", "QP_SOLVERS", "STATUS", "MPCSettings"]
