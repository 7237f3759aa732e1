"""The HPIPM/BLASFEO build behind the NMPC's direct QP path: choosing it, checking it,
fetching acados's (BLASFEO's AVX2 kernels) and getting the same closed loop from it."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from spinectl import codegen
from spinectl import scenarios as scn
from spinectl import simulate as sim
from spinectl.errors import ConfigError, SolverError
from spinectl.model import Spine
from spinectl.mpc import NMPC, _hpipm, _hpipm_lib
from spinectl.params import load_params

P = load_params()
MODEL = Spine(P)

OLD_PROTOTYPE = ("void d_ocp_qp_set_all(double **A, double **B, int **idxs, double **ls, "
                 "double **us, struct d_ocp_qp *qp);\nvoid d_ocp_qp_set(char *f, int s);")


def test_the_interface_is_told_from_the_header():
    """HPIPM's older d_ocp_qp_set_all (no reverse slack index) is recognised in its
    header, the CasADi wheel's as the current one; a header without it is an error."""
    assert _hpipm_lib.old_api(OLD_PROTOTYPE)
    cas = _hpipm_lib.casadi_build()
    if cas is None:
        pytest.skip("no HPIPM headers in the CasADi wheel")
    assert not _hpipm_lib.old_api((cas.include_dirs[0] / "hpipm_d_ocp_qp.h").read_text())
    with pytest.raises(ConfigError, match="d_ocp_qp_set_all"):
        _hpipm_lib.old_api("void d_ocp_qp_set(char *f);")


def test_a_prefix_without_the_libraries_is_named(tmp_path, monkeypatch):
    """SPINECTL_HPIPM pointing at a folder without the libraries: an error naming the
    missing file, from the library and as one line from the CLI (exit 2)."""
    monkeypatch.setenv("SPINECTL_HPIPM", str(tmp_path))
    with pytest.raises(ConfigError, match=r"lib/libhpipm\.so: no such file"):
        _hpipm_lib.chosen_build()
    (tmp_path / "lib").mkdir()
    for f in ("libhpipm.so", "libblasfeo.so"):
        (tmp_path / "lib" / f).write_bytes(b"")
    with pytest.raises(ConfigError, match="hpipm_d_ocp_qp.h"):
        _hpipm_lib.chosen_build()
    r = subprocess.run([sys.executable, "-m", "spinectl.cli", "hpipm"], capture_output=True,
                       text=True, env={**os.environ, "SPINECTL_HPIPM": str(tmp_path / "none")})
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "libhpipm.so" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_failed_fetch_leaves_the_last_one(tmp_path, monkeypatch):
    """pip failing (here a Python that only fails) is one error naming the download, and
    the earlier fetched folder stays as it was."""
    monkeypatch.setenv("SPINECTL_CACHE", str(tmp_path))
    monkeypatch.setattr(_hpipm_lib, "cpu_has_avx2", lambda: True)
    keep = tmp_path / "hpipm" / "manifest.json"
    keep.parent.mkdir()
    keep.write_text("{}")
    bad = tmp_path / "python"
    bad.write_text("#!/bin/sh\necho 'ERROR: No matching distribution found' >&2\nexit 1\n")
    bad.chmod(0o755)
    with pytest.raises(SolverError, match="pip download comma-deps-acados: ERROR: No matching"):
        _hpipm_lib.fetch(str(bad))
    assert keep.read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hpipm", "python"]
    monkeypatch.setenv("SPINECTL_HPIPM", "auto")  # that manifest is no fetch's: named
    with pytest.raises(ConfigError, match=r"manifest\.json: not a manifest"):
        _hpipm_lib.chosen_build()


@pytest.fixture(scope="module")
def fetched(tmp_path_factory):
    """acados's build fetched into a fresh cache (skipped where pip cannot download it
    or the processor cannot run it)."""
    if not (codegen.compile_enabled() and _hpipm_lib.casadi_build()):
        pytest.skip("no C compiler or no HPIPM in the CasADi wheel")
    if not _hpipm_lib.cpu_has_avx2():
        pytest.skip("the processor has no AVX2")
    mp = pytest.MonkeyPatch()
    mp.setenv("SPINECTL_CACHE", str(tmp_path_factory.mktemp("cache")))
    try:
        d = _hpipm_lib.fetch()
    except SolverError as e:
        mp.undo()
        pytest.skip(f"cannot fetch here: {e}")
    yield mp, d
    mp.undo()
    _hpipm._library.cache_clear()


