"""Executors of a sweep: in this process, local ``spawn``-ed worker processes or a
Dask distributed cluster (the ``dask`` extra), behind one small interface."""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
import pickle
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager

from .._signals import descendants
from .._watch import worker_init
from ..errors import ConfigError
from ._plan import ControllerRequest, Task, request_key


class _Executor:
    """Interface: :meth:`submit` work, iterate :meth:`completed` for ``(fn, item, result,
    exception)`` as it finishes (work submitted while iterating is included); :meth:`map`
    is both at once."""

    workers = 1
    description = ""

    def map(self, fn, items):
        """Submit every item and iterate over the outcomes as they finish.

        Parameters
        ----------
        fn : callable
            A module-level function (picklable), called as ``fn(item)``.
        items : iterable

        Yields
        ------
        tuple
            ``(item, result, exception)``.
        """
        for it in items:
            self.submit(fn, it)
        for _, it, r, exc in self.completed():
            yield it, r, exc

    def close(self, wait: bool = True):
        """Stop the executor (cancel the work not started).

        Parameters
        ----------
        wait : bool
            Wait for the work in progress (False: leave at once).
        """
        pass


class SerialExecutor(_Executor):
    """Runs everything in this process, in submission order."""

    description = "in-process (1 worker)"

    def __init__(self):
        self._queue: list = []

    def submit(self, fn, item, priority: float = 0.0):
        """Hand over one piece of work.

        Parameters
        ----------
        fn : callable
            A module-level function (picklable), called as ``fn(item)``.
        item : object
            Its argument.
        priority : float
            Higher runs first where the executor orders its queue (Dask).
        """
        self._queue.append((fn, item))

    def pending(self) -> int:
        """Work submitted and not yet handed back by :meth:`completed`.

        Returns
        -------
        int
        """
        return len(self._queue)

    def completed(self):
        """The submitted work as it finishes (work submitted while iterating included).

        Yields
        ------
        tuple
            ``(fn, item, result, exception)``: ``result`` is None when ``exception`` is set.
        """
        while self._queue:
            fn, item = self._queue.pop(0)
            try:
                r = fn(item)
            except Exception as e:  # noqa: BLE001 - handed to the caller
                yield fn, item, None, e
            else:
                yield fn, item, r, None


def _terminate(procs, grace_s: float = 0.5) -> None:
    """Stop worker processes now: SIGTERM to them and SIGKILL to their own children
    (e.g. a C compiler), then SIGKILL to any worker still there after ``grace_s``."""
    procs = [p for p in procs if p.is_alive()]
    kids = [k for p in procs for k in descendants(p.pid)]
    for p in procs:
        p.terminate()
    for k in kids:
        try:
            os.kill(k, signal.SIGKILL)
        except OSError:
            pass
    end = time.monotonic() + grace_s
    for p in procs:
        p.join(max(0.0, end - time.monotonic()))
    for p in procs:
        if p.is_alive():
            p.kill()
            p.join(1.0)


class ProcessExecutor(_Executor):
    """A local pool of ``spawn``-ed worker processes (works the same on every OS).

    A worker that dies (killed, out of memory) breaks the pool: the pool is started
    again and the unfinished work is submitted again, up to ``retries`` times.

    Parameters
    ----------
    workers : int
        Worker processes.
    retries : int
        Restarts of a broken pool.
    """

    def __init__(self, workers: int, retries: int = 2):
        self.workers = workers
        self.retries = retries
        self.restarts = 0
        self.description = f"local processes ({workers} workers)"
        self._pending: dict = {}
        self.pool = self._start()

    def _start(self):
        with _single_thread_env():
            main = threading.current_thread() is threading.main_thread()
            return ProcessPoolExecutor(max_workers=self.workers,
                                       mp_context=mp.get_context("spawn"),
                                       initializer=worker_init,
                                       initargs=(os.getpid(), main))

    def submit(self, fn, item, priority: float = 0.0):
        """Hand over one piece of work.

        Parameters
        ----------
        fn : callable
            A module-level function (picklable), called as ``fn(item)``.
        item : object
            Its argument.
        priority : float
            Higher runs first where the executor orders its queue (Dask).
        """
        self._pending[self.pool.submit(fn, item)] = (fn, item)

    def pending(self) -> int:
        """Work submitted and not yet handed back by :meth:`completed`.

        Returns
        -------
        int
        """
        return len(self._pending)

    def completed(self):
        """The submitted work as it finishes (work submitted while iterating included).

        Yields
        ------
        tuple
            ``(fn, item, result, exception)``: ``result`` is None when ``exception`` is set.
        """
        while self._pending:
            done, _ = wait(list(self._pending), return_when=FIRST_COMPLETED)
            broken = []
            for f in done:
                fn, item = self._pending.pop(f)
                exc = f.exception()
                if isinstance(exc, BrokenProcessPool):
                    broken.append((fn, item))
                    continue
                yield fn, item, (None if exc else f.result()), exc
            if broken:
                broken += list(self._pending.values())  # every pending future fails too
                self._pending.clear()
                self.pool.shutdown(wait=False, cancel_futures=True)
                self.restarts += 1
                if self.restarts > self.retries:
                    for fn, item in broken:
                        yield fn, item, None, BrokenProcessPool(
                            f"a worker process died {self.restarts} times")
                    return
                self.pool = self._start()
                for fn, item in broken:
                    self.submit(fn, item)

    def close(self, wait: bool = True):
        """Stop the executor (cancel the work not started).

        Parameters
        ----------
        wait : bool
            Wait for the work in progress (False: leave at once: the worker processes
            are terminated, the work in progress is lost).
        """
        for f in self._pending:
            f.cancel()
        self._pending.clear()
        procs = list((getattr(self.pool, "_processes", None) or {}).values())
        self.pool.shutdown(wait=wait, cancel_futures=True)
        if not wait:
            _terminate(procs)


