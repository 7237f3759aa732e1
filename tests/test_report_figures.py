"""The report's figures drawn from synthetic inputs: every marker inside its axes, the
log-scale trade-off, hollow markers for runs that do not qualify, the runs without a
value shown at the panel's edge, every joint of a scenario where every joint moves, and
the sizes and formats the page embeds."""

import struct

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PathCollection
from matplotlib.lines import Line2D

from spinectl.report import _figqueue
from spinectl.report import _figures as F

CTRLS = ["pi-current", "pi-torque", "nmpc-rti"]
STY = F.styles(CTRLS)
N = 5


def _series(seed: int, joint: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, 400)
    d = {"t_s": t, "power_W": 2 + np.exp(-t) + 0.1 * rng.standard_normal(t.size)}
    for k in range(1, N + 1):
        ref = np.deg2rad(2.0) * (t > 0.2) if joint in (0, k) else np.zeros_like(t)
        d[f"ref{k}_rad"] = ref
        d[f"theta{k}_rad"] = ref * (1 - np.exp(-3 * t) * np.cos(6 * t)) + 1e-3 * k * np.sin(t)
        d[f"i_left{k}_A"] = 0.3 + 0.1 * np.sin(5 * t)
        d[f"i_right{k}_A"] = 0.1 * np.cos(5 * t)
        d[f"duty_left{k}"] = 0.02 + 0.01 * np.sin(5 * t)
        d[f"duty_right{k}"] = 0.01 * np.cos(5 * t)
        d[f"contact{k}"] = np.where((t > 1) & (t < 1.1), 1, 0)
    return pd.DataFrame(d)


def _scenario_args(joint: int = 5):
    series = {c: _series(i, joint) for i, c in enumerate(CTRLS)}
    worst = {"pi-current": 1, "pi-torque": 2, "nmpc-rti": 4}
    return ("fig16-2deg-j5", series, joint, N, STY, worst, np.deg2rad(0.04),
            np.deg2rad(4.5))


def _tradeoff_pts(ys) -> pd.DataFrame:
    rows = []
    for i, c in enumerate(CTRLS):
        for k, tag in enumerate(("1deg", "2deg", "3deg")):
            rows.append({"controller": c, "tag": tag, "copper_energy_J": 2.0 + i + 0.3 * k,
                         "settling_time_s": ys[(3 * i + k) % len(ys)],
                         "qualifies": not (i == 1 and k == 0),
                         "why_not": "did not settle" if i == 1 and k == 0 else "",
                         "flagged": i == 2 and k == 2})
    return pd.DataFrame(rows)


#: Values decades apart (a log scale) and a run without a value (did not settle).
LOG_YS = [0.02, 1.5, 2.8, 0.9, np.nan, 3.2, 0.05, 2.2, 1.1]


def _sensitivity_data() -> pd.DataFrame:
    rows = []
    perts = {"coil resistance": [0.8, 1.2], "flux coefficients": [-1.96, 1.96]}
    for i, c in enumerate(CTRLS):
        rows.append({"controller": c, "perturbation": "nominal", "pert_value": np.nan,
                     "settling_time_s": 2.0 + i, "overshoot_pct": 0.1 * i, "flags": ""})
        for p, vals in perts.items():
            for v in vals:
                unsettled = p == "flux coefficients" and v < 0 and i < 2
                rows.append({"controller": c, "perturbation": p, "pert_value": v,
                             "settling_time_s": np.nan if unsettled else 2.0 + i + 0.1 * v,
                             "overshoot_pct": 0.1 * i + 0.05 * v,
                             "did_not_settle": unsettled, "qualifies": not unsettled,
                             "why_not": "did not settle" if unsettled else "",
                             "flags": "limit cycle (joint 5)" if (i, v) == (2, 1.2) else ""})
    return pd.DataFrame(rows)


SENS_ARGS = ("fig16-2deg-j5", _sensitivity_data(), ["settling_time_s", "overshoot_pct"],
             [("coil resistance", 1.0, "scale [-]"),
              ("flux coefficients", 0.0, "z [standard errors]")], STY)


