"""What a built controller is, in words, for the report's controllers table: read once
when the controller is built (:func:`describe`) and kept with its build outcome, so that
a report whose runs all come from the cache still says it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

DASH = "\u2014"


def preview_of(ctrl) -> str:
    """The NMPC's reference preview in words.

    Parameters
    ----------
    ctrl : object
        A controller; its ``preview`` attribute is a bool or the number of reference
        rows it is handed, ``dt_s`` its sample time [s], ``settings.horizon`` (an NMPC)
        how far its plan looks.

    Returns
    -------
    str
    """
    p = getattr(ctrl, "preview", False)
    if isinstance(p, bool | np.bool_):
        return "yes" if p else "no"
    try:
        k = int(p)
    except (TypeError, ValueError):
        return str(p)
    if k <= 1:
        return "no"
    # the plan looks its horizon ahead (an NMPC is handed one row more: the next sample's
    # horizon end, for the QP it prepares)
    ahead = getattr(getattr(ctrl, "settings", None), "horizon", k - 1)
    dt = getattr(ctrl, "dt_s", None)
    return f"yes: {ahead} samples ahead" + (f" ({ahead * dt * 1e3:g} ms)" if dt else "")


def qp_build(c) -> str | None:
    """The HPIPM build an NMPC's QPs run on, in words (None: it solves none with HPIPM).

    Parameters
    ----------
    c : object
        A controller; an NMPC has ``qp_path`` (``hpipm-ocp`` and ``sqp``: the direct path,
        on the build ``SPINECTL_HPIPM`` chooses; ``hpipm``: CasADi's ``conic``).

    Returns
    -------
    str or None
    """
    path = getattr(c, "qp_path", "")
    if path == "hpipm":
        return "HPIPM (CasADi wheel, through conic)"
    if path not in ("hpipm-ocp", "sqp"):
        return None
    from ..mpc import _hpipm

    name = _hpipm.build_name()
    return f"HPIPM ({name})" if name else None


def describe(c) -> dict:
    """What a controller is: its architecture, schedule, design load, gains and their
    source, certificate, and for an NMPC its mode, horizon and weights.

    Parameters
    ----------
    c : object
        The built controller (None: nothing known).

    Returns
    -------
    dict
        architecture, schedule, design_load, gains, certificate, mpc (a dict of strings:
        mode, horizon, dt, weights and, where it has one, qp_build; or None), preview (a
        string, or None): plain strings, "\u2014" where the controller does not say.
    """
    d = {"architecture": DASH, "schedule": DASH, "design_load": DASH, "gains": DASH,
         "certificate": DASH, "mpc": None, "preview": None}
    if c is None:
        return d
    if getattr(c, "arch", None) is not None:
        return _cascaded(c, d)
    s = getattr(c, "settings", None)
    if s is not None and hasattr(s, "horizon"):
        return _nmpc(c, s, d)
    d["architecture"] = type(c).__name__
    return d


def _cascaded(c, d: dict) -> dict:
    """:func:`describe` of a cascaded PI controller (``c.arch``), filling ``d``."""
    arch = c.arch
    rate = bool(getattr(getattr(c, "outer", None), "rate", False))
    pos = "PIDF position loop (rate feedback)" if rate else "PI position loop"
    d["architecture"] = {"current": f"cascaded: {pos}, inner current PI (Fig 13)",
                         "torque": f"cascaded: {pos}, inner torque PI (Fig 14)"
                         }.get(arch, arch)
    sched = any(getattr(getattr(c, k, None), "scheduled", False) for k in ("outer", "inner"))
    d["schedule"] = "scheduled in the joint angle" if sched else "fixed gains"
    gov = getattr(c, "governor", None)
    if gov is not None:
        env = ", ".join(f"{np.rad2deg(v):.2f}" for v in gov.envelope_rad)
        d["schedule"] += (f"; references limited to the certified envelope +-[{env}] deg, "
                          f"changes ramped over {gov.ramp_s:g} s")
    si = getattr(c, "schedule_info", None)
    if isinstance(si, dict):
        loads = si.get("loads_kg")
        if loads:
            d["design_load"] = ", ".join(f"{float(x):g}" for x in loads) + " kg"
            if len(loads) > 1:
                d["schedule"] = d["schedule"].replace(
                    "scheduled in the joint angle", "scheduled in the joint angle and the "
                    "tip load", 1)
        if "certified" in si:
            # every check point inside the envelope passes, by the envelope's definition
            verdict = ("certified" if si["certified"] else "certified inside its envelope"
                       if si.get("envelope_deg") else "NOT certified")
            d["certificate"] = verdict + (f": {si['certificate']}" if si.get("certificate")
                                          else "")
    p = getattr(c, "params", None)
    src = getattr(p, "source", None) or getattr(p, "name", None)
    d["gains"] = ("spinectl.gains.default_schedule (designed on the model)" if sched
                  else f"[control] table of {Path(str(src)).name}" if src
                  else "[control] table")
    return d


def _nmpc(c, s, d: dict) -> dict:
    """:func:`describe` of an NMPC (its settings ``s``), filling ``d``."""
    d["architecture"] = "nonlinear MPC on the full model (duty cycles)"
    d["schedule"] = DASH
    d["gains"] = "cost weights"
    d["preview"] = preview_of(c)
    mode = getattr(c, "mode", "")
    conv = ("Gauss-Newton SQP (HPIPM) to convergence, IPOPT where it does not converge"
            if getattr(c, "qp_path", "") == "sqp"
            else "IPOPT to convergence")
    solver = (conv if mode == "converged"
              else f"RTI: one {str(getattr(s, 'qp_solver', 'qp')).upper()} QP per sample"
              + (", solved ahead at the predicted state; duty by its sensitivity"
                 if getattr(s, "feedback", "qp") == "sensitivity" else ""))
    w = {k: getattr(s, k) for k in ("track_weight", "terminal_weight", "velocity_weight",
                                    "copper_weight", "rate_weight") if hasattr(s, k)}
    d["mpc"] = {"mode": f"{mode} ({solver})", "horizon": f"{s.horizon} × "
                f"{s.dt_s * 1e3:g} ms = {s.horizon * s.dt_s * 1e3:g} ms",
                "dt": f"{s.dt_s * 1e3:g} ms", "weights": ", ".join(
                    f"{k.removesuffix('_weight')} {v:g}" for k, v in w.items())}
    qp = qp_build(c)
    if qp:
        d["mpc"]["qp_build"] = qp
    return d
