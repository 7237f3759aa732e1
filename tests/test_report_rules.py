"""The report's rules on small synthetic sweeps: what may be "best", what counts as
settled, flags on every joint, "not run" and "undefined", the real-time verdict and the
findings in words.

The sweeps are real plans (:func:`spinectl.sweep.expand` of a spec) whose runs are
synthetic closed-loop time series with known behaviour, turned into metrics by the
same code as a real run (:func:`spinectl.sweep.compute_metrics`)."""

from html.parser import HTMLParser

import matplotlib
import numpy as np
import pandas as pd
import pytest

from spinectl import report, sweep
from spinectl.simulate import SimResult
from spinectl.sweep._run import _too_slow

DT = 1e-3
DUR = 4.0
T0 = 0.2  # the fig16 step time of the spec below [s]
STEP = np.deg2rad(2.0)

SPEC = f"""
[sweep]
name = "synthetic"
[controllers]
include = ["pi-current", "pi-torque", "nmpc-rti"]
[[scenarios]]
group = "steps"
kind = "fig16"
joint = 5
t_step_s = {T0}
duration_s = {DUR}
step_deg = 2
[[scenarios]]
group = "steps"
kind = "fig16"
joint = 5
t_step_s = {T0}
duration_s = {DUR}
step_deg = 1
exclude_controllers = ["nmpc-rti"]
"""


def series(theta5, held=None, n=5, step=STEP):
    """A 5-joint run: joint 5 follows ``theta5`` (its reference steps at T0), joint 2
    ``held`` (reference 0), the others stay at 0; 1 A on the left coil of joint 5."""
    t = np.arange(0, DUR, DT)
    cols = {"t_s": t}
    for j in range(1, n + 1):
        th = theta5 if j == n else (held if (j == 2 and held is not None) else 0 * t)
        ref = np.where(t >= T0, step, 0.0) if j == n else 0 * t
        cols[f"theta{j}_rad"] = th
        cols[f"ref{j}_rad"] = ref
        cols[f"i_left{j}_A"] = np.full_like(t, 1.0 if j == n else 0.0)
        cols[f"i_right{j}_A"] = 0 * t
        cols[f"duty_left{j}"] = np.full_like(t, 0.05 if j == n else 0.0)
        cols[f"duty_right{j}"] = 0 * t
        cols[f"contact{j}"] = np.zeros(t.size, int)
    cols["copper_W"] = np.full_like(t, 2.5)
    cols["power_W"] = np.full_like(t, 2.4)
    return pd.DataFrame(cols)


def first_order(tau, scale=1.0):
    t = np.arange(0, DUR, DT)
    return np.where(t >= T0, scale * STEP * (1 - np.exp(-(t - T0) / tau)), 0.0)


def late_settler():
    """Inside the band early, leaves it at 1 s and enters it again only 0.1 s before the
    end: never dwells the required max(0.5 s, 10 % of 4 s) = 0.5 s."""
    t = np.arange(0, DUR, DT)
    y = first_order(0.05)
    return np.where((t > 1.0) & (t < DUR - 0.1), 0.8 * STEP, y)


def growing():
    t = np.arange(0, DUR, DT)
    return np.deg2rad(0.02) * np.exp(1.2 * t) * np.sin(2 * np.pi * 6 * t)


def fake_sweep(tmp_path, outcomes: dict, stats: dict | None = None, spec_text: str = SPEC):
    """A SweepResult of the spec with synthetic runs. ``outcomes``: (controller, step_deg)
    -> DataFrame (a run), or a string (the run is "not run" with that reason)."""
    p = tmp_path / "spec.toml"
    p.write_text(spec_text)
    spec = sweep.load_spec(p)
    plan = sweep.expand(spec)
    results, infos = {}, {}
    for t in plan.tasks:
        what = outcomes[(t.controller.name, t.scenario.meta["amplitude_deg"])]
        if isinstance(what, str):
            r = sweep.TaskResult(t.key, t.run_id, t.controller.name, t.scenario.name, [], None,
                                 error=what, error_kind="too-slow")
        else:
            sim = SimResult(what, t.scenario.name, t.controller.name, DT, 0.1,
                            meta=t.scenario.meta)
            r = sweep.TaskResult(t.key, t.run_id, t.controller.name, t.scenario.name,
                                 sweep.compute_metrics(sim, t.plant), what.iloc[::10],
                                 envelope=sweep.envelope(what, 200), samples=len(what),
                                 dt_s=DT)
            if stats and t.controller.name in stats:
                r.stats = stats[t.controller.name]
        results[t.key] = r
        infos[t.controller.name] = sweep.ControllerInfo(
            t.controller.name, kind="python" if "nmpc" in t.controller.name else "rolled",
            dt_s=2e-3 if "nmpc" in t.controller.name else 0.0)
    return sweep.SweepResult(plan, results, infos, list(results), [], "synthetic", 1.0)


