"""Output files: never overwrite silently, never leave half a file behind."""

from __future__ import annotations

import io as _io
import os
import shutil
import tempfile
import tomllib
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

from .errors import ConfigError, DataError, OutputExistsError


def check_writable(path: str | Path, force: bool = False) -> Path:
    """Raise :class:`OutputExistsError` if ``path`` exists and ``force`` is false."""
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(f"{path}: exists already; pass --force to overwrite it")
    return path


def atomic_write(path: str | Path, write: Callable[[Path], None], force: bool = False) -> Path:
    """Write a file atomically: ``write(tmp_path)`` then rename onto ``path``.

    A failure in ``write`` leaves no file (and an existing one untouched).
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
    """Atomically write ``text`` to ``path``."""
    return atomic_write(path, lambda p: p.write_text(text), force)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def output_dir(path: str | Path, force: bool = False):
    """Build an output folder atomically: yields a temporary sibling folder that
    replaces ``path`` only when the block succeeds (deleted on failure)."""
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
    """Parse a TOML file; a missing or malformed file is a one-line :class:`ConfigError`."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8-sig"))  # a BOM is not an error
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None


def read_csv(path: str | Path, **kw):
    """Read a CSV with pandas (``#`` lines are comments); a missing or unreadable file
    is a one-line :class:`DataError`."""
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
    """Column ``col`` as floats; a cell that is not a number is a :class:`DataError`
    naming the file, the row (``first_row`` is the line of the first data row) and the
    column."""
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
