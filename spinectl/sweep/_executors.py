"""Executors of a sweep: in this process, local ``spawn``-ed worker processes or a
Dask distributed cluster (the ``dask`` extra), behind one small interface."""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
import pickle
import signal
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager

from ..errors import ConfigError
from ._plan import ControllerRequest, Task, request_key


class _Executor:
    """Interface: :meth:`submit` work, iterate :meth:`completed` for ``(fn, item, result,
    exception)`` as it finishes (work submitted while iterating is included); :meth:`map`
    is both at once."""

    workers = 1
    description = ""

    def map(self, fn, items):
        for it in items:
            self.submit(fn, it)
        for _, it, r, exc in self.completed():
            yield it, r, exc

    def close(self, wait: bool = True):
        pass


class SerialExecutor(_Executor):
    """Runs everything in this process, in submission order."""

    description = "in-process (1 worker)"

    def __init__(self):
        self._queue: list = []

    def submit(self, fn, item, priority: float = 0.0):
        self._queue.append((fn, item))

    def pending(self) -> int:
        return len(self._queue)

    def completed(self):
        while self._queue:
            fn, item = self._queue.pop(0)
            try:
                r = fn(item)
            except Exception as e:  # noqa: BLE001 - handed to the caller
                yield fn, item, None, e
            else:
                yield fn, item, r, None


def _worker_init():
    # keep every worker single-threaded: the parallelism is across processes
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(k, "1")
    # Ctrl-C reaches the whole process group: a worker leaves at once and quietly (the
    # parent reports the interruption; finished results are in its cache already)
    signal.signal(signal.SIGINT, lambda *_: os._exit(130))


class ProcessExecutor(_Executor):
    """A local pool of ``spawn``-ed worker processes (works the same on every OS).

    A worker that dies (killed, out of memory) breaks the pool: the pool is started
    again and the unfinished work is submitted again, up to ``retries`` times.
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
            return ProcessPoolExecutor(max_workers=self.workers,
                                       mp_context=mp.get_context("spawn"),
                                       initializer=_worker_init)

    def submit(self, fn, item, priority: float = 0.0):
        self._pending[self.pool.submit(fn, item)] = (fn, item)

    def pending(self) -> int:
        return len(self._pending)

    def completed(self):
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
        for f in self._pending:
            f.cancel()
        self.pool.shutdown(wait=wait, cancel_futures=True)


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
        key = f"spinectl-{fn.__name__}-{_item_key(item)}"
        f = self.client.submit(fn, item, key=key, retries=self.retries, pure=False,
                               priority=priority)
        self._pending[f.key] = (fn, item)
        self._futures.append(f)
        self._ac.add(f)

    def pending(self) -> int:
        return len(self._pending)

    def completed(self):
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
    """The executor for ``workers`` local processes (default: all cores) or a Dask
    ``scheduler`` (address ``tcp://HOST:PORT`` or a ``distributed.Client``)."""
    if scheduler is not None:
        return DaskExecutor(scheduler)
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ConfigError(f"workers: expected an integer >= 1, got {workers}")
    return SerialExecutor() if workers == 1 else ProcessExecutor(workers)