def fair_outcomes():
    return {("pi-current", 2.0): series(first_order(0.05), held=growing()),  # fastest
            ("pi-torque", 2.0): series(first_order(0.2)),
            ("nmpc-rti", 2.0): "not run (too slow: estimated 99 s)",
            ("pi-current", 1.0): series(late_settler()),
            ("pi-torque", 1.0): series(first_order(0.3))}


class _Cells(HTMLParser):
    def __init__(self):
        super().__init__()
        self.cells, self.inside, self.text = [], False, None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table" and "summary" in (a.get("class") or ""):
            self.inside = True
        elif tag == "td" and self.inside:
            self.cells.append({**a, "text": ""})
            self.text = self.cells[-1]

    def handle_data(self, data):
        if self.text is not None:
            self.text["text"] += data

    def handle_endtag(self, tag):
        if tag == "td":
            self.text = None
        if tag == "table":
            self.inside = False


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rules")
    res = fake_sweep(tmp, fair_outcomes())
    path = report.write(res, tmp / "report").path
    p = _Cells()
    p.feed((path / "index.html").read_text())
    cells = {(c["data-controller"], c["data-scenario"]): c for c in p.cells}
    return res, path, cells


def test_a_held_joint_with_a_growing_envelope_is_flagged_and_loses_best(written):
    _, path, cells = written
    per = pd.read_csv(path / "per_run.csv")
    cur = per[(per.controller == "pi-current") & (per.scenario == "fig16-2deg-j5")].iloc[0]
    assert cur["growing_envelope"] and "growing envelope (joint 2)" in cur["flags"]
    # pi-current settles four times faster on the stepped joint, yet pi-torque is best
    tor = per[(per.controller == "pi-torque") & (per.scenario == "fig16-2deg-j5")].iloc[0]
    assert cur["settling_time_s"] < tor["settling_time_s"] / 3
    assert cells[("pi-current", "fig16-2deg-j5")]["data-best"] == "false"
    assert cells[("pi-current", "fig16-2deg-j5")]["data-flag"] == "flagged"
    assert cells[("pi-torque", "fig16-2deg-j5")]["data-best"] == "true"
    # the held joints' error is reported: joint 2 is the worst one
    assert cur["worst_joint"] == 2
    assert cur["held_error_max_rad"] == pytest.approx(np.abs(growing()[-1000:]).max(), rel=1e-6)


def test_a_controller_that_did_not_run_a_scenario_is_never_best_there(written):
    res, path, cells = written
    c = cells[("nmpc-rti", "fig16-2deg-j5")]
    assert c["data-best"] == "false" and "not run" in c["text"]
    assert "too slow: estimated 99 s" in c.get("title", "")
    runs = pd.read_csv(path / "runs.csv")
    assert set(runs.loc[runs.controller == "nmpc-rti", "status"]) == {"not run"}
    # asked for nowhere in the 1 deg step (excluded by the spec): a dash, not a value
    c = cells[("nmpc-rti", "fig16-1deg-j5")]
    assert c["data-best"] == "false" and c["text"].split(":")[-1].strip() == "—"
    # best_of directly: a controller without a value, or flagged, never wins
    values = {("a", "s"): 1.0, ("b", "s"): 2.0}
    assert report.best_of(values, {("a", "s"): "not run"}, ["a", "b", "c"], "s") == ["b"]
    assert report.best_of(values, {}, ["c"], "s") == []


def test_a_run_settling_only_in_its_last_samples_did_not_settle(written):
    _, path, cells = written
    per = pd.read_csv(path / "per_run.csv")
    late = per[(per.controller == "pi-current") & (per.scenario == "fig16-1deg-j5")].iloc[0]
    assert late["did_not_settle"] and np.isnan(late["settling_time_s"])
    c = cells[("pi-current", "fig16-1deg-j5")]
    assert "did not settle" in c["text"] and c["data-best"] == "false"
    assert cells[("pi-torque", "fig16-1deg-j5")]["data-best"] == "true"
    summ = pd.read_csv(path / "summary.csv")
    row = summ[(summ.controller == "pi-current") & (summ.scenario == "fig16-1deg-j5")].iloc[0]
    assert row["flag"] == "did not settle"


