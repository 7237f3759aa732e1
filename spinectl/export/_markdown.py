"""The exported folder's README.md: what the step computes, in words, and the page
itself (``templates/export/README.md.j2``)."""

from __future__ import annotations

import numpy as np

from ._ccode import PRECISIONS
from ._contract import CascadedPIController, ExportableController
from ._result import ExportResult
from ._templates import render


def _is_cascade(controller) -> bool:
    """Whether ``controller`` is a cascaded PI / PIDF of the current or torque architecture."""
    return (isinstance(controller, CascadedPIController)
            and controller.arch in ("current", "torque"))


def loops(controller: ExportableController) -> dict:
    """What ``export.json`` says of the loops of a cascaded PI / PIDF controller.

    Parameters
    ----------
    controller : ExportableController
        The exported controller.

    Returns
    -------
    dict
        ``position_loop`` (``"PI"``, ``"PIDF"``, or None for another controller),
        ``derivative_filter_s`` (the PIDF filter time constant [s], else None) and
        ``governor`` (``{"envelope_rad": [N values], "ramp_s": ...}``, else None).
    """
    if not _is_cascade(controller):
        return {"position_loop": None, "derivative_filter_s": None, "governor": None}
    outer = controller.outer
    gov = getattr(controller, "governor", None)
    return {"position_loop": "PIDF" if outer.rate else "PI",
            "derivative_filter_s": float(outer.filter_s) if outer.rate else None,
            "governor": None if gov is None else {"envelope_rad": list(gov.envelope_rad),
                                                  "ramp_s": gov.ramp_s}}


def _gains(g, what: str) -> str:
    """How a loop's gains are given: fixed, or scheduled over which angles."""
    if not g.scheduled:
        return f"fixed {what} gains per joint"
    grid = np.rad2deg(g.theta_grid_rad)
    return (f"{what} gains per joint scheduled over the measured angle ({grid.size} points "
            f"from {grid[0]:.2f} to {grid[-1]:.2f} deg, linear interpolation, clamped)")


def _position_lines(controller: CascadedPIController) -> list[str]:
    """The bullets of the reference governor (if any) and the position loop."""
    outer, r_o = controller.outer, controller.r_outer
    dt_ms = controller.params.timing.outer_dt_s * 1e3
    lines = []
    gov = getattr(controller, "governor", None)
    if gov is not None:
        env = ", ".join(f"{v:.4g}" for v in gov.envelope_rad)
        deg = ", ".join(f"{np.rad2deg(v):.2f}" for v in gov.envelope_rad)
        lines.append(
            f"- **reference governor** per joint, every {r_o} calls: each reference limited "
            f"to +-envelope = [{env}] rad (+-[{deg}] deg, joint 1 first), and each change of "
            f"the limited reference shaped into a ramp of {gov.ramp_s:g} s from the shaped "
            "reference to the new target; the position loop tracks the shaped reference "
            "(logged as `ref_shaped` [rad], `ref_limited` 1 where ref lies outside);")
    if not outer.rate:
        lines.append(f"- **position PI** per joint, every {r_o} calls: desired joint torque "
                     "tau* [N m] from the angle error e = ref - theta [rad]; "
                     f"{_gains(outer, 'position')};")
        return lines + _feedforward_lines(controller)
    tf_ms = outer.filter_s * 1e3
    lines.append(
        f"- **position PIDF** per joint, every {r_o} calls ({dt_ms:g} ms): desired joint "
        "torque tau* = kp e + ki int e dt - kd y [N m], e = ref - theta [rad], kp [N m/rad], "
        "ki [N m/(rad s)], kd [N m s/rad]; the derivative acts on the measured angle, not "
        "the error (a reference step kicks nothing): y = s / (T_f s + 1) theta [rad/s], "
        f"filter time constant T_f = {tf_ms:g} ms, backward Euler at the position-loop "
        f"period, y[k] = (T_f y[k-1] + theta[k] - theta[k-1]) / (T_f + {dt_ms:g} ms); "
        f"{_gains(outer, 'position (kp, ki, kd)')};")
    return lines + _feedforward_lines(controller)


def _feedforward_lines(controller: CascadedPIController) -> list[str]:
    """The bullet of the holding-torque feedforward (if any)."""
    ff = getattr(controller, "feedforward_load_kg", None)
    if ff is None:
        return []
    share = getattr(controller, "feedforward_fraction", 1.0)
    part = "" if share == 1 else f"{share:g} x "
    return [f"- **holding-torque feedforward** added to tau*: {part}(g(ref) + K ref) [N m], "
            f"the statics of the spine (gravity of the modules and of a {ff:g} kg tip load, "
            "the joint springs) at the (shaped) reference pose, so the integrators correct "
            "only the model's error;"]


