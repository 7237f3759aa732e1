"""Operating points and linear models: equilibria, balance, Jacobians vs finite differences."""

import json

import numpy as np
import pytest

from spinectl import cli
from spinectl import flux as fx
from spinectl import linearize as lz
from spinectl.errors import DomainError
from spinectl.mechanics import gravity_torque
from spinectl.params import load_params

P = load_params()
MODEL = lz.model_for(P)
N = P.n
DEG = np.pi / 180

POINTS = [  # (angles [deg], tip load [kg])
    ([0, 0, 0, 0, 1.0], 0.0),
    ([1.0, -2.0, 0.0, 3.0, 4.0], 0.458),
    ([-3.0, 2.5, -1.0, 0.5, -4.0], 0.0),
    ([2.0] * 5, 0.458),
]


@pytest.mark.parametrize("deg, load", POINTS)
def test_trim_is_an_equilibrium_and_balances_spring_gravity_load(deg, load):
    th = np.array(deg) * DEG
    op = lz.trim(P, th, load)
    pv = MODEL.pvec(P, load)
    xdot = np.asarray(MODEL.ode(op.x, op.u, np.zeros(N), pv)).ravel()
    assert np.max(np.abs(xdot[N:2 * N])) < 1e-6  # joint accelerations [rad/s^2]
    assert np.max(np.abs(xdot[2 * N:])) < 1e-10  # flux rates [Wb/s]
    assert np.allclose(op.x[N:2 * N], 0)
    # balance from the numpy APIs: tau_L(theta, i_L) + tau_R(theta, i_R) = g + K theta
    tau = (fx.torque(th, op.i_left_A, P.flux, "left", check="off")
           + fx.torque(th, op.i_right_A, P.flux, "right", check="off"))
    need = gravity_torque(th, P, load) + np.array(P.mechanics.springs_Nm_per_rad) * th
    assert np.allclose(tau, need, rtol=1e-8, atol=1e-11)
    # one coil per joint, the one whose torque has the needed sign; duty = R i / V_dc
    assert np.all(op.i_left_A * op.i_right_A == 0)
    assert np.all((op.i_left_A > 0) == (need > 1e-14))
    assert np.all((op.i_right_A > 0) == (need < -1e-14))
    r, v = P.electrical.coil_resistance_ohm, P.electrical.bus_voltage_V
    assert np.allclose(op.duty_left + op.duty_right, r * op.current_A / v)


def test_trim_with_external_torque_and_the_printout():
    w = np.array([0.05, 0, 0, 0, -0.01])
    op = lz.trim(P, np.full(N, 1.0 * DEG), 0.0, tau_ext=w)
    xdot = np.asarray(MODEL.ode(op.x, op.u, w, MODEL.pvec(P))).ravel()
    assert np.max(np.abs(xdot)) < 1e-6
    assert "coil" in str(op) and "left" in str(op)


def test_infeasible_targets_are_refused_clearly():
    with pytest.raises(DomainError, match="current limit"):
        lz.trim(P.with_(current_limit_A=0.3), np.full(N, 2.0 * DEG), 0.458)
    with pytest.raises(DomainError, match="stop"):
        lz.trim(P, [0, 0, 0, 0, 4.6 * DEG])
    with pytest.raises(DomainError, match="current limit"):
        lz.trim(P, np.zeros(N), tau_ext=[0, 0, 0, 0, 5.0])


def _fd_jacobian(x0, u0, w0, pv):
    f = lambda x, u: np.asarray(MODEL.ode(x, u, w0, pv)).ravel()  # noqa: E731
    a = np.zeros((4 * N, 4 * N))
    b = np.zeros((4 * N, 2 * N))
    for k in range(4 * N):
        h = 1e-6 if k < 2 * N else 1e-8
        e = np.zeros(4 * N)
        e[k] = h
        if k >= 2 * N and x0[k] == 0:  # idle coil: conducting side of the diode
            a[:, k] = (f(x0 + 2 * e, u0) - f(x0 + e, u0)) / h
        else:
            a[:, k] = (f(x0 + e, u0) - f(x0 - e, u0)) / (2 * h)
    for k in range(2 * N):
        e = np.zeros(2 * N)
        e[k] = 1e-6
        b[:, k] = (f(x0, u0 + e) - f(x0, u0 - e)) / 2e-6
    return a, b