def test_undefined_is_not_did_not_settle(tmp_path):
    # a 0 deg "step": the settling time is undefined (no step), not "did not settle"
    text = SPEC.replace("step_deg = 1\n", "step_deg = 0\n")
    out = fair_outcomes()
    flat = series(0 * first_order(0.1), step=0.0)
    for c in ("pi-current", "pi-torque"):
        out[(c, 0.0)] = flat
    res = fake_sweep(tmp_path, out, spec_text=text)
    path = report.write(res, tmp_path / "r").path
    p = _Cells()
    p.feed((path / "index.html").read_text())
    cells = {(c["data-controller"], c["data-scenario"]): c for c in p.cells}
    c = cells[("pi-torque", "fig16-0deg-j5")]
    assert "undefined" in c["text"] and "did not settle" not in c["text"]
    assert c["data-best"] == "false"


def test_findings_name_the_winner_the_margin_and_why_the_others_lose(written):
    res, path, _ = written
    html = (path / "index.html").read_text()
    start = html.index('class="findings"')
    text = html[start:html.index("</div>", start)]
    assert "<b>pi-torque</b> is best in 2 of 2 scenarios" in text
    assert "growing envelope on joint 2" in text and "not run (too slow: estimated 99 s)" in text
    assert "did not settle" in text
    assert "peak current" in text and "copper energy" in text


def _realtime_section(path):
    html = (path / "index.html").read_text()
    start = html.index('id="realtime-table"')
    return html[start:html.index("</table>", start)]


def test_realtime_verdict_counts_the_calls_over_the_sample_period(tmp_path):
    rng = np.random.default_rng(0)
    k = 2000
    fb = rng.uniform(0.5e-3, 1.5e-3, k)
    prep = np.where(np.arange(k) % 10 == 0, 2.0e-3, 0.4e-3)  # every 10th call over budget
    st = pd.DataFrame({"t_s": np.arange(k) * 2e-3, "wall_s": fb + prep, "feedback_time_s": fb,
                       "prep_time_s": prep, "solve_time_s": fb + prep, "iterations": 3})
    out = fair_outcomes()
    out[("nmpc-rti", 2.0)] = series(first_order(0.1))
    res = fake_sweep(tmp_path, out, stats={"nmpc-rti": st})
    sec = _realtime_section(report.write(res, tmp_path / "r").path)
    over = 100 * np.mean(fb + prep > 2e-3)
    assert 9 < over < 11
    assert f"<td>{over:.3g}</td>" in sec
    assert "does NOT meet the 2 ms budget" in sec
    assert "feedback phase alone" in sec  # feedback p99 < 2 ms
    p99 = np.percentile((fb + prep) * 1e3, 99)
    assert f"<td>{p99:.3g}</td>" in sec and f"p99 {p99:.3g} ms" in sec
    # with the CPU time reported (here: the calls waited for a core), the verdict reads it
    st["cpu_time_s"] = 0.9 * np.minimum(fb + prep, 2e-3)
    res = fake_sweep(tmp_path, out, stats={"nmpc-rti": st})
    sec = _realtime_section(report.write(res, tmp_path / "r2").path)
    assert "meets the 2 ms budget (CPU time): p99 1.8 ms" in sec and "NOT" not in sec
    assert f"<td>{over:.3g}</td>" in sec  # the wall-time share is still shown


@pytest.mark.parametrize("what, words", [
    ("slow call", "1 call over 2× the sample period (max 4.5 ms)"),
    ("fallback", "3 fallback calls"),
    ("not converged", "2 calls not converged (0.1 %)")])
def test_realtime_meets_only_without_slow_fallback_or_failed_calls(tmp_path, what, words):
    """p99 within the sample period is not enough: one call over twice the sample, a
    fallback or a call that did not converge is a miss, said with its numbers."""
    k = 2000
    cpu = np.full(k, 1.0e-3)
    fallback, success = np.zeros(k), np.ones(k, bool)
    if what == "slow call":
        cpu[500] = 4.5e-3
    elif what == "fallback":
        fallback[[10, 20, 30]] = 1
    else:
        success[[5, 6]] = False
    st = pd.DataFrame({"t_s": np.arange(k) * 2e-3, "wall_s": cpu, "solve_time_s": cpu,
                       "cpu_time_s": cpu, "fallback": fallback, "success": success})
    assert np.percentile(cpu, 99) <= 2e-3
    out = fair_outcomes()
    out[("nmpc-rti", 2.0)] = series(first_order(0.1))
    path = report.write(fake_sweep(tmp_path, out, stats={"nmpc-rti": st}), tmp_path / "r").path
    sec = _realtime_section(path)
    assert "does NOT meet the 2 ms budget (CPU time)" in sec and words in sec
    first = (path / "index.html").read_text().split('id="verdict"')[1].split("</table>")[0]
    assert "Real time" in first and "<b>none</b>" in first and words in first


