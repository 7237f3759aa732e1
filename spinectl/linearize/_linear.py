"""Linearization: exact CasADi Jacobians at operating points as state-space models."""

from __future__ import annotations

import control
import numpy as np

from ..model import Spine
from ..params import SpineParams
from ._model import _as_model, _funs
from ._trim import OperatingPoint

#: Flux [Wb] given to an idle coil when linearizing: the diode clamp i = max(i, 0) has a
#: kink at zero current, and the Jacobian is taken on the conducting side of it.
IDLE_FLUX_WB = 1e-12


def _lin_state(op: OperatingPoint, model: Spine) -> np.ndarray:
    x = op.x.copy()
    n = model.n
    for j in range(n):  # idle coils: conducting side of the diode kink
        if op.i_left_A[j] == 0:
            x[2 * n + j] = max(x[2 * n + j], IDLE_FLUX_WB)
        if op.i_right_A[j] == 0:
            x[3 * n + j] = max(x[3 * n + j], IDLE_FLUX_WB)
    return x


def jacobians(model, ops: list[OperatingPoint], params: SpineParams | None = None) -> dict:
    """Exact Jacobians at many operating points in one mapped call.

    Parameters
    ----------
    model : Spine or SpineParams
    ops : list of OperatingPoint
        K operating points (from :func:`trim` or :func:`trim_many`).
    params : SpineParams, optional
        Numeric parameters (default the model's).

    Returns
    -------
    dict
        Arrays with a leading point axis: ``A`` (K, 4N, 4N), ``B`` (K, 4N, 2N) duty
        inputs, ``Bw`` (K, 4N, N) external-torque inputs, ``C`` (K, 4N, 4N) and ``D``
        (K, 4N, 2N) for the outputs [theta, i_left, i_right, tau_e].
    """
    model = _as_model(model)
    par = params or model.params
    kk = len(ops)
    lay = model.layout
    xs = np.vstack([_lin_state(op, model) for op in ops])
    us = np.vstack([op.u for op in ops])
    ws = np.vstack([op.tau_ext_Nm for op in ops])
    pv = np.vstack([model.pvec(par, op.load_kg) for op in ops])
    res = _funs(model)["jac"].map(kk)(xs.T, us.T, ws.T, pv.T)
    nx, nu, n = lay.nx, lay.nu, model.n
    shapes = {"A": (nx, nx), "B": (nx, nu), "Bw": (nx, n), "C": (4 * n, nx), "D": (4 * n, nu)}
    out = {}
    for name, r in zip(("A", "B", "Bw", "C", "D"), res[:5], strict=True):
        r = np.asarray(r)  # (rows, K * cols), column blocks per point
        rows, cols = shapes[name]
        out[name] = r.reshape(rows, kk, cols).transpose(1, 0, 2)
    return out


def output_names(n: int) -> list[str]:
    """Names of the linear model's outputs.

    Parameters
    ----------
    n : int
        Number of joints.

    Returns
    -------
    list of str
        ``theta{k}_rad``, ``i_left{k}_A``, ``i_right{k}_A``, ``tau{k}_Nm`` for every joint.
    """
    j = range(1, n + 1)
    return ([f"theta{k}_rad" for k in j] + [f"i_left{k}_A" for k in j]
            + [f"i_right{k}_A" for k in j] + [f"tau{k}_Nm" for k in j])


def linearize(model, op: OperatingPoint, disturbance: bool = True,
              params: SpineParams | None = None) -> control.StateSpace:
    """Linear model of the full spine at an operating point (exact CasADi Jacobians).

    Parameters
    ----------
    model : Spine or SpineParams
    op : OperatingPoint
        From :func:`trim`.
    disturbance : bool
        Add the external joint torques tau_ext [N m] as inputs after the duties.
    params : SpineParams, optional
        Numeric parameters (default the model's).

    Returns
    -------
    control.StateSpace
        Deviations from ``op``: states theta [rad], omega [rad/s], flux_left,
        flux_right [Wb] per joint (the model's layout); inputs the duty cycles (and
        tau_ext); outputs theta, i_left, i_right [A] and tau_e [N m] per joint. An idle
        coil is linearized on the conducting side of its diode (d/dt i = (V d - R i)/L).

    Examples
    --------
    >>> import numpy as np
    >>> from spinectl import Spine, load_params
    >>> from spinectl.linearize import linearize, trim
    >>> model = Spine(load_params())
    >>> sys = linearize(model, trim(model, np.radians([2.0] * 5), load_kg=0.458))
    >>> type(sys).__name__, sys.nstates, sys.ninputs, sys.noutputs   # a control.StateSpace
    ('StateSpace', 20, 15, 20)
    >>> sys.input_labels[:2], sys.input_labels[-1], sys.output_labels[0]
    (['duty_left1', 'duty_left2'], 'tau_ext5_Nm', 'theta1_rad')
    """
    model = _as_model(model)
    jac = jacobians(model, [op], params)
    a, b, bw, c, d = (jac[k][0] for k in ("A", "B", "Bw", "C", "D"))
    n = model.n
    lay = model.layout
    inputs = lay.u_names()
    if disturbance:
        b = np.hstack([b, bw])
        d = np.hstack([d, np.zeros((4 * n, n))])
        inputs = inputs + [f"tau_ext{k + 1}_Nm" for k in range(n)]
    return control.ss(a, b, c, d, states=lay.x_names(), inputs=inputs,
                      outputs=output_names(n), name="spine_linear")
