"""The controller interface: the protocol every controller satisfies and its two kinds."""

from __future__ import annotations

from typing import Protocol

import casadi as ca
import numpy as np

from ..model import Spine


class ControllerProtocol(Protocol):
    """What every controller provides, whichever way it is stepped.

    Two kinds implement it, and :func:`run` takes either:

    * :class:`RolledController` (the cascaded PIs, fixed or gain-scheduled, and
      :class:`OpenLoop`): one CasADi Function ``(xc, meas, cmd, pc) -> (xc_next, u,
      aux)`` (:meth:`RolledController.build`) evaluated every plant sample and rolled
      together with the plant in compiled chunks; its state ``xc`` lives in the run.
    * :class:`PyController` (the NMPC): stepped from Python every :attr:`dt_s` seconds
      (:meth:`PyController.step`), keeping its own state between calls.

    Attributes
    ----------
    name : str
        Label in results (:attr:`SimResult.controller`).
    dt_s : float or None
        Sample time [s]: how often the controller computes a new command (a rolled
        controller's fastest loop; ``None``: every plant sample).
    stats : dict
        Summary of the calls since :meth:`reset` (empty where the controller keeps none).
    """

    name: str

    @property
    def dt_s(self) -> float | None:
        """Sample time [s] (``None``: every plant sample)."""
        ...  # pragma: no cover - interface

    @property
    def stats(self) -> dict:
        """Summary of the calls since :meth:`reset`."""
        ...  # pragma: no cover - interface

    def reset(self, model: Spine, x0: np.ndarray, p: np.ndarray) -> None:
        """Start a run.

        Parameters
        ----------
        model : Spine
            The plant model of the run.
        x0 : numpy.ndarray
            Initial plant state.
        p : numpy.ndarray
            The plant's parameter vector (:meth:`Spine.pvec`, tip load included).
        """
        ...  # pragma: no cover - interface


class RolledController:
    """A controller written in CasADi, rolled together with the plant.

    Subclasses set :attr:`name`, :attr:`nxc` (controller state size) and
    :attr:`aux_names` (logged signals), and implement :meth:`build` returning
    ``(xc, meas, cmd, pc) -> (xc_next, u, aux)`` evaluated once per plant sample,
    where ``meas = [theta (N), i_left (N), i_right (N)]`` after the sensor model,
    ``cmd`` is the scenario's command (references, or duties for open loop), and
    ``pc`` is :meth:`pvec` (numeric controller parameters, symbolic in the Function
    so that gains change without recompiling). Satisfies :class:`ControllerProtocol`.
    """

    name = "controller"
    nxc = 0
    aux_names: tuple[str, ...] = ()
    command = "reference"  # which scenario signal feeds ``cmd``: "reference" or "duty"
    dt_s: float | None = None  # sample time [s]; None: every plant sample

    def build(self, model: Spine) -> ca.Function:  # pragma: no cover - interface
        """The controller step ``(xc, meas, cmd, pc) -> (xc_next, u, aux)``.

        Parameters
        ----------
        model : Spine

        Returns
        -------
        casadi.Function
        """
        raise NotImplementedError

    def pvec(self) -> np.ndarray:
        """The numeric parameters ``pc`` of the step (none by default).

        Returns
        -------
        numpy.ndarray
        """
        return np.zeros(0)

    def xc0(self, model: Spine, x0: np.ndarray) -> np.ndarray:
        """The initial controller state (zeros by default).

        Parameters
        ----------
        model : Spine
        x0 : numpy.ndarray
            Initial plant state.

        Returns
        -------
        numpy.ndarray
            Length :attr:`nxc`.
        """
        return np.zeros(self.nxc)

    def cache_key(self) -> str:
        """Identifies the structure of :meth:`build` (not its numeric parameters).

        Returns
        -------
        str
        """
        return type(self).__name__

    def reset(self, model: Spine, x0: np.ndarray, p: np.ndarray) -> None:
        """Nothing to do: a rolled controller's state lives in the run (:meth:`xc0`).

        Parameters
        ----------
        model : Spine
        x0 : numpy.ndarray
            Initial plant state.
        p : numpy.ndarray
            The plant's parameter vector.
        """

    @property
    def stats(self) -> dict:
        """Empty: a rolled controller's calls are not timed one by one."""
        return {}


#: The CasADi base class under its former name: code that subclasses it, or asks whether a
#: controller is rolled with the plant (``isinstance``), keeps working.
Controller = RolledController


class OpenLoop(RolledController):
    """Passes the scenario's duty cycles (2N channels) straight to the converters."""

    name = "open-loop"
    command = "duty"

    def build(self, model: Spine) -> ca.Function:
        """The pass-through step: ``u = clip(cmd, 0, 1)``.

        Parameters
        ----------
        model : Spine

        Returns
        -------
        casadi.Function
        """
        n = model.n
        xc, meas, cmd, pc = (ca.SX.sym(k, m) for k, m in
                             (("xc", 0), ("meas", 3 * n), ("cmd", 2 * n), ("pc", 0)))
        u = ca.fmin(ca.fmax(cmd, 0), 1)
        return ca.Function("open_loop", [xc, meas, cmd, pc], [xc, u, ca.SX(0, 1)])


class PyController:
    """A controller stepped from Python every :attr:`dt_s` seconds (e.g. NMPC).

    :meth:`step` gets the time [s], the measurement ``[theta, i_left, i_right]``
    and the reference trajectory over the controller's preview (rows: samples of
    ``dt_s`` from now on, columns: joints) and returns the duty cycles (2N) to
    hold until the next call, plus a dict of statistics to log (numbers only).
    Satisfies :class:`ControllerProtocol`.
    """

    name = "python"
    dt_s = 1e-3
    preview = 1  # reference samples handed to step()

    def reset(self, model: Spine, x0: np.ndarray, p: np.ndarray) -> None:
        """Start a run (nothing by default).

        Parameters
        ----------
        model : Spine
        x0 : numpy.ndarray
            Initial plant state.
        p : numpy.ndarray
            The plant's parameter vector (tip load included).
        """

    def step(self, t: float, meas: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, dict]:
        """One controller sample.

        Parameters
        ----------
        t : float
            Time [s].
        meas : numpy.ndarray
            ``[theta (N) [rad], i_left (N) [A], i_right (N) [A]]`` after the sensors.
        ref : numpy.ndarray
            Reference preview [rad], shape (:attr:`preview`, N).

        Returns
        -------
        u : numpy.ndarray
            Duty cycles ``[left (N), right (N)]`` held until the next call.
        info : dict
            Numbers to log for this call (``SimResult.stats``).
        """
        raise NotImplementedError

    @property
    def stats(self) -> dict:
        """Summary of the calls since :meth:`reset` (none by default)."""
        return {}
