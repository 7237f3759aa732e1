"""Controllers by name: the table :func:`make` reads.

The registry sits above the modules that define controllers (:mod:`spinectl.cascaded`,
:mod:`spinectl.gains` for the schedules, :mod:`spinectl.mpc`); none of them imports it.
Every controller it builds satisfies :class:`spinectl.simulate.ControllerProtocol`, so
``simulate.run(model, scenario, make(name, params))`` runs any of them.
"""

from __future__ import annotations

from .cascaded import SCHEDULED_PI_FEEDFORWARD, CascadedPI
from .errors import SpinectlError
from .gains import (
    GainTargets,
    default_governor,
    default_schedule,
    default_schedule_info,
    split_arch,
)
from .mpc import NMPC
from .params import SpineParams
from .simulate import ControllerProtocol, OpenLoop


def _nmpc(mode):
    def build(params, **kw):
        return NMPC(params, mode=mode, **kw)
    return build


def _scheduled(name):
    """The scheduled controller of an architecture: its default schedule at the tip load
    and the reference governor of its envelope there. The PI ones feed forward the share
    :data:`spinectl.cascaded.SCHEDULED_PI_FEEDFORWARD` of the holding torque of their
    (shaped) reference at that load: their slowest closed-loop poles (0.1-0.4 1/s) leave
    the Fig 16 steps several per cent short after 4 s without it. The PIDF ones run
    without feedforward (with it the limited 4 deg step reaches the stop; without it they
    settle within 0.03 deg)."""
    arch, rate = split_arch(name)

    def build(params, load_kg: float | None = None, **kw):
        outer, inner = default_schedule(params, name, load_kg)
        kw.setdefault("name", f"{name}-sched")
        kw.setdefault("governor", default_governor(params, name, load_kg))
        if not rate:
            kw.setdefault("feedforward_load_kg", GainTargets.from_params(
                params).schedule_load_kg if load_kg is None else load_kg)
            kw.setdefault("feedforward_fraction", SCHEDULED_PI_FEEDFORWARD)
        ctrl = CascadedPI(params, arch, outer=outer, inner=inner, **kw)
        ctrl.schedule_info = default_schedule_info(params, name, load_kg)
        return ctrl
    return build


#: Controllers whose gains depend on the tip load: a scenario's load is given to them as
#: the keyword ``load_kg`` (:func:`takes_load`).
_LOAD_SCHEDULED = ("pi-current-sched", "pi-torque-sched", "pid-current-sched",
                   "pid-torque-sched")

#: Controllers that solve QPs with HPIPM (their solve times, and their numbers to its
#: tolerances, depend on the build: :func:`uses_hpipm`).
_HPIPM = ("nmpc", "nmpc-rti")

_REGISTRY = {
    "open-loop": lambda params, **kw: OpenLoop(),
    "pi-current": lambda params, **kw: CascadedPI(params, "current", **kw),
    "pi-torque": lambda params, **kw: CascadedPI(params, "torque", **kw),
    "pi-current-sched": _scheduled("pi-current"),
    "pi-torque-sched": _scheduled("pi-torque"),
    "pid-current-sched": _scheduled("pid-current"),
    "pid-torque-sched": _scheduled("pid-torque"),
    "nmpc": _nmpc("converged"),
    "nmpc-rti": _nmpc("rti"),
}


def takes_load(name: str) -> bool:
    """Whether a controller is built for a tip load.

    Parameters
    ----------
    name : str
        Registered controller name.

    Returns
    -------
    bool
        True for the scheduled controllers, which interpolate their gain schedule in the
        load and limit their references to its envelope at that load (keyword
        ``load_kg`` [kg] of :func:`make`).
    """
    return name in _LOAD_SCHEDULED


def uses_hpipm(name: str) -> bool:
    """Whether a controller solves its QPs with HPIPM, whose build
    (:mod:`spinectl.mpc._hpipm_lib`) sets its solve times.

    Parameters
    ----------
    name : str
        Registered controller name.

    Returns
    -------
    bool
    """
    return name in _HPIPM


def names() -> tuple[str, ...]:
    """Every registered controller name.

    Returns
    -------
    tuple of str
    """
    return tuple(_REGISTRY)


def available() -> list[str]:
    """Controller names that can be built in this installation (all of them).

    Returns
    -------
    list of str
    """
    return list(_REGISTRY)


def make(name: str, params: SpineParams, /, **kw) -> ControllerProtocol:
    """Build a controller by name.

    Parameters
    ----------
    name : str
        ``open-loop``, ``pi-current``, ``pi-torque``, ``pi-current-sched``,
        ``pi-torque-sched``, ``nmpc`` or ``nmpc-rti``.
    params : SpineParams
        The controller's parameters (gains, timing, prediction model).
    **kw
        Go to the controller's constructor (e.g. ``outer=``, ``inner=``, ``table=``
        for the PI controllers, ``load_kg=`` [kg] for the scheduled ones, any
        :class:`spinectl.mpc.MPCSettings` field for the NMPC).

    Returns
    -------
    ControllerProtocol
        A :class:`~spinectl.simulate.RolledController` or a
        :class:`~spinectl.simulate.PyController`.

    Raises
    ------
    SpinectlError
        For an unknown name.
    """
    if name not in _REGISTRY:
        raise SpinectlError(f"controller: unknown name {name!r} (expected one of "
                            f"{', '.join(_REGISTRY)})")
    return _REGISTRY[name](params, **kw)
