"""Output files: never overwrite silently, never leave half a file behind."""

from __future__ import annotations

import io as _io
import os
import shutil
import tempfile
import tomllib
from collections.abc import Callable
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from .. import _signals
from ..errors import ConfigError, OutputExistsError, SpinectlError, option
from . import _guard
from ._guard import check_regular, guard, session

if TYPE_CHECKING:
    from ._csv import Table

__all__ = ["Table", "atomic_write", "cell_problem", "check_regular", "check_writable", "file_stem",
           "csv_bytes", "data_path", "guard", "open_table", "output_dir", "read_table",
           "read_toml", "session", "write_text"]


def data_path(name: str) -> Path:
    """Path of a file shipped in ``data/`` (installed as the package ``spinectl.data``; in a
    source checkout, the ``data/`` folder beside the package).

    Parameters
    ----------
    name : str
        File name (or relative path) inside ``data/``.

    Returns
    -------
    Path
    """
    try:
        base = resources.files("spinectl.data")
    except ModuleNotFoundError:
        base = Path(__file__).resolve().parents[2] / "data"
    return Path(str(base.joinpath(name)))


def check_writable(path: str | Path, force: bool = False, inputs=(),
                   folder: bool | None = None) -> Path:
    """Check, before any work, that an output can be written at ``path``.

    Parameters
    ----------
    path : str or Path
        The output file or folder.
    force : bool
        Overwrite an existing output.
    inputs : iterable of path
        The files the command reads: an output that is also an input is refused.
    folder : bool, optional
        True: the output is a folder (an existing file there is refused); False: a file
        (an existing folder there is refused); None: either.

    Returns
    -------
    Path
        The path to write: ``path``, or the real path of the file or folder a symbolic
        link at ``path`` points to (written through, the link kept).

    Raises
    ------
    OutputExistsError
        The output exists and ``force`` is false.
    SpinectlError
        The output is one of the inputs or holds one, it is a dangling symbolic link, its
        name (or its temporary sibling's) is too long, or it cannot be created there (a
        file where a folder belongs, a folder where a file belongs, no write permission).
    """
    given = Path(path)
    path = _guard.check_link(given)
    _guard.check_name(path)
    for src in inputs:
        if src is None or not Path(src).exists():
            continue
        r, s = _guard.real(path), _guard.real(src)
        if s == r or r in s.parents:
            raise SpinectlError(_guard._clash(given, src, s == r))
    if path.exists():
        if folder is True and not path.is_dir():
            raise SpinectlError(f"{path}: a file is there, expected a folder for the outputs")
        if folder is False and path.is_dir():
            raise SpinectlError(f"{path}: a folder is there, expected a file name")
        if not force:
            raise OutputExistsError(f"{path}: exists already; pass {option('force')} to "
                                    "overwrite it")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise SpinectlError(f"{path}: cannot be created ({parent} is a file, not a folder)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SpinectlError(f"{path}: cannot be created (no permission to write in {parent})")
    return path


def atomic_write(path: str | Path, write: Callable[[Path], None], force: bool = False) -> Path:
    """Write a file atomically: ``write(tmp_path)`` then rename onto ``path``.

    A failure in ``write`` leaves no file (and an existing one untouched).

    Parameters
    ----------
    path : str or Path
        The file to write.
    write : callable
        ``write(tmp_path)`` writes the content to a temporary file beside ``path``.
    force : bool
        Replace an existing file.

    Returns
    -------
    Path
    """
    path = check_writable(path, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    _signals.register(tmp)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
        write(Path(tmp))
        _guard.check_replace(path)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        _signals.forget(tmp)
    return path


def write_text(path: str | Path, text: str, force: bool = False) -> Path:
    """Atomically write ``text`` to ``path``.

    Parameters
    ----------
    path : str or Path
    text : str
    force : bool
        Replace an existing file.

    Returns
    -------
    Path
    """
    return atomic_write(path, lambda p: p.write_text(text), force)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def output_dir(path: str | Path, force: bool = False):
    """Build an output folder atomically.

    Yields a temporary sibling folder that replaces ``path`` only when the block
    succeeds (deleted on failure).

    Parameters
    ----------
    path : str or Path
        The folder to write.
    force : bool
        Replace an existing one.

    Yields
    ------
    Path
        The temporary folder to fill.
    """
    path = check_writable(path, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _signals.register(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        yield tmp
        _guard.check_replace(path)
        if path.exists():
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        _signals.forget(tmp)


def read_toml(path: str | Path, what: str = "file") -> dict:
    """Parse a TOML file; a missing or malformed file is a one-line :class:`ConfigError`.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is (in the message of a missing one).

    Returns
    -------
    dict
    """
    path = Path(path)
    check_regular(path, "file")
    _guard.note_read(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8-sig"))  # a BOM is not an error
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None


def open_table(path: str | Path, allow_empty: bool = False) -> Table:
    """Open a CSV: check it is UTF-8 text, number its rows and read its header.

    Blank lines and ``#`` comment lines are skipped, a byte-order mark is dropped, CRLF
    ends lines as LF does. No data is parsed until :meth:`Table.load`.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    allow_empty : bool
        Accept a header with no data row.

    Returns
    -------
    Table
        Its header (``columns``, stripped), the file line of every data row (``lines``)
        and its SHA-256.

    Raises
    ------
    DataError
        One line naming the file when it is missing, not UTF-8, empty or has no data row.
    """
    from ._csv import open_csv  # numpy and pandas: not for `spinectl --help`

    return open_csv(path, allow_empty)


def read_table(path: str | Path, numeric=(), text=(), finite: bool = True,
               rest: bool = False) -> Table:
    """Read the columns ``numeric`` (as floats) and ``text`` (as strings) of a CSV.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    numeric, text : sequence of str
        Column names (stripped, as in the header); each must be present.
    finite : bool
        Refuse NaN and infinite numbers too (the default), not only cells that are no
        number.
    rest : bool
        Read every other column of the file as text too.

    Returns
    -------
    Table
        ``numbers[column]`` float arrays, ``text[column]`` categoricals, ``frame()``.

    Raises
    ------
    DataError
        One line naming the file, and the row (its line in the file) and the column of
        the first bad cell, or the missing column.
    """
    from ._csv import open_csv

    t = open_csv(path)
    missing = [c for c in (*numeric, *text) if c not in t.raw]
    if missing:
        t.fail(f"missing column '{missing[0]}' (columns are {t.columns})")
    if rest:
        text = [*text, *(c for c in t.columns if c not in numeric and c not in text)]
    t.load(numeric, text, finite)
    return t


def csv_bytes(df) -> bytes:
    """A numeric DataFrame as CSV text (7 significant digits), fast (numpy, not pandas).

    Parameters
    ----------
    df : pandas.DataFrame
        Numeric columns only (their names, with units, become the header).

    Returns
    -------
    bytes
        The CSV text, one header line then one line per row.
    """
    import numpy as np

    buf = _io.StringIO()
    np.savetxt(buf, df.to_numpy(dtype=float), fmt="%.7g", delimiter=",",
               header=",".join(df.columns), comments="")
    return buf.getvalue().encode()


#: Longest readable stem :func:`file_stem` keeps (a file name is at most 255 bytes, and
#: a run's or a figure's name adds a prefix, a hash and a suffix).
STEM_MAX = 80


def file_stem(text: str, max_len: int = STEM_MAX) -> str:
    """A file-name-safe stem of ``text``: runs of other characters than letters, digits,
    ``.``, ``+`` and ``-`` become ``-``; a longer stem is cut and ends in a hash of the
    whole text, so that two long labels do not meet in one name.

    Parameters
    ----------
    text : str
        A label (a scenario's name, a group).
    max_len : int
        Longest stem returned.

    Returns
    -------
    str

    Examples
    --------
    >>> file_stem("fig16 3deg [non-ideal sensors]")
    'fig16-3deg-non-ideal-sensors'
    >>> len(file_stem("x" * 300)), file_stem("x" * 300) != file_stem("x" * 299)
    (80, True)
    """
    import hashlib
    import re

    stem = re.sub(r"[^A-Za-z0-9.+-]+", "-", text).strip("-")
    if len(stem) <= max_len:
        return stem
    tag = hashlib.sha256(text.encode()).hexdigest()[:8]
    return stem[:max_len - 9].rstrip("-") + "-" + tag


def __getattr__(name: str):
    """The CSV reader's names, imported on first use (numpy and pandas are not needed by
    ``spinectl --help``)."""
    if name in ("Table", "cell_problem"):
        from . import _csv

        return getattr(_csv, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

