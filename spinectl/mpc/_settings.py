"""NMPC settings (the ``[mpc]`` table's record lives with the parameter file's schema,
:class:`spinectl.params.MPCSettings`) and the constants of the solvers' statistics."""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from ..params import INTEGRATORS, MODES, QP_SOLVERS, MPCSettings

DEG = np.pi / 180.0

class Status(IntEnum):
    """Status of a sample's solve (``info["status"]``)."""

    SOLVED = 0
    ACCEPTABLE = 1  # solved to the solver's acceptable level
    ITERATION_LIMIT = 2
    INFEASIBLE = 3
    FAILURE = 4
    EXCEPTION = 5
    RELAXED = 6  # solved with the current limit (and, on the conic path, the angles) relaxed


#: Status codes in the per-call statistics (``info["status"]``), described.
STATUS = {Status.SOLVED: "solved", Status.ACCEPTABLE: "solved to acceptable level",
          Status.ITERATION_LIMIT: "iteration limit", Status.INFEASIBLE: "infeasible",
          Status.FAILURE: "solver failure", Status.EXCEPTION: "exception",
          Status.RELAXED: "solved with the current limit relaxed"}
_OK = (Status.SOLVED, Status.ACCEPTABLE, Status.RELAXED)


class Fallback(IntEnum):
    """What a sample applied when its solve failed (``info["fallback"]``)."""

    NONE = 0
    SHIFTED_PLAN = 1  # the last successful plan, shifted by the samples since
    SAFE_DUTY = 2  # coils off


#: Fallback codes (``info["fallback"]``), described.
FALLBACK = {Fallback.NONE: "none", Fallback.SHIFTED_PLAN: "shifted previous plan",
            Fallback.SAFE_DUTY: "safe duty (coils off)"}


class Bounds(IntEnum):
    """The bounds a QP is solved with, in the order a sample tries them."""

    HARD = 0  # every bound hard, the angles at their soft bounds
    SOFT = 1  # the angle bounds soft (exact L1 penalty with slacks)
    RELAXED = 2  # soft angles and the current limit dropped (flux cap only)


_N_WTS = 5  # track, terminal, velocity, copper, rate
_EPS_H = 1e-9  # Hessian regularisation (stage-wise blocks must be positive definite)
#: Scales of the RTI QP's variables (angle, velocity, flux, duty): typical step sizes.
_QP_SCALE = (DEG, 0.1, 0.01, 0.1)
_IPOPT_STATUS = {"Solve_Succeeded": 0, "Solved_To_Acceptable_Level": 1,
                 "Maximum_Iterations_Exceeded": 2, "Maximum_CpuTime_Exceeded": 2,
                 "Maximum_WallTime_Exceeded": 2, "Infeasible_Problem_Detected": 3,
                 "Restoration_Failed": 3}

__all__ = ["DEG", "FALLBACK", "INTEGRATORS", "MODES", "QP_SOLVERS", "STATUS", "Bounds", "Fallback",
           "MPCSettings", "Status"]
