"""Set-up of a sweep's local worker process. Standard library only: it is the first code
a spawned worker runs, before any of the heavy imports its work needs, so a worker whose
parent is killed leaves at once even while it is still importing."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

#: Seconds between two looks of a worker at its parent process.
PARENT_POLL_S = 0.2


def worker_init(parent_pid: int | None = None, death_signal: bool = False):
    """Initializer of every local worker process.

    Parameters
    ----------
    parent_pid : int, optional
        The sweep's process: the worker leaves as soon as it is gone (SIGKILL included).
    death_signal : bool
        Also ask Linux to kill the worker when its parent thread ends
        (``PR_SET_PDEATHSIG``; only set when the pool is started from the main thread).
    """
    # keep every worker single-threaded: the parallelism is across processes
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(k, "1")
    # Ctrl-C reaches the whole process group: a worker leaves at once and quietly (the
    # parent reports the interruption; finished results are in its cache already)
    signal.signal(signal.SIGINT, lambda *_: os._exit(130))
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if parent_pid is not None:
        watch_parent(parent_pid, death_signal)


def watch_parent(parent_pid: int, death_signal: bool) -> None:
    """Make this process leave when ``parent_pid`` is gone.

    Parameters
    ----------
    parent_pid : int
        The process to outlive by at most :data:`PARENT_POLL_S` seconds.
    death_signal : bool
        Also use the kernel's parent-death signal on Linux (works even while C code
        holds the interpreter). On every OS a daemon thread polls ``os.getppid()``.
    """
    if death_signal and sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # no prctl here: the thread below does it
            pass
    if os.getppid() != parent_pid:  # the parent died before the watch was set
        os._exit(1)

    def watch():
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(PARENT_POLL_S)

    threading.Thread(target=watch, name="spinectl-parent-watch", daemon=True).start()
