"""A flux map in place of eq 16 through the toolchain: the spine file's ``flux.map``, the
plant model, trim and linearisation, the eq-20 table, the controllers and the gain design."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from spinectl import controllers as ct
from spinectl import flux as fx
from spinectl import gains as gn
from spinectl import linearize as lz
from spinectl import scenarios as scn
from spinectl.errors import ConfigError
from spinectl.fluxmap import FluxMap
from spinectl.io import data_path
from spinectl.lookup import TorqueTable
from spinectl.params import load_params

P = load_params()
N = P.n
LIM = P.mechanics.joint_limit_rad
DEG = np.pi / 180


@pytest.fixture(scope="module")
def eq16_map():
    """The shipped spine's eq 16 tabulated on a grid (flux and torque), as a flux map."""
    th = np.linspace(-LIM, LIM, 37)
    cur = np.r_[0.05, 0.1, 0.15, np.linspace(0.25, 5.0, 20)]  # the trims need low currents
    t, i = np.meshgrid(th, cur, indexing="ij")
    return FluxMap.from_grid(th, cur, fx.flux_linkage(t, i, P.flux),
                             fx.torque(t, i, P.flux, check="off"), source="eq 16 on a grid")


@pytest.fixture(scope="module")
def fea_map():
    d = pd.read_csv(data_path("p1_fea_flux.csv"), comment="#")
    grid = {v: d.pivot(index="theta_rad", columns="current_A", values=v).to_numpy()
            for v in ("flux_Wb", "torque_Nm")}
    return FluxMap.from_grid(np.unique(d.theta_rad), np.unique(d.current_A), grid["flux_Wb"],
                             grid["torque_Nm"], source="P1 FEA map")


def test_a_map_of_eq16_makes_the_eq16_spine(eq16_map):
    """The same coils tabulated: the ODE, the trim and the linearisation agree with eq 16's
    to the tabulation's accuracy."""
    pm = P.with_(flux_map=eq16_map)
    m0, m1 = lz.model_for(P), lz.model_for(pm)
    rng = np.random.default_rng(3)
    for _ in range(5):
        th = rng.uniform(-0.8 * LIM, 0.8 * LIM, N)
        cur = rng.uniform(0.3, 3.0, 2 * N)
        lam = np.concatenate([np.asarray(v).ravel() for v in
                              m0.flux_of_current(th, cur[:N], cur[N:], m0.pvec())])
        x = np.concatenate([th, rng.normal(0, 0.1, N), lam])
        u = rng.uniform(0, 1, 2 * N)
        f0 = np.asarray(m0.ode(x, u, np.zeros(N), m0.pvec())).ravel()
        f1 = np.asarray(m1.ode(x, u, np.zeros(N), m1.pvec())).ravel()
        assert np.max(np.abs(f1 - f0)) <= 2e-3 * np.max(np.abs(f0))
    th = np.full(N, 2.0 * DEG)
    a, b = lz.trim(m0, th, 0.458), lz.trim(m1, th, 0.458, params=pm)
    np.testing.assert_allclose(b.current_A, a.current_A, rtol=2e-3)
    ea = np.sort_complex(np.linalg.eigvals(lz.jacobians(m0, [a])["A"][0]))
    eb = np.sort_complex(np.linalg.eigvals(lz.jacobians(m1, [b], pm)["A"][0]))
    slow = np.abs(ea) < 200  # the mechanical and slow electrical modes
    # the slowest (0.4 1/s, the loaded chain's unstable open-loop mode) is a difference of
    # the springs' and the coils' stiffness, where the tabulation's error shows most
    np.testing.assert_allclose(eb[slow], ea[slow], rtol=2e-2, atol=0.03)


def test_the_current_inverse_is_the_maps_inverse(fea_map):
    """On the FEA map: i(lambda(theta, i), theta) = i, i(0) = 0, di/dlambda = 1 / L_inc."""
    inv = fea_map.current_function()
    rng = np.random.default_rng(4)
    th, cur = rng.uniform(-LIM, LIM, 500), rng.uniform(0.0, 5.0, 500)
    lam = fea_map.flux_linkage(th, cur)
    back = np.asarray(inv.map(th.size)(lam[None, :], th[None, :])).ravel()
    assert np.max(np.abs(back - cur)) < 1e-8
    assert abs(float(inv(0.0, 0.01))) < 1e-12
    lam1 = fea_map.flux_linkage(0.01, 1.0)
    h = 1e-7
    slope = (float(inv(lam1 + h, 0.01)) - float(inv(lam1 - h, 0.01))) / (2 * h)
    assert slope == pytest.approx(1.0 / fea_map.evaluate(0.01, 1.0)[1], rel=1e-5)


