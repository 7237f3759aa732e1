"""``spinectl compare``: controllers over a scenario sweep, written as an HTML report."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..errors import ConfigError, as_flags

#: An interactive compare estimated longer than this [s] asks before it starts.
CONFIRM_S = 30 * 60

COMPARE_EPILOG = """\
examples:
  spinectl compare --out report/         the shipped default sweep; open report/index.html
  spinectl compare --spec my.toml --out r2/ --workers 2
  spinectl compare --spec my.toml --out r2/ --scheduler tcp://10.0.0.5:8786
                                         the same runs on a Dask cluster

A sweep spec (TOML) lists controllers, [[scenarios]] entries (kind fig16, table3,
tip-torque or csv; lists under 'vary' expand to one run each), [[perturbations]] of
coil resistance, springs, supply voltage and the flux coefficients (within their
confidence intervals) and seeds; see data/compare_default.toml. A controller may
also be any Python class named module:Class in controllers.include: it is imported
(its code runs) only with --allow-plugins. Every run is cached by a hash of its
inputs: an interrupted compare picks up where it stopped (Ctrl-C or SIGTERM stop it
at once: exit 130 / 143, nothing half-written left). Before it starts, compare prints
its estimated run time; run from a terminal, a sweep estimated over 30 min asks for
confirmation first (--yes: do not ask).

The summary line counts the runs in the report's words: ok (ran to its end; of
those, how many qualify and how many are flagged: a joint chatters, has a limit
cycle or a growing envelope), failed (stopped with an error) and not run (left out
before it started, e.g. estimated too slow). The report folder holds index.html
(self-contained: every figure embedded) and its CSVs; --figure-files also writes the
figures to png/.

exit status: 0 every run ok; 1 a run failed or a controller could not be built (how
many, and the first failure's message, on stderr); 2 bad input. By default compare
stops at the first failure and writes no report; --keep-going runs everything, writes
the report with the failures marked, and still exits 1.
"""


def add_cli(subparsers) -> None:
    """Add ``spinectl compare`` to the subcommand parsers ``subparsers``.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The ``spinectl`` command's subparsers.
    """
    p = subparsers.add_parser(
        "compare", help="compare controllers over a scenario sweep and write an HTML report",
        description="Run every controller on every scenario of a sweep spec (with parameter "
        "perturbations and seeds), locally on all cores or on a Dask cluster, and write a "
        "report folder: index.html (self-contained), metrics.csv, time series and plots.",
        epilog=COMPARE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--spec", type=Path, help="sweep spec TOML (default: the shipped "
                   "compare_default.toml: Fig 16 steps, Table III, small perturbations)")
    p.add_argument("--out", type=Path, required=True, help="report folder to write")
    p.add_argument("--scheduler", metavar="ADDR", help="Dask scheduler address "
                   "tcp://HOST:PORT (default: local processes)")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes "
                   "(default: all cores; 1 = in this process)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out folder")
    p.add_argument("--cache", type=Path, metavar="DIR", help="result cache folder (default "
                   "$SPINECTL_CACHE/sweeps or ~/.cache/spinectl/sweeps)")
    p.add_argument("--recompute", action="store_true", help="ignore cached results")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--yes", action="store_true", help="do not ask for confirmation of a "
                   "sweep estimated over 30 min (asked only when run from a terminal)")
    p.add_argument("--allow-plugins", action="store_true", help="allow controllers named "
                   "module:Class in the spec's controllers.include (the module is imported: "
                   "its code runs)")
    p.add_argument("--figure-files", action="store_true", help="also write every figure to "
                   "DIR/png/ (each figure of the page then links to its file); by default the "
                   "figures are only embedded in index.html")
    p.add_argument("--keep-going", action="store_true", help="do not stop at the first "
                   "failed run or controller that cannot be built: run everything and write "
                   "the report (the exit status is still 1 when anything failed)")
    p.set_defaults(func=_compare)  # signals: spinectl.cli.main (spinectl._signals)


def _confirmed(est, yes: bool) -> bool:
    """Print the sweep's estimate; from a terminal, ask before a sweep estimated over
    :data:`CONFIRM_S` (unless ``yes``). Returns whether to start."""
    print(est, flush=True)
    if yes or est.seconds <= CONFIRM_S or not sys.stdin.isatty():
        return True
    try:
        ans = input(f"this sweep is estimated over {CONFIRM_S / 60:.0f} min; start it? "
                    "[y/N] ")
    except EOFError:
        return False
    return ans.strip().lower() in ("y", "yes")


def _compare(a) -> int:
    # the library is imported here, not at the top: ``spinectl --help`` stays fast
    from .. import io, report, sweep

    io.check_writable(a.out, a.force)
    t0 = time.perf_counter()
    spec = sweep.load_spec(a.spec)
    try:
        ex = sweep.make_executor(a.workers, a.scheduler)
    except ConfigError as e:
        raise ConfigError(f"--{e}") from None  # "scheduler: ..." -> "--scheduler: ..."
    try:
        if not _confirmed(sweep.estimate(spec, workers=ex.workers, cache=a.cache,
                                         recompute=a.recompute), a.yes):
            print("spinectl compare: not started", file=sys.stderr)
            ex.close()
            return 1
        try:
            res = sweep.run_sweep(spec, cache=a.cache, progress=not a.quiet,
                                  recompute=a.recompute, executor=ex, keep_going=a.keep_going,
                                  allow_plugins=a.allow_plugins)
        except sweep.SweepFailed as e:
            print(f"spinectl compare: {as_flags(str(e))}; stopped, no report written "
                  "(--keep-going runs the rest and writes it)", file=sys.stderr)
            ex.close(wait=False)
            return 1
        # the local workers, once started, also draw the report's figures
        plots = ex if isinstance(ex, sweep.ProcessExecutor) and res.computed else None
        rep = report.write(res, a.out, force=a.force, executor=plots,
                           figure_files=a.figure_files)
    except BaseException:
        ex.close(wait=False)
        raise
    else:
        ex.close()
    print(f"sweep {res.spec.name}: {len(res.computed)} runs computed, {len(res.cached)} from "
          f"the cache, on {res.executor} in {res.wall_s:.1f} s")
    print(f"{rep.counts()}; {rep.figures} figures")
    print(f"wrote {a.out / 'index.html'} in {time.perf_counter() - t0:.1f} s")
    failed = res.failure_summary()
    if failed:
        print(f"spinectl compare: {failed}", file=sys.stderr)
        return 1
    return 0
