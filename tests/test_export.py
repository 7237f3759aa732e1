"""C export of the closed-loop controllers (spinectl.export).

The generated C is compiled with the system compiler and driven with the inputs a
closed-loop simulation recorded (the measurement the controller saw at sample k is
the state logged at the start of sample k, with ideal sensors); its duty cycles and
logged signals must equal the simulator's controller step by step.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pandas as pd
import pytest

from spinectl import export, simulate
from spinectl.codegen import compiler
from spinectl.errors import ConfigError, OutputExistsError, SpinectlError
from spinectl.export._ccode import _mark_unused_parameters, _to_single
from spinectl.export._host import _meta
from spinectl.model import Spine
from spinectl.params import load_params
from spinectl.scenarios import Scenario, Signal

CC = compiler()
needs_cc = pytest.mark.skipif(
    CC is None, reason="no C compiler ($CC, cc, gcc or clang) on PATH: the exported C "
    "cannot be compiled and compared on this host")

#: Single-precision tolerance, relative to max(|value|, the signal's full scale).
RTOL_SINGLE = 1e-4
#: Single-precision tolerance on the controller's internal state (see check_run).
RTOL_SINGLE_STATE = 1e-3
#: Double-precision tolerance (absolute on duties; relative to full scale on aux).
TOL_DOUBLE = 1e-9


# ------------------------------------------------------------------ a small test controller
class ToyPI(simulate.Controller):
    """A small cascaded PI written for these tests: outer PI every ``every`` samples with
    a kp scheduled over the measured angle (parametric interpolant), coil selection by
    the sign of the torque demand, square-root torque-to-current map, inner P on the
    current, duty saturation and conditional-integration anti-windup."""

    name = "toy-pi"

    def __init__(self, n, every=10):
        self.n = n
        self.r_outer = every  # loop rates of its own (export.MultiRateController)
        self.r_inner = 1
        self.nxc = 2 * n + 1
        self.grid = [-0.08, 0.0, 0.08]
        self.aux_names = tuple(f"iref{j + 1}_A" for j in range(n))

    def pvec(self):
        # kp over the grid, ki, inner kp, current limit, outer ratio, outer dt
        return np.array([3.0, 2.0, 1.0, 30.0, 0.2, 3.0, self.r_outer, 1e-3])

    def cache_key(self):
        return f"ToyPI{self.n}"

    def build(self, model):
        n, ng = self.n, len(self.grid)
        xc, meas, cmd = ca.SX.sym("xc", self.nxc), ca.SX.sym("meas", 3 * n), ca.SX.sym("cmd", n)
        pc = ca.SX.sym("pc", ng + 5)
        kpv, ki, kpi, imax, every, dto = (pc[:ng], pc[ng], pc[ng + 1], pc[ng + 2], pc[ng + 3],
                                          pc[ng + 4])
        th, il, ir = meas[:n], meas[n:2 * n], meas[2 * n:]
        integ, iref_h, cnt = xc[:n], xc[n:2 * n], xc[2 * n]
        sched = ca.interpolant("kp_sched", "linear", [self.grid])
        e = cmd - th
        kp = ca.vertcat(*[sched(th[j], kpv) for j in range(n)])
        tau = kp * e + integ
        upd = cnt < 0.5
        tau_c = ca.fmin(ca.fmax(tau, -0.5), 0.5)
        integ_n = ca.if_else(upd, integ + ca.if_else(ca.fabs(tau) > 0.5, 0, ki * dto * e), integ)
        iref_n = ca.if_else(upd, ca.fmin(ca.sqrt(ca.fabs(tau_c) / 0.05), imax), iref_h)
        cnt_n = ca.if_else(cnt + 1 >= every, 0, cnt + 1)
        il_ref = ca.if_else(tau_c > 0, iref_n, 0)
        ir_ref = ca.if_else(tau_c > 0, 0, iref_n)
        u = ca.fmin(ca.fmax(ca.vertcat(kpi * (il_ref - il), kpi * (ir_ref - ir)), 0), 1)
        return ca.Function("toy", [xc, meas, cmd, pc],
                           [ca.vertcat(integ_n, iref_n, cnt_n), u, iref_n])


def step_scenario(n, duration=0.6):
    """Steps of the top joint (2 deg, -1 deg, 3 deg) and a 1 deg step of joint 1."""
    t = [0.0, 0.05, 0.25, 0.4]
    r = np.zeros((4, n))
    r[1:, -1] = np.deg2rad([2.0, -1.0, 3.0])
    r[2:, 0] = np.deg2rad(1.0)
    return Scenario("steps", duration, reference=Signal.from_arrays(t, r))


def recorded(res: simulate.SimResult, n: int, aux_names):
    """Controller inputs and outputs as the simulation logged them."""
    d = res.data

    def cols(fmt):
        return d[[fmt.format(j + 1) for j in range(n)]].to_numpy()

    ins = (cols("theta{}_rad"), cols("i_left{}_A"), cols("i_right{}_A"), cols("ref{}_rad"))
    duty = np.hstack([cols("duty_left{}"), cols("duty_right{}")])
    aux = d[list(aux_names)].to_numpy() if aux_names else np.zeros((len(d), 0))
    return ins, duty, aux


def scaled_error(c, py, what):
    """|c - py| relative to max(|value|, the column's full scale over the run, 1e-3); on
    duty cycles (``what`` = "duty") relative to their full scale 1."""
    assert c.shape == py.shape, what
    if what == "duty":
        scale = np.ones(py.shape[1])
    else:
        scale = np.maximum(np.abs(py).max(axis=0), 1e-3) if py.size else np.ones(0)
    return np.abs(c - py) / np.maximum(np.abs(py), scale)


def assert_matches(c, py, precision, what):
    """Exported against simulated: 1e-9 (double) or 1e-4 (single) in :func:`scaled_error`."""
    err = scaled_error(c, py, what)
    tol = TOL_DOUBLE if precision == "double" else RTOL_SINGLE
    k, j = np.unravel_index(np.argmax(err), err.shape) if err.size else (0, 0)
    assert err.size == 0 or err.max() <= tol, (
        f"{what}: step {k}, column {j}: C {c[k, j]!r} vs CasADi {py[k, j]!r} "
        f"(scaled error {err.max():.3g} > {tol:g})")


@pytest.fixture(scope="module")
def model():
    return Spine(load_params())


@pytest.fixture(scope="module")
def toy_run(model):
    ctrl = ToyPI(model.n)
    res = simulate.run(model, step_scenario(model.n), ctrl, sensors=simulate.Sensors())
    return ctrl, res


@pytest.fixture(scope="module")
def toy_exports(model, tmp_path_factory):
    ctrl = ToyPI(model.n)
    root = tmp_path_factory.mktemp("toy")
    return {prec: export.export_c(ctrl, model, root / prec, precision=prec, build=False)
            for prec in ("double", "single")}


# ------------------------------------------------------------------ generation and compile
@needs_cc
@pytest.mark.parametrize("precision", ["double", "single"])
@pytest.mark.parametrize("opt", ["-O0", "-O2", "-Os"])
def test_generated_code_compiles_strict(toy_exports, precision, opt, tmp_path):
    folder = toy_exports[precision].folder
    for src in ("spine_ctrl.c", "spine_ctrl_core.c"):
        r = subprocess.run([CC, *export.STRICT_FLAGS, opt, "-c", str(folder / src), "-o",
                            str(tmp_path / (src + ".o"))], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr


@needs_cc
def test_firmware_style_program_uses_only_the_header(toy_exports, tmp_path):
    """A user program that includes only spine_ctrl.h, keeps the state in static storage,
    links both objects and steps the controller: a positive error on joint 1 drives
    only its left coil (positive torque), a negative one only its right coil."""
    folder = toy_exports["double"].folder
    main = tmp_path / "main.c"
    main.write_text("""
#include <stdio.h>
#include "spine_ctrl.h"
static spine_ctrl_state ctrl;
int main(void) {
  spine_ctrl_real th[SPINE_CTRL_N_JOINTS] = {0}, il[SPINE_CTRL_N_JOINTS] = {0};
  spine_ctrl_real ir[SPINE_CTRL_N_JOINTS] = {0}, ref[SPINE_CTRL_N_JOINTS] = {0};
  spine_ctrl_real dl[SPINE_CTRL_N_JOINTS], dr[SPINE_CTRL_N_JOINTS];
  if (spine_ctrl_init(&ctrl)) return 1;
  ref[0] = 0.02;
  if (spine_ctrl_step(&ctrl, th, il, ir, ref, dl, dr)) return 2;
  printf("%.17g %.17g\\n", (double)dl[0], (double)dr[0]);
  spine_ctrl_init(&ctrl);
  ref[0] = -0.02;
  if (spine_ctrl_step(&ctrl, th, il, ir, ref, dl, dr)) return 3;
  printf("%.17g %.17g\\n", (double)dl[0], (double)dr[0]);
  return 0;
}
""")
    exe = tmp_path / "ctrl_demo"
    r = subprocess.run([CC, *export.STRICT_FLAGS, "-O2", f"-I{folder}", str(main),
                        str(folder / "spine_ctrl.c"), str(folder / "spine_ctrl_core.c"),
                        "-o", str(exe), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    dl_pos, dr_pos, dl_neg, dr_neg = map(float, out)
    assert dl_pos > 0 and dr_pos == 0
    assert dr_neg > 0 and dl_neg == 0


@needs_cc
def test_two_named_controllers_link_into_one_program(model, tmp_path):
    """--name prefixes every exported symbol: a double and a float controller coexist."""
    ctrl = ToyPI(model.n)
    a = export.export_c(ctrl, model, tmp_path / "a", name="ctrl_a", build=False)
    b = export.export_c(ctrl, model, tmp_path / "b", name="ctrl_b", precision="single",
                        build=False)
    main = tmp_path / "main.c"
    main.write_text("""
#include "ctrl_a.h"
#include "ctrl_b.h"
static ctrl_a_state sa;
static ctrl_b_state sb;
int main(void) {
  ctrl_a_real th[5] = {0}, i0[5] = {0}, r[5] = {0.01, 0, 0, 0, 0}, dl[5], dr[5];
  ctrl_b_real thf[5] = {0}, i0f[5] = {0}, rf[5] = {0.01f, 0, 0, 0, 0}, dlf[5], drf[5];
  ctrl_a_init(&sa);
  ctrl_b_init(&sb);
  if (ctrl_a_step(&sa, th, i0, i0, r, dl, dr) || ctrl_b_step(&sb, thf, i0f, i0f, rf, dlf, drf))
    return 1;
  return (dl[0] > 0 && dlf[0] > 0 && dl[0] - (double)dlf[0] < 1e-6) ? 0 : 2;
}
""")
    exe = tmp_path / "two"
    srcs = [str(r.folder / f"{r.name}{part}.c") for r in (a, b) for part in ("", "_core")]
    r = subprocess.run([CC, *export.STRICT_FLAGS, f"-I{a.folder}", f"-I{b.folder}", str(main),
                        *srcs, "-o", str(exe), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert subprocess.run([str(exe)]).returncode == 0


@needs_cc
def test_no_dynamic_allocation_and_no_mutable_static_data(toy_exports):
    for prec, res in toy_exports.items():
        ext = export.undefined_symbols(res.folder)
        assert not ext & {"malloc", "calloc", "realloc", "free", "printf", "abort"}, (prec, ext)
        # libm, and what C compilers may call even for freestanding code
        allowed = {"sqrt", "fabs", "fmin", "fmax", "fmod", "floor", "ceil", "sqrtf", "fabsf",
                   "fminf", "fmaxf", "fmodf", "floorf", "ceilf", "memset", "memcpy", "memmove"}
        assert ext <= allowed, (prec, ext - allowed)
        size = export.object_size(res.folder)
        assert size["text"] > 0
        assert size["data"] == 0 and size["bss"] == 0, (prec, size)  # state is caller-owned


@needs_cc
def test_static_work_arrays_are_checked_against_the_codegen_sizes(toy_exports, tmp_path):
    """Shrinking the state's work array below CasADi's work-size macro breaks the build."""
    folder = toy_exports["double"].folder
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in folder.iterdir():
        (bad / f.name).write_text(f.read_text())
    hdr = bad / "spine_ctrl.h"
    text = hdr.read_text()
    need = int(next(ln.split()[2] for ln in (folder / "spine_ctrl_core.h").read_text()
                    .splitlines() if ln.startswith("#define spine_ctrl_core_SZ_W")))
    assert f"#define SPINE_CTRL_SZ_W {need}" in text
    hdr.write_text(text.replace(f"#define SPINE_CTRL_SZ_W {need}",
                                f"#define SPINE_CTRL_SZ_W {need - 1}"))
    r = subprocess.run([CC, *export.STRICT_FLAGS, "-c", str(bad / "spine_ctrl.c"), "-o",
                        str(tmp_path / "x.o")], capture_output=True, text=True)
    assert r.returncode != 0


def test_unused_parameters_are_marked_and_used_ones_left_alone():
    src = ("static int f(const double** arg, double** res, int* iw, double* w, int mem) {\n"
           "  res[0][0] = arg[0][0] + w[0];\n  return 0;\n}\n"
           "void g(int mem) {\n}\n")
    out = _mark_unused_parameters(src)
    assert "(void)iw;" in out and "(void)mem;" in out
    assert "(void)arg;" not in out and "(void)w;" not in out and "(void)res;" not in out
    assert out.count("(void)mem;") == 2


_DOUBLE_LIBM = {"sqrt", "fabs", "fmin", "fmax", "fmod", "floor", "ceil", "exp", "log", "pow"}


@needs_cc
def test_single_precision_computes_in_float_only(toy_exports, tmp_path):
    """No double arithmetic in the single-precision build: clean under -Wdouble-promotion
    -Wfloat-conversion, and no double libm function is linked (the double build has them)."""
    folder = toy_exports["single"].folder
    for src in ("spine_ctrl.c", "spine_ctrl_core.c"):
        r = subprocess.run([CC, *export.STRICT_FLAGS, "-Wdouble-promotion", "-Wfloat-conversion",
                            "-O2", "-c", str(folder / src), "-o", str(tmp_path / (src + ".o"))],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    single = export.undefined_symbols(folder)
    double = export.undefined_symbols(toy_exports["double"].folder)
    assert not single & _DOUBLE_LIBM, single
    assert "sqrtf" in single and "sqrt" in double  # the toy takes a square root


def test_float_rewrite_leaves_comments_and_names_alone():
    src = ('/* generated by CasADi 3.8.2: 2.5 */\n#define casadi_fmax CASADI_PREFIX(fmax)\n'
           'a1=(2.*a0); a2=casadi_fmax(a1,1.5e-03); a3=sqrt(a2); a4=1e-300; a5=.5; x2=a2;\n'
           'const char* s = "1.5";\n')
    out = _to_single(src)
    assert "/* generated by CasADi 3.8.2: 2.5 */" in out and '"1.5"' in out
    assert "CASADI_PREFIX(fmax)" in out and "casadi_fmax(a1,1.5e-03f)" in out
    assert "(2.f*a0)" in out and "sqrtf(a2)" in out and "a5=.5f" in out
    assert "a4=1e-300;" in out and "x2=a2" in out  # outside float range: left as it is


def test_parameters_and_initial_state_are_embedded(toy_exports, model):
    ctrl = ToyPI(model.n)
    meta = _meta(toy_exports["double"].folder)
    assert meta["pc"] == ctrl.pvec().tolist()
    assert meta["xc0"] == ctrl.xc0(model, model.x0()).tolist()
    assert meta["outer_every"] == ctrl.r_outer
    readme = (toy_exports["double"].folder / "README.md").read_text()
    for word in ("spine_ctrl_init", "spine_ctrl_step", "rad", "every 10 calls", "100 us"):
        assert word in readme


def test_non_reference_controller_is_refused(model, tmp_path):
    with pytest.raises(ConfigError, match="reference"):
        export.export_c(simulate.OpenLoop(), model, tmp_path / "ol", build=False)
    assert not (tmp_path / "ol").exists()


# ------------------------------------------------------------------ equivalence (toy)
@needs_cc
@pytest.mark.parametrize("precision", ["double", "single"])
def test_toy_export_equals_the_simulated_controller(model, toy_run, toy_exports, precision):
    ctrl, res = toy_run
    ins, duty, aux = recorded(res, model.n, ctrl.aux_names)
    assert duty[:, :model.n].max() > 0.05 and duty[:, model.n:].max() > 0.05  # both coils
    host = export.compile_host(toy_exports[precision].folder)
    duty_c, xc_c, aux_c = host.run(*ins)
    assert_matches(duty_c, duty, precision, "duty")
    assert_matches(aux_c, aux, precision, "aux")
    # the CasADi Function evaluated from Python (VM) gives the same trajectory, state included
    duty_vm, xc_vm, aux_vm = export.casadi_reference(ctrl, model, *ins)
    np.testing.assert_allclose(duty_vm, duty, atol=TOL_DOUBLE, rtol=0)
    assert_matches(xc_c, xc_vm, precision, "xc")
    # one-step comparison from the CasADi state: exact up to the precision, every step
    xc_prev = np.vstack([ctrl.xc0(model, model.x0())[None, :], xc_vm[:-1]])
    duty_1, xc_1, _ = host.run(*ins, xc=xc_prev)
    assert_matches(duty_1, duty_vm, precision, "duty")
    assert_matches(xc_1, xc_vm, precision, "xc")


@needs_cc
def test_export_reports_sizes_timing_and_self_check(model, tmp_path):
    res = export.export_c(ToyPI(model.n), model, tmp_path / "c", check_steps=500)
    assert res.check_error is not None and res.check_error <= TOL_DOUBLE
    assert res.step_ns is not None and res.step_ns > 0
    assert res.object_bytes["text"] > 0 and res.state_bytes > 0
    text = str(res)
    assert "host time per step" in text and "object code" in text
    for f in ("spine_ctrl.h", "spine_ctrl.c", "spine_ctrl_core.c", "spine_ctrl_core.h"):
        assert res.source_bytes[f] == (tmp_path / "c" / f).stat().st_size
    with pytest.raises(OutputExistsError):
        export.export_c(ToyPI(model.n), model, tmp_path / "c", build=False)


# ------------------------------------------------------------------ missing compiler
def test_missing_compiler_is_a_clear_error(model, tmp_path, monkeypatch, capsys):
    empty = tmp_path / "empty_bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.delenv("CC", raising=False)
    with pytest.raises(SpinectlError, match="no C compiler"):
        export.export_c(ToyPI(model.n), model, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    from spinectl.cli import main
    rc = main(["export-c", "--arch", "pi-current", "--out", str(tmp_path / "cli")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "no C compiler" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "cli").exists()
    # sources alone need no compiler
    res = export.export_c(ToyPI(model.n), model, tmp_path / "src", build=False)
    assert (res.folder / "spine_ctrl_core.c").exists() and res.step_ns is None


def test_cli_help_teaches():
    r = subprocess.run([sys.executable, "-m", "spinectl.cli", "export-c", "--help"],
                       capture_output=True, text=True, cwd=Path(__file__).parents[1])
    assert r.returncode == 0
    for word in ("--arch", "--gains", "--precision", "--out", "--force", "examples"):
        assert word in r.stdout


# ------------------------------------------------------------------ the cascaded PI controllers
controllers = pytest.importorskip("spinectl.controllers")
scenarios = pytest.importorskip("spinectl.scenarios")


def scheduled_gains(params, arch):
    """(outer, inner) gain schedules over the joint angle (spinectl.gains)."""
    from spinectl.gains import default_schedule
    return default_schedule(params, arch)


_PI_BUILDS: dict = {}


def pi_case(model, arch, gains, root):
    """(controller, {precision: HostController}) for ``arch`` and fixed/scheduled gains."""
    key = (arch, gains)
    if key not in _PI_BUILDS:
        par = model.params
        kw = {}
        if gains == "scheduled":
            kw["outer"], kw["inner"] = scheduled_gains(par, arch)
        ctrl = controllers.CascadedPI(par, arch, **kw)
        _PI_BUILDS[key] = ctrl, host_builds(ctrl, model, root, f"{arch}_{gains}")
    return _PI_BUILDS[key]


def host_builds(ctrl, model, root, stem: str) -> dict:
    """{precision: HostController} of ``ctrl`` exported to ``root / stem_precision``."""
    hosts = {}
    for prec in ("double", "single"):
        out = root / f"{stem}_{prec}"
        export.export_c(ctrl, model, out, precision=prec, build=False)
        hosts[prec] = export.compile_host(out)
    return hosts


@pytest.fixture(scope="module")
def pi_root(tmp_path_factory):
    return tmp_path_factory.mktemp("pi")


#: A coil decision sign(tau*) is ill-conditioned in float when |tau*| is below this
#: fraction of tau*'s full scale (~100 float ulps; tau* = kp e + integral cancels there).
BRANCH_TOL = 1e-5


def check_run(model, ctrl, hosts, sc):
    """Export against the simulator on one scenario.

    Double: free running from init, 1e-9. Single: per step from the CasADi controller's
    state, outputs (duties, aux) to 1e-4 relative (a float controller replayed open loop
    accumulates its own integrator rounding, which the loop corrects on the target but a
    replay does not). A float step may select the other coil where the double
    controller's tau* is within float resolution of 0 (:data:`BRANCH_TOL`), and a step
    near a hold point may miss 1e-4 by float rounding that the cancellation in tau*
    amplifies (at most twice the tolerance): such steps, and only such steps, may differ,
    and they must be rare. The internal state is
    checked to :data:`RTOL_SINGLE_STATE`: near a hold point tau* = kp e + integral
    cancels two large terms, so float keeps only ~4 digits of it there.
    """
    res = simulate.run(model, sc, ctrl, sensors=simulate.Sensors())  # ideal sensors
    ins, duty, aux = recorded(res, model.n, ctrl.aux_names)
    assert np.isfinite(duty).all() and duty.max() > 0.01, sc.name  # the coils were driven
    duty_c, _, aux_c = hosts["double"].run(*ins)
    assert_matches(duty_c, duty, "double", "duty")
    assert_matches(aux_c, aux, "double", "aux")
    duty_py, xc_py, aux_py = export.casadi_reference(ctrl, model, *ins, native=True)
    np.testing.assert_allclose(duty_py, duty, atol=TOL_DOUBLE, rtol=0)
    xc_prev = np.vstack([ctrl.xc0(model, model.x0())[None, :], xc_py[:-1]])
    duty_s, xc_s, aux_s = hosts["single"].run(*ins, xc=xc_prev)
    err = np.zeros(len(duty))
    for c, py, what in ((duty_s, duty, "duty"), (aux_s, aux, "aux")):
        err = np.maximum(err, scaled_error(c, py, what).max(axis=1))
    bad = err > RTOL_SINGLE
    tau_cols = [k for k, nm in enumerate(ctrl.aux_names) if nm.startswith("tau_ref")]
    assert tau_cols
    tau = aux[:, tau_cols]
    undecidable = (np.abs(tau) <= BRANCH_TOL * max(np.abs(tau).max(), 1e-3)).any(axis=1)
    ok = ~bad | undecidable | (err <= 2 * RTOL_SINGLE)
    assert ok.all(), (f"{sc.name}: single precision differs at step {np.argmin(ok)} by "
                      f"{err[np.argmin(ok)]:.3g} where the coil decision is well conditioned")
    assert bad.sum() <= max(3, 1e-4 * len(bad)), f"{sc.name}: {bad.sum()} steps differ"
    keep = ~bad
    assert_matches(duty_s[keep], duty[keep], "single", "duty")
    assert_matches(aux_s[keep], aux[keep], "single", "aux")
    err_x = scaled_error(xc_s[keep], xc_py[keep], "xc")
    assert err_x.max() <= RTOL_SINGLE_STATE, f"{sc.name}: state error {err_x.max():.3g}"
    return res


@needs_cc
@pytest.mark.parametrize("gains", ["fixed", "scheduled"])
@pytest.mark.parametrize("arch", ["current", "torque"])
def test_pi_export_equals_simulator_fig16_2deg(model, pi_root, arch, gains):
    ctrl, hosts = pi_case(model, arch, gains, pi_root)
    res = check_run(model, ctrl, hosts, scenarios.fig16(model.n, step_deg=2.0))
    # the stepped joint (5) moved toward +2 deg, driven by its left coil (coil 1)
    assert res.data["theta5_rad"].max() > np.deg2rad(1.0)
    assert res.data["duty_left5"].max() > 0


@needs_cc
@pytest.mark.slow
@pytest.mark.parametrize("gains", ["fixed", "scheduled"])
@pytest.mark.parametrize("arch", ["current", "torque"])
def test_pi_export_equals_simulator_full_fig16_and_table3(model, pi_root, arch, gains):
    ctrl, hosts = pi_case(model, arch, gains, pi_root)
    runs = scenarios.fig16_steps(model.n) + scenarios.table3_angles(model.n)
    for sc in runs:
        if sc.reference is not None and np.any(np.asarray(sc.reference.values)):
            check_run(model, ctrl, hosts, sc)


@needs_cc
def test_cli_exports_and_reports(tmp_path, capsys):
    from spinectl.cli import main
    out = tmp_path / "fw"
    rc = main(["export-c", "--arch", "pi-torque", "--precision", "single", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "host time per step" in text and "object code" in text and "source:" in text
    header = (out / "spine_ctrl.h").read_text()
    assert "typedef float spine_ctrl_real;" in header
    assert "pi-torque" in (out / "README.md").read_text()
    assert main(["export-c", "--arch", "pi-torque", "--out", str(out)]) == 2  # no --force
    assert "--force" in capsys.readouterr().err
    # another torque table travels with the controller (11 points instead of the default)
    from spinectl.lookup import TorqueTable
    table = tmp_path / "table.csv"
    par = load_params()
    TorqueTable.from_coeffs(par.flux, par.mechanics.joint_limit_rad, points=11).to_csv(table)
    assert main(["export-c", "--arch", "pi-current", "--out", str(out), "--force",
                 "--no-build", "--table", str(table)]) == 0
    assert "typedef double spine_ctrl_real;" in (out / "spine_ctrl.h").read_text()
    assert "at 1 A, 11 points" in (out / "README.md").read_text()


@pytest.fixture(scope="module")
def small_schedule(model, tmp_path_factory):
    """A torque-architecture schedule on 5 angles at no load, written by the gains module's
    own writers (as `spinectl gains` does)."""
    gains = pytest.importorskip("spinectl.gains")
    par = model.params
    targets = gains.GainTargets.from_params(par).with_(grid_points=5, loads_kg=(0.0,))
    sch = gains.schedule(par, "torque", targets)
    folder = tmp_path_factory.mktemp("sched")
    sch.to_csv(folder / "schedule.csv")
    (folder / "schedule.toml").write_text(sch.to_toml())
    return sch, folder


def test_gain_schedule_files_travel_with_the_controller(model, small_schedule, tmp_path,
                                                        capsys):
    from spinectl.cli import main
    sch, folder = small_schedule
    from spinectl.cascaded import SCHEDULED_PI_FEEDFORWARD

    def want_at(load):  # a PI schedule travels as pi-torque-sched: with the feedforward
        return controllers.CascadedPI(model.params, "torque", *sch.gains(0.0),
                                      feedforward_load_kg=load,
                                      feedforward_fraction=SCHEDULED_PI_FEEDFORWARD).pvec()
    want = want_at(0.0)
    for src, rtol in ((folder, 1e-15), (folder / "schedule.csv", 1e-15),
                      (folder / "schedule.toml", 1e-9)):  # the TOML keeps 10 digits
        out = tmp_path / f"out_{Path(src).name}"
        assert main(["export-c", "--arch", "pi-torque", "--gains", str(src), "--no-build",
                     "--out", str(out)]) == 0
        meta = _meta(out)
        np.testing.assert_allclose(meta["pc"], want, rtol=rtol, atol=0)
        readme = (out / "README.md").read_text()
        assert "scheduled over the measured angle (5 points" in readme
        assert f"{SCHEDULED_PI_FEEDFORWARD:g} x (g(ref) + K ref)" in readme
    capsys.readouterr()
    # a torque-loop schedule refused for the current architecture (gains in other units)
    assert main(["export-c", "--arch", "pi-current", "--gains", str(folder), "--no-build",
                 "--out", str(tmp_path / "wrong")]) == 2
    assert "architecture 'torque'" in capsys.readouterr().err
    assert not (tmp_path / "wrong").exists()
    # several tip loads: one must be chosen
    two = tmp_path / "two_loads.csv"
    pd.concat([sch.table, sch.table.assign(load_kg=0.458)]).to_csv(two, index=False)
    assert main(["export-c", "--arch", "pi-torque", "--gains", str(two), "--no-build",
                 "--out", str(tmp_path / "amb")]) == 2
    assert "--load-kg" in capsys.readouterr().err
    assert main(["export-c", "--arch", "pi-torque", "--gains", str(two), "--load-kg", "0.458",
                 "--no-build", "--out", str(tmp_path / "amb")]) == 0
    np.testing.assert_allclose(_meta(tmp_path / "amb")["pc"], want_at(0.458), rtol=1e-15)


# ------------------------------------------------------------------ the exporter's contract
def test_controller_rates_come_from_the_controller(model, tmp_path):
    """A MultiRateController's own ratio sets the loop rates in export.json and the README
    (here every 5 samples, not the 10 of params.timing)."""
    ctrl = ToyPI(model.n, every=5)
    assert isinstance(ctrl, export.MultiRateController)
    res = export.export_c(ctrl, model, tmp_path / "c5", build=False)
    meta = _meta(res.folder)
    assert meta["outer_every"] == 5 and meta["inner_every"] == 1
    assert "every 5 calls" in (res.folder / "README.md").read_text()


def test_controller_outside_the_contract_is_refused(model, tmp_path):
    """An object without the ExportableController members: one error naming what lacks."""
    class NoBuild:
        name, nxc, command, aux_names = "half", 0, "reference", ()

        def pvec(self):
            return np.zeros(0)

    assert not isinstance(NoBuild(), export.ExportableController)
    with pytest.raises(ConfigError, match="lacks build, xc0, cache_key"):
        export.export_c(NoBuild(), model, tmp_path / "x", build=False)
    assert not (tmp_path / "x").exists()
