"""The report's one qualification rule and its first screen, on small synthetic sweeps
(the helpers of test_report_rules: real plans, synthetic closed-loop series turned into
metrics by the code of a real run).

A held joint that still swings, a run that touches a stop, a loaded hold that did not
settle: none is ever "best", every table says why, the steady power of a run that did
not settle is not shown, and the verdict table at the top of the page names only
controllers whose runs qualify."""

import re
from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest
from test_report_rules import DT, DUR, T0, _Cells, fake_sweep, first_order, series

from spinectl import cli, metrics, report
from spinectl.report import _sections

T = np.arange(0, DUR, DT)


def swinging_held(p2p_deg=0.15, period_s=1.0):
    """A held joint swinging slowly about its reference for the whole run: too few
    crossings for a limit cycle, the same amplitude throughout (no growing envelope), far
    below chattering, yet ``p2p_deg`` peak-to-peak in the last second."""
    return np.deg2rad(p2p_deg / 2) * np.sin(2 * np.pi * T / period_s)


def cells_of(path):
    p = _Cells()
    p.feed((path / "index.html").read_text())
    return {(c["data-controller"], c["data-scenario"]): c for c in p.cells}


# ------------------------------------------------------------------ the rule, on steps

@pytest.fixture(scope="module")
def swing(tmp_path_factory):
    """pi-current settles its stepped joint four times faster than pi-torque, but its
    held joint 2 still swings 0.15 deg p2p at the end; pi-current's 1 deg step touches a
    stop once."""
    tmp = tmp_path_factory.mktemp("swing")
    touch = series(first_order(0.05))
    touch.loc[(touch.t_s > 0.4) & (touch.t_s < 0.41), "contact5"] = 1
    out = {("pi-current", 2.0): series(first_order(0.05), held=swinging_held()),
           ("pi-torque", 2.0): series(first_order(0.2)),
           ("nmpc-rti", 2.0): "not run (too slow: estimated 99 s)",
           ("pi-current", 1.0): touch,
           ("pi-torque", 1.0): series(first_order(0.3))}
    res = fake_sweep(tmp, out)
    path = report.write(res, tmp / "r").path
    return res, path


def test_a_held_joint_still_swinging_is_never_best(swing):
    _, path = swing
    per = pd.read_csv(path / "per_run.csv")
    cur = per[(per.controller == "pi-current") & (per.scenario == "fig16-2deg-j5")].iloc[0]
    # no flag of the metrics catches it, and the stepped joint settled fastest ...
    assert cur["flags"] != cur["flags"] or not cur["flags"]  # empty (NaN in the CSV)
    assert not cur["did_not_settle"]
    tor = per[(per.controller == "pi-torque") & (per.scenario == "fig16-2deg-j5")].iloc[0]
    assert cur["settling_time_s"] < tor["settling_time_s"] / 3
    # ... yet the run's own series say joint 2 moves 0.15 deg in the last second
    assert np.rad2deg(cur["hold_p2p_max_rad"]) == pytest.approx(0.15, rel=0.05)
    assert not cur["qualifies"] and not cur["settled"]
    assert "did not settle (joint 2" in cur["why_not"] and "p2p in the last 1 s" in cur["why_not"]
    c = cells_of(path)[("pi-current", "fig16-2deg-j5")]
    assert c["data-best"] == "false" and c["data-flag"] == "did not settle"
    assert "p2p in the last 1 s" in c["text"]  # the reason is in the cell
    assert cells_of(path)[("pi-torque", "fig16-2deg-j5")]["data-best"] == "true"
    summ = pd.read_csv(path / "summary.csv").set_index(["controller", "scenario"])
    assert not summ.loc[("pi-current", "fig16-2deg-j5"), "qualifies"]
    assert "p2p" in summ.loc[("pi-current", "fig16-2deg-j5"), "why_not"]