@pytest.mark.parametrize("deg, load", POINTS)
def test_jacobians_match_finite_differences_of_the_ode(deg, load):
    op = lz.trim(P, np.array(deg) * DEG, load)
    sys = lz.linearize(P, op)
    pv = MODEL.pvec(P, load)
    a_fd, b_fd = _fd_jacobian(op.x, op.u, op.tau_ext_Nm, pv)
    scale = np.maximum(np.abs(a_fd).max(axis=0, keepdims=True), 1.0)
    idle = np.array([k >= 2 * N and op.x[k] == 0 for k in range(4 * N)])
    err = np.abs(sys.A - a_fd) / scale
    assert np.max(err[:, ~idle]) < 2e-4
    # a currentless coil: its own R/L dynamics, and no first-order torque (tau ~ i^2)
    assert np.max(err[2 * N:, idle]) < 1e-4
    assert np.max(np.abs(sys.A[N:2 * N, idle]) / scale[:, idle]) < 1e-6
    assert np.allclose(sys.B[:, :2 * N], b_fd, rtol=1e-5, atol=1e-6)
    # external torque enters as M^-1
    from spinectl.mechanics import mass_matrix
    minv = np.linalg.inv(mass_matrix(op.theta_rad, P, load))
    assert np.allclose(sys.B[N:2 * N, 2 * N:], minv, rtol=1e-9)


def test_statespace_is_named():
    op = lz.trim(P, np.zeros(N))
    sys = lz.linearize(P, op)
    assert sys.state_labels[:2] == ["theta1_rad", "theta2_rad"]
    assert "flux_right5_Wb" in sys.state_labels
    assert sys.input_labels[0] == "duty_left1" and sys.input_labels[-1] == "tau_ext5_Nm"
    assert sys.output_labels[-1] == "tau5_Nm" and "i_left3_A" in sys.output_labels
    assert sys.nstates == 4 * N and sys.ninputs == 3 * N


@pytest.mark.parametrize("deg", [-3.0, 0.0, 1.0, 3.5])
def test_reduced_plants_from_inductance_resistance_and_stiffness(deg):
    th = np.zeros(N)
    th[4] = deg * DEG
    op = lz.trim(P, th)
    jp = lz.joint_plant(P, op, 4)
    i0 = jp.current_A
    coil = jp.coil
    # duty -> current at fixed angle: V_dc / (L s + R), L the incremental inductance
    cp = jp.current_plant()
    L = fx.incremental_inductance(th[4], i0 if i0 > 0 else 0.0, P.flux, coil, check="off")
    r, v = P.electrical.coil_resistance_ohm, P.electrical.bus_voltage_V
    assert np.isclose(cp.dcgain(), v / r, rtol=1e-6)
    assert np.isclose(-np.linalg.eigvals(cp.A)[0], r / L, rtol=1e-4)
    # torque -> position at fixed current: stiffness k + dg/dtheta - dtau/dtheta|_i
    h = 1e-6

    def net(t):
        x = th.copy()
        x[4] = t
        return (gravity_torque(x, P)[4] + P.mechanics.springs_Nm_per_rad[4] * t
                - fx.torque(t, i0, P.flux, coil, check="off"))

    k_fd = (net(th[4] + h) - net(th[4] - h)) / (2 * h)
    assert np.isclose(jp.stiffness_fixed_current, k_fd, rtol=1e-4, atol=1e-6)
    tp = jp.torque_plant()
    assert np.isclose(tp.dcgain(), 1 / k_fd, rtol=1e-3)


def test_magnetic_negative_stiffness_beats_the_spring_from_about_2_deg():
    """The cause of architecture 1's trouble: at fixed current the coil's dtau/dtheta
    exceeds spring + gravity stiffness of joint 5 (the plant turns unstable)."""
    k_net = []
    for deg in (0.5, 1.0, 3.0, 4.0):
        th = np.zeros(N)
        th[4] = deg * DEG
        k_net.append(lz.joint_plant(P, lz.trim(P, th), 4).stiffness_fixed_current)
    assert k_net[0] > 0 and k_net[1] > 0
    assert k_net[2] < 0 and k_net[3] < k_net[2]


def test_cli_trim_and_linearize(tmp_path, capsys):
    out = tmp_path / "op.json"
    assert cli.main(["trim", "--at-deg", "0,0,0,0,2", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["coil"][4] == "left" and doc["i_left_A"][4] > 0
    assert cli.main(["trim", "--at-deg", "1", "--out", str(out)]) == 2  # exists, no --force
    npz = tmp_path / "ss.npz"
    assert cli.main(["linearize", "--at-rad", "0.01", "--load-kg", "0.458", "--out",
                     str(npz)]) == 0
    data = np.load(npz)
    assert data["A"].shape == (4 * N, 4 * N) and list(data["states"])[0] == "theta1_rad"
    js = tmp_path / "ss.json"
    assert cli.main(["linearize", "--at-deg", "1", "--out", str(js)]) == 0
    assert len(json.loads(js.read_text())["B"][0]) == 3 * N
    capsys.readouterr()
    assert cli.main(["trim", "--at-deg", "0,0,0,0,5"]) == 2
    assert cli.main(["trim", "--at-deg", "1,2"]) == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    assert cli.main(["linearize", "--at-deg", "1", "--out", str(tmp_path / "ss.txt")]) == 2