def describe(controller: ExportableController) -> str:
    """Markdown bullets saying what the exported step computes.

    Parameters
    ----------
    controller : ExportableController
        A :class:`CascadedPIController` of the current or torque architecture is
        described from its loops (position PI or PIDF, a reference governor), gains,
        rates and torque table; any other controller by the first paragraph of its class
        docstring.

    Returns
    -------
    str
        Markdown (bullets, or one paragraph).
    """
    if not _is_cascade(controller):
        doc = (type(controller).__doc__ or controller.name).strip().split("\n\n")[0]
        return " ".join(doc.split())
    arch, inner, r_i = controller.arch, controller.inner, controller.r_inner
    npts = len(controller.table.theta_rad)
    i_max = f"{controller.params.electrical.current_limit_A:g} A"
    lines = _position_lines(controller) + [
        "- **coil selection** by the sign of tau*: the left coil (coil 1) for tau* >= 0, the "
        "right coil (coil 2) otherwise; the other coil gets no drive;",
        f"- tau* limited to what the selected coil gives at {i_max} (torque lookup table "
        f"tau_lookup(theta) at 1 A, {npts} points, linear, mirrored for the right coil);",
    ]
    if arch == "current":
        lines.append("- **torque-to-current** (eq 20): i* = sqrt(|tau*| / tau_lookup(theta)), "
                     f"then the **current PI** on i* - i every {r_i} call(s) -> duty; "
                     f"{_gains(inner, 'current-loop')};")
    else:
        lines.append("- **torque estimate** (eq 20): tau_hat = tau_lookup(theta) i^2, then the "
                     f"**torque PI** on |tau*| - tau_hat every {r_i} call(s) -> duty; "
                     f"{_gains(inner, 'torque-loop')};")
    lines.append("- **saturation** of the duty to [0, 1] and of tau*, with conditional-"
                 "integration **anti-windup** on both loops (the PIDF's integrator too).")
    return "\n".join(lines)


def _table(names: list[str] | None, head: str) -> str:
    """Markdown table of the named entries (empty when the controller names none)."""
    if names is None:
        return ""
    if not names:
        return f"(no {head})"
    rows = [f"| {k} | `{nm}` |" for k, nm in enumerate(names)]
    return "\n".join([f"| index | {head} |", "|---|---|", *rows])


def _readme(meta: dict, res: ExportResult) -> str:
    """Text of the folder's README.md from its ``export.json`` and what was measured."""
    n = meta["n_joints"]
    dt = meta["dt_s"]
    every = meta["outer_every"]
    figures = "\n".join(f"- {s}" for s in res.figures()) or "-"
    if res.state_bytes is not None:
        state_note = f"{res.state_bytes} bytes on the host"
    else:
        w = meta["work"]
        real = {"double": 8, "single": 4}[meta["precision"]]
        nbytes = (real * (2 * max(meta["nxc"], 1) + max(meta["naux"], 1) + 5 * n
                          + max(w["w"], 1)) + 4 * max(w["iw"], 1))
        state_note = f"about {nbytes} bytes of numbers plus {w['arg'] + w['res']} pointers"
    return render(
        "README.md.j2",
        name=meta["name"], NAME=meta["name"].upper(), title=meta["title"],
        command=meta["command"], version=meta["spinectl_version"], n=n,
        precision=meta["precision"], ctype=PRECISIONS[meta["precision"]],
        state_note=state_note,
        dt_us=dt * 1e6, rate_khz=1e-3 / dt, outer_every=every, outer_dt_us=every * dt * 1e6,
        inner_every=meta["inner_every"], inner_dt_us=meta["inner_every"] * dt * 1e6,
        nxc=meta["nxc"], naux=meta["naux"], npc=meta["npc"],
        state_table=_table(meta["xc_names"], "`xc` entry"), casadi=meta["casadi_version"],
        description=meta["description"],
        state_doc=("" if meta["xc_names"] is not None else
                   f" (layout documented by `{meta['controller_class']}`)"),
        aux_table=_table(meta["aux_names"], "`aux` signal"),
        host=res.compiler or "not built", figures=figures, outer_loop=_outer_loop(meta),
        pc_doc=(" (values and their names, in order, in `export.json`: `pc`, `pc_names`)"
                if meta.get("pc_names") else " (values, in order, in `export.json`)"))


def _outer_loop(meta: dict) -> str:
    """The slower loop's row label of the README's sample-time table."""
    loop = meta.get("position_loop")
    text = f"position {loop}" if loop else "position loop"
    return ("reference governor, " + text) if meta.get("governor") else text