def test_a_run_that_touches_a_stop_does_not_qualify(swing):
    _, path = swing
    per = pd.read_csv(path / "per_run.csv")
    r = per[(per.controller == "pi-current") & (per.scenario == "fig16-1deg-j5")].iloc[0]
    assert r["stop_contacts"] == 1 and not r["qualifies"]
    assert r["criterion"] == "stop contact" and "stop contact (joint 5: 1×)" in r["why_not"]
    c = cells_of(path)[("pi-current", "fig16-1deg-j5")]
    assert c["data-best"] == "false" and c["data-flag"] == "stop contact"
    assert cells_of(path)[("pi-torque", "fig16-1deg-j5")]["data-best"] == "true"
    runs = pd.read_csv(path / "runs.csv").set_index(["controller", "scenario"])
    assert not runs.loc[("pi-current", "fig16-1deg-j5"), "qualifies"]
    assert "stop contact" in runs.loc[("pi-current", "fig16-1deg-j5"), "why_not"]


def test_a_scenario_meant_to_reach_the_stop_may_touch_it():
    """A joint whose reference is the stop's angle may touch the stop; the other joints
    may not."""
    d = series(first_order(0.05))
    d.loc[d.t_s > 1.0, "contact5"] = 1
    rows = pd.DataFrame(metrics.table([d.pipe(lambda x: _sim(x))]))
    env = d
    stop = float(np.deg2rad(2.0))  # here the 2 deg step is "the stop"
    got = report.judge_run(rows, env, DUR, stop_rad=stop)
    assert got["qualifies"], got["why_not"]
    got = report.judge_run(rows, env, DUR, stop_rad=float(np.deg2rad(4.5)))
    assert not got["qualifies"] and got["criterion"] == "stop contact"


def _sim(df):
    from spinectl.simulate import SimResult
    return SimResult(df, "s", "c", DT, 0.0)


def test_cells_say_why_a_value_is_missing():
    """One meaning per symbol: "did not settle", "not settled" (a steady value held
    back), "undefined" (no value); never the dash of "not asked"."""
    row = {"settling_time_s": np.nan, "did_not_settle": True, "settled": False,
           "steady_power_W": 1.2, "steady_state_error_rad": 1e-4, "overshoot_pct": np.nan,
           "rise_time_s": 0.1}
    assert _sections.value_text("settling_time_s", row) == "did not settle"
    assert _sections.value_text("steady_power_W", row) == "not settled"
    assert _sections.value_text("steady_state_error_rad", row) == "not settled"
    assert _sections.value_text("overshoot_pct", row) == "undefined"
    row["settled"] = True
    assert _sections.value_text("steady_power_W", row) == "1.2"


# ------------------------------------------------------------------ loaded holds

HOLDS = """
[sweep]
name = "holds"
[controllers]
include = ["pi-current", "pi-torque"]
[[scenarios]]
group = "holds"
kind = "table3"
duration_s = 4.0
angle_deg = 2
"""


def hold(tau=0.1, swing_deg=0.0, angle_deg=2.0):
    """Every joint to ``angle_deg`` at T0 (a first-order response), the held joints
    swinging ``swing_deg`` peak-to-peak about it; 2 W at the end."""
    a = np.deg2rad(angle_deg)
    ref = np.where(T >= T0, a, 0.0)
    th = np.where(T >= T0, a * (1 - np.exp(-(T - T0) / tau)), 0.0)
    cols = {"t_s": T}
    for j in range(1, 6):
        cols[f"theta{j}_rad"] = th + (swinging_held(swing_deg) if j < 5 else 0.0)
        cols[f"ref{j}_rad"] = ref
        for side in ("left", "right"):
            cols[f"i_{side}{j}_A"] = np.full_like(T, 0.5 if side == "left" else 0.0)
            cols[f"duty_{side}{j}"] = np.full_like(T, 0.05 if side == "left" else 0.0)
        cols[f"contact{j}"] = np.zeros(T.size, int)
    cols["copper_W"] = np.full_like(T, 2.0)
    cols["power_W"] = np.full_like(T, 2.0)
    return pd.DataFrame(cols)