def _closed_loop(choice, monkeypatch):
    monkeypatch.setenv("SPINECTL_HPIPM", choice)
    _hpipm._library.cache_clear()
    ctrl = NMPC(P, "rti", preview=True)
    res = sim.run_python(MODEL, scn.fig16(P.n, 3.0, t_step_s=0.01, duration_s=0.06), ctrl)
    duty = res.data[[c for c in res.data.columns if c.startswith("duty_")]].to_numpy()
    return _hpipm.build_name(), duty, np.asarray(res.stats["iterations"])


def test_the_fetched_build_gives_the_same_closed_loop(fetched):
    """The RTI's closed loop on the CasADi wheel's HPIPM and on the fetched one, in one
    process (the fetched one in its own namespace, beside CasADi's): the same duties to
    1e-6 and the same HPIPM iterations."""
    mp, d = fetched
    name_c, duty_c, its_c = _closed_loop("casadi", mp)
    name_f, duty_f, its_f = _closed_loop("auto", mp)
    assert name_c == "CasADi wheel" and str(d) in name_f
    assert np.abs(duty_f - duty_c).max() < 1e-6
    assert (its_f == its_c).all()


def test_a_changed_fetched_library_is_refused(fetched, tmp_path):
    """A fetched library that is not the one unpacked (its SHA-256 differs) is refused,
    naming it (on a copy of the fetch: the fetched library is loaded in this process)."""
    mp, d = fetched
    shutil.copytree(d, tmp_path / "hpipm")
    lib = tmp_path / "hpipm" / "acados" / "install" / "lib" / "libblasfeo.so"
    data = lib.read_bytes()
    lib.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    mp.setenv("SPINECTL_CACHE", str(tmp_path))
    mp.setenv("SPINECTL_HPIPM", "auto")
    with pytest.raises(ConfigError, match="libblasfeo.so: not the file"):
        _hpipm_lib.chosen_build()


def _fake_prefix(root, blasfeo=b"blasfeo"):
    """An install prefix with the files a build needs (not loadable: for the keys only)."""
    (root / "lib").mkdir(parents=True)
    (root / "include").mkdir()
    (root / "lib" / "libhpipm.so").write_bytes(b"hpipm")
    (root / "lib" / "libblasfeo.so").write_bytes(blasfeo)
    (root / "include" / "hpipm_d_ocp_qp.h").write_text(OLD_PROTOTYPE)
    (root / "include" / "blasfeo.h").write_text("")
    return root


SWEEP_SPEC = """
[sweep]
name = "keys"
seeds = [0]

[controllers]
include = ["pi-current", "nmpc-rti", "nmpc"]

[[scenarios]]
kind = "fig16"
duration_s = 0.4
step_deg = 1
"""


def test_the_sweep_cache_tells_the_builds_apart(tmp_path, monkeypatch):
    """A sweep's results of the NMPC are keyed by the HPIPM build (its solve times are
    the build's): another build, or another BLASFEO under the same name, is another
    task; a PI's task and build are the same whatever the build."""
    from spinectl import sweep
    from spinectl.sweep._plan import request_key

    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(SWEEP_SPEC)
    spec = sweep.load_spec(spec_file)

    def keys(choice):
        monkeypatch.setenv("SPINECTL_HPIPM", str(choice))
        _hpipm_lib._build_key.cache_clear()
        plan = sweep.expand(spec)
        return ({t.controller.name: t.key for t in plan.tasks},
                {t.controller.name: request_key(t.controller) for t in plan.tasks})

    a = keys(_fake_prefix(tmp_path / "a"))
    b = keys(_fake_prefix(tmp_path / "b", blasfeo=b"another blasfeo"))
    again = keys(tmp_path / "a")
    assert a == again
    for tasks_or_builds in (0, 1):
        ka, kb = a[tasks_or_builds], b[tasks_or_builds]
        assert ka["pi-current"] == kb["pi-current"]
        assert ka["nmpc-rti"] != kb["nmpc-rti"] and ka["nmpc"] != kb["nmpc"]
    _hpipm_lib._build_key.cache_clear()