def test_a_failing_verdict_names_the_qp_build_and_its_time_per_iteration(tmp_path):
    """The solve times scale with the QP solver's build: the controllers table names the
    build an NMPC ran on, and a verdict that fails says it with the time per HPIPM
    iteration over the calls (total QP time over total iterations); one that meets does
    not."""
    k = 2000
    its = np.where(np.arange(k) % 100 == 0, 40, 3)
    qp = its * 0.2e-3  # 0.2 ms an iteration
    cpu = 0.5e-3 + qp  # the 40-iteration calls: 8.5 ms, over 2x the sample
    st = pd.DataFrame({"t_s": np.arange(k) * 2e-3, "wall_s": cpu, "solve_time_s": cpu,
                       "cpu_time_s": cpu, "iterations": its, "qp_time_s": qp})
    out = fair_outcomes()
    out[("nmpc-rti", 2.0)] = series(first_order(0.1))
    res = fake_sweep(tmp_path, out, stats={"nmpc-rti": st})
    from spinectl.sweep._describe import describe

    details = {**describe(None), "architecture": "nonlinear MPC", "preview": "no",
               "mpc": {"mode": "rti", "horizon": "20", "dt": "2 ms", "weights": "track 1",
                       "qp_build": "HPIPM (a test build)"}}
    res.controllers["nmpc-rti"].details = details
    path = report.write(res, tmp_path / "r").path
    html = (path / "index.html").read_text()
    table = html[html.index('id="controllers-table"'):]
    assert "QPs: HPIPM (a test build)" in table[:table.index("</table>")]
    sec = _realtime_section(path)
    assert "does NOT meet" in sec
    assert "its QPs: HPIPM (a test build), 0.2 ms an iteration" in sec
    fast = st.assign(cpu_time_s=0.5e-3, solve_time_s=0.5e-3, wall_s=0.5e-3)
    res = fake_sweep(tmp_path, out, stats={"nmpc-rti": fast})
    res.controllers["nmpc-rti"].details = details
    sec = _realtime_section(report.write(res, tmp_path / "r2").path)
    assert "meets the 2 ms budget" in sec and "an iteration" not in sec


def test_writing_a_report_leaves_the_matplotlib_backend_alone(tmp_path):
    before = matplotlib.get_backend()
    matplotlib.use("svg")
    try:
        report.write(fake_sweep(tmp_path, fair_outcomes()), tmp_path / "r")
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(before)


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.hrefs = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "a" and a.get("href") and not a["href"].startswith("#"):
            self.hrefs.append(a["href"])


def test_every_file_the_page_names_is_linked_and_exists(written, tmp_path):
    _, path, _ = written
    html = (path / "index.html").read_text()
    p = _Links()
    p.feed(html)
    assert any(h.endswith(".csv") for h in p.hrefs)
    for h in p.hrefs:
        assert (path / h).is_file(), h
    for f in ("metrics.csv", "runs.csv", "summary.csv"):
        assert f'href="{f}"' in html
    # the figures are embedded once: no png/ folder, no link to one, unless asked
    assert not (path / "png").exists() and not any("png/" in h for h in p.hrefs)
    assert html.count("data:image/") >= 2
    res = fake_sweep(tmp_path, fair_outcomes())
    both = report.write(res, tmp_path / "files", figure_files=True).path
    p = _Links()
    p.feed((both / "index.html").read_text())
    pngs = [h for h in p.hrefs if h.startswith("png/")]
    assert pngs and all((both / h).is_file() for h in pngs)
    assert len(list((both / "png").iterdir())) == (both / "index.html").read_text().count(
        "data:image/")


