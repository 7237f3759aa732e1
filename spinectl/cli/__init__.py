"""Command line: ``spinectl SUBCOMMAND ...``. Each subcommand parses its arguments,
calls one library function and writes files; errors print as one line (exit 2)."""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import warnings
from contextlib import contextmanager

from ..errors import SpinectlError, as_flags

#: Subcommands added by other modules through ``add_cli(subparsers)``, with the one-line
#: help shown by ``spinectl --help``. A module is imported only when one of its
#: commands runs, so the CLI starts fast.
COMMANDS = {
    "fit": ("spinectl.cli.fit", "fit the flux-linkage coefficients alpha(theta), beta(theta)"
            " to a CSV"),
    "fit-steps": ("spinectl.cli.fit", "coil resistance and flux coefficients from "
                  "blocked-rotor voltage steps"),
    "table": ("spinectl.cli.fit", "torque lookup table at 1 A (eq 20) from torque data or a "
              "flux model"),
    "trim": ("spinectl.cli.linearize", "steady coil currents and duties that hold target joint "
             "angles"),
    "linearize": ("spinectl.cli.linearize", "linear state-space model of the spine at an operating "
                  "point"),
    "gains": ("spinectl.cli.gains", "design PI gain schedules of the cascaded controllers"),
    "design": ("spinectl.cli.design", "Section II sizing: actuator vs geared motors (eq 1-11, "
               "Figs 5-7)"),
    "compare": ("spinectl.cli.compare", "compare controllers over a scenario sweep and write an "
                "HTML report"),
    "export-c": ("spinectl.cli.export", "export a cascaded PI controller to standalone C99"),
    "fea": ("spinectl.cli.fea", "flux-linkage and torque map of one actuator by 2D nonlinear FEA"),
    "hpipm": ("spinectl.cli.hpipm", "the HPIPM/BLASFEO build the NMPC's QP runs on; --fetch "
              "a faster one"),
    "pil": ("spinectl.cli.pil", "run an exported controller on an emulated Cortex-M4F against "
            "the plant (QEMU): flash, RAM, instructions per step"),
}

EPILOG = """\
examples:
  spinectl simulate --scenario fig9 --out fig9.csv       paper Fig 9, constant torques
  spinectl simulate --duty 0.02 --duration 2 --out run/  open loop, 2 % duty on every left coil
  spinectl compare --out report/                         the default controller comparison

Units are SI and radians in files and in the library; options that take degrees
say so in their name (--step-deg).
"""


