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

from .errors import ConfigError, DataError, OutputExistsError, SpinectlError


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
        base = Path(__file__).resolve().parent.parent / "data"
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

    Raises
    ------
    OutputExistsError
        The output exists and ``force`` is false.
    SpinectlError
        The output is one of the inputs, or it cannot be created there (a file where a
        folder belongs, a folder where a file belongs, no write permission).
    """
    path = Path(path)
    for src in inputs:
        if src is not None and Path(src).exists() and path.exists() and \
                os.path.samefile(src, path):
            raise SpinectlError(f"{path}: is also an input of this command; write the output "
                                "elsewhere")
    if path.exists():
        if folder is True and not path.is_dir():
            raise SpinectlError(f"{path}: a file is there, expected a folder for the outputs")
        if folder is False and path.is_dir():
            raise SpinectlError(f"{path}: a folder is there, expected a file name")
        if not force:
            raise OutputExistsError(f"{path}: exists already; pass --force to overwrite it")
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
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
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
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if path.exists():
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    os.replace(tmp, path)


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
    try:
        return tomllib.loads(path.read_text(encoding="utf-8-sig"))  # a BOM is not an error
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None


def read_csv(path: str | Path, **kw):
    """Read a CSV with pandas (``#`` lines are comments).

    Parameters
    ----------
    path : str or Path
    **kw
        Options of :func:`pandas.read_csv`.

    Returns
    -------
    DataFrame

    Raises
    ------
    DataError
        One line naming the file when it is missing or unreadable.
    """
    import pandas as pd

    path = Path(path)
    kw.setdefault("comment", "#")
    try:
        return pd.read_csv(path, **kw)
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: not a readable CSV ({str(e).splitlines()[0]})") from None


def numeric_column(df, col: str, path: str | Path, first_row: int = 2):
    """Column ``col`` of a table read from a file, as floats.

    Parameters
    ----------
    df : DataFrame
    col : str
        The column.
    path : str or Path
        The file it was read from (in the message).
    first_row : int
        The line of the file that holds the first data row.

    Returns
    -------
    ndarray

    Raises
    ------
    DataError
        The column is missing, or a cell is not a number (naming the file, the row and
        the column).
    """
    import numpy as np
    import pandas as pd

    if col not in df.columns:
        raise DataError(f"{path}: missing column '{col}'")
    num = pd.to_numeric(df[col], errors="coerce")
    bad = num.isna().to_numpy()
    if bad.any():
        k = int(np.argmax(bad))
        raise DataError(f"{path}: row {k + first_row}, column '{col}': expected a number, "
                        f"got {df[col].iloc[k]!r}")
    return num.to_numpy(dtype=float)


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
