"""The sweep's disk cache: one ``.npz`` file per task key (arrays and a JSON header, read
with ``allow_pickle=False``) and one JSON file per controller request, written
atomically, so an interrupted sweep restarts with only the missing tasks.

Nothing in the cache is unpickled: a damaged, tampered or foreign entry is a miss
(recomputed), never code run and never an exception."""

from __future__ import annotations

import dataclasses
import io
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..codegen import cache_dir
from ..io import atomic_write
from ._plan import ControllerRequest, request_key
from ._worker import ControllerInfo, TaskResult

#: Format of the entries (an entry of another format is a miss).
FORMAT = 2

#: TaskResult fields stored as tables, and as raw bytes.
_FRAMES = ("timeseries", "envelope", "stats")
_BYTES = ("timeseries_csv",)
#: ControllerInfo fields stored (the pickled prototype never is: it is rebuilt).
_INFO_FIELDS = tuple(f.name for f in dataclasses.fields(ControllerInfo) if f.name != "prototype")


class ResultCache:
    """Task results on disk, one ``.npz`` per key, written atomically.

    Parameters
    ----------
    root : str or Path, optional
        Default ``$SPINECTL_CACHE/sweeps`` (``~/.cache/spinectl/sweeps``).
    """

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else cache_dir() / "sweeps"
        self.root.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.npz"

    def _info_path(self, req: ControllerRequest) -> Path:
        return self.root / "controllers" / f"{request_key(req)}.json"

    def get(self, key: str) -> TaskResult | None:
        """The stored result of a task.

        Parameters
        ----------
        key : str
            The task's key (:attr:`Task.key`).

        Returns
        -------
        TaskResult or None
            None when absent, unreadable or not a valid entry of this key (it is then
            recomputed).
        """
        try:
            r = _decode_result(self._path(key).read_bytes())
        except Exception:  # noqa: BLE001 - a missing or damaged entry is recomputed
            return None
        return r if r.key == key else None

    def put(self, r: TaskResult) -> None:
        """Store a task's result (replacing an older one).

        Parameters
        ----------
        r : TaskResult
        """
        data = _encode_result(r)
        atomic_write(self._path(r.key), lambda p: p.write_bytes(data), force=True)

    def get_info(self, req: ControllerRequest) -> ControllerInfo | None:
        """The stored build outcome of a controller request (without the built
        controller itself: a controller to run is built again).

        Parameters
        ----------
        req : ControllerRequest

        Returns
        -------
        ControllerInfo or None
        """
        try:
            doc = json.loads(self._info_path(req).read_text(encoding="utf-8"))
            return _decode_info(doc)
        except Exception:  # noqa: BLE001 - a missing or damaged entry is recomputed
            return None

    def put_info(self, req: ControllerRequest, info: ControllerInfo) -> None:
        """Store the build outcome of a controller request (not the pickled controller).

        Parameters
        ----------
        req : ControllerRequest
        info : ControllerInfo
        """
        doc = {"format": FORMAT, **{k: getattr(info, k) for k in _INFO_FIELDS}}
        text = json.dumps(doc, default=_plain)
        atomic_write(self._info_path(req), lambda p: p.write_text(text, encoding="utf-8"),
                     force=True)

    def __contains__(self, key: str) -> bool:
        """Whether the task's result is stored and readable, as :meth:`get` reads it (a
        truncated or damaged entry is not: the sweep recomputes it)."""
        return self.get(key) is not None

    def __repr__(self):
        return f"ResultCache({self.root})"


def _plain(v):
    """JSON form of the numpy scalars a result may carry."""
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"not storable in the cache: {type(v).__name__}")