def test_a_hold_that_did_not_settle_has_no_steady_power_and_is_never_best(tmp_path):
    out = {("pi-current", 2.0): hold(swing_deg=0.15), ("pi-torque", 2.0): hold()}
    # the swinging controller also draws less power: the old rule made it best
    out[("pi-current", 2.0)]["power_W"] = 1.0
    res = fake_sweep(tmp_path, out, spec_text=HOLDS)
    path = report.write(res, tmp_path / "r").path
    html = (path / "index.html").read_text()
    c = cells_of(path)
    assert c[("pi-current", "table3-2deg")]["data-best"] == "false"
    assert c[("pi-torque", "table3-2deg")]["data-best"] == "true"
    assert "did not settle" in c[("pi-current", "table3-2deg")]["text"]
    assert c[("pi-current", "table3-2deg")]["data-value"] == ""  # not a steady figure
    summ = pd.read_csv(path / "summary.csv").set_index("controller")
    assert np.isnan(summ.loc["pi-current", "value"]) and summ.loc["pi-torque", "value"] == 2.0
    # the Table III table: "not settled" with the reason, never the number
    start = html.index('id="table3-table"')
    t3 = html[start:html.index("</table>", start)]
    row = t3[t3.index(">pi-current<"):]
    row = row[:row.index("</tr>")]
    assert "not settled" in row and "p2p in the last 1 s" in row and ">1<" not in row
    # the first screen names the one that qualifies for holding
    first = html[html.index('id="verdict"'):html.index("</table>", html.index('id="verdict"'))]
    assert re.search(r"Holding under load.*?<b>pi-torque</b>", first, re.S)


# ------------------------------------------------------------------ the first screen

class _Ids(HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids, self.order, self.tables, self.heads = set(), [], 0, 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
            self.order.append(a["id"])
        self.tables += tag == "table"
        self.heads += tag == "thead"


def test_the_verdict_comes_first_and_every_caveat_links_to_its_evidence(swing):
    _, path = swing
    html = (path / "index.html").read_text()
    p = _Ids()
    p.feed(html)
    assert p.order.index("verdict") < p.order.index("summary") < p.order.index("rule")
    assert p.tables == p.heads  # every table has a header row group (print repeats it)
    first = html[html.index('id="verdict"'):html.index("</table>", html.index('id="verdict"'))]
    # tracking: pi-torque, the only controller that qualifies in both steps
    assert re.search(r"Tracking steps.*?<b>pi-torque</b>", first, re.S)
    assert "qualifies in 2 of 2" in first
    cav = html[html.index('id="caveats"'):html.index("</ul>", html.index('id="caveats"'))]
    links = re.findall(r'href="#([^"]+)"', cav)
    assert len(links) >= 3 and all(x in p.ids for x in links), links
    assert "circular" in cav and "mutual coupling" in cav and "eq 16" in cav


def test_one_vocabulary_in_the_summary_line_and_the_page(swing):
    res, path = swing
    runs = pd.read_csv(path / "runs.csv")
    assert set(runs["status"]) == {"ok", "not run"}
    assert {"flagged", "qualifies", "why_not"} <= set(runs.columns)
    rep = report.Report(path, len(runs), 0, 3, 0.1, not_run=1, flagged=0,
                        qualify=int(runs["qualifies"].sum()))
    line = rep.counts()
    ok = len(runs) - 1
    assert line == f"{len(runs)} runs: {ok} ok (2 qualify, 0 flagged), 0 failed, 1 not run"
    html = (path / "index.html").read_text()
    assert f"{len(runs) - 1} ok (2 qualify, 0 flagged), 0 failed, 1 not run" in " ".join(
        html.split())


def test_compare_documents_figure_files(capsys):
    with pytest.raises(SystemExit):
        cli.main(["compare", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--figure-files" in text and "png/" in text
