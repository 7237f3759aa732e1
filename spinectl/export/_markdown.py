"""The exported folder's README.md: what the step computes, in words, and the page
itself (``templates/export/README.md.j2``)."""

from __future__ import annotations

import numpy as np

from ._ccode import PRECISIONS
from ._contract import CascadedPIController, ExportableController
from ._result import ExportResult
from ._templates import render


def describe(controller: ExportableController) -> str:
    """Markdown bullets saying what the exported step computes.

    Parameters
    ----------
    controller : ExportableController
        A :class:`CascadedPIController` of the current or torque architecture is
        described from its loops, gains, rates and torque table; any other controller by
        the first paragraph of its class docstring.

    Returns
    -------
    str
        Markdown (bullets, or one paragraph).
    """
    if not (isinstance(controller, CascadedPIController)
            and controller.arch in ("current", "torque")):
        doc = (type(controller).__doc__ or controller.name).strip().split("\n\n")[0]
        return " ".join(doc.split())
    arch, outer, inner = controller.arch, controller.outer, controller.inner

    def gains(g, what):
        if not g.scheduled:
            return f"fixed {what} gains per joint"
        grid = np.rad2deg(g.theta_grid_rad)
        return (f"{what} gains per joint scheduled over the measured angle ({grid.size} points "
                f"from {grid[0]:.2f} to {grid[-1]:.2f} deg, linear interpolation, clamped)")

    r_o, r_i = controller.r_outer, controller.r_inner
    npts = len(controller.table.theta_rad)
    i_max = f"{controller.params.electrical.current_limit_A:g} A"
    lines = [
        f"- **position PI** per joint, every {r_o} calls: desired joint torque tau* [N m] from "
        f"the angle error ref - theta [rad]; {gains(outer, 'position')};",
        "- **coil selection** by the sign of tau*: the left coil (coil 1) for tau* >= 0, the "
        "right coil (coil 2) otherwise; the other coil gets no drive;",
        f"- tau* limited to what the selected coil gives at {i_max} (torque lookup table "
        f"tau_lookup(theta) at 1 A, {npts} points, linear, mirrored for the right coil);",
    ]
    if arch == "current":
        lines.append("- **torque-to-current** (eq 20): i* = sqrt(|tau*| / tau_lookup(theta)), "
                     f"then the **current PI** on i* - i every {r_i} call(s) -> duty; "
                     f"{gains(inner, 'current-loop')};")
    else:
        lines.append("- **torque estimate** (eq 20): tau_hat = tau_lookup(theta) i^2, then the "
                     f"**torque PI** on |tau*| - tau_hat every {r_i} call(s) -> duty; "
                     f"{gains(inner, 'torque-loop')};")
    lines.append("- **saturation** of the duty to [0, 1] and of tau*, with conditional-"
                 "integration **anti-windup** on both loops.")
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
        host=res.compiler or "not built", figures=figures)