def _encode_result(r: TaskResult) -> bytes:
    """A result as ``.npz`` bytes: a JSON header (scalars, metrics, events, the
    tables' column names and dtypes) and, per table, one 2-D array per column dtype (a
    few arrays a table, not one a column: reading them back is what a warm sweep costs)."""
    arrays, tables = {}, {}
    for name in _FRAMES:
        df = getattr(r, name)
        if df is None:
            continue
        cols, blocks = [], {}
        for c in df.columns:
            a = df[c].to_numpy()
            kind = str(a.dtype)
            store = "str" if a.dtype == object else kind
            blocks.setdefault(store, []).append(a.astype(str) if a.dtype == object else a)
            cols.append([str(c), kind, store, len(blocks[store]) - 1])
        for store, parts in blocks.items():
            arrays[f"{name}.{store}"] = np.stack(parts, axis=1)
        tables[name] = {"rows": len(df), "columns": cols}
    for name in _BYTES:
        arrays[name] = np.frombuffer(getattr(r, name), dtype=np.uint8)
    skip = set(_FRAMES) | set(_BYTES)
    head = {"format": FORMAT, "tables": tables,
            **{f.name: getattr(r, f.name) for f in dataclasses.fields(TaskResult)
               if f.name not in skip}}
    arrays["header"] = np.frombuffer(json.dumps(head, default=_plain).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _decode_result(data: bytes) -> TaskResult:
    """The result of :func:`_encode_result` bytes (raises on anything not valid)."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        head = json.loads(z["header"].tobytes().decode())
        if head.pop("format", None) != FORMAT:
            raise ValueError("another cache format")
        tables = head.pop("tables")
        kw = {}
        for name, t in tables.items():
            if name not in _FRAMES:
                raise ValueError(f"unknown table {name!r}")
            cols, blocks = {}, {}
            for col, kind, store, k in t["columns"]:
                if store not in blocks:
                    blocks[store] = z[f"{name}.{store}"]
                    if blocks[store].ndim != 2 or len(blocks[store]) != t["rows"]:
                        raise ValueError(f"{name}.{store}: shape {blocks[store].shape}, "
                                         f"expected {t['rows']} rows")
                a = blocks[store][:, k]
                cols[col] = a.astype(object) if kind == "object" else a.astype(kind)
            kw[name] = pd.DataFrame(cols, columns=[c[0] for c in t["columns"]])
        for name in _BYTES:
            kw[name] = z[name].astype(np.uint8).tobytes()
    r = TaskResult(**head, **kw)
    _check_result(r)
    return r


def _check_result(r: TaskResult) -> None:
    """Raise when a decoded result does not have the types a run produces."""
    for k in ("key", "run_id", "controller", "scenario", "error_kind", "worker"):
        if not isinstance(getattr(r, k), str):
            raise ValueError(f"{k}: not a string")
    if r.error is not None and not isinstance(r.error, str):
        raise ValueError("error: not a string")
    if not isinstance(r.metrics, list) or not all(isinstance(m, dict) for m in r.metrics):
        raise ValueError("metrics: not a list of tables")
    for m in r.metrics:
        for v in m.values():
            if not (v is None or isinstance(v, (str, bool, int, float))):
                raise ValueError("metrics: not plain values")
    for k in ("wall_s", "sim_wall_s", "dt_s", "started"):
        if not isinstance(getattr(r, k), (int, float)) or not math.isfinite(getattr(r, k)):
            raise ValueError(f"{k}: not a finite number")
    if r.estimated_s is not None and not (isinstance(r.estimated_s, (int, float))
                                          and math.isfinite(r.estimated_s)):
        raise ValueError("estimated_s: not a finite number")
    if not isinstance(r.samples, int) or not isinstance(r.events, list) or \
            not isinstance(r.warnings, list):
        raise ValueError("samples, events or warnings: wrong type")


def _decode_info(doc: dict) -> ControllerInfo:
    if not isinstance(doc, dict) or doc.pop("format", None) != FORMAT or \
            set(doc) != set(_INFO_FIELDS):
        raise ValueError("not a controller entry of this format")
    info = ControllerInfo(**doc)
    if not isinstance(info.name, str) or not isinstance(info.kind, str) or \
            not all(isinstance(getattr(info, k), (int, float))
                    for k in ("wall_s", "started", "dt_s", "step_s", "timed_calls",
                              "warmup_calls")) or \
            not isinstance(info.details, dict):
        raise ValueError("wrong types")
    return info