def test_too_slow_runs_and_groups_are_marked_not_run(tmp_path):
    text = """
[sweep]
max_estimated_run_s = 10
max_estimated_controller_s = 10
[controllers]
include = ["pi-current"]
[[scenarios]]
group = "a"
kind = "fig16"
duration_s = 3.0
vary.step_deg = [1, 2]
[[scenarios]]
group = "b"
kind = "table3"
duration_s = 12.0
[[scenarios]]
group = "c"
kind = "fig16"
duration_s = 5.0
step_deg = 3
"""
    p = tmp_path / "s.toml"
    p.write_text(text)
    spec = sweep.load_spec(p)
    tasks = sweep.expand(spec).tasks
    info = sweep.ControllerInfo("x", kind="python", dt_s=1e-3, step_s=1e-3)  # est = duration
    slow = _too_slow(spec, tasks, info)
    by = {t.scenario.name: slow.get(t.key, "") for t in tasks}
    assert by["fig16-1deg-j5"] == by["fig16-2deg-j5"] == ""  # group a: 6 s, fits in 10 s
    assert by["table3-2deg"] == "not run (too slow: estimated 12 s)"  # over 10 s per run
    assert by["fig16-3deg-j5"].startswith("not run (too slow: estimated 5 s; this group")
    # rolled controllers are never left out
    assert not _too_slow(spec, tasks, sweep.ControllerInfo("x", kind="rolled"))


def test_a_sweep_result_hands_over_its_tables(tmp_path):
    res = fake_sweep(tmp_path, fair_outcomes())
    fr = res.to_frames()
    n = res.params.n
    assert len(fr.runs) == len(res.plan.tasks) and fr.runs["run_id"].is_unique
    status = dict(zip(fr.runs["controller"] + "/" + fr.runs["scenario"], fr.runs["status"],
                      strict=True))
    assert status["nmpc-rti/fig16-2deg-j5"] == "not run"
    assert status["pi-torque/fig16-1deg-j5"] == "ok"
    per_run = fr.metrics.groupby("run_id").size()
    ok = fr.runs.loc[fr.runs["status"] == "ok", "run_id"]
    assert set(per_run.index) == set(ok) and (per_run == n).all()
    assert list(fr.metrics.columns[:len(sweep.RUN_COLS)]) == list(sweep.RUN_COLS)
    sc = fr.scenarios.set_index("scenario")
    assert set(sc.index) == set(fr.runs["scenario"])
    assert sc.loc["fig16-2deg-j5", "amplitude_deg"] == 2.0
    assert sc.loc["fig16-1deg-j5", "duration_s"] == DUR
    # the entry's rank metric ("" when it names none) is resolved by the report's rules
    assert set(fr.runs["rank_by"]) == {""}
    assert set(report.frames(res).runs["rank_by"]) == {report.DEFAULT_RANK[""]}


def test_a_figure_key_depends_on_the_values_not_on_how_a_table_sits_in_memory():
    """A table read back from the sweep's cache and the same table just computed lay out
    their blocks apart; their figures are the same figure (drawn once), and a changed
    value is another figure."""
    import numpy as np
    import pandas as pd

    from spinectl.report._figqueue import _job_key

    t = np.linspace(0, 1, 50)
    a = pd.DataFrame({"t_s": t, "theta1_rad": np.sin(t), "flag": ["x"] * 50})
    b = pd.concat([a[["t_s"]], a[["theta1_rad"]].copy(), a[["flag"]]], axis=1)
    assert a._mgr.nblocks != b._mgr.nblocks  # laid out apart
    assert _job_key(("trace", (a, 0.5, "j1"))) == _job_key(("trace", (b, 0.5, "j1")))
    c = b.copy()
    c.loc[10, "theta1_rad"] += 1e-12
    assert _job_key(("trace", (c, 0.5, "j1"))) != _job_key(("trace", (a, 0.5, "j1")))


def test_a_verdict_pick_that_is_not_real_time_says_so(tmp_path):
    """The tracking verdict names the best qualifying controller; where that one is a
    Python-side controller over its sample budget, its caveat says it is not real time,
    with its p99."""
    k = 2000
    slow = np.full(k, 4e-3)
    st = pd.DataFrame({"t_s": np.arange(k) * 2e-3, "wall_s": slow, "solve_time_s": slow,
                       "cpu_time_s": slow, "fallback": np.zeros(k), "success": np.ones(k, bool)})
    out = fair_outcomes()
    out[("nmpc-rti", 2.0)] = series(first_order(0.02))  # the only run that qualifies
    out[("pi-torque", 1.0)] = out[("pi-torque", 2.0)] = series(late_settler())
    path = report.write(fake_sweep(tmp_path, out, stats={"nmpc-rti": st}), tmp_path / "r").path
    first = (path / "index.html").read_text().split('id="verdict"')[1].split("</table>")[0]
    track = first.split("Tracking steps")[1].split("</tr>")[0]
    assert "<b>nmpc-rti</b>" in track, track
    assert "not real time here (p99 4 ms of a 2 ms sample)" in track, track