def _solve_args():
    rng = np.random.default_rng(3)
    st = pd.DataFrame({"controller": np.repeat(["nmpc-rti", "pi-current"], 4000),
                       "time_s": rng.lognormal(np.log(5e-4), 0.5, 8000),
                       "feedback_time_s": rng.lognormal(np.log(2e-4), 0.5, 8000)})
    return st, {"nmpc-rti": 2e-3, "pi-current": 1e-3}, STY


def _power_args():
    tab = pd.DataFrame([[1.0, 1.4, 2.1, np.nan, 4.2], [1.1, 1.5, 2.0, 3.0, 4.0]],
                       index=CTRLS[:2], columns=[0.0, 1.0, 2.0, 3.0, 4.0])
    return tab, [3.9, 4.3, 5.0, 6.0, 7.3], STY


FIGURES = {"plot_scenario": _scenario_args(), "plot_scenario (every joint)": _scenario_args(0),
           "plot_tradeoff": ("Fig 16 steps", _tradeoff_pts(LOG_YS), STY, "copper_energy_J",
                             "settling_time_s"),
           "plot_tradeoff (linear)": ("holds", _tradeoff_pts([1.0, 1.5, 2.0, np.nan]), STY,
                                      "copper_energy_J", "settling_time_s"),
           "plot_sensitivity": SENS_ARGS, "plot_solve_times": _solve_args(),
           "plot_power": _power_args()}


def _draw(name: str):
    return F.DRAW[name.split(" ")[0]](*FIGURES[name])


def _points(ax):
    """(artist, x, y) of every data point of the axes' scatter collections and lines in
    data coordinates (lines such as ``axhline`` are partly in axes coordinates:
    skipped)."""
    for c in ax.collections:
        if isinstance(c, PathCollection) and c.get_offset_transform() == ax.transData:
            xy = np.asarray(c.get_offsets(), dtype=float).reshape(-1, 2)
            yield c, xy[:, 0], xy[:, 1]
    for ln in ax.lines:
        if ln.get_transform() == ax.transData:
            xy = np.asarray(ln.get_xydata(), dtype=float).reshape(-1, 2)
            yield ln, xy[:, 0], xy[:, 1]


def _hollow(c: PathCollection) -> bool:
    fc = c.get_facecolors()
    return len(fc) == 0 or float(np.max(fc[:, 3])) == 0.0


@pytest.mark.parametrize("name", list(FIGURES))
def test_every_marker_of_every_figure_lies_inside_its_axes(name):
    fig = _draw(name)
    fig.canvas.draw()  # limits as drawn
    n = 0
    for ax in fig.axes:
        (x0, x1), (y0, y1) = sorted(ax.get_xlim()), sorted(ax.get_ylim())
        for scale, lo in ((ax.get_xscale(), x0), (ax.get_yscale(), y0)):
            assert scale != "log" or lo > 0, f"{name}: a log axis from {lo}"
        for art, x, y in _points(ax):
            ok = np.isfinite(x) & np.isfinite(y)
            n += int(ok.sum())
            tol = 1e-9 * max(abs(y1 - y0), 1e-300)
            out = ~((x[ok] >= x0) & (x[ok] <= x1) & (y[ok] >= y0 - tol) & (y[ok] <= y1 + tol))
            assert not out.any(), (f"{name}: {art} has {int(out.sum())} points outside "
                                   f"x {x0:g}..{x1:g}, y {y0:g}..{y1:g}: "
                                   f"{np.c_[x[ok][out], y[ok][out]][:3]}")
    assert n >= 9  # the smallest: the trade-off, one marker per run


