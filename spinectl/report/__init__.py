"""The comparison report of a sweep: one self-contained HTML page and its data.

:func:`write` turns a :class:`spinectl.sweep.SweepResult` into a folder::

    index.html        one page, no external assets (plots embedded as PNG data URIs;
                      each links to its file in png/ and every CSV is linked)
    metrics.csv       one row per run and joint: every metric of spinectl.metrics
    per_run.csv       one row per run: the values the page shows (stepped joint, held
                      joints, flags of every joint)
    runs.csv          one row per run: controller, scenario, perturbation, seed, status
                      (ok, failed, not run)
    summary.csv       the summary (rank metric per controller x scenario, flag, best)
    table3_power.csv  Table III-style steady input power per controller and angle
    solve_times.csv   per-call times of the Python-side (NMPC) controllers
    timeseries/*.csv  every run's time series, every k-th plant sample
    png/*.png         the plots of the page (150 dpi)
    spec.toml         the sweep spec as run

The page is rendered from the Jinja2 template ``spinectl/templates/report.html.j2``.
The numbers on the page are the ones in ``metrics.csv`` (the same per-run dicts).

Ranking (:func:`summary`, :func:`best_of`): in every scenario the best controller is
the one with the lowest rank metric (the entry's ``rank_by``, default
:data:`DEFAULT_RANK`; lower is better) among the controllers that ran the scenario
and whose runs finished with no flag on ANY joint (chattering, limit cycle, growing
envelope), settled (when ranked by settling time: a dwell in the band to the end of
the run, see :mod:`spinectl.metrics`) and stayed on target (steady-state error of
every joint within ``[report] tolerance_deg``, default :data:`TOLERANCE_DEG`) and
whose reference was not limited: a run whose reference governor limited a joint's
reference to the certified envelope (``reference_limited`` in ``metrics.csv``; its
tracking metrics are against the limited, shaped reference it could reach) did not
make the requested move, is marked "limited" in the summary and scenario tables and
is never the best.
Controllers that tie are all marked; with several seeds the metric is averaged and a
flag of any seed counts. A controller marked "not run" (e.g. too slow) or that the
spec did not ask for in a scenario is never the best there.
"""

from ._figures import DPI, render_figure, styles
from ._format import display, fmt, label
from ._page import Report, versions, write
from ._tables import (
                      DEFAULT_RANK,
                      FLAG_COLS,
                      LIMITED_WORDS,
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

__all__ = ["DEFAULT_RANK", "DPI", "FLAG_COLS", "LIMITED_WORDS", "PAPER_TABLE3_W", "RUN_COLS",
           "TOLERANCE_DEG", "Report", "Summary", "best_of", "display", "fmt", "frames", "label",
           "render_figure", "run_values", "styles", "summary", "table3", "versions", "write"]
