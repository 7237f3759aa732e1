"""The page's queue of figures: collected while the page is built, drawn at the end (in
worker processes when there are some), read back from a cache of figures drawn before.

The figures themselves are :mod:`._figures`' (imported when needed: that module
re-exports :class:`Figures`)."""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd


def _canonical(obj):
    """What a figure's argument holds, independent of how it sits in memory: a table as
    its columns, dtypes and values (a table read back from the sweep's cache and the
    same table just computed pickle differently, their blocks laid out apart)."""
    if isinstance(obj, pd.DataFrame):
        return ("frame", tuple(map(str, obj.columns)), tuple(map(str, obj.dtypes)),
                tuple(_canonical(obj[c].to_numpy()) for c in obj.columns),
                _canonical(obj.index.to_numpy()))
    if isinstance(obj, pd.Series):
        return ("series", str(obj.name), _canonical(obj.to_numpy()),
                _canonical(obj.index.to_numpy()))
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            return ("objects", obj.shape, tuple(map(repr, obj.ravel().tolist())))
        return ("array", str(obj.dtype), obj.shape, np.ascontiguousarray(obj).tobytes())
    if isinstance(obj, dict):
        return ("dict", tuple((repr(k), _canonical(v)) for k, v in obj.items()))
    if isinstance(obj, list | tuple):
        return (type(obj).__name__, tuple(_canonical(v) for v in obj))
    return obj


def _job_key(job) -> str:
    """Hash of a figure job (function, arguments by value, format) and of the source of
    the modules that draw and encode it."""
    from . import _figfile, _figures

    h = hashlib.sha256(Path(_figures.__file__).read_bytes()
                       + Path(_figfile.__file__).read_bytes())
    h.update(pickle.dumps(_canonical(job), protocol=pickle.HIGHEST_PROTOCOL))
    return h.hexdigest()[:32]


def _store(path: Path, data: bytes) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".fig.", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except OSError:  # a read-only cache: the figure is simply drawn again next time
        pass


def _render(job) -> bytes:
    from ._figures import render_figure

    return render_figure(job)


def _render_item(item) -> bytes:
    return _render(item[1])


class Figures:
    """Figures of the page: collected first (a placeholder goes into the page), then
    rendered, in parallel when an executor is given, and put in as data URIs
    (:func:`data_uri`).

    Parameters
    ----------
    fmt : {"png", "svg"}
        The figures' format (:func:`save`); an SVG figure's file name ends in ``.svg``.
    """

    def __init__(self, fmt: str = "png"):
        from ._figures import FORMATS

        if fmt not in FORMATS:
            raise ValueError(f"figure format {fmt!r}: one of {FORMATS}")
        self.fmt = fmt
        self.jobs: dict[str, tuple] = {}

    @staticmethod
    def token(fname: str) -> str:
        """The placeholder of a figure in the page until it is drawn.

        Parameters
        ----------
        fname : str
            The figure's file name (a key of :meth:`render`'s answer).

        Returns
        -------
        str
        """
        return f"@@figure:{fname}@@"

    def add(self, fname: str, fn: str, *args) -> dict:
        """Queue a figure.

        Parameters
        ----------
        fname : str
            Its file name in ``png/`` (its suffix becomes the format's).
        fn : str
            The plot function (a key of ``PLOTS``).
        *args
            Its arguments (picklable).

        Returns
        -------
        dict
            ``{"src": placeholder, "href": "png/<file name>"}``.
        """
        fname = str(Path(fname).with_suffix("." + self.fmt))
        self.jobs[fname] = (fn, args) if self.fmt == "png" else (fn, args, self.fmt)
        return {"src": self.token(fname), "href": f"png/{fname}"}

    def render(self, executor=None, cache: Path | None = None) -> dict[str, bytes]:
        """Draw every queued figure.

        Parameters
        ----------
        executor : optional
            A local :mod:`spinectl.sweep` executor whose workers draw them (default: in
            this process).
        cache : Path, optional
            A folder of figures keyed by a hash of the figure's inputs, its format and
            this module's source (a figure drawn before is read back, not drawn again).

        Returns
        -------
        dict
            File name -> PNG or SVG bytes.
        """
        out, keys = {}, {}
        items = list(self.jobs.items())
        if cache is not None:
            for f, job in items:
                keys[f] = _job_key(job)
                p = cache / f"{keys[f]}.{self.fmt}"
                if p.is_file():
                    out[f] = p.read_bytes()
            items = [(f, job) for f, job in items if f not in out]
        if executor is None or getattr(executor, "workers", 1) < 2 or len(items) < 2:
            drawn = {f: _render(job) for f, job in items}
        else:
            drawn = {}
            for (f, job), data, exc in executor.map(_render_item, items):
                drawn[f] = data if exc is None else _render(job)
        for f, data in drawn.items():
            if f in keys:
                _store(cache / f"{keys[f]}.{self.fmt}", data)
        return {**out, **drawn}

    def __len__(self):
        return len(self.jobs)