def test_the_plants_coil_table_is_the_map_at_the_flux_state(fea_map):
    """The plant model's one-table coil (flux, theta) -> (i, tau) against the map's own
    inverse and co-energy torque on the FEA map: within 5e-4 A below 4.9 A and 3e-4 of the
    largest torque; 0 at no and negative flux; current gain 1 / L at no flux."""
    st = fea_map.state_function()
    rng = np.random.default_rng(5)
    th, cur = rng.uniform(-LIM, LIM, 2000), rng.uniform(0.0, 4.9, 2000)
    lam = fea_map.flux_linkage(th, cur)
    i, tau = (np.asarray(v).ravel() for v in st.map(th.size)(lam[None, :], th[None, :]))
    tau_map = fea_map.torque(th, cur)
    assert np.max(np.abs(i - cur)) < 5e-4
    assert np.max(np.abs(tau - tau_map)) < 3e-4 * np.max(np.abs(tau_map))
    for flux in (0.0, -1e-3):
        assert [float(v) for v in st(flux, 0.02)] == [0.0, 0.0]
    h = 1e-7
    slope = float(st(h, 0.02)[0]) / h
    assert slope == pytest.approx(1.0 / fea_map.evaluate(0.02, 1e-6)[1], rel=1e-4)
    # the model's flux guard is at most the flux at the map's largest current
    guard = np.asarray(fea_map.flux_end_function().map(th.size)(th[None, :])).ravel()
    top = fea_map.flux_linkage(th, fea_map.current_A[-1])
    assert np.all(guard <= top) and np.all(guard > 0.995 * top)


def test_the_map_plant_balances_its_electrical_energy(fea_map):
    """On the FEA-map plant (its one-table coils): int v i dt = copper loss + field energy
    change + mechanical work of the coils, with field energy and torque from the map's
    co-energy (W = lambda i - W'), as for eq 16 in tests/test_model.py; and the work the
    plant's own torque does on the joints is the map's (the table's torque is the
    co-energy's, not only its current)."""
    from spinectl import simulate as sim
    pm = P.with_(flux_map=fea_map)
    duty = np.zeros(2 * N)
    duty[N - 1] = 0.05  # left coil of joint 5
    duty[N - 2] = 0.03
    sc = scn.Scenario("pulse", 0.4, duty=scn.Signal.from_arrays([0.0, 0.25], [duty, duty * 0]))
    res = sim.run(lz.model_for(pm), sc)
    d, dt = res.data, res.dt_s
    e_in, e_cu = d["power_W"].sum() * dt, d["copper_W"].sum() * dt
    work, field = 0.0, 0.0
    for j in range(N):
        for side in ("left", "right"):
            th = d[f"theta{j + 1}_rad"].to_numpy()
            i = d[f"i_{side}{j + 1}_A"].to_numpy()
            lam, _, _, wco, tau = fea_map.evaluate(th, i, side)
            work += np.sum(tau[:-1] * np.diff(th))
            w = lam * i - wco
            field += w[-1] - w[0]
    assert e_in > 0.01 and work > 1e-5
    assert e_in == pytest.approx(e_cu + field + work, rel=2e-3)
    plant = sum(np.sum(d[f"tau{j + 1}_Nm"].to_numpy()[:-1]
                       * np.diff(d[f"theta{j + 1}_rad"].to_numpy())) for j in range(N))
    assert plant == pytest.approx(work, rel=1e-3)


def test_a_spine_file_takes_a_flux_map(tmp_path, eq16_map):
    (tmp_path / "map.toml").write_text(eq16_map.to_toml())
    text = data_path("spine_p1.toml").read_text()
    spine = tmp_path / "spine.toml"
    spine.write_text(text.replace("[flux]\n", '[flux]\nmap = "map.toml"\n', 1))
    p = load_params(spine)
    assert p.flux_map == eq16_map
    tab = TorqueTable.for_params(p)
    assert "flux map" in tab.source
    np.testing.assert_allclose(tab.torque_Nm_per_A2,
                               TorqueTable.for_params(P).torque_Nm_per_A2, rtol=2e-2)
    spine.write_text(text.replace("[flux]\n", '[flux]\nmap = "nowhere.toml"\n', 1))
    with pytest.raises(ConfigError, match="field 'flux.map': no such file"):
        load_params(spine)
    narrow = FluxMap(eq16_map.theta_rad[2:-2], eq16_map.current_A,
                     eq16_map.coenergy_J[2:-2], source="narrow")
    (tmp_path / "map.toml").write_text(narrow.to_toml())
    spine.write_text(text.replace("[flux]\n", '[flux]\nmap = "map.toml"\n', 1))
    with pytest.raises(ConfigError, match="joint_limit_rad.*inside the flux map"):
        load_params(spine)


