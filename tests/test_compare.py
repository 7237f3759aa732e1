"""Controller comparison: sweep specs, cached and resumable execution, local vs Dask, report."""

import base64
import io
import os
import pickle
import re
import subprocess
import sys
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from spinectl import cli, controllers, metrics, report, sweep
from spinectl import flux as fx
from spinectl import scenarios as scn
from spinectl import simulate as sim
from spinectl.controllers import CascadedPI, PIGains
from spinectl.errors import ConfigError, SpinectlError
from spinectl.model import Spine
from spinectl.params import load_params
from spinectl.sweep import _estimate as sweep_estimate
from spinectl.sweep import _worker as sweep_worker

P = load_params()
ROOT = Path(__file__).resolve().parents[1]
DUR, T_STEP, RAMP = 0.8, 0.1, 0.2

SPEC = f"""
[sweep]
name = "test"
seeds = [0]
max_points = 200

[controllers]
include = ["pi-current", "pi-torque", "test_compare:sluggish"]

[[scenarios]]
kind = "fig16"
duration_s = {DUR}
t_step_s = {T_STEP}
vary.step_deg = [1, 3]

[[scenarios]]
kind = "table3"
duration_s = {DUR}
ramp_s = {RAMP}
vary.angle_deg = [0, 2]

[[scenarios]]
kind = "fig16"
step_deg = 1
duration_s = {DUR}
t_step_s = {T_STEP}
perturb = true
controllers = ["pi-current"]

[[perturbations]]
kind = "coil_resistance"
scale = [0.8, 1.2]

[report]
tolerance_deg = 0.1
"""


def sluggish(params, **kw):
    """pi-current with a quarter of its position gains (a deliberately slower controller)."""
    outer, inner = controllers.default_gains(params, "current")
    slow = PIGains(outer.kp / 4, outer.ki / 4)
    return CascadedPI(params, "current", outer=slow, inner=inner, name="sluggish")


class PyP(sim.PyController):
    """A Python-side proportional duty law (stands in for NMPC: stepped every 1 ms)."""

    name = "py-p"
    dt_s = 1e-3

    def __init__(self, params, gain=20.0):
        self.gain = gain
        self.calls = 0

    def reset(self, model, x0, p):
        self.calls = 0

    def step(self, t, meas, ref):
        n = ref.shape[1]
        e = ref[0] - meas[:n]
        self.calls += 1
        u = np.concatenate([np.clip(self.gain * e, 0, 1), np.clip(-self.gain * e, 0, 1)])
        return u, {"iterations": 1 + self.calls % 3, "success": True}


def py_p(params, **kw):
    return PyP(params, **kw)


def broken(params, **kw):
    raise SpinectlError("this controller cannot be built here")


