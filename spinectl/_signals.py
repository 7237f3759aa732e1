"""How every ``spinectl`` command stops on a signal. Standard library only.

SIGINT, SIGTERM and SIGHUP end the command: the first one kills the command's worker
and child processes at once (a process pool then no longer waits for work in
progress), then raises in the main thread (``KeyboardInterrupt`` for SIGINT,
:class:`Terminated` for SIGTERM, :class:`HungUp` for SIGHUP), so that every ``with``
block removes its temporary file or folder on the way out. A second signal during that
clean-up is ignored. Should the clean-up not be done within :data:`GRACE_S` seconds, a
watchdog thread removes the registered temporaries itself and ends the program.

The exit status is 128 + the signal's number: 130 (SIGINT), 143 (SIGTERM), 129
(SIGHUP). A command that keeps finished work where it can resume names it with
:func:`note` (one clause, added to the one-line message).
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

#: Seconds the main thread has to clean up after a signal before the watchdog ends the
#: program (the commands promise to be gone within 2 s).
GRACE_S = 1.3

#: The signals that stop a command, with the exit status and the word of its message.
SIGNALS = {signal.SIGINT: (130, "interrupted"), signal.SIGTERM: (143, "terminated")}
if hasattr(signal, "SIGHUP"):
    SIGNALS[signal.SIGHUP] = (129, "hung up")


class Stopped(BaseException):
    """A signal stopped the command (a BaseException, as KeyboardInterrupt: no
    ``except Exception`` mistakes it for a failure of the work).

    Parameters
    ----------
    signum : int
        The signal.
    """

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class Terminated(Stopped):
    """SIGTERM reached the command."""


class HungUp(Stopped):
    """SIGHUP reached the command (its terminal closed)."""


class _State:
    def __init__(self):
        self.hit: int | None = None
        self.done = threading.Event()
        self.notes: list[str] = []
        self.lock = threading.Lock()
        self.temporaries: dict[Path, None] = {}


_STATE = _State()


def register(path: str | Path) -> Path:
    """Remember a temporary file or folder: removed if the program must end before its
    owner removes it (see :data:`GRACE_S`).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Path
    """
    path = Path(path)
    with _STATE.lock:
        _STATE.temporaries[path] = None
    return path


def forget(path: str | Path) -> None:
    """The temporary ``path`` was removed or renamed onto its output by its owner.

    Parameters
    ----------
    path : str or Path
    """
    with _STATE.lock:
        _STATE.temporaries.pop(Path(path), None)


def remove_temporaries() -> None:
    """Remove every registered temporary that is still there."""
    with _STATE.lock:
        paths = list(_STATE.temporaries)
        _STATE.temporaries.clear()
    for p in paths:
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
        except OSError:
            pass


def note(text: str) -> None:
    """Add ``text`` (what was kept and how to resume) to the message of a stop.

    Parameters
    ----------
    text : str
    """
    _STATE.notes.append(text)


def descendants(pid: int | None = None) -> list[int]:
    """Process ids of the descendants of ``pid`` (default this process), children first
    (Linux ``/proc``; elsewhere none).

    Parameters
    ----------
    pid : int, optional

    Returns
    -------
    list of int
    """
    out, todo = [], [os.getpid() if pid is None else pid]
    while todo:
        p = todo.pop(0)
        for task in Path(f"/proc/{p}/task").glob("*/children"):
            try:
                kids = [int(c) for c in task.read_text().split()]
            except (OSError, ValueError):
                continue
            out += kids
            todo += kids
    return out


def _tracker_pid() -> int | None:
    """The multiprocessing resource tracker of this process, if one runs."""
    rt = sys.modules.get("multiprocessing.resource_tracker")
    tracker = getattr(rt, "_resource_tracker", None) if rt else None
    return getattr(tracker, "_pid", None)


def kill_children(tracker: bool = False) -> list[int]:
    """SIGKILL every descendant of this process (workers, compilers, their children).

    Parameters
    ----------
    tracker : bool
        Also the multiprocessing resource tracker (by default it is left to remove the
        pools' semaphores and leave by itself once this process is gone).

    Returns
    -------
    list of int
        The processes signalled.
    """
    keep = None if tracker else _tracker_pid()
    pids = [p for p in descendants() if p != keep]
    for p in pids:
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass
    return pids


def _reap(pids, timeout_s: float = 0.3) -> None:
    """Collect the exit of the killed children of this process (no zombie left)."""
    end = time.monotonic() + timeout_s
    left = set(pids)
    while left and time.monotonic() < end:
        for p in list(left):
            try:
                done, _ = os.waitpid(p, os.WNOHANG)
            except ChildProcessError:  # not our child, or collected already
                done = p
            if done:
                left.discard(p)
        if left:
            time.sleep(0.01)


def _release_pools() -> None:
    """After the workers are gone: run multiprocessing's exit finalizers (unlink the
    pools' semaphores) and stop its resource tracker, so that it leaves quietly."""
    util = sys.modules.get("multiprocessing.util")
    if util is not None:
        try:
            util._run_finalizers(0)
        except Exception:  # noqa: BLE001 - best effort while the program ends
            pass
    pid = _tracker_pid()
    if pid is None:
        return
    rt = sys.modules["multiprocessing.resource_tracker"]._resource_tracker
    try:
        # /dev/null over our end of its pipe, in one step: the tracker reads the end of
        # the pipe (it unlinks what is left and leaves), and a finalizer that runs late
        # in another thread (a pool's semaphore collected) writes to a file that is
        # still open, never to a closed descriptor
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, rt._fd)
        finally:
            os.close(null)
    except (OSError, TypeError):
        pass
    _reap([pid], 0.5)
    try:
        os.kill(pid, signal.SIGKILL)
    except OSError:
        pass
    _reap([pid], 0.2)
    rt._pid = None