def test_the_table_command_reads_a_map_spine_as_the_controllers_do(tmp_path, fea_map):
    """``spinectl table --from SPINE`` on a spine whose [flux] names a flux map tabulates
    the map (held at its floor), exactly as TorqueTable.for_params; a coefficient file
    naming the map does the same; without a map it stays eq 19."""
    from spinectl import cli

    (tmp_path / "map.toml").write_text(fea_map.to_toml())
    text = data_path("spine_p1.toml").read_text()
    spine = tmp_path / "spine.toml"
    spine.write_text(text.replace("[flux]\n", '[flux]\nmap = "map.toml"\n', 1))
    want = TorqueTable.for_params(load_params(spine), points=19)
    assert "flux map" in want.source
    assert cli.main(["table", "--from", str(spine), "--points", "19", "--out",
                     str(tmp_path / "t.csv")]) == 0
    got = TorqueTable.from_csv(tmp_path / "t.csv")
    np.testing.assert_allclose(got.theta_rad, want.theta_rad, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.torque_Nm_per_A2, want.torque_Nm_per_A2, rtol=1e-12,
                               atol=1e-12)
    eq19 = TorqueTable.for_params(P, points=19)
    assert np.max(np.abs(np.subtract(got.torque_Nm_per_A2, eq19.torque_Nm_per_A2))) > 1e-3
    coeffs = tmp_path / "coeffs.toml"
    coeffs.write_text('[flux]\nalpha = [2.5242, -1.1867, 0.1599]\nbeta = [375.9, -123.4, 8.234]\n'
                      'map = "map.toml"\n')
    assert cli.main(["table", "--from", str(coeffs), "--points", "19", "--out",
                     str(tmp_path / "c.csv")]) == 0
    np.testing.assert_allclose(TorqueTable.from_csv(tmp_path / "c.csv").torque_Nm_per_A2,
                               want.torque_Nm_per_A2, rtol=1e-12, atol=1e-12)
    assert cli.main(["table", "--from", str(data_path("spine_p1.toml")), "--points", "19",
                     "--out", str(tmp_path / "e.csv")]) == 0
    np.testing.assert_allclose(TorqueTable.from_csv(tmp_path / "e.csv").torque_Nm_per_A2,
                               eq19.torque_Nm_per_A2, rtol=1e-12)


def test_the_controllers_and_the_gain_design_run_on_the_fea_map(fea_map):
    """The P1 FEA map (whose left coil pulls back at -4.5 deg): the eq-20 table is held at
    its floor there, the fixed-gain cascade tracks a Fig 16 step with every joint held,
    and the coupled gain design certifies its inner angles."""
    pm = P.with_(flux_map=fea_map)
    tab = TorqueTable.for_params(pm)
    assert "held at" in tab.source and min(tab.torque_Nm_per_A2) > 0
    model = lz.model_for(pm)
    r = ct.run(model, scn.fig16(N, step_deg=2.0, duration_s=2.0), ct.make("pi-torque", pm))
    final = np.rad2deg([r.data[f"theta{j}_rad"].to_numpy()[-1] for j in range(1, N + 1)])
    assert final[-1] == pytest.approx(2.0, abs=0.3)
    assert np.all(np.abs(final[:-1]) < 0.05)
    s = gn.schedule(pm, "current", grid=np.deg2rad([-2.0, 0.0, 2.0]), loads=[0.0])
    assert s.certified, s.failing()


@pytest.mark.slow
def test_the_nmpc_runs_on_the_fea_map(fea_map):
    """The RTI NMPC built on the flux-map plant (its sensitivities through the map's
    splines) closes the loop: duties inside [0, 1], joint 5 moving towards the step."""
    from spinectl.mpc import NMPC
    from spinectl.simulate import run_python

    pm = P.with_(flux_map=fea_map)
    c = NMPC(pm, "rti")
    r = run_python(lz.model_for(pm), scn.fig16(N, step_deg=1.0, t_step_s=0.0,
                                               duration_s=0.03), c)
    duty = r.data[[f"duty_left{j}" for j in range(1, N + 1)]].to_numpy()
    assert np.all((duty >= -1e-9) & (duty <= 1 + 1e-9))
    assert r.data["theta5_rad"].to_numpy()[-1] > 0.05 * DEG