def test_the_log_scale_tradeoff_spreads_its_markers_over_the_axes():
    """The headline figure: log scale set before the limits (a linear margin below the
    smallest value went below zero, and every marker sat on the top edge)."""
    fig = _draw("plot_tradeoff")
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    lo, hi = ax.get_ylim()
    assert 0 < lo < 0.02 and 3.2 < hi < 100
    ys = np.concatenate([c.get_offsets()[:, 1] for c in ax.collections if len(c.get_offsets())])
    frac = (np.log10(ys) - np.log10(lo)) / (np.log10(hi) - np.log10(lo))
    assert frac.min() < 0.15 and np.ptp(frac) > 0.6  # spread, not on one edge
    labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text()
              and lo <= t.get_position()[1] <= hi]
    assert len(labels) >= 2 and len(set(labels)) == len(labels)


def _marker_at(ax, x: float, y: float | None = None, atol: float = 1e-8) -> list:
    out = []
    for c in ax.collections:
        xy = np.asarray(c.get_offsets(), dtype=float).reshape(-1, 2)
        hit = np.isclose(xy[:, 0], x, atol=atol) & (True if y is None
                                                    else np.isclose(xy[:, 1], y))
        if hit.any():
            out.append((c, xy[hit]))
    return out


def test_tradeoff_markers_are_hollow_when_the_run_does_not_qualify_or_is_flagged():
    fig = _draw("plot_tradeoff (linear)")
    ax = fig.axes[0]
    pts = FIGURES["plot_tradeoff (linear)"][1]
    for _, r in pts.iterrows():
        (c, xy), = _marker_at(ax, r["copper_energy_J"])
        want_hollow = (not r["qualifies"]) or r["flagged"] or not np.isfinite(r["settling_time_s"])
        assert _hollow(c) == want_hollow, r.to_dict()
    # a column absent: qualifies by default, not flagged by default
    bare = pts.drop(columns=["qualifies", "why_not", "flagged"])
    ax = F.draw_tradeoff("holds", bare, STY, "copper_energy_J", "settling_time_s").axes[0]
    for _, r in bare[np.isfinite(bare["settling_time_s"])].iterrows():
        (c, _), = _marker_at(ax, r["copper_energy_J"])
        assert not _hollow(c)


def test_a_run_that_did_not_settle_is_on_the_tradeoffs_dotted_line_above_the_others():
    fig = _draw("plot_tradeoff (linear)")
    ax = fig.axes[0]
    pts = FIGURES["plot_tradeoff (linear)"][1]
    miss = pts[~np.isfinite(pts["settling_time_s"])]
    (edge,) = [ln.get_ydata()[0] for ln in ax.lines if ln.get_linestyle() == ":"]
    assert edge > np.nanmax(pts["settling_time_s"]) and edge < ax.get_ylim()[1]
    for x in miss["copper_energy_J"]:
        (c, xy), = _marker_at(ax, x)
        assert np.isclose(xy[0, 1], edge) and _hollow(c)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert F._EDGE in legend and F._HOLLOW in legend and set(CTRLS) <= set(legend)


def test_a_sensitivity_run_that_did_not_settle_is_shown_at_the_top_edge():
    fig = _draw("plot_sensitivity")
    data = SENS_ARGS[1]
    miss = data[data["did_not_settle"].fillna(False).astype(bool)]
    assert len(miss) == 2
    # the flux block's first panel: settling time; the point at z = -1.96 of each
    # unsettled controller is an open triangle above every value of the panel
    ax = next(a for a in fig.axes if a.get_title() == "flux coefficients")
    (hi,) = {a.get_ylim()[1] for a in [ax]}
    hits = _marker_at(ax, -1.96, atol=0.05 * np.ptp(ax.get_xlim()))  # side by side
    top = [(c, xy) for c, xy in hits if np.all(xy[:, 1] > data["settling_time_s"].max())]
    assert top and sum(len(xy) for _, xy in top) == len(miss)
    assert all(_hollow(c) for c, _ in top) and all(xy[:, 1].max() < hi for _, xy in top)
    xs = np.concatenate([xy[:, 0] for _, xy in top])
    assert np.unique(xs).size == xs.size  # apart, not on top of each other
    assert F._EDGE in [t.get_text() for t in fig.legends[0].get_texts()]
    # a flagged run is hollow
    ax_r = next(a for a in fig.axes if a.get_title() == "coil resistance")
    for c, _ in _marker_at(ax_r, 1.2, 2.0 + 2 + 0.12):
        assert _hollow(c)