def is_program() -> bool:
    """Whether this process is the ``spinectl`` program (not a library call from Python).

    Returns
    -------
    bool
    """
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    return (spec is not None and spec.name.startswith("spinectl.cli")) or \
        Path(sys.argv[0] if sys.argv else "").name == "spinectl"


def message(signum: int, command: str = "") -> str:
    """The one-line message of a stop by ``signum``, with the notes of :func:`note`.

    Parameters
    ----------
    signum : int
    command : str
        The subcommand (``gains``).

    Returns
    -------
    str
    """
    word = SIGNALS.get(signum, (1, "stopped"))[1]
    name = signal.Signals(signum).name
    head = f"spinectl {command}:" if command else "spinectl:"
    return "; ".join([f"{head} {word} ({name})", *_STATE.notes])


def exit_code(signum: int) -> int:
    """128 + the signal's number (130 SIGINT, 143 SIGTERM, 129 SIGHUP).

    Parameters
    ----------
    signum : int

    Returns
    -------
    int
    """
    return SIGNALS.get(signum, (128 + int(signum), ""))[0]


def finish(signum: int, command: str = "") -> int:
    """End a stopped command: kill what is left of its children, release the process
    pools, remove the temporaries, print the one-line message and, as the program,
    leave at once (the interpreter's teardown of the compiled libraries takes over a
    second). Called from Python, it returns the exit status.

    Parameters
    ----------
    signum : int
    command : str

    Returns
    -------
    int
    """
    _reap(kill_children())
    _release_pools()
    remove_temporaries()
    _STATE.done.set()
    code = exit_code(signum)
    print(message(signum, command), file=sys.stderr)
    if is_program():
        for f in (sys.stdout, sys.stderr):
            try:
                f.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)
    return code


def _watchdog(signum: int, command: str) -> None:
    if _STATE.done.wait(GRACE_S):
        return
    kill_children(tracker=True)
    remove_temporaries()
    try:
        sys.stderr.write(message(signum, command) + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    os._exit(exit_code(signum))


def signalled() -> int | None:
    """The signal that stopped the command, or None.

    Returns
    -------
    int or None
    """
    return _STATE.hit


@contextmanager
def stop_on_signals(command: str = ""):
    """Within the block, SIGINT, SIGTERM and SIGHUP stop the command as this module
    describes (in the main thread only; elsewhere the block runs unchanged).

    Parameters
    ----------
    command : str
        The subcommand, for the watchdog's message.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _STATE
    _STATE = _State()

    def handler(signum, frame):
        if _STATE.hit is not None:
            return  # the clean-up of the first signal is under way
        _STATE.hit = signum
        kill_children()  # a process pool's shutdown no longer waits for its work
        if is_program():
            threading.Thread(target=_watchdog, args=(signum, command), daemon=True,
                             name="spinectl-signal-watchdog").start()
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise (Terminated if signum == signal.SIGTERM else HungUp)(signum)

    old = {s: signal.signal(s, handler) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _STATE.done.set()
