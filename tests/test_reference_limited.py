"""A run whose reference governor limited the reference to the certified envelope says so:
in its metrics (``reference_limited``, the per-joint limited fraction, the tracking
metrics against the reference it could reach), in both metrics.csv files and in the
report, where it is marked "limited" and never ranked best."""

from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest

from spinectl import controllers, metrics, report, scenarios, sweep
from spinectl.cascaded import CascadedPI, ReferenceGovernor
from spinectl.model import Spine
from spinectl.params import load_params
from spinectl.report import _findings
from spinectl.simulate import SimResult

STEP_DEG = 2.0
TOL_DEG = 0.05  # how far past the envelope the angle may go (sensor noise, a small overshoot)


@pytest.fixture(scope="module")
def spine():
    par = load_params()
    return par, Spine(par)


def governed_run(spine, envelope_deg: float):
    """A Fig 16-like step of joint 5 to 2 deg, 1.5 s, with a governed CascadedPI."""
    par, model = spine
    sc = scenarios.fig16(par.n, step_deg=STEP_DEG, joint=5, duration_s=1.5)
    gov = ReferenceGovernor((np.deg2rad(envelope_deg),) * par.n, 0.3)
    ctrl = CascadedPI(par, "current", governor=gov)
    return controllers.run(model, sc, ctrl, par)


@pytest.fixture(scope="module")
def limited(spine):
    return governed_run(spine, 1.0)


@pytest.fixture(scope="module")
def unlimited(spine):
    return governed_run(spine, 3.0)


def test_a_step_past_the_envelope_is_limited_and_stays_inside_it(spine, limited):
    par, _ = spine
    ms = metrics.compute(limited, par)
    assert all(m.reference_limited for m in ms)  # the run's flag, on every joint
    assert ms[4].reference_limited_frac > 0.5  # limited from the step (0.2 s) to the end
    assert all(m.reference_limited_frac == 0 for m in ms[:4])
    th5 = limited.data["theta5_rad"].to_numpy()
    assert np.rad2deg(np.abs(th5).max()) <= 1.0 + TOL_DEG
    # the tracking metrics of joint 5 are against the reference it could reach (1 deg)
    assert np.rad2deg(ms[4].step_rad) == pytest.approx(1.0, abs=1e-9)
    shaped = limited.data["ref_shaped5_rad"].to_numpy()
    tail = limited.data["t_s"].to_numpy() >= 0.75 * 1.5
    assert ms[4].steady_state_error_rad == pytest.approx(np.mean((shaped - th5)[tail]))
    # in both metrics.csv tables: `spinectl simulate` (metrics.table) and a sweep's
    tab = metrics.table([limited], par)
    assert tab["reference_limited"].all()
    rows = sweep.compute_metrics(limited, par)
    assert all(r["reference_limited"] is True for r in rows)
    assert rows[4]["reference_limited_frac"] == pytest.approx(ms[4].reference_limited_frac)


def test_the_same_step_inside_a_wider_envelope_is_not_limited(spine, unlimited):
    par, _ = spine
    ms = metrics.compute(unlimited, par)
    assert not any(m.reference_limited for m in ms)
    assert all(m.reference_limited_frac == 0 for m in ms)
    assert np.rad2deg(ms[4].step_rad) == pytest.approx(STEP_DEG)  # the requested step
    assert not metrics.table([unlimited], par)["reference_limited"].any()


# ------------------------------------------------------------------ synthetic runs

DT = 1e-3
DUR = 3.0
T0 = 0.2
STEP = np.deg2rad(STEP_DEG)
ENV = np.deg2rad(1.0)


def series(tau: float, governed_env: float | None = None, n: int = 5) -> pd.DataFrame:
    """A 5-joint run: joint 5 steps to 2 deg at T0 and follows its reachable reference
    (first order, ``tau``); with ``governed_env`` the governor's signals limit it there."""
    t = np.arange(0, DUR, DT)
    target = STEP if governed_env is None else min(STEP, governed_env)
    cols = {"t_s": t}
    for j in range(1, n + 1):
        ref = np.where(t >= T0, STEP, 0.0) if j == n else 0 * t
        th = np.where(t >= T0, target * (1 - np.exp(-(t - T0) / tau)), 0.0) if j == n else 0 * t
        cols[f"theta{j}_rad"] = th
        cols[f"ref{j}_rad"] = ref
        for side in ("left", "right"):
            cols[f"i_{side}{j}_A"] = np.full_like(t, 0.5 if j == n and side == "left" else 0.0)
            cols[f"duty_{side}{j}"] = np.full_like(t, 0.05 if j == n and side == "left" else 0.0)
        cols[f"contact{j}"] = np.zeros(t.size, int)
    if governed_env is not None:
        for j in range(1, n + 1):
            r = cols[f"ref{j}_rad"]
            cols[f"ref_shaped{j}_rad"] = np.clip(r, -governed_env, governed_env)
            cols[f"ref_limited{j}"] = (np.abs(r) > governed_env).astype(float)
    cols["copper_W"] = np.full_like(t, 1.0)
    cols["power_W"] = np.full_like(t, 1.0)
    return pd.DataFrame(cols)


def test_a_controller_without_the_signals_is_not_limited():
    ms = metrics.compute(SimResult(series(0.05), "s", "c", DT, 0.0))
    assert not any(m.reference_limited for m in ms)
    assert all(m.reference_limited_frac == 0 for m in ms)