def test_every_joint_is_drawn_when_every_joint_moves():
    fig = _draw("plot_scenario (every joint)")
    ax = fig.axes[0]
    per = {c: sum(1 for ln in ax.lines if ln.get_color() == STY[c]["color"]
                  and ln.get_marker() in ("None", None, "")) for c in CTRLS}
    assert per == dict.fromkeys(CTRLS, N), per
    assert "joints 1, 2, 3, 4" in " ".join(t.get_text() for t in ax.texts)
    one = _draw("plot_scenario").axes[0]
    assert sum(1 for ln in one.lines if ln.get_color() == STY["pi-current"]["color"]
               and ln.get_marker() in ("None", None, "")) == 1


def _png_width(data: bytes) -> int:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">I", data[16:20])[0]


@pytest.mark.parametrize("name", ["plot_scenario", "plot_tradeoff", "plot_sensitivity",
                                  "plot_solve_times", "plot_power"])
def test_figures_are_drawn_for_the_width_a_phone_shows_them_at(name):
    """A phone shows a figure about 380 px wide: a PNG of at most twice that, an SVG
    whose text is no smaller than 7 pt at 6.4 in (about 7 px on the phone)."""
    png = F.PLOTS[name](*FIGURES[name])
    assert 500 <= _png_width(png) <= 760
    fig = _draw(name)
    assert fig.get_figwidth() <= 6.5
    fig.canvas.draw()
    sizes = [t.get_fontsize() for t in fig.findobj(lambda a: hasattr(a, "get_fontsize")
                                                   and hasattr(a, "get_text"))
             if t.get_text().strip() and t.get_visible()]
    assert min(sizes) >= 6.5, min(sizes)


def test_svg_figures_and_their_data_uris():
    svg = F.plot_scenario(*FIGURES["plot_scenario"], fmt="svg")
    assert F.mime_type(svg) == "image/svg+xml"
    assert b"<text" in svg  # text as text: sharp and legible at any width
    assert b"<image" in svg  # the long time series as one image, to keep the page small
    assert svg == F.plot_scenario(*FIGURES["plot_scenario"], fmt="svg")  # reproducible
    uri = F.data_uri(svg)
    assert uri.startswith("data:image/svg+xml")
    if ";base64," not in uri:
        assert not set(uri) & set('"&#%\n<>') - {"%"} and "%22" in uri
    png = F.plot_power(*FIGURES["plot_power"])
    assert F.data_uri(png).startswith("data:image/png;base64,iVBOR")
    with pytest.raises(ValueError):
        F.mime_type(b"GIF89a")
    with pytest.raises(ValueError):
        F.save(_draw("plot_power"), "jpg")


def test_queued_figures_take_the_format_in_their_file_name_and_cache(tmp_path):
    figs = _figqueue.Figures("svg")
    img = figs.add("table3_power.png", "plot_power", *FIGURES["plot_power"])
    assert img == {"src": _figqueue.Figures.token("table3_power.svg"),
                   "href": "png/table3_power.svg"}
    got = figs.render(cache=tmp_path)
    assert list(got) == ["table3_power.svg"] and F.mime_type(got["table3_power.svg"]) == \
        "image/svg+xml"
    assert [p.suffix for p in tmp_path.iterdir()] == [".svg"]
    png = _figqueue.Figures()
    png.add("table3_power.png", "plot_power", *FIGURES["plot_power"])
    assert F.mime_type(png.render(cache=tmp_path)["table3_power.png"]) == "image/png"
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".png", ".svg"]
    with pytest.raises(ValueError):
        _figqueue.Figures("gif")


def test_legend_proxies_are_lines_not_data():
    """The marker conventions in a legend are not points of the axes."""
    h, lab = F._proxies(edge=True)
    assert lab == [F._HOLLOW, F._EDGE] and all(isinstance(x, Line2D) for x in h)
    assert all(x.axes is None for x in h)
