"""C export of the rate-feedback controllers: a PIDF position loop (derivative on the
measured angle, first-order filter) over the current or torque PI, and the reference
governor (spinectl.export).

The exported C is checked against the CasADi controller as tests/test_export.py does for
the PI (its helpers): double precision free running to 1e-9, single precision step by
step from the CasADi state to 1e-4, over a closed-loop Fig 16 replay.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from test_export import TOL_DOUBLE, check_run, host_builds, needs_cc

from spinectl import export, scenarios, simulate
from spinectl.cascaded import ReferenceGovernor  # also spinectl.gains.ReferenceGovernor
from spinectl.controllers import CascadedPI, default_gains
from spinectl.errors import ConfigError
from spinectl.export._host import _meta
from spinectl.gains import PIGains
from spinectl.model import Spine
from spinectl.params import load_params

#: Derivative gains of the test PIDF loops [N m s/rad], joint 1 (bottom) first.
KD = np.array([0.3, 0.25, 0.2, 0.15, 0.1])
#: Derivative filter time constant of the test PIDF loops [s].
FILTER_S = 4e-3


@pytest.fixture(scope="module")
def model():
    return Spine(load_params())


def pidf_fixed(params, arch, kd=KD):
    """(outer PIDF, inner PI) fixed gains: the [control] PI gains plus ``kd``."""
    outer, inner = default_gains(params, arch)
    return PIGains.fixed(outer.kp, outer.ki, params.n, kd=kd, filter_s=FILTER_S), inner


def pidf_scheduled(params, arch):
    """(outer PIDF, inner PI): kp, ki and kd scheduled over 5 angles in +-4 deg [rad]."""
    outer, inner = default_gains(params, arch)
    grid = np.deg2rad(np.linspace(-4.0, 4.0, 5))
    shape = 1.0 + 0.3 * (grid / grid[-1]) ** 2  # stiffer toward the stops
    kp = outer.kp[:, None] * shape
    ki = outer.ki[:, None] * shape
    kd = KD[:, None] * (1.5 - 0.5 * shape)
    return PIGains(kp, ki, grid, kd=kd, filter_s=FILTER_S), inner


_BUILDS: dict = {}


def case(model, key, ctrl, root):
    """(controller, {precision: HostController}) of ``ctrl``, exported once per ``key``."""
    if key not in _BUILDS:
        _BUILDS[key] = ctrl, host_builds(ctrl, model, root, key)
    return _BUILDS[key]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("pidf")


# ------------------------------------------------------------------ equivalence
@needs_cc
@pytest.mark.parametrize("arch", ["current", "torque"])
def test_fixed_pidf_export_equals_simulator_fig16(model, root, arch):
    par = model.params
    ctrl = CascadedPI(par, arch, *pidf_fixed(par, arch))
    assert ctrl.name == f"pid-{arch}"
    ctrl, hosts = case(model, f"fixed-{arch}", ctrl, root)
    res = check_run(model, ctrl, hosts, scenarios.fig16(model.n, step_deg=2.0))
    assert res.data["theta5_rad"].max() > np.deg2rad(1.0)


@needs_cc
def test_scheduled_pidf_export_equals_simulator_fig16(model, root):
    par = model.params
    ctrl = CascadedPI(par, "torque", *pidf_scheduled(par, "torque"))
    assert ctrl.outer.scheduled and ctrl.outer.rate
    ctrl, hosts = case(model, "sched-torque", ctrl, root)
    res = check_run(model, ctrl, hosts, scenarios.fig16(model.n, step_deg=2.0))
    assert res.data["theta5_rad"].max() > np.deg2rad(1.0)


@needs_cc
def test_governed_pidf_export_equals_simulator_fig16(model, root):
    """A 3 deg step against a 2 deg envelope: limited, ramped, and the C does the same."""
    par = model.params
    gov = ReferenceGovernor((np.deg2rad(2.0),) * model.n, 0.3)
    ctrl = CascadedPI(par, "current", *pidf_fixed(par, "current"), governor=gov)
    ctrl, hosts = case(model, "gov-current", ctrl, root)
    res = check_run(model, ctrl, hosts, scenarios.fig16(model.n, step_deg=3.0))
    shaped = res.data["ref_shaped5_rad"].to_numpy()
    assert shaped.max() == pytest.approx(np.deg2rad(2.0))
    assert res.data["ref_limited5"].max() == 1
    # a ramp: the shaped reference takes ~0.3 s to reach the envelope, not one sample
    t = res.data["t_s"].to_numpy()
    rise = t[np.argmax(shaped >= 0.99 * shaped.max())] - t[np.argmax(shaped > 0)]
    assert 0.25 < rise < 0.35


@needs_cc
def test_pidf_with_zero_kd_gives_the_pi_duties(model, root):
    """kd = 0: the PIDF export's duties equal the PI export's, step for step."""
    par = model.params
    pi = CascadedPI(par, "torque")
    pid0 = CascadedPI(par, "torque", *pidf_fixed(par, "torque", kd=0.0))
    assert pid0.name == "pid-torque" and pid0.nxc == pi.nxc + 2 * model.n
    _, h_pi = case(model, "pi-torque", pi, root)
    _, h_pid = case(model, "pid0-torque", pid0, root)
    sc = scenarios.fig16(model.n, step_deg=2.0)
    res = simulate.run(model, sc, pi, sensors=simulate.Sensors())
    d = res.data
    ins = tuple(d[[f.format(j + 1) for j in range(model.n)]].to_numpy()
                for f in ("theta{}_rad", "i_left{}_A", "i_right{}_A", "ref{}_rad"))
    for prec in ("double", "single"):
        duty_pi, _, aux_pi = h_pi[prec].run(*ins)
        duty_pid, _, aux_pid = h_pid[prec].run(*ins)
        tol = TOL_DOUBLE if prec == "double" else 1e-6
        assert np.max(np.abs(duty_pid - duty_pi)) <= tol, prec
        assert np.max(np.abs(aux_pid - aux_pi)) <= tol * max(np.abs(aux_pi).max(), 1), prec
    assert duty_pi.max() > 0.01


# ------------------------------------------------------------------ what the folder says
def test_pidf_folder_documents_loops_state_and_parameters(model, tmp_path):
    par = model.params
    gov = ReferenceGovernor((0.04, 0.04, 0.04, 0.04, 0.035), 0.5)
    ctrl = CascadedPI(par, "torque", *pidf_scheduled(par, "torque"), governor=gov)
    res = export.export_c(ctrl, model, tmp_path / "c", build=False)
    meta = _meta(res.folder)
    assert meta["position_loop"] == "PIDF" and meta["derivative_filter_s"] == FILTER_S
    assert meta["governor"] == {"envelope_rad": list(gov.envelope_rad), "ramp_s": 0.5}
    assert meta["pc"] == ctrl.pvec().tolist() and meta["nxc"] == ctrl.nxc
    pc = dict(zip(meta["pc_names"], meta["pc"], strict=True))
    assert pc["derivative_filter_s"] == FILTER_S and pc["ramp_s"] == 0.5
    assert pc["envelope5_rad"] == 0.035
    assert pc["outer_kd2_at0_Nms_per_rad"] == ctrl.outer.kd[1, 0]
    assert pc["outer_kp5_at4_Nm_per_rad"] == ctrl.outer.kp[4, 4]
    assert pc["inner_ki1_per_Nms"] == ctrl.inner.ki[0]
    assert pc["outer_dt_s"] == par.timing.outer_dt_s
    assert len(meta["xc_names"]) == ctrl.nxc
    readme = (res.folder / "README.md").read_text()
    for words in ("**position PIDF**", "kd [N m s/rad]", "derivative acts on the measured angle",
                  "T_f = 4 ms", "**reference governor**", "ramp of 0.5 s",
                  "reference governor, position PIDF -> torque", "`theta_rate_filtered1_radps`",
                  "`ref_shaped5_rad`", "scheduled over the measured angle (5 points", "pc_names"):
        assert words in readme, words
    # a PI export documents a PI loop and no governor
    res = export.export_c(CascadedPI(par, "current"), model, tmp_path / "pi", build=False)
    meta = _meta(res.folder)
    assert meta["position_loop"] == "PI" and meta["governor"] is None
    assert meta["derivative_filter_s"] is None and len(meta["xc_names"]) == 1 + 6 * model.n
    readme = (res.folder / "README.md").read_text()
    assert "**position PI**" in readme and "governor**" not in readme


def test_state_names_follow_what_the_controller_does(model):
    """The exported state names match the CasADi step: held torque = tau_ref, held duties =
    u, the derivative's last angle = theta at the last position-loop sample, the shaped
    reference = its logged signal, and xc0 where the names say."""
    par = model.params
    gov = ReferenceGovernor((0.03,) * model.n, 0.2)
    ctrl = CascadedPI(par, "current", *pidf_fixed(par, "current"), governor=gov)
    xc_names, _ = export._layout.layout_names(ctrl)
    ins = export.synthetic_inputs(model, 600)
    duty, xc, aux = export.casadi_reference(ctrl, model, *ins)
    ix = {nm: k for k, nm in enumerate(xc_names)}
    ax = {nm: k for k, nm in enumerate(ctrl.aux_names)}
    n = model.n
    for j in range(1, n + 1):
        np.testing.assert_array_equal(xc[:, ix[f"tau_ref_held{j}_Nm"]],
                                      aux[:, ax[f"tau_ref{j}_Nm"]])
        np.testing.assert_array_equal(xc[:, ix[f"duty_held_left{j}_1"]], duty[:, j - 1])
        np.testing.assert_array_equal(xc[:, ix[f"duty_held_right{j}_1"]], duty[:, n + j - 1])
        np.testing.assert_array_equal(xc[:, ix[f"ref_shaped{j}_rad"]],
                                      aux[:, ax[f"ref_shaped{j}_rad"]])
        last = xc[:, ix[f"theta_last{j}_rad"]]
        outer_k = np.arange(0, 600, ctrl.r_outer)
        np.testing.assert_array_equal(last[outer_k], ins[0][outer_k, j - 1])
        assert np.all(np.abs(xc[:, ix[f"ref_target{j}_rad"]]) <= 0.03)
    x0 = ctrl.xc0(model, model.x0())
    assert x0[ix["sample_counter"]] == 0
    assert np.all(np.diff(xc[:, ix["sample_counter"]])[:8] == 1)


# ------------------------------------------------------------------ from files and the CLI
def write_pi_schedule(params, arch, folder):
    """A minimal PI schedule.csv (the [control] gains on 3 angles at no load)."""
    outer, inner = default_gains(params, arch)
    rows = [{"joint": j + 1, "load_kg": 0.0, "theta_rad": th, "outer_kp": outer.kp[j],
             "outer_ki": outer.ki[j], "inner_kp": inner.kp[j], "inner_ki": inner.ki[j]}
            for j in range(params.n) for th in (-0.05, 0.0, 0.05)]
    folder.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(folder / "schedule.csv", index=False)
    return folder


def test_arch_names_map_to_the_cascade():
    assert export.ARCHS == {"pi-current": ("current", False), "pi-torque": ("torque", False),
                            "pid-current": ("current", True), "pid-torque": ("torque", True)}


def test_pi_schedule_refused_for_a_pid_arch(model, tmp_path, capsys):
    from spinectl.cli import main
    par = model.params
    folder = write_pi_schedule(par, "torque", tmp_path / "sched")
    assert export.build_controller(par, "pi-torque", folder).name == "pi-torque"
    with pytest.raises(ConfigError, match=r"gains: .*sched.*PI position gains \(no kd\)"):
        export.build_controller(par, "pid-torque", folder)
    assert main(["export-c", "--arch", "pid-torque", "--gains", str(folder), "--no-build",
                 "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--gains" in err and "schedule.csv" in err
    assert not (tmp_path / "x").exists()


def test_pidf_schedule_refused_for_a_pi_arch(model, tmp_path, monkeypatch):
    par = model.params
    folder = write_pi_schedule(par, "current", tmp_path / "sched")
    outer, inner = pidf_scheduled(par, "current")
    monkeypatch.setattr(export._controller, "_scheduled", lambda p, a, load: (outer, inner, 0.0, p))
    with pytest.raises(ConfigError, match=r"PIDF position gains \(kd\).*`arch=pid-current`"):
        export.build_controller(par, "pi-current", folder)
    assert export.build_controller(par, "pid-current", folder).outer.rate


def test_pid_arch_without_gains_takes_the_default_pidf_schedule_and_its_governor(model):
    """No --gains for pid-*: the shipped default PIDF schedule at the tip load, with the
    reference governor of its certified envelope; the PI archs keep their fixed gains."""
    from spinectl.gains import default_governor, default_schedule

    par = model.params
    ctrl = export.build_controller(par, "pid-torque", load_kg=0.458)
    outer, inner = default_schedule(par, "pid-torque", 0.458)
    assert ctrl.outer.rate and ctrl.arch == "torque" and ctrl.name == "pid-torque"
    assert ctrl.outer == outer and ctrl.inner == inner
    assert ctrl.governor == default_governor(par, "pid-torque", 0.458) is not None
    assert not export.build_controller(par, "pi-current").outer.scheduled


def test_envelope_file_adds_the_governor(model, tmp_path):
    par = model.params
    folder = write_pi_schedule(par, "torque", tmp_path / "sched")
    assert export.build_controller(par, "pi-torque", folder).governor is None
    rows = [{"load_kg": 0.0, "joint": j, "situation": "fig16", "envelope_rad": 0.05 + 0.001 * j}
            for j in range(1, par.n + 1)]
    rows.append({"load_kg": 0.0, "joint": 0, "situation": "table3", "envelope_rad": 0.0535})
    pd.DataFrame(rows).to_csv(folder / "envelope.csv", index=False)
    ctrl = export.build_controller(par, "pi-torque", folder / "schedule.csv")
    # each joint: the least of its own Fig 16 envelope and the Table III one
    want = tuple(min(0.05 + 0.001 * j, 0.0535) for j in range(1, par.n + 1))
    assert ctrl.governor.envelope_rad == pytest.approx(want)


def test_cli_help_names_the_pid_archs():
    from spinectl.cli.export import ARCH_CHOICES, EXPORT_EPILOG
    assert set(ARCH_CHOICES) == set(export.ARCHS)
    assert "--arch pid-torque" in EXPORT_EPILOG