@contextmanager
def _single_thread_env():
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in keys}
    for k in keys:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class DaskExecutor(_Executor):
    """Tasks on a Dask distributed cluster (``pip install 'spinectl[dask]'``).

    A task that raises is retried ``retries`` times; a task whose worker dies is
    rescheduled by the scheduler on another worker (up to its ``allowed-failures``).

    Parameters
    ----------
    scheduler : str or distributed.Client
        The scheduler's address ``tcp://HOST:PORT`` or a connected client (then the
        caller closes it).
    retries : int
        Retries of a task that raises.

    Raises
    ------
    ConfigError
        ``dask.distributed`` is not installed, or the scheduler cannot be reached.
    """

    def __init__(self, scheduler, retries: int = 2):
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise ConfigError("scheduler: dask.distributed is not installed "
                              "(pip install 'spinectl[dask]')") from None
        self.retries = retries
        if isinstance(scheduler, str):
            try:
                self.client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as e:
                raise ConfigError(f"scheduler: cannot connect to {scheduler} ({e})") from None
            self._own = True
        else:
            self.client = scheduler
            self._own = False
        info = self.client.scheduler_info()
        self.workers = max(1, len(info.get("workers", {})))
        self.description = f"Dask cluster {self.client.scheduler.address} ({self.workers} workers)"
        self._ac = as_completed()
        self._pending: dict = {}
        self._futures: list = []

    def submit(self, fn, item, priority: float = 0.0):
        """Hand over one piece of work.

        Parameters
        ----------
        fn : callable
            A module-level function (picklable), called as ``fn(item)``.
        item : object
            Its argument.
        priority : float
            Higher runs first where the executor orders its queue (Dask).
        """
        key = f"spinectl-{fn.__name__}-{_item_key(item)}"
        f = self.client.submit(fn, item, key=key, retries=self.retries, pure=False,
                               priority=priority)
        self._pending[f.key] = (fn, item)
        self._futures.append(f)
        self._ac.add(f)

    def pending(self) -> int:
        """Work submitted and not yet handed back by :meth:`completed`.

        Returns
        -------
        int
        """
        return len(self._pending)

    def completed(self):
        """The submitted work as it finishes (work submitted while iterating included).

        Yields
        ------
        tuple
            ``(fn, item, result, exception)``: ``result`` is None when ``exception`` is set.
        """
        for f in self._ac:
            fn, item = self._pending.pop(f.key)
            try:
                r = f.result()
            except Exception as e:  # noqa: BLE001 - KilledWorker, lost data, ...
                yield fn, item, None, e
            else:
                yield fn, item, r, None
            f.release()

    def close(self, wait: bool = True):
        """Stop the executor (cancel the work not started).

        Parameters
        ----------
        wait : bool
            Wait for the work in progress (False: leave at once).
        """
        if self._futures:
            self.client.cancel(self._futures)
        if self._own:
            self.client.close()


def _item_key(it) -> str:
    if isinstance(it, tuple) and isinstance(it[0], Task):
        return it[0].key
    if isinstance(it, ControllerRequest):
        return request_key(it)
    return hashlib.sha256(pickle.dumps(it)).hexdigest()[:16]


def make_executor(workers: int | None = None, scheduler=None):
    """The executor of a sweep.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default: all cores; 1: in this process).
    scheduler : str or distributed.Client, optional
        A Dask scheduler (address ``tcp://HOST:PORT`` or a client) instead.

    Returns
    -------
    SerialExecutor, ProcessExecutor or DaskExecutor

    Raises
    ------
    ConfigError
        ``workers`` below 1, or the Dask scheduler cannot be used.
    """
    if scheduler is not None:
        return DaskExecutor(scheduler)
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ConfigError(f"workers: expected an integer >= 1, got {workers}")
    return SerialExecutor() if workers == 1 else ProcessExecutor(workers)
