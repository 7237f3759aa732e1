"""The sweep's disk cache: one pickle per task key (and per controller request),
written atomically, so an interrupted sweep restarts with only the missing tasks."""

from __future__ import annotations

import pickle
from pathlib import Path

from ..codegen import cache_dir
from ..io import atomic_write
from ._plan import ControllerRequest, request_key
from ._worker import ControllerInfo, TaskResult


class ResultCache:
    """Task results on disk, one pickle per key, written atomically.

    Parameters
    ----------
    root : str or Path, optional
        Default ``$SPINECTL_CACHE/sweeps`` (``~/.cache/spinectl/sweeps``).
    """

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else cache_dir() / "sweeps"
        self.root.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.pkl"

    def _info_path(self, req: ControllerRequest) -> Path:
        return self.root / "controllers" / f"{request_key(req)}.pkl"

    def get(self, key: str) -> TaskResult | None:
        """The stored result of a task.

        Parameters
        ----------
        key : str
            The task's key (:attr:`Task.key`).

        Returns
        -------
        TaskResult or None
            None when absent or unreadable (a damaged entry is recomputed).
        """
        r = _load(self._path(key))
        return r if isinstance(r, TaskResult) and r.key == key else None

    def put(self, r: TaskResult) -> None:
        """Store a task's result (replacing an older one).

        Parameters
        ----------
        r : TaskResult
        """
        data = pickle.dumps(r, protocol=pickle.HIGHEST_PROTOCOL)
        atomic_write(self._path(r.key), lambda p: p.write_bytes(data), force=True)

    def get_info(self, req: ControllerRequest) -> ControllerInfo | None:
        """The stored build outcome of a controller request (for cached-only controllers).

        Parameters
        ----------
        req : ControllerRequest

        Returns
        -------
        ControllerInfo or None
        """
        info = _load(self._info_path(req))
        return info if isinstance(info, ControllerInfo) else None

    def put_info(self, req: ControllerRequest, info: ControllerInfo) -> None:
        """Store the build outcome of a controller request.

        Parameters
        ----------
        req : ControllerRequest
        info : ControllerInfo
        """
        data = pickle.dumps(info)
        atomic_write(self._info_path(req), lambda p: p.write_bytes(data), force=True)

    def __contains__(self, key: str) -> bool:
        return self._path(key).exists()

    def __repr__(self):
        return f"ResultCache({self.root})"


def _load(path: Path):
    """The unpickled content of ``path``, or None when it is missing or damaged."""
    try:
        with path.open("rb") as fh:
            return pickle.load(fh)
    except Exception:  # noqa: BLE001 - a missing or damaged entry is recomputed
        return None
