"""What a preparation leaves for the next feedback, one small record per QP path, and the
solve-or-relax of the paths that solve through CasADi (``conic`` and IPOPT).

The direct path (``hpipm-ocp``) keeps the preparation's outputs in the buffers of its
compiled calls (:class:`spinectl.mpc._rti_direct.DirectRTI`, which has its own
:meth:`~spinectl.mpc._rti_direct.DirectRTI.solve_or_relax` over :class:`Bounds`); its
record holds the reference the QP was built for and the QP solved ahead, if any.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class ConicPrepared:
    """The ``conic`` path's prepared QP: the preparation Function's outputs by name
    (CasADi matrices, as the feedback Function and ``conic`` take them) and the
    reference rows it was built for.

    Attributes
    ----------
    x0, w_lin, H, grad, A, gaps, A0, flux_max, f : casadi.DM
        The outputs of ``mpc_prepare`` (see :mod:`spinectl.mpc._ocp`).
    ref : numpy.ndarray
        The reference rows (N+1, flattened) the QP was prepared for.
    """

    x0: ca.DM
    w_lin: ca.DM
    H: ca.DM
    grad: ca.DM
    A: ca.DM
    gaps: ca.DM
    A0: ca.DM
    flux_max: ca.DM
    f: ca.DM
    ref: np.ndarray

    @classmethod
    def from_outputs(cls, f: ca.Function, outputs, ref: np.ndarray) -> ConicPrepared:
        """The record from the outputs of the preparation Function ``f``, by its output
        names (a renamed output fails here, not in the numbers).

        Parameters
        ----------
        f : casadi.Function
            The preparation Function (named outputs).
        outputs : sequence of casadi.DM
            Its outputs, in its order.
        ref : numpy.ndarray
            The reference rows the QP was prepared for.

        Returns
        -------
        ConicPrepared
        """
        return cls(**dict(zip(f.name_out(), outputs, strict=True)), ref=ref)


@dataclass(frozen=True)
class AheadStep:
    """A QP solved ahead at the predicted state (``feedback = "sensitivity"``).

    Attributes
    ----------
    info : dict
        Its statistics (as :meth:`DirectRTI.solve_or_relax` gives them, with the cost).
    dz : numpy.ndarray or None
        Its scaled step (None: it failed).
    w_lin : numpy.ndarray
        The linearisation point it was built around.
    """

    info: dict
    dz: np.ndarray | None
    w_lin: np.ndarray


@dataclass(frozen=True)
class DirectPrepared:
    """The direct path's prepared QP (its data stay in the compiled calls' buffers).

    Attributes
    ----------
    ref : numpy.ndarray
        The reference rows (N+1, flattened) the QP was prepared for.
    ahead : AheadStep or None
        The QP solved ahead in the preparation (None with ``feedback = "qp"``).
    """

    ref: np.ndarray
    ahead: AheadStep | None = None


@dataclass(frozen=True)
class Attempt:
    """One solve of :func:`solve_or_relax`.

    Attributes
    ----------
    result : object
        What the solve returned (a QP step, an IPOPT solution).
    ok : bool
        Whether it solved.
    status : object
        The solver's own return status.
    iterations : int
    """

    result: object
    ok: bool
    status: object
    iterations: int


def solve_or_relax(solves: Sequence[Callable[[], Attempt]]) -> list[Attempt]:
    """The solves in turn (the problem as posed, then relaxed) until one succeeds.

    Parameters
    ----------
    solves : sequence of callables
        Each returns an :class:`Attempt`; the first is the problem as posed.

    Returns
    -------
    list of Attempt
        The attempts made, in order: the last one is the first that succeeded, or
        every one failed.
    """
    made = []
    for solve in solves:
        made.append(solve())
        if made[-1].ok:
            break
    return made
