"""What the exporter reads from a controller: the written contract.

:class:`ExportableController` is what every exported controller provides (the
:class:`spinectl.simulate.Controller` interface: any subclass satisfies it).
Optional protocols add to it: :class:`MultiRateController` (the controller states its
own loop rates), :class:`NamedLayout` (it names its state and parameter entries) and
:class:`CascadedPIController` (the exported README then describes the cascade, its gains
and its torque table in words). The exporter checks
them with ``isinstance`` (the protocols are runtime-checkable: every attribute named
below must exist) and reads nothing else from the controller.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ..errors import ConfigError

if TYPE_CHECKING:  # annotations only
    from ..controllers import PIGains
    from ..lookup import TorqueTable
    from ..model import Spine
    from ..params import SpineParams


@runtime_checkable
class ExportableController(Protocol):
    """A controller written in CasADi that :func:`spinectl.export.export_c` can export.

    Attributes
    ----------
    name : str
        Label of the controller (documentation and error messages only).
    nxc : int
        Entries of the controller state ``xc`` [1]; ``0`` for a static controller.
    command : str
        The scenario signal that feeds ``cmd``; only ``"reference"`` (joint angle
        references [rad], N entries) can be exported. ``"duty"`` (open loop) is refused.
    aux_names : sequence of str
        Names of the logged signals ``aux`` the step returns, units in the names
        (e.g. ``tau_ref1_Nm``); documented in the exported README when its length matches
        the Function's ``aux`` output.
    """

    name: str
    nxc: int
    command: str
    aux_names: Sequence[str]

    def build(self, model: Spine) -> ca.Function:
        """The controller step evaluated once per plant sample.

        Parameters
        ----------
        model : Spine
            The spine the controller runs on (N joints, sample times).

        Returns
        -------
        casadi.Function
            ``(xc, meas, cmd, pc) -> (xc_next, u, aux)`` with column vectors ``xc``
            (:attr:`nxc`), ``meas = [theta [rad], i_left [A], i_right [A]]`` (3N), ``cmd``
            the references [rad] (N), ``pc`` (:meth:`pvec`); ``xc_next`` (:attr:`nxc`),
            ``u`` the duties in [0, 1] of the left then the right coils (2N), ``aux``
            the logged signals.
        """
        ...

    def pvec(self) -> np.ndarray:
        """The numeric controller parameters ``pc`` (SI units), frozen into the C code.

        Returns
        -------
        numpy.ndarray
            One-dimensional array, the length of the Function's ``pc`` input.
        """
        ...

    def xc0(self, model: Spine, x0: np.ndarray) -> np.ndarray:
        """The initial controller state (``NAME_init`` resets to it).

        Parameters
        ----------
        model : Spine
            The spine.
        x0 : numpy.ndarray
            The plant state the controller starts from (``model.x0()``, at rest, upright).

        Returns
        -------
        numpy.ndarray
            :attr:`nxc` entries.
        """
        ...

    def cache_key(self) -> str:
        """Identifies the structure of :meth:`build` (not its numeric parameters).

        Returns
        -------
        str
            Written to ``export.json``; keys the compiled reference Functions.
        """
        ...


#: The members of :class:`ExportableController`, in the order an error lists the missing.
_MEMBERS = (*ExportableController.__annotations__, "build", "pvec", "xc0", "cache_key")


@runtime_checkable
class MultiRateController(Protocol):
    """A controller that runs its loops at its own rates (optional).

    Without these attributes the exporter takes the ratios from ``params.timing``:
    ``round(outer_dt_s / plant_dt_s)`` and ``round(inner_dt_s / plant_dt_s)``.

    Attributes
    ----------
    r_outer : int
        Calls of the step (plant samples of ``plant_dt_s`` [s]) per update of the
        position loop, >= 1.
    r_inner : int
        Calls of the step per update of the inner (current or torque) loop, >= 1.
    """

    r_outer: int
    r_inner: int


@runtime_checkable
class CascadedPIController(ExportableController, MultiRateController, Protocol):
    """A cascaded PI or PIDF controller (paper Figs 13, 14), described in the README.

    Attributes
    ----------
    arch : str
        ``"current"`` (position PI -> current PI, architecture 1) or ``"torque"``
        (position PI -> torque PI, architecture 2); any other value: the README quotes
        the controller's class docstring instead.
    outer, inner : PIGains
        Position-loop gains (tau* [N m] from the angle error [rad]) and inner-loop gains
        (duty [1] from the current [A] or torque [N m] error); ``scheduled`` and
        ``theta_grid_rad`` [rad] say whether and over which angles they are tabulated.
    table : TorqueTable
        Normalised torque lookup table at 1 A (eq 19, 20); ``theta_rad`` [rad] its points.
    params : SpineParams
        The spine parameters; ``electrical.current_limit_A`` [A] is the coil current limit.

    Notes
    -----
    Outer gains with ``kd`` (``PIGains.rate``) make the position loop a PIDF (derivative
    on the measured angle, first-order filter of ``filter_s`` [s]). An optional attribute
    ``governor`` (a :class:`spinectl.gains.ReferenceGovernor` or None, read with
    ``getattr``) adds the reference governor's envelope [rad] and ramp [s] to the README
    and ``export.json``. Without :class:`NamedLayout` the state and parameter names
    follow the layout :class:`spinectl.cascaded.CascadedPI` documents.
    """

    arch: str
    outer: PIGains
    inner: PIGains
    table: TorqueTable
    params: SpineParams


@runtime_checkable
class NamedLayout(Protocol):
    """A controller that names the entries of its state and parameters (optional).

    The README then tabulates the state layout and ``export.json`` carries both lists
    (only when a list's length matches the Function's ``xc`` or ``pc`` input).

    Attributes
    ----------
    xc_names : sequence of str
        Name of each entry of the controller state ``xc``, units in the names.
    pc_names : sequence of str
        Name of each embedded parameter of ``pc``, units in the names.
    """

    xc_names: Sequence[str]
    pc_names: Sequence[str]


def exportable(controller) -> ExportableController:
    """``controller`` if it provides :class:`ExportableController`, else a clear error.

    Parameters
    ----------
    controller : object
        The controller to export.

    Returns
    -------
    ExportableController
        The same object.

    Raises
    ------
    ConfigError
        When an attribute or method of the contract is missing, or the controller does
        not track references (``command`` is not ``"reference"``).
    """
    if not isinstance(controller, ExportableController):
        missing = [m for m in _MEMBERS if not hasattr(controller, m)]
        raise ConfigError(f"controller {type(controller).__name__}: not exportable, it lacks "
                          f"{', '.join(missing)} (see spinectl.export.ExportableController)")
    if controller.command != "reference":
        raise ConfigError(f"controller {controller.name}: only reference-tracking controllers "
                          f"can be exported (its command is {controller.command!r})")
    return controller


def loop_every(controller: ExportableController, model: Spine, loop: str) -> int:
    """Calls of the step per update of the ``outer`` or ``inner`` loop.

    Parameters
    ----------
    controller : ExportableController
        The controller; a :class:`MultiRateController` gives its own ratios.
    model : Spine
        The spine; otherwise ``params.timing`` gives ``round(<loop>_dt_s / plant_dt_s)``.
    loop : {"outer", "inner"}
        Which loop.

    Returns
    -------
    int
        The ratio, >= 1.
    """
    if isinstance(controller, MultiRateController):
        v = controller.r_outer if loop == "outer" else controller.r_inner
        if not isinstance(v, int | np.integer) or v < 1:
            raise ConfigError(f"controller {controller.name}: r_{loop} must be an integer "
                              f">= 1, got {v!r}")
        return int(v)
    t = model.params.timing
    dt = t.outer_dt_s if loop == "outer" else t.inner_dt_s
    return max(1, int(round(dt / t.plant_dt_s)))
