"""The model cache and the symbolic helpers of one model: state from currents, the trim
rootfinder, the Jacobians."""

from __future__ import annotations

import functools

import casadi as ca

from ..model import Spine
from ..params import SpineParams


@functools.cache
def model_for(params: SpineParams) -> Spine:
    """The symbolic model of a parameter set, built once per parameter set.

    Parameters
    ----------
    params : SpineParams

    Returns
    -------
    Spine
    """
    return Spine(params)


def _as_model(obj) -> Spine:
    return obj if isinstance(obj, Spine) else model_for(obj)


_FUNS: dict = {}


def _funs(model: Spine) -> dict:
    """Symbolic helpers of one model: state from currents, trim rootfinder, Jacobians."""
    key = id(model)
    if key in _FUNS and _FUNS[key][0] is model:
        return _FUNS[key][1]
    n, lay = model.n, model.layout
    th = ca.SX.sym("theta", n)
    i_l = ca.SX.sym("i_left", n)
    i_r = ca.SX.sym("i_right", n)
    p = ca.SX.sym("p", lay.np)
    lam_l, lam_r = model.flux_of_current(th, i_l, i_r, p)  # the model's own coils
    x = ca.vertcat(th, ca.SX.zeros(n), lam_l, lam_r)
    state = ca.Function("state_from_currents", [th, i_l, i_r, p], [x])

    # ---- trim rootfinder: unknown currents of the conducting coils
    cur = ca.SX.sym("i", n)
    tau_req = ca.SX.sym("tau_req", n)
    sgn = ca.SX.sym("sign", n)  # +1 left coil, -1 right coil, 0 none
    on_l = sgn > 0
    on_r = sgn < 0
    xs = state(th, on_l * cur, on_r * cur, p)
    tau_e = model.outputs(xs, ca.DM.zeros(lay.nu), p)[2]
    # sqrt form: tau ~ i^2 near zero, so sqrt(|tau|) is nearly linear in i (well posed
    # Newton steps); joints that need no torque keep i = 0.
    active = sgn * sgn
    res = ca.if_else(active > 0,
                     ca.sqrt(ca.fmax(sgn * tau_e, 0)) - ca.sqrt(ca.fmax(sgn * tau_req, 0)), cur)
    g = ca.Function("trim_residual", [cur, ca.vertcat(th, tau_req, sgn, p)], [res])
    rf = ca.rootfinder("trim", "newton", g, {"abstol": 1e-14, "max_iter": 60,
                                             "error_on_fail": False})

    # ---- Jacobians of the ODE and of the outputs
    xx = ca.SX.sym("x", lay.nx)
    uu = ca.SX.sym("u", lay.nu)
    ww = ca.SX.sym("w", n)
    f = model.ode(xx, uu, ww, p)
    il, ir, te, _, _ = model.outputs(xx, uu, p)
    y = ca.vertcat(xx[:n], il, ir, te)
    jac = ca.Function("spine_jacobians", [xx, uu, ww, p],
                      [ca.jacobian(f, xx), ca.jacobian(f, uu), ca.jacobian(f, ww),
                       ca.jacobian(y, xx), ca.jacobian(y, uu), f],
                      ["x", "u", "w", "p"], ["A", "B", "Bw", "C", "D", "xdot"])
    out = dict(state=state, rootfinder=rf, residual=g, jac=jac)
    _FUNS[key] = (model, out)
    return out