def _command(argv) -> str | None:
    for a in argv:
        if not a.startswith("-"):
            return a
    return None


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line (and exit status 2)."""

    def error(self, message):
        """Print ``message`` as one line naming the command and exit with status 2.

        Parameters
        ----------
        message : str
            What argparse found wrong.
        """
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def parser(argv=None) -> argparse.ArgumentParser:
    """The argument parser; only the module of the command in ``argv`` is imported
    (``argv=None``: all of them, e.g. for documentation).

    Parameters
    ----------
    argv : list of str, optional
        The arguments (their command selects the module to import).

    Returns
    -------
    argparse.ArgumentParser
    """
    ap = Parser(
        prog="spinectl", epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Model-based control and identification of the bioinspired "
        "reluctance-actuated spine: fit flux models, design PI gains, simulate and compare "
        "controllers offline.")
    ap.add_argument("--verbose", action="store_true",
                    help="show the messages CasADi and the solvers print from C++ (hidden by "
                    "default); may also follow the command")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    importlib.import_module("spinectl.cli.simulate").add_cli(sub)
    wanted = _command(argv) if argv is not None else None
    modules = ({m for m, _ in COMMANDS.values()} if argv is None
               else {COMMANDS[wanted][0]} if wanted in COMMANDS else set())
    for cmd, (module, text) in COMMANDS.items():
        if cmd in sub.choices:
            continue
        if module in modules:
            importlib.import_module(module).add_cli(sub)
        else:
            sub.add_parser(cmd, help=text)  # placeholder: listed in --help, never run
    return ap


def os_error_line(e: OSError) -> str:
    """An operating-system error as one line naming the path and the reason.

    Parameters
    ----------
    e : OSError
        The error (permission denied, read-only file system, a folder where a file
        belongs, no space left, ...).

    Returns
    -------
    str
    """
    where = " -> ".join(str(p) for p in (e.filename, e.filename2) if p is not None)
    reason = e.strerror or str(e) or type(e).__name__
    return f"{where}: {reason.lower()}" if where else reason


@contextmanager
def native_stderr(verbose: bool):
    """Keep the messages C and C++ libraries write to the process's stderr (CasADi's
    warnings, solver banners) out of the terminal unless ``verbose``; Python's own
    stderr (errors, progress bars, warnings) still reaches it.

    Parameters
    ----------
    verbose : bool
        Let the libraries' messages through.
    """
    try:
        fd = sys.__stderr__.fileno() if not verbose else -1
    except (AttributeError, OSError, ValueError):  # no real stderr (embedded, captured)
        fd = -1
    if fd < 0:
        yield
        return
    sys.__stderr__.flush()
    saved = os.dup(fd)
    swap = sys.stderr is sys.__stderr__
    if swap:  # Python's writes keep the terminal
        sys.stderr = os.fdopen(os.dup(saved), "w", buffering=1)
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, fd)
    os.close(null)
    try:
        yield
    finally:
        if swap:
            sys.stderr.flush()
        os.dup2(saved, fd)
        os.close(saved)
        if swap:
            sys.stderr.close()
            sys.stderr = sys.__stderr__


def main(argv=None) -> int:
    """Run ``spinectl`` with the arguments ``argv`` (default: the command line).

    Every command runs under the same guards: its numbers within range and its outputs
    checked against its inputs before any work (:mod:`spinectl.cli._guard`), its outputs
    locked while it runs, and SIGINT, SIGTERM and SIGHUP ending it, its workers and its
    children at once (:mod:`spinectl._signals`).

    Parameters
    ----------
    argv : list of str, optional
        Arguments after the program name.

    Returns
    -------
    int
        Exit status: 0 done, 1 a run failed, 2 bad input or an output that cannot be
        written (one line on stderr naming the file or field), 130 / 143 / 129 stopped by
        SIGINT / SIGTERM / SIGHUP.
    """
    from .. import _signals

    argv = sys.argv[1:] if argv is None else list(argv)
    command = _command(argv) or ""
    try:
        with _signals.stop_on_signals(command):
            return _main(argv)
    except (KeyboardInterrupt, _signals.Stopped):
        return _signals.finish(_signals.signalled() or signal.SIGINT, command)


def _main(argv) -> int:
    from .. import io
    from . import _guard

    verbose = "--verbose" in argv  # before or after the command
    argv = [x for x in argv if x != "--verbose"]
    ap = parser(argv)
    try:
        a = ap.parse_args(argv)
    except SystemExit as e:  # a usage error (one line, status 2); --help exits as usual
        if e.code in (0, None):
            raise
        return int(e.code) if isinstance(e.code, int) else 2
    if not getattr(a, "func", None):
        ap.print_help()
        return 2
    try:
        with warnings.catch_warnings(), native_stderr(verbose), io.session():
            warnings.simplefilter("default")
            _guard.check_numbers(a, ap)
            _guard.check_files(a)
            return int(a.func(a) or 0)
    except SpinectlError as e:
        print(f"spinectl {a.command}: error: {as_flags(str(e))}", file=sys.stderr)
        return int(getattr(e, "exit_status", 2))
    except OSError as e:  # an output folder that is read-only, full, a file, ...
        print(f"spinectl {a.command}: error: {os_error_line(e)}", file=sys.stderr)
        return 2
    except RecursionError:
        print(f"spinectl {a.command}: error: input nested too deeply (a cycle of file "
              "references?)", file=sys.stderr)
        return 2
    except (OverflowError, MemoryError) as e:
        what = "a number out of range" if isinstance(e, OverflowError) else "out of memory"
        print(f"spinectl {a.command}: error: {what} ({e or type(e).__name__}); an input "
              "too large?", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