def write_spec(tmp_path, text=SPEC, name="spec.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("compare")
    spec = sweep.load_spec(write_spec(tmp))
    res = sweep.run_sweep(spec, workers=1, cache=tmp / "cache", progress=False,
                          allow_plugins=True)
    rep = report.write(res, tmp / "report")
    return res, rep.path


class _Cells(HTMLParser):
    """The <td> attributes of the summary table."""

    def __init__(self):
        super().__init__()
        self.inside = False
        self.cells = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table" and "summary" in (a.get("class") or "").split():
            self.inside = True
        elif tag == "td" and self.inside:
            self.cells.append(a)

    def handle_endtag(self, tag):
        if tag == "table":
            self.inside = False


def summary_cells(path):
    p = _Cells()
    p.feed((path / "index.html").read_text())
    return p.cells


# ------------------------------------------------------------------ report numbers

def _scenario(name):
    """The test sweep's scenarios, rebuilt here from spinectl.scenarios directly."""
    table = {}
    for s in (1, 3):
        sc = scn.fig16(P.n, step_deg=s, duration_s=DUR, t_step_s=T_STEP)
        table[sc.name] = sc
    for a in (0, 2):
        sc = scn.table3(P.n, angle_deg=a, duration_s=DUR, ramp_s=RAMP)
        table[sc.name] = sc
    return table[name]


def test_report_numbers_equal_the_per_run_metrics(swept):
    res, path = swept
    runs = pd.read_csv(path / "runs.csv")
    met = pd.read_csv(path / "metrics.csv")
    # 3 controllers x 4 scenarios, plus 2 perturbed runs of pi-current (its nominal 1 deg
    # step is shared with the fig16 entry)
    assert len(runs) == 3 * 4 + 2 and (runs["status"] == "ok").all()
    model = Spine(P)
    sens = controllers.default_sensors(P)
    fields = [f for f in met.columns if f.endswith(("_s", "_pct", "_rad", "_A", "_J", "_W"))
              and f not in ("pert_value",)]
    assert {"settling_time_s", "steady_state_error_rad", "steady_power_W"} <= set(fields)
    for _, r in runs.iterrows():
        plant = P if r["perturbation"] == "nominal" else P.with_(
            coil_resistance_ohm=P.electrical.coil_resistance_ohm * r["pert_value"])
        ctrl = sluggish(P) if r["controller"] == "test_compare:sluggish" else controllers.make(
            r["controller"], P)
        direct = sim.run(model, _scenario(r["scenario"]), ctrl, params=plant,
                         sensors=sim.Sensors(sens.encoder_rad, sens.current_noise_A, r["seed"]))
        want = metrics.compute(direct, plant)
        got = met[met["run_id"] == r["run_id"]].sort_values("joint")
        assert len(got) == len(want) == P.n
        np.testing.assert_allclose(got["run_steady_power_W"], metrics.steady_power(direct),
                                   rtol=1e-12)
        for m, (_, g) in zip(want, got.iterrows(), strict=True):
            for f in fields:
                if f == "run_steady_power_W":
                    continue
                np.testing.assert_allclose(g[f], getattr(m, f), rtol=1e-12, atol=0,
                                           equal_nan=True, err_msg=f"{r['run_id']} {f}")
            assert bool(g["chattering"]) == m.chattering
            assert g["stop_contacts"] == m.stop_contacts
    # the summary cells carry the same numbers (the rank metric of the shown joint)
    cells = [c for c in summary_cells(path) if c.get("data-value")]
    assert cells
    nominal = runs[runs["perturbation"] == "nominal"].set_index(["controller", "scenario"])
    for c in cells:
        rid = nominal.loc[(c["data-controller"], c["data-scenario"]), "run_id"]
        rank = nominal.loc[(c["data-controller"], c["data-scenario"]), "rank_by"]
        rows = met[met["run_id"] == rid]
        aj = int(rows["active_joint"].iloc[0])
        assert aj > 0 or rank.startswith("run_")  # all-joint scenarios rank a run-level value
        want = rows[rows["joint"] == aj][rank].iloc[0] if aj > 0 else rows[rank].iloc[0]
        assert float(c["data-value"]) == pytest.approx(want, rel=1e-12)


def test_summary_marks_the_right_best_controller(swept):
    res, path = swept
    runs = pd.read_csv(path / "runs.csv")
    met = pd.read_csv(path / "metrics.csv")
    tol = np.deg2rad(0.1)
    cells = summary_cells(path)
    marked = {}
    for c in cells:
        if c.get("data-best") == "true":
            marked.setdefault(c["data-scenario"], set()).add(c["data-controller"])
    nominal = runs[runs["perturbation"] == "nominal"]
    checked = 0
    for scen, g in nominal.groupby("scenario"):
        cand = {}
        for _, r in g.iterrows():
            rows = met[met["run_id"] == r["run_id"]]
            aj = int(rows["active_joint"].iloc[0])
            shown = rows[rows["joint"] == aj] if aj > 0 else rows
            # a flag on ANY joint, not only the shown one, rules a run out
            if rows[["chattering", "limit_cycle", "growing_envelope"]].astype(bool).any().any():
                continue
            if np.abs(rows["steady_state_error_rad"]).max() > tol:
                continue
            if r["rank_by"] == "settling_time_s" and shown["did_not_settle"].astype(bool).any():
                continue
            v = shown[r["rank_by"]].max() if aj > 0 else shown[r["rank_by"]].iloc[0]
            if np.isfinite(v):
                cand[r["controller"]] = v
        best = ({c for c, v in cand.items() if v <= min(cand.values()) * (1 + 1e-9) + 1e-300}
                if cand else set())
        assert marked.get(scen, set()) == best, scen
        checked += bool(best)
    assert checked >= 1  # the test sweep has scenarios with a winner


def test_best_of_skips_flagged_and_missing_runs():
    ctrl = ["a", "b", "c", "d"]
    values = {("a", "s"): 0.5, ("b", "s"): 0.1, ("c", "s"): 0.3, ("d", "s"): float("nan")}
    flags = {("a", "s"): "", ("b", "s"): "chattering", ("c", "s"): "", ("d", "s"): ""}
    assert report.best_of(values, flags, ctrl, "s") == ["c"]
    flags[("c", "s")] = "off-target"
    assert report.best_of(values, flags, ctrl, "s") == ["a"]
    assert report.best_of(values, {k: "failed" for k in flags}, ctrl, "s") == []
    values[("c", "s")], flags[("c", "s")] = 0.5, ""
    assert report.best_of(values, flags, ctrl, "s") == ["a", "c"]  # a tie marks both


def test_report_is_one_self_contained_page(swept):
    res, path = swept
    html = (path / "index.html").read_text()
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", html)  # no external assets
    assert "<script src" not in html and "<link" not in html
    imgs = re.findall(r'<img[^>]*src="([^"]+)"', html)
    assert len(imgs) >= 5  # 4 scenarios + Table III power (+ sensitivity)
    for src in imgs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (path / "png").exists()  # the figures are stored once: embedded
    for key in ("Table III", "Parameter sensitivity", "Configuration, versions and seeds",
                "casadi"):
        assert key in html
    for ts in (path / "timeseries").glob("*.csv"):
        df = pd.read_csv(ts)
        assert 2 <= len(df) <= 201 and df["t_s"].is_monotonic_increasing
    t3 = pd.read_csv(path / "table3_power.csv", index_col=0)
    assert list(t3.columns.astype(float)) == [0.0, 2.0] and len(t3) == 3


def test_the_report_says_which_coil_model_the_plant_has(swept, tmp_path):
    """The page's header names the plant's coil model: eq 16 on the default spine, the
    flux map (with its source) on a map spine."""
    import dataclasses

    from spinectl.fluxmap import FluxMap
    res, path = swept
    assert "coils: eq 16 (Fröhlich, degree 2)" in (path / "index.html").read_text()
    th, cur = np.linspace(-0.08, 0.08, 9), np.linspace(0.0, 5.0, 6)[1:]
    t, i = np.meshgrid(th, cur, indexing="ij")
    fmap = FluxMap.from_grid(th, cur, fx.flux_linkage(t, i, P.flux), source="a test map")
    other = dataclasses.replace(res, plan=dataclasses.replace(res.plan,
                                                             params=P.with_(flux_map=fmap)))
    html = (report.write(other, tmp_path / "map").path / "index.html").read_text()
    assert "coils: flux map (a test map)" in html


# ------------------------------------------------------------------ keys and caching

def test_task_keys_are_stable_and_depend_on_the_inputs(tmp_path):
    spec = sweep.load_spec(write_spec(tmp_path))
    a, b = sweep.expand(spec), sweep.expand(spec)
    assert [t.key for t in a.tasks] == [t.key for t in b.tasks]
    assert len({t.key for t in a.tasks}) == len(a.tasks)
    t = a.tasks[0]
    import dataclasses
    changed = dataclasses.replace(t, plant=P.with_(coil_resistance_ohm=2.6))
    relabelled = dataclasses.replace(t, labels={"group": "other"})
    assert changed.key != t.key and relabelled.key == t.key
    # a different seed is a different run
    assert dataclasses.replace(t, seed=1).key != t.key


def test_interrupted_sweep_resumes_and_recomputes_only_missing_tasks(tmp_path, monkeypatch):
    text = SPEC.replace('include = ["pi-current", "pi-torque", "test_compare:sluggish"]',
                        'include = ["pi-current", "pi-torque"]')
    spec = sweep.load_spec(write_spec(tmp_path, text))
    total = len(sweep.expand(spec).tasks)
    real = sweep.run_task
    calls = []

    def dies_after(k):
        def run(task, prototype=None):
            if len(calls) == k:
                raise KeyboardInterrupt  # the user stops the sweep
            calls.append(task.key)
            return real(task, prototype)
        return run

    monkeypatch.setattr(sweep_worker, "run_task", dies_after(3))
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(spec, workers=1, cache=tmp_path / "cache", progress=False)
    assert len(calls) == 3
    first = list(calls)
    calls.clear()
    monkeypatch.setattr(sweep_worker, "run_task", dies_after(10**6))
    res = sweep.run_sweep(spec, workers=1, cache=tmp_path / "cache", progress=False)
    assert len(calls) == total - 3 and not set(calls) & set(first)
    assert sorted(res.cached) == sorted(first) and len(res.computed) == total - 3
    # nothing lost: the resumed sweep equals one run from scratch
    calls.clear()
    fresh = sweep.run_sweep(spec, workers=1, cache=tmp_path / "fresh", progress=False)
    assert len(calls) == total
    assert _metrics_by_key(res) == _metrics_by_key(fresh)
    # and a third call computes nothing
    calls.clear()
    again = sweep.run_sweep(spec, workers=1, cache=tmp_path / "cache", progress=False)
    assert calls == [] and len(again.cached) == total


def _metrics_by_key(res):
    return {k: [tuple((f, round(v, 12) if isinstance(v, float) and np.isfinite(v) else str(v))
                      for f, v in sorted(m.items())) for m in r.metrics]
            for k, r in res.results.items()}


@pytest.mark.slow
def test_killed_compare_process_resumes(tmp_path):
    """A `spinectl compare` process killed midway leaves its finished runs in the cache;
    the restart computes only the rest."""
    text = SPEC.replace('include = ["pi-current", "pi-torque", "test_compare:sluggish"]',
                        'include = ["pi-current", "pi-torque"]')
    text = text.replace(f"duration_s = {DUR}", "duration_s = 3.0")
    spec_path = write_spec(tmp_path, text)
    cache = tmp_path / "cache"
    cmd = [sys.executable, "-m", "spinectl.cli", "compare", "--spec", str(spec_path), "--out",
           str(tmp_path / "r"), "--cache", str(cache), "--workers", "1", "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None:
            if len(list(cache.glob("??/*.npz"))) >= 2:
                break
            time.sleep(0.05)
    finally:
        proc.kill()
        proc.wait()
    done = {p.stem for p in cache.glob("??/*.npz")}
    assert len(done) >= 2, proc.stderr.read().decode()[-2000:]
    spec = sweep.load_spec(spec_path)
    total = len(sweep.expand(spec).tasks)
    assert len(done) < total, "the process finished before it was killed"
    res = sweep.run_sweep(spec, workers=1, cache=cache, progress=False)
    assert set(res.cached) == done and len(res.computed) == total - len(done)
    assert not (tmp_path / "r").exists()  # the killed run left no half report


# ------------------------------------------------------------------ local processes, Dask

def _small(tmp_path):
    text = SPEC.replace('include = ["pi-current", "pi-torque", "test_compare:sluggish"]',
                        'include = ["pi-current", "pi-torque"]')
    return sweep.load_spec(write_spec(tmp_path, text))


def test_dask_local_cluster_gives_the_same_metrics(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = _small(tmp_path)
    local = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c1", progress=False)
    # loopback only, one in-process worker thread; connected by address as --scheduler does
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  protocol="tcp://", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        dask = sweep.run_sweep(spec, scheduler=cluster.scheduler_address, cache=tmp_path / "c2",
                               progress=False)
    assert "Dask" in dask.executor
    assert len(dask.computed) == len(local.computed) == len(local.plan.tasks)
    assert _metrics_by_key(dask) == _metrics_by_key(local)


@pytest.mark.slow
def test_local_process_pool_gives_the_same_metrics(tmp_path):
    spec = _small(tmp_path)
    serial = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c1", progress=False)
    pool = sweep.run_sweep(spec, workers=2, cache=tmp_path / "c2", progress=False)
    assert "2 workers" in pool.executor
    assert _metrics_by_key(pool) == _metrics_by_key(serial)
    # the figures drawn by worker processes are the ones drawn here
    a = report.write(serial, tmp_path / "r1", figure_files=True).path
    ex = sweep.ProcessExecutor(2)
    try:
        b = report.write(pool, tmp_path / "r2", executor=ex, figure_files=True).path
    finally:
        ex.close()
    pa, pb = sorted((a / "png").glob("*.png")), sorted((b / "png").glob("*.png"))
    assert [p.name for p in pa] == [p.name for p in pb] and pa
    assert all(x.read_bytes() == y.read_bytes() for x, y in zip(pa, pb, strict=True))
    assert "@@figure" not in (b / "index.html").read_text()


# ------------------------------------------------------------------ CLI

def test_existing_out_is_not_overwritten_without_force(tmp_path, capsys):
    spec = write_spec(tmp_path, SPEC.replace(
        'include = ["pi-current", "pi-torque", "test_compare:sluggish"]',
        'include = ["pi-current"]').replace("vary.step_deg = [1, 3]", "vary.step_deg = [1]"))
    out = tmp_path / "report"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    args = ["compare", "--spec", str(spec), "--out", str(out), "--cache", str(tmp_path / "c"),
            "--workers", "1", "--quiet"]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--force" in err and str(out) in err
    assert (out / "mine.txt").read_text() == "keep me" and not (out / "index.html").exists()
    assert cli.main(args + ["--force"]) == 0
    assert (out / "index.html").exists() and not (out / "mine.txt").exists()


@pytest.mark.parametrize("edit, key", [
    (lambda s: s + "\n[bogus]\nx = 1\n", "bogus"),
    (lambda s: s.replace("vary.step_deg", "vary.stepdeg"), "scenarios[0].vary.stepdeg"),
    (lambda s: s.replace('kind = "table3"', 'kind = "table4"'), "scenarios[1].kind"),
    (lambda s: s.replace("seeds = [0]", 'seeds = "zero"'), "sweep.seeds"),
    (lambda s: s.replace('kind = "coil_resistance"', 'kind = "coil"'), "perturbations[0].kind"),
    (lambda s: s.replace("scale = [0.8, 1.2]", "scale = [0.8, -1.2]"),
     "perturbations[0].scale"),
    (lambda s: s.replace('"pi-torque", ', '"pi-torq", '), "controllers.include"),
    (lambda s: s.replace('controllers = ["pi-current"]', 'controllers = ["pi"]'),
     "scenarios[2].controllers"),
    (lambda s: s.replace("max_points = 200", "max_points = 2"), "sweep.max_points"),
    (lambda s: s.replace("duration_s = 0.8\nt_step_s", "duration = 0.8\nt_step_s", 1),
     "scenarios[0].duration"),
    (lambda s: s.replace("[sweep]", "[sweep\n"), "not valid TOML"),
])
def test_bad_spec_gives_a_one_line_error_naming_the_key(tmp_path, capsys, edit, key):
    spec = write_spec(tmp_path, edit(SPEC))
    code = cli.main(["compare", "--spec", str(spec), "--out", str(tmp_path / "r"), "--cache",
                     str(tmp_path / "c"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert key in err and str(spec) in err
    assert not (tmp_path / "r").exists()


def test_bad_scenario_value_is_reported_with_its_entry(tmp_path):
    spec = write_spec(tmp_path, SPEC.replace("vary.step_deg = [1, 3]\n",
                                             "vary.step_deg = [1, 3]\njoint = 9\n", 1))
    with pytest.raises(ConfigError, match=r"scenarios\[0\] \(fig16\).*joint 9"):
        sweep.expand(sweep.load_spec(spec))


def test_a_controller_that_cannot_be_built_is_skipped_with_a_note(tmp_path):
    text = SPEC.replace('include = ["pi-current", "pi-torque", "test_compare:sluggish"]',
                        'include = ["pi-current", "test_compare:broken"]')
    text = text.replace("vary.angle_deg = [0, 2]", "vary.angle_deg = [2]")
    res = sweep.run_sweep(sweep.load_spec(write_spec(tmp_path, text)), workers=1,
                          cache=tmp_path / "c", progress=False,
                          allow_plugins=True)
    assert res.controllers["test_compare:broken"].error
    assert {r.controller for r in res.results.values()} == {"pi-current"}
    rep = report.write(res, tmp_path / "r")
    html = (rep.path / "index.html").read_text()
    assert "test_compare:broken</b> was skipped" in html
    assert "this controller cannot be built here" in html


def test_solve_time_statistics_of_python_side_controllers(tmp_path):
    text = SPEC.replace('include = ["pi-current", "pi-torque", "test_compare:sluggish"]',
                        'include = ["pi-current", "test_compare:py_p"]')
    text = text.replace("vary.angle_deg = [0, 2]", "vary.angle_deg = [2]")
    res = sweep.run_sweep(sweep.load_spec(write_spec(tmp_path, text)), workers=1,
                          cache=tmp_path / "c", progress=False,
                          allow_plugins=True)
    assert res.controllers["test_compare:py_p"].kind == "python"
    path = report.write(res, tmp_path / "r").path
    st = pd.read_csv(path / "solve_times.csv")
    assert set(st["controller"]) == {"test_compare:py_p"}
    runs = pd.read_csv(path / "runs.csv")
    mine = runs[(runs.controller == "test_compare:py_p") & (runs.perturbation == "nominal")]
    # every run carries its estimate beside its wall time: samples x steady cost per sample
    info = res.controllers["test_compare:py_p"]
    assert info.step_s > 0 and info.warmup_calls == sweep_worker.WARMUP_CALLS
    py = runs[runs.controller == "test_compare:py_p"]
    assert np.allclose(py["estimated_s"], py["duration_s"] / 1e-3 * info.step_s)
    assert (py["wall_s"] > 0).all()
    assert runs.loc[runs.controller == "pi-current", "estimated_s"].isna().all()
    # one statistics row per controller call: duration / 1 ms per run
    assert len(st) == sum(int(round(d / 1e-3)) for d in mine["duration_s"])
    html = (path / "index.html").read_text()
    sec = html[html.index('id="solve"'):html.index('id="controllers"')]
    assert (st["time_s"] == st["wall_s"]).all()  # PyP reports no solve time of its own
    med = f"{np.median(st['wall_s']) * 1e3:.3g}"
    p95 = f"{np.percentile(st['wall_s'], 95) * 1e3:.3g}"
    mean_it = f"{st['iterations'].mean():.3g}"
    for v in (med, p95, mean_it):
        assert f"<td>{v}</td>" in sec, v


def test_run_time_limit_stops_python_side_runs_and_is_not_cached(tmp_path):
    text = SPEC.replace('include = ["pi-current", "pi-torque", "test_compare:sluggish"]',
                        'include = ["pi-current", "test_compare:py_p"]')
    text = text.replace("max_points = 200", "max_points = 200\nrun_time_limit_s = 1e-9")
    spec = sweep.load_spec(write_spec(tmp_path, text))
    res = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False,
                          allow_plugins=True)
    py = [r for r in res.results.values() if r.controller == "test_compare:py_p"]
    pi = [r for r in res.results.values() if r.controller == "pi-current"]
    assert py and all(r.error_kind == "time-limit" and "run_time_limit_s" in r.error for r in py)
    assert pi and not any(r.error for r in pi)  # rolled runs are not limited
    again = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False,
                          allow_plugins=True)
    assert {r.key for r in py} <= set(again.computed)  # a stopped run is never cached
    assert {r.key for r in pi} <= set(again.cached)
    html = (report.write(again, tmp_path / "r").path / "index.html").read_text()
    assert "over the sweep&#39;s run_time_limit_s" in html


def test_python_side_runs_estimated_too_slow_are_not_run_nor_cached(tmp_path):
    text = SPEC.replace('include = ["pi-current", "pi-torque", "test_compare:sluggish"]',
                        'include = ["pi-current", "test_compare:py_p"]')
    text = text.replace("max_points = 200", "max_points = 200\nmax_estimated_run_s = 1e-6")
    spec = sweep.load_spec(write_spec(tmp_path, text))
    res = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False,
                          allow_plugins=True)
    py = [r for r in res.results.values() if r.controller == "test_compare:py_p"]
    assert py and all(r.error_kind == "too-slow" and r.error.startswith(
        "not run (too slow: estimated") for r in py)
    assert not any(r.error for r in res.results.values() if r.controller == "pi-current")
    est = sweep.estimate(spec, cache=tmp_path / "c")  # they will not run again: not counted
    assert (est.runs, est.too_slow, est.seconds) == (0, len(py), 0.0)
    assert f"{len(py)} not run: estimated too slow" in str(est)
    again = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False,
                          allow_plugins=True)
    assert not any(r.key in again.cached for r in py)  # never cached
    path = report.write(again, tmp_path / "r").path
    runs = pd.read_csv(path / "runs.csv")
    assert set(runs.loc[runs.controller == "test_compare:py_p", "status"]) == {"not run"}
    # the estimate that left each run out is recorded with it
    py = runs[runs.controller == "test_compare:py_p"]
    step = again.controllers["test_compare:py_p"].step_s
    assert step > 0 and np.allclose(py["estimated_s"], py["duration_s"] / 1e-3 * step)
    assert all(f"estimated {e:.0f} s" in why for e, why in zip(py["estimated_s"], py["error"],
                                                                strict=True))
    summ = pd.read_csv(path / "summary.csv")
    mine = summ[summ.controller == "test_compare:py_p"]
    assert len(mine) and not mine["best"].any() and set(mine["flag"]) == {"not run"}


def test_default_spec_is_valid_and_covers_the_paper_experiments():
    spec = sweep.load_spec()
    plan = sweep.expand(spec)
    names = {t.scenario.name for t in plan.tasks}
    for s in (1, 2, 3, 4):
        assert any(n.startswith(f"fig16-{s}deg-j5") for n in names)
    for a in (0, 1, 2, 3, 4):
        assert f"table3-{a}deg" in names
    assert all(t.scenario.load_kg == pytest.approx(0.458) for t in plan.tasks
               if t.scenario.name.startswith("table3"))
    kinds = {p.kind for p in spec.perturbations}
    assert kinds == {"coil_resistance", "springs", "flux", "supply_voltage"}
    want = [c for c in controllers.available() if c not in spec.exclude]
    assert [r.name for r in plan.requests] == want
    # the flux perturbation stays inside the model's domain and changes the torque
    flux = [t for t in plan.tasks if t.pert_kind == "flux"]
    assert flux and all(t.plant.flux != P.flux for t in flux)


# ------------------------------------------------------------------ the default comparison
# (run once per session: the conftest fixture default_comparison)

@pytest.fixture(scope="module")
def default_runs(default_comparison):
    """runs.csv of the default comparison's report."""
    assert default_comparison.status == 0, default_comparison.stderr
    return pd.read_csv(default_comparison.out / "runs.csv", keep_default_na=False,
                       na_values=[""])


def _nominal(runs, scenario):
    return runs[(runs.scenario == scenario) & (runs.perturbation == "nominal")]


@pytest.mark.slow
def test_default_compare_reports_every_available_controller(default_comparison, default_runs):
    html = (default_comparison.out / "index.html").read_text()
    for c in controllers.available():
        if c == "open-loop":
            continue
        assert c in set(default_runs["controller"]) or f"{c}</b> was skipped" in html, c


def _left_out_by_the_limits(run, spec) -> bool:
    """A run left out on its estimate, as the spec's limits say: over the run limit, or
    in a group that would pass the controller's limit."""
    why = run["error"]
    return why.startswith("not run (too slow: estimated") and (
        run["estimated_s"] > spec.max_estimated_run_s
        or f"would pass the sweep's {spec.max_estimated_controller_s:g} s" in why)


FIG16 = [f"fig16-{s}deg-j5" for s in (1, 2, 3, 4)]
TABLE3 = [f"table3-{a}deg" for a in (0, 1, 2, 3, 4)]


@pytest.mark.slow
def test_default_compare_runs_every_controller_in_every_step_and_hold(default_runs):
    """Every controller ran every Fig 16 step (1-4 deg) and every Table III hold (0-4 deg)
    to its end; the converged NMPC where the spec asks for it (the steps and the 2 deg
    hold), and there it runs or is left out by the spec's run limit on its estimate."""
    spec = sweep.load_spec()
    assert "converged NMPC is not asked for the other Table III holds" in spec.text
    for c in default_runs["controller"].unique():
        for sc in FIG16 + TABLE3:
            mine = _nominal(default_runs, sc)
            mine = mine[mine.controller == c]
            if c == "nmpc" and sc != "table3-2deg" and sc in TABLE3:
                assert mine.empty, (c, sc)  # not asked (the spec says why)
                continue
            assert len(mine) == 1, (c, sc)
            (st,) = mine["status"]
            if c == "nmpc" and st == "not run":  # a machine slow enough to pass the limits
                assert _left_out_by_the_limits(mine.iloc[0], spec), mine["error"].iloc[0]
                continue
            assert st == "ok", (c, sc, mine["error"].iloc[0])


@pytest.mark.slow
def test_default_compare_runs_the_rti_nmpc_in_every_scenario(default_runs):
    rti = default_runs[default_runs.controller == "nmpc-rti"]
    assert set(rti["status"]) == {"ok"}, rti.loc[rti.status != "ok", "error"].tolist()
    every = {tuple(r) for r in default_runs[["scenario", "perturbation", "pert_value",
                                              "seed"]].astype(str).to_numpy()}
    mine = {tuple(r) for r in rti[["scenario", "perturbation", "pert_value",
                                   "seed"]].astype(str).to_numpy()}
    assert mine == every and len(rti) == len(every)


@pytest.mark.slow
def test_default_compare_records_every_nmpc_estimate_beside_its_time(default_runs):
    spec = sweep.load_spec()
    py = default_runs.controller.isin(["nmpc", "nmpc-rti"])
    nmpc = default_runs[py]
    assert (nmpc["estimated_s"] > 0).all()
    assert (nmpc.loc[nmpc.status == "ok", "wall_s"] > 0).all()
    assert default_runs.loc[~py, "estimated_s"].isna().all()  # rolled: never left out
    left = default_runs[default_runs.status != "ok"]
    assert set(left["status"]) <= {"not run"} and set(left["controller"]) <= {"nmpc"}
    assert all(_left_out_by_the_limits(r, spec) for _, r in left.iterrows())


def test_the_sweep_library_does_not_import_the_report_nor_the_cli():
    """The report reads a sweep, never the reverse; the CLI sits on top of both."""
    code = ("import sys, spinectl.sweep; bad = [m for m in sys.modules if m.startswith("
            "('spinectl.report', 'spinectl.cli'))]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


# ------------------------------------------------------------------ exit status

SMALL = f"""
[sweep]
name = "small"
seeds = [0]
max_points = 200

[controllers]
include = ["pi-current"]

[[scenarios]]
kind = "fig16"
step_deg = 1
duration_s = {DUR}
t_step_s = {T_STEP}
"""


class Exploding(PyP):
    """A Python-side controller whose run fails halfway (its build and timing pass)."""

    name = "exploding"

    def step(self, t, meas, ref):
        if t > DUR / 2:
            raise ValueError(f"the duty law blew up at t = {t:.3g} s")
        return super().step(t, meas, ref)


def exploding(params, **kw):
    return Exploding(params, **kw)


def _compare(tmp_path, spec_text, *extra):
    spec = write_spec(tmp_path, spec_text)
    return cli.main(["compare", "--spec", str(spec), "--out", str(tmp_path / "r"), "--cache",
                     str(tmp_path / "c"), "--workers", "1", "--quiet", *extra])


def test_compare_of_good_runs_exits_0(tmp_path, capsys):
    assert _compare(tmp_path, SMALL) == 0
    assert "failed" not in capsys.readouterr().err
    assert (tmp_path / "r" / "index.html").exists()


@pytest.mark.parametrize("gain", ["[1.0, 2.0]", '"fast"'])
def test_compare_exits_1_when_no_controller_can_be_built(tmp_path, capsys, gain):
    """A per-joint gain list of the wrong length, or a string, as the outer PI gains."""
    text = SMALL + f"\n[controllers.options.pi-current]\nouter = {gain}\n"
    assert _compare(tmp_path, text) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller pi-current could not be built" in err[0], err
    assert "outer gains: expected PIGains" in err[0]
    assert not (tmp_path / "r").exists()  # stopped: no report
    # --keep-going writes the report and still says so
    assert _compare(tmp_path, text, "--keep-going") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert "1 controller could not be built" in err[-1] and "outer gains" in err[-1], err
    assert (tmp_path / "r" / "index.html").exists()


def test_compare_exits_1_when_a_run_fails(tmp_path, capsys):
    text = SMALL.replace('include = ["pi-current"]',
                         'include = ["pi-current", "test_compare:exploding"]')
    assert _compare(tmp_path, text, "--allow-plugins") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "failed: ValueError: the duty law blew up at t = " in err[0], err
    assert not (tmp_path / "r").exists()
    assert _compare(tmp_path, text, "--allow-plugins", "--keep-going") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert "1 of 2 runs failed" in err[-1] and "the duty law blew up" in err[-1], err
    runs = pd.read_csv(tmp_path / "r" / "runs.csv")
    assert dict(zip(runs.controller, runs.status, strict=True)) == {
        "pi-current": "ok", "test_compare:exploding": "failed"}


# ------------------------------------------------------------------ cache format, plugins

class _Trap:
    """Unpickling this creates a file: proves whether a cache entry was unpickled."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (Path(self.path).touch, ())


def _same(a, b):
    """Equal values, NaN equal to NaN."""
    return a == b or (isinstance(a, float) and isinstance(b, float) and np.isnan(a)
                      and np.isnan(b))


def test_cached_results_are_data_files_equal_to_a_fresh_run(tmp_path):
    text = SMALL.replace('include = ["pi-current"]', 'include = ["pi-current", "pi-torque"]')
    spec = sweep.load_spec(write_spec(tmp_path, text))
    fresh = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False)
    hit = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False)
    assert len(hit.cached) == len(fresh.computed) == 2 and not hit.computed
    for k, r in fresh.results.items():
        c = hit.results[k]
        assert len(c.metrics) == len(r.metrics) == P.n
        for m, n in zip(r.metrics, c.metrics, strict=True):
            assert m.keys() == n.keys()
            assert all(_same(m[f], n[f]) and type(m[f]) is type(n[f]) for f in m), m
        pd.testing.assert_frame_equal(c.timeseries, r.timeseries, check_exact=True)
        pd.testing.assert_frame_equal(c.envelope, r.envelope, check_exact=True)
        assert c.timeseries_csv == r.timeseries_csv and c.events == r.events
    files = [p for p in (tmp_path / "c").rglob("*") if p.is_file()]
    assert {p.suffix for p in files} == {".npz", ".json"}
    for p in files:  # plain data: readable without unpickling anything
        if p.suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                assert "header" in z.files
        else:
            assert "prototype" not in p.read_text()


def test_a_sweep_from_the_cache_still_says_what_its_controllers_are(tmp_path):
    """The controllers table reads what each build recorded; a second sweep whose runs
    and builds all come from the cache (no controller built, no prototype) says the
    same: architecture, schedule, gains and their source."""
    from spinectl.report import _findings as fnd

    text = SMALL.replace('include = ["pi-current"]', 'include = ["pi-current", "pi-torque"]')
    spec = sweep.load_spec(write_spec(tmp_path, text))
    fresh = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False)
    hit = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False)
    assert not hit.computed
    for name in ("pi-current", "pi-torque"):
        assert hit.controllers[name].prototype is None
        d = fnd.describe(name, hit.controllers[name])
        assert d == fnd.describe(name, fresh.controllers[name])
        assert d["architecture"].startswith("cascaded: PI position loop, inner")
        assert d["schedule"] == "fixed gains" and "[control] table of" in d["gains"]


def test_tampered_cache_entries_are_misses_never_unpickled(tmp_path):
    text = SMALL.replace("step_deg = 1", "vary.step_deg = [1, 2, 3, 4]")
    spec = sweep.load_spec(write_spec(tmp_path, text))
    first = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False)
    paths = sorted((tmp_path / "c").glob("??/*.npz"))
    assert len(paths) == 4
    trap = tmp_path / "unpickled"
    valid = paths[0].read_bytes()
    paths[0].write_bytes(pickle.dumps(_Trap(trap)))  # a pickle where a result belongs
    paths[1].write_bytes(paths[1].read_bytes()[:200])  # truncated
    paths[2].write_bytes(b"\x00garbage")
    paths[3].write_bytes(valid)  # a valid entry, of another task
    for p in (tmp_path / "c" / "controllers").glob("*.json"):
        p.write_text("{not json")
    # the estimate counts them as the sweep will: none cached, four to run
    est = sweep.estimate(spec, workers=1, cache=tmp_path / "c")
    assert est.cached == 0, est
    again = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False)
    assert not trap.exists()
    assert not again.cached and len(again.computed) == 4
    assert _metrics_by_key(again) == _metrics_by_key(first)


def test_module_class_controllers_need_allow_plugins(tmp_path, capsys):
    text = SMALL.replace('include = ["pi-current"]',
                         'include = ["pi-current", "test_compare:sluggish"]')
    spec = sweep.load_spec(write_spec(tmp_path, text))
    with pytest.raises(ConfigError, match=r"controllers\.include.*test_compare:sluggish.*"
                                          r"`allow_plugins=True`"):
        sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False)
    assert _compare(tmp_path, text) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controllers.include" in err[0] and "--allow-plugins" in err[0]
    assert not (tmp_path / "r").exists()
    assert _compare(tmp_path, text, "--allow-plugins") == 0


# ------------------------------------------------------------------ estimate before starting

class _Terminal(io.StringIO):
    """Typed answers, as from a terminal."""

    def isatty(self):
        return True


def test_estimate_follows_the_runs_to_compute(tmp_path):
    spec = sweep.load_spec(write_spec(tmp_path, SMALL))
    one = sweep.estimate(spec, workers=1, cache=tmp_path / "c")
    assert (one.runs, one.cached, one.untimed) == (1, 0, 1) and one.seconds > 0
    assert sweep.estimate(spec, workers=2, cache=tmp_path / "c").seconds == \
        pytest.approx(one.seconds / 2)
    longer = sweep.load_spec(write_spec(tmp_path, SMALL.replace(f"duration_s = {DUR}",
                                                                "duration_s = 8.0"), "l.toml"))
    assert sweep.estimate(longer, cache=tmp_path / "c").seconds > one.seconds
    sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False)
    done = sweep.estimate(spec, cache=tmp_path / "c")
    assert (done.runs, done.cached, done.seconds) == (0, 1, 0.0)


def test_steady_call_cost_leaves_out_the_warm_up_calls():
    # CPU clock at the start of every call: two slow first samples, then 1 ms each
    starts = np.cumsum([0.0, 0.8, 0.3] + [1e-3] * 5)
    assert sweep.steady_call_cost(starts, warmup=2) == pytest.approx(1e-3)
    assert sweep.steady_call_cost(starts, warmup=0) == pytest.approx(1.105 / 7)
    assert sweep.steady_call_cost([0.0, 0.5, 1.5], warmup=5) == pytest.approx(0.75)  # all
    with pytest.raises(ValueError, match="at least 2 calls"):
        sweep.steady_call_cost([1.0])
    with pytest.raises(ValueError, match="warmup"):
        sweep.steady_call_cost(starts, warmup=-1)


def test_a_python_side_controller_is_timed_after_its_warm_up(tmp_path, monkeypatch):
    """The build-time timing run leaves out the first calls (compilation, first solves):
    on a CPU clock that the controller advances by 1 s in each of its first 3 calls and
    by 2 ms in every later one, the steady cost is 2 ms per sample."""
    clock = [0.0]
    monkeypatch.setattr(sweep_worker.time, "process_time", lambda: clock[0])

    class WarmingUp(PyP):
        def step(self, t, meas, ref):
            clock[0] += 1.0 if self.calls < 3 else 2e-3
            return super().step(t, meas, ref)

    step, timed, warm = sweep_worker._time_steps(Spine(P), WarmingUp(P), P, native=False)
    assert step == pytest.approx(2e-3)
    assert (timed, warm) == (sweep_worker.TIMING_CALLS - sweep_worker.WARMUP_CALLS,
                             sweep_worker.WARMUP_CALLS)
    clock[0] = 0.0
    step, timed, warm = sweep_worker._time_steps(Spine(P), WarmingUp(P), P, native=False,
                                                 calls=4, warmup=0)
    assert step == pytest.approx((3 + 2e-3) / 4) and (timed, warm) == (4, 0)
    # a run's estimate: its controller samples x that steady cost
    info = sweep.ControllerInfo("x", kind="python", dt_s=1e-3, step_s=2e-3)
    task = sweep.expand(sweep.load_spec(write_spec(tmp_path, SMALL))).tasks[0]
    assert sweep_estimate.run_estimate(task, info) == pytest.approx(
        task.scenario.duration_s / 1e-3 * 2e-3)
    assert sweep_estimate.run_estimate(task, sweep.ControllerInfo("x", kind="rolled")) is None


def test_compare_prints_its_estimate_and_asks_before_a_long_sweep(tmp_path, capsys,
                                                                  monkeypatch):
    from spinectl.cli import compare as cmd
    monkeypatch.setattr(cmd, "CONFIRM_S", -1.0)  # every sweep is "long"
    monkeypatch.setattr(sys, "stdin", _Terminal("n\n"))
    assert _compare(tmp_path, SMALL) == 1
    out = capsys.readouterr()
    assert "estimated run time:" in out.out and "start it? [y/N]" in out.out
    assert "not started" in out.err and not (tmp_path / "r").exists()
    monkeypatch.setattr(sys, "stdin", _Terminal("y\n"))
    assert _compare(tmp_path, SMALL) == 0
    assert "start it?" in capsys.readouterr().out and (tmp_path / "r" / "index.html").exists()
    monkeypatch.setattr(sys, "stdin", _Terminal(""))
    assert _compare(tmp_path, SMALL, "--force", "--yes") == 0
    out = capsys.readouterr().out
    assert "estimated run time:" in out and "start it?" not in out
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))  # not a terminal: just the estimate
    assert _compare(tmp_path, SMALL, "--force") == 0
    out = capsys.readouterr().out
    assert "(1 cached)" in out and "start it?" not in out


def test_a_load_scheduled_controller_runs_at_its_scenarios_load(tmp_path):
    """A scheduled controller in a loaded scenario runs with the gains and the envelope of
    that load, in a sweep and in spinectl simulate, exactly as built by hand at that load
    (the sweep's prototype is of the spec's request, the unloaded one: not reused)."""
    from spinectl.params import load_params

    text = """
[sweep]
name = "loaded"
seeds = [0]
[controllers]
include = ["pid-torque-sched"]
[[scenarios]]
kind = "table3"
angle_deg = 2
duration_s = 1.0
"""
    spec = sweep.load_spec(write_spec(tmp_path, text))
    res = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False)
    (r,) = res.results.values()
    par = load_params()
    sc = scn.table3(par.n, angle_deg=2.0, duration_s=1.0)
    model = Spine(par)

    def direct(load):
        run = controllers.run(model, sc, controllers.make("pid-torque-sched", par,
                                                          load_kg=load))
        return [m.held_error_max_rad for m in metrics.compute(run, par)]

    got = [m["held_error_max_rad"] for m in r.metrics]
    assert np.allclose(got, direct(0.458), rtol=1e-9, atol=1e-12)
    assert not np.allclose(got, direct(0.0), rtol=1e-3, atol=1e-9)
    out = tmp_path / "sim"
    assert cli.main(["simulate", "--controller", "pid-torque-sched", "--scenario", "table3",
                     "--angle-deg", "2", "--duration", "1", "--out", str(out)]) == 0
    sim = pd.read_csv(out / "metrics.csv")
    assert np.allclose(sim.held_error_max_rad, direct(0.458), rtol=1e-9, atol=1e-12)


def test_a_long_scenario_label_gives_short_file_names(tmp_path):
    """A 300-character label would make a run's time-series file and its figure names pass
    the file system's 255-byte limit: their stems are cut and end in a hash, and the
    report is written."""
    text = SMALL.replace('kind = "fig16"', f'kind = "fig16"\nlabel = "{"long label " * 30}"')
    spec = sweep.load_spec(write_spec(tmp_path, text))
    res = sweep.run_sweep(spec, workers=1, cache=tmp_path / "c", progress=False)
    rep = report.write(res, tmp_path / "r", figure_files=True)
    names = [p.name for p in rep.path.rglob("*")]
    assert any(n.startswith("pi-current") for n in names), names
    assert max(len(n.encode()) for n in names) <= 120, max(names, key=len)


@pytest.mark.parametrize("seeds", ["[-1]", "[0, 4294967296]"])
def test_a_spec_refuses_seeds_numpy_cannot_take(seeds, tmp_path):
    """Seeds outside 0 .. 2^32 - 1 are a spec error naming the field (not a failed run)."""
    text = SMALL.replace("seeds = [0]", f"seeds = {seeds}")
    with pytest.raises(ConfigError, match=r"field 'sweep\.seeds'.*>= 0"):
        sweep.load_spec(write_spec(tmp_path, text))