def metric_rows(outcomes: dict) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(runs, metrics) frames of one fig16 scenario: ``outcomes`` controller -> run."""
    runs, met = [], []
    for k, (c, df) in enumerate(outcomes.items()):
        rid = f"r{k}"
        base = {"run_id": rid, "controller": c, "scenario": "fig16-2deg-j5",
                "perturbation": "nominal", "active_joint": 5, "seed": 0}
        runs.append({**base, "status": "ok", "error": "", "group": "steps",
                     "rank_by": "settling_time_s"})
        for m in sweep.compute_metrics(SimResult(df, "fig16-2deg-j5", c, DT, 0.0), None):
            met.append({**m, **base})
    return pd.DataFrame(runs), pd.DataFrame(met)


def test_a_limited_run_is_marked_and_never_best():
    """The limited controller settles fastest (on its 1 deg), yet the other is best."""
    runs, met = metric_rows({"fast-gov": series(0.05, ENV), "slow": series(0.2)})
    per = report.run_values(met)
    fast = per[per.controller == "fast-gov"].iloc[0]
    assert fast["reference_limited"] and fast["limited"] == (report.LIMITED_WORDS
                                                             + " (joint 5)")
    assert fast["flags"] == ""  # a mark beside the flags, not one of them
    slow = per[per.controller == "slow"].iloc[0]
    assert not slow["reference_limited"] and slow["limited"] == ""
    assert fast["settling_time_s"] < slow["settling_time_s"] / 2
    summ = report.summary(runs, per)
    key = ("fast-gov", "fig16-2deg-j5")
    assert summ.flags[key] == "limited" and key in summ.limited
    assert summ.best["fig16-2deg-j5"] == ["slow"]
    assert bool(summ.frame.set_index("controller").loc["fast-gov", "limited"])
    words = _findings.group_findings("steps", summ, per, runs)
    assert "<b>slow</b> is best" in words
    assert "reference limited to the certified envelope on joint 5" in words


def test_a_limited_run_with_another_flag_keeps_its_limited_mark():
    """Did not settle (the rule that already holds) and limited: both are said."""
    late = series(3.0, ENV)  # far too slow to settle in 3 s
    runs, met = metric_rows({"gov": late, "free": series(0.2)})
    per = report.run_values(met)
    summ = report.summary(runs, per)
    key = ("gov", "fig16-2deg-j5")
    assert summ.flags[key] == "did not settle"  # the other rules are unchanged
    assert summ.limited[key].startswith(report.LIMITED_WORDS)
    words = _findings.group_findings("steps", summ, per, runs)
    assert "did not settle" in words and report.LIMITED_WORDS in words


class _Tags(HTMLParser):
    """The summary cells (their attributes and text) and the controller headers of the
    scenario tables that carry a "limited" tag."""

    def __init__(self):
        super().__init__()
        self.cells, self.cur, self.th, self.limited_rows = [], None, None, []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "td" and "data-controller" in a:
            self.cur = {**a, "text": ""}
            self.cells.append(self.cur)
        elif tag == "th":
            self.th = ""
        elif tag == "span" and "limited" in (a.get("class") or "") and self.th is not None:
            self.limited_rows.append(self.th.strip())

    def handle_data(self, data):
        if self.cur is not None:
            self.cur["text"] += data
        if self.th is not None:
            self.th += data

    def handle_endtag(self, tag):
        if tag == "td":
            self.cur = None
        if tag == "th":
            self.th = None


SPEC = f"""
[sweep]
name = "limited"
[controllers]
include = ["pi-current", "pi-torque"]
[[scenarios]]
group = "steps"
kind = "fig16"
joint = 5
t_step_s = {T0}
duration_s = {DUR}
step_deg = {STEP_DEG}
"""


def test_the_page_marks_a_limited_run(tmp_path):
    p = tmp_path / "spec.toml"
    p.write_text(SPEC)
    plan = sweep.expand(sweep.load_spec(p))
    runs = {"pi-current": series(0.05, ENV), "pi-torque": series(0.2)}
    results, infos = {}, {}
    for t in plan.tasks:
        df = runs[t.controller.name]
        sim = SimResult(df, t.scenario.name, t.controller.name, DT, 0.1, meta=t.scenario.meta)
        results[t.key] = sweep.TaskResult(
            t.key, t.run_id, t.controller.name, t.scenario.name,
            sweep.compute_metrics(sim, t.plant), df.iloc[::10],
            envelope=sweep.envelope(df, 100), samples=len(df), dt_s=DT)
        infos[t.controller.name] = sweep.ControllerInfo(t.controller.name, kind="rolled")
    res = sweep.SweepResult(plan, results, infos, list(results), [], "synthetic", 1.0)
    path = report.write(res, tmp_path / "report").path
    html = (path / "index.html").read_text()
    tags = _Tags()
    tags.feed(html)
    cells = {c["data-controller"]: c for c in tags.cells}
    assert cells["pi-current"]["data-flag"] == "limited"
    assert cells["pi-current"]["data-best"] == "false" and "limited" in cells["pi-current"]["text"]
    assert cells["pi-torque"]["data-best"] == "true"
    assert any(r.startswith("pi-current") for r in tags.limited_rows)  # the scenario table
    assert "reference limited to the certified envelope" in html  # the legend
    met = pd.read_csv(path / "metrics.csv")
    assert set(met.groupby("controller")["reference_limited"].all().items()) == {
        ("pi-current", True), ("pi-torque", False)}
