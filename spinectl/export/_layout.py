"""Names of the state and parameter entries of a cascaded PI / PIDF controller that does
not name them itself (:class:`CascadedPIController` without :class:`NamedLayout`), after
the layout :class:`spinectl.cascaded.CascadedPI` documents (``xc``, ``pvec``)."""

from __future__ import annotations

from ._contract import CascadedPIController, ExportableController, NamedLayout


def _per_joint(n: int, *fmts: str) -> list[str]:
    """``fmt.format(j)`` for j = 1..N, for each format in turn."""
    return [f.format(j) for f in fmts for j in range(1, n + 1)]


def cascaded_xc_names(n: int, rate: bool, governor: bool) -> list[str]:
    """The controller-state names of a cascaded PI / PIDF controller.

    Parameters
    ----------
    n : int
        Joints.
    rate : bool
        A PIDF position loop (the derivative's last angle and filtered rate).
    governor : bool
        A reference governor (shaped reference, ramp rate, last limited target).

    Returns
    -------
    list of str
        ``1 + 6N (+ 2N) (+ 3N)`` names, units in the names (``_1``: a duty cycle).
    """
    names = ["sample_counter"] + _per_joint(
        n, "pos_integral{}_Nm", "tau_ref_held{}_Nm", "inner_integral_left{}_1",
        "inner_integral_right{}_1", "duty_held_left{}_1", "duty_held_right{}_1")
    if rate:
        names += _per_joint(n, "theta_last{}_rad", "theta_rate_filtered{}_radps")
    if governor:
        names += _per_joint(n, "ref_shaped{}_rad", "ref_ramp_rate{}_radps",
                            "ref_target{}_rad")
    return names


def _gain_names(g, loop: str, units: tuple[str, ...]) -> list[str]:
    """Names of ``PIGains.vector()``: fixed ``[kp, ki(, kd)]`` per joint, or per joint and
    grid point the interleaved values."""
    terms = ("kp", "ki", "kd")[:3 if g.rate else 2]
    if not g.scheduled:
        return [f"{loop}_{t}{j}_{u}" for t, u in zip(terms, units, strict=False)
                for j in range(1, g.n + 1)]
    m = g.theta_grid_rad.size
    return [f"{loop}_{t}{j}_at{k}_{u}" for j in range(1, g.n + 1) for k in range(m)
            for t, u in zip(terms, units, strict=False)]


#: Units of the gains in names: position loop, current loop, torque loop.
_UNITS = {"outer": ("Nm_per_rad", "Nm_per_rads", "Nms_per_rad"),
          "current": ("per_A", "per_As"), "torque": ("per_Nm", "per_Nms")}


def cascaded_pc_names(controller: CascadedPIController) -> list[str]:
    """The embedded-parameter names of a cascaded PI / PIDF controller (``pvec`` order).

    Parameters
    ----------
    controller : CascadedPIController
        Its ``outer`` / ``inner`` gains and optional ``governor``.

    Returns
    -------
    list of str
        Outer gains, inner gains (schedules: per joint, per grid point ``atK``), the
        sample times and ratios, the current limit, a PIDF loop's ``filter_s``, a
        governor's envelope and ramp time, the holding-torque feedforward's mechanical
        parameters, springs and share.
    """
    outer, inner = controller.outer, controller.inner
    n = outer.n
    names = (_gain_names(outer, "outer", _UNITS["outer"])
             + _gain_names(inner, "inner", _UNITS[controller.arch])
             + ["outer_dt_s", "inner_dt_s", "r_outer", "r_inner", "current_limit_A"])
    if outer.rate:
        names.append("derivative_filter_s")
    if getattr(controller, "governor", None) is not None:
        names += _per_joint(n, "envelope{}_rad") + ["ramp_s"]
    if getattr(controller, "feedforward_load_kg", None) is not None:
        from ..mechanics import MECH_PARAMS

        names += [f"feedforward_{k}" for k in MECH_PARAMS] + _per_joint(
            n, "feedforward_spring{}_Nm_per_rad") + ["feedforward_fraction"]
    return names


def layout_names(controller: ExportableController) -> tuple[list | None, list | None]:
    """The controller's names of its ``xc`` and ``pc`` entries, where known.

    Parameters
    ----------
    controller : ExportableController
        A :class:`NamedLayout` names its own; a cascaded PI / PIDF of the current or torque
        architecture gets the names of :func:`cascaded_xc_names` and
        :func:`cascaded_pc_names`.

    Returns
    -------
    xc_names, pc_names : list of str or None
        None when unknown (the caller also drops a list whose length does not match).
    """
    if isinstance(controller, NamedLayout):
        return list(controller.xc_names), list(controller.pc_names)
    if isinstance(controller, CascadedPIController) and controller.arch in ("current", "torque"):
        gov = getattr(controller, "governor", None) is not None
        return (cascaded_xc_names(controller.outer.n, controller.outer.rate, gov),
                cascaded_pc_names(controller))
    return None, None
