"""The comparison report of a sweep: one self-contained HTML page and its data.

:func:`write` turns a :class:`spinectl.sweep.SweepResult` into a folder::

    index.html        one page, no external assets (plots embedded as PNG data URIs;
                      every CSV is linked)
    metrics.csv       one row per run and joint: every metric of spinectl.metrics
    per_run.csv       one row per run: the values the page shows (stepped joint, held
                      joints, flags of every joint) and whether it qualifies (qualifies,
                      why_not, criterion, settled)
    runs.csv          one row per run: controller, scenario, perturbation, seed, status
                      (ok, failed, not run), flagged, qualifies, why_not
    summary.csv       the summary (rank metric per controller x scenario, flag, best,
                      qualifies, why_not)
    table3_power.csv  Table III-style steady input power per controller and angle
    solve_times.csv   per-call times of the Python-side (NMPC) controllers
    timeseries/*.csv  every run's time series, every k-th plant sample
    png/*.png         the plots of the page (150 dpi), only with ``figure_files=True``
                      (``spinectl compare --figure-files``); the page embeds them anyway
    spec.toml         the sweep spec as run

The page is rendered from the Jinja2 template ``spinectl/templates/report.html.j2``.
The numbers on the page are the ones in ``metrics.csv`` (the same per-run dicts).

One vocabulary, the same on the page, in ``runs.csv`` and in ``spinectl compare``'s
summary line: *failed*: the run stopped with an error; *not run*: left out before it
started (e.g. estimated too slow), never compared; *flagged*: it ran to its end but a
joint chatters, has a limit cycle or a growing envelope.

Qualification (:mod:`spinectl.report._qualify`), one rule for every group, rank metric,
table, figure marker and ``summary.csv``: a run qualifies only when it ran to its end,
no joint is flagged, it touched no end stop (unless its reference reaches the stop),
every joint settled (judged from the run's own series: inside the settling band over
the final max(0.5 s, 10 % of the run), at most 0.1 deg peak-to-peak over the last
second, not growing), every joint is on target (steady-state error within
``[report] tolerance_deg``, default :data:`TOLERANCE_DEG`) and no reference governor
limited its reference to the certified envelope. Steady quantities (:data:`STEADY`)
are shown only for runs that settled.

Ranking (:func:`summary`, :func:`best_of`): in every scenario the best controller is
the one with the lowest rank metric (the entry's ``rank_by``, default
:data:`DEFAULT_RANK`; lower is better) among the controllers whose runs qualify.
Controllers that tie are all marked; with several seeds the metric is averaged and a
reason of any seed counts. A controller marked "not run" (e.g. too slow) or that the
spec did not ask for in a scenario is never the best there.
"""

from ._figures import DPI, render_figure, styles
from ._format import display, fmt, label
from ._page import Report, versions, write
from ._qualify import CRITERIA, FLAG_COLS, LIMITED_WORDS, STEADY, judge_run
from ._tables import (
                      DEFAULT_RANK,
                      PAPER_TABLE3_W,
                      RUN_COLS,
                      TOLERANCE_DEG,
                      Summary,
                      best_of,
                      frames,
                      run_values,
                      summary,
                      table3,
)

__all__ = ["CRITERIA", "DEFAULT_RANK", "DPI", "FLAG_COLS", "LIMITED_WORDS", "PAPER_TABLE3_W",
           "RUN_COLS", "STEADY", "TOLERANCE_DEG", "Report", "Summary", "best_of", "display",
           "fmt", "frames", "judge_run", "label", "render_figure", "run_values", "styles",
           "summary", "table3", "versions", "write"]
