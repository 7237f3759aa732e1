"""The one CSV reader (every CSV spinectl and identification read): bounded memory,
one-line errors that name the file, the row (its line in the file) and the column.

A file is read in two passes. The first (:func:`scan`) streams its bytes in blocks:
SHA-256, the UTF-8 check (a byte that is not UTF-8 is named by its offset) and the line
numbers of the header and data rows (blank lines and ``#`` comment lines are skipped, a
UTF-8 byte-order mark is dropped, CRLF ends lines as LF does). The second
(:func:`load`) parses only the wanted columns with pandas' C parser, in chunks of
:data:`CHUNK_ROWS` rows, numbers straight to float64 and text to categoricals, into
preallocated arrays: the peak memory is the result plus one chunk, not a copy of the
text. Only when a cell is not a number does a slow path (:func:`first_bad_cell`) read
the file again as text, chunk by chunk, to name the row and column.
"""

from __future__ import annotations

import codecs
import hashlib
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import ConfigError, DataError

#: Rows per chunk of the streamed CSV parse (bounds the parser's working memory).
CHUNK_ROWS = 1 << 16
#: Bytes per block of the first pass over a file (hash, UTF-8 check, line numbers).
_BLOCK = 1 << 20
#: A line that is not data: blank or a ``#`` comment (matched at the start of a line).
_NOT_DATA = re.compile(rb"[ \t\r\f\v]*(?:#|\n)")
#: The first bytes a line that is not data can start with.
_MAYBE_NOT_DATA = np.frombuffer(b" \t\r\f\v#\n", dtype=np.uint8)
_MISSING = ("nan", "na", "n/a", "null", "none")


@dataclass
class Table:
    """A CSV file: its header, the file line of every data row and, once loaded, the
    wanted columns.

    Parameters
    ----------
    path : str
        The file (named in every message).
    columns : list of str
        Header names, stripped.
    raw : dict
        Each stripped name to its name as written in the file.
    lines : ndarray of int
        The line in the file (1-based) of each data row.
    sha256 : str
        The file's SHA-256 (hex).
    numbers : dict
        Loaded numeric columns: name to float array.
    text : dict
        Loaded text columns: name to a categorical of stripped strings.
    """

    path: str
    columns: list
    raw: dict
    lines: np.ndarray
    sha256: str
    numbers: dict = field(default_factory=dict)
    text: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.lines.size)

    def where(self, k: int | None = None, column: str | None = None) -> str:
        """Where in the file: ``path: row L, column 'c'``.

        Parameters
        ----------
        k : int, optional
            Data row (0-based); the message gives its line ``L`` in the file.
        column : str, optional
            Column name.

        Returns
        -------
        str
        """
        s = self.path
        if k is not None:
            s += f": row {int(self.lines[k])}"
        if column is not None:
            s += f", column '{column}'" if k is not None else f": column '{column}'"
        return s

    def fail(self, msg: str, k: int | None = None, column: str | None = None):
        """Raise a one-line :class:`DataError`: :meth:`where`, then ``msg``.

        Parameters
        ----------
        msg : str
            What is wrong and what was expected.
        k : int, optional
            Data row (0-based).
        column : str, optional
            Column name.

        Raises
        ------
        DataError
        """
        raise DataError(f"{self.where(k, column)}: {msg}")

    def load(self, numeric=(), text=(), finite: bool = False) -> Table:
        """Parse columns of the file (streamed, in chunks).

        Parameters
        ----------
        numeric : sequence of str
            Columns read as float64 into ``numbers``.
        text : sequence of str
            Columns read as stripped strings into ``text``.
        finite : bool
            Refuse NaN and infinite numbers too.

        Returns
        -------
        Table
            Itself.

        Raises
        ------
        DataError
            Naming the row and column of the first cell that is no (finite) number.
        """
        load(self, list(numeric), list(text), finite)
        return self

    def frame(self, infer: bool = False):
        """The loaded columns as a DataFrame (file order; text as plain strings).

        Parameters
        ----------
        infer : bool
            Turn a text column whose every cell is ``True`` or ``False`` into booleans,
            and one whose non-empty cells are all numbers into floats (empty cells NaN),
            as pandas would read them.

        Returns
        -------
        DataFrame
        """
        cols = {}
        for c in self.columns:
            if c in self.numbers:
                cols[c] = self.numbers[c]
            elif c in self.text:
                cols[c] = _infer(np.asarray(self.text[c], dtype=str)) if infer else \
                    np.asarray(self.text[c], dtype=str)
        return pd.DataFrame(cols)

    def cell(self, k: int, column: str) -> str:
        """A cell as written in the file (stripped), for messages: re-reads the file up
        to that row unless the column is loaded as text.

        Parameters
        ----------
        k : int
            Data row (0-based).
        column : str
            Column name.

        Returns
        -------
        str
        """
        if column in self.text:
            return str(self.text[column][k])
        start = 0
        for chunk in chunks(self, [column], str):
            if k < start + len(chunk):
                return str(chunk.iloc[k - start, 0]).strip()
            start += len(chunk)
        return ""


def _infer(cells: np.ndarray) -> np.ndarray:
    if cells.size and np.isin(cells, ("True", "False")).all():
        return cells == "True"
    num = pd.to_numeric(pd.Series(cells), errors="coerce").to_numpy(dtype=float)
    filled = cells != ""
    if filled.any() and not (filled & np.isnan(num)).any():
        return num
    return cells


def scan(path: Path) -> tuple[str, np.ndarray]:
    """One streamed pass over a file's bytes: its SHA-256, the UTF-8 check, and the
    line numbers (1-based) of its non-blank, non-comment lines (header and data rows)."""
    from ._guard import check_regular, note_read

    h = hashlib.sha256()
    dec = codecs.getincrementaldecoder("utf-8")()
    try:
        check_regular(path, "CSV file")
    except ConfigError as e:
        raise DataError(str(e)) from None
    note_read(path)
    skip = []  # line numbers of the blank and comment lines
    n_lines, offset, carry = 0, 0, b""
    try:
        fh = open(path, "rb")
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DataError(f"{path}: is a folder, expected a CSV file") from None
    except OSError as e:
        raise DataError(f"{path}: cannot be read ({e.strerror})") from None
    with fh:
        while True:
            block = fh.read(_BLOCK)
            h.update(block)
            pending = len(dec.getstate()[0])
            try:
                dec.decode(block, final=not block)
            except UnicodeDecodeError as e:
                raise DataError(f"{path}: not a text CSV file (byte {offset - pending + e.start}"
                                " is not UTF-8)") from None
            lines = carry + (block[len(codecs.BOM_UTF8):] if offset == 0
                             and block.startswith(codecs.BOM_UTF8) else block)
            offset += len(block)
            if block:  # complete lines only; the rest waits for the next block
                cut = lines.rfind(b"\n") + 1
                lines, carry = lines[:cut], lines[cut:]
            elif lines:  # the last line has no newline
                lines += b"\n"
            if lines:
                nl = np.flatnonzero(np.frombuffer(lines, dtype=np.uint8) == 10)
                starts = np.concatenate([[0], nl[:-1] + 1])
                first = np.frombuffer(lines, dtype=np.uint8)[starts]
                # only a line that starts with white space, '#' or its end can be no data
                for j in np.flatnonzero(np.isin(first, _MAYBE_NOT_DATA)):
                    if _NOT_DATA.match(lines, int(starts[j])):
                        skip.append(n_lines + 1 + int(j))
                n_lines += nl.size
            if not block:
                break
    keep = np.ones(n_lines + 1, dtype=bool)
    keep[0] = False
    keep[np.asarray(skip, dtype=np.int64)] = False
    return h.hexdigest(), np.flatnonzero(keep)


def pandas_options(**kw) -> dict:
    return {"comment": "#", "skipinitialspace": True, "encoding": "utf-8-sig",
            "keep_default_na": False, "index_col": False, **kw}


def unreadable(path, e: Exception) -> DataError:
    return DataError(f"{path}: not a readable CSV ({str(e).strip().splitlines()[0]})")


def open_csv(path: str | Path, allow_empty: bool = False) -> Table:
    """Scan a CSV (:func:`scan`) and read its header; no data is parsed yet."""
    path = Path(path)
    sha, content = scan(path)
    if content.size == 0:
        raise DataError(f"{path}: empty file (no header row)")
    try:
        header = pd.read_csv(path, nrows=0, **pandas_options()).columns
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as e:
        raise unreadable(path, e) from None
    raw = {}
    for c in header:
        raw.setdefault(str(c).strip(), c)
    _refuse_duplicates(path)
    if content.size == 1 and not allow_empty:
        raise DataError(f"{path}: no data rows after the header")
    return Table(str(path), list(raw), raw, content[1:], sha)


def _refuse_duplicates(path: Path) -> None:
    """A header that names a column twice (pandas would read the second as ``name.1``
    and the first would be used silently) is refused, naming the column."""
    try:
        row = pd.read_csv(path, nrows=1, header=None, dtype=str,
                          **pandas_options(index_col=None))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError):
        return
    seen = set()
    for c in (str(v).strip() for v in row.iloc[0].tolist()) if len(row) else ():
        if c in seen:
            raise DataError(f"{path}: column '{c}' is given twice in the header (expected "
                            "each column once)")
        seen.add(c)


def chunks(t: Table, columns: list, dtype):
    """The file in chunks of :data:`CHUNK_ROWS` rows: the ``columns`` (stripped names)
    of each, of ``dtype`` (a type, or a dict by stripped name).

    Every column is parsed (other columns by pandas' inference, one chunk at a time,
    never kept): ``usecols`` would switch off the C parser's check of the number of
    fields per row.
    """
    dt = {t.raw[c]: (dtype[c] if isinstance(dtype, dict) else dtype) for c in columns}
    try:
        with pd.read_csv(t.path, dtype=dt, chunksize=CHUNK_ROWS, **pandas_options()) as reader:
            while True:
                with warnings.catch_warnings():  # only around pandas, not across a yield
                    warnings.simplefilter("error", pd.errors.ParserWarning)
                    warnings.simplefilter("ignore", pd.errors.DtypeWarning)
                    chunk = next(reader, None)
                if chunk is None:
                    return
                chunk.columns = [str(c).strip() for c in chunk.columns]
                yield chunk[columns]
    except pd.errors.ParserWarning:
        raise DataError(f"{t.path}: row {int(t.lines[0])}: more fields than the header's "
                        f"{len(t.raw)} columns") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise unreadable(t.path, e) from None


def cell_problem(cell: str) -> str | None:
    """What is wrong with a cell that should hold a finite number.

    Parameters
    ----------
    cell : str
        The cell as written (stripped).

    Returns
    -------
    str or None
        The message (``expected a number, got 'abc'``), or None when it is fine.
    """
    v = pd.to_numeric(pd.Series([cell]), errors="coerce").iloc[0]
    if np.isfinite(v):
        return None
    if cell == "":
        return "empty cell, expected a number"
    if np.isnan(v) and cell.lower() in _MISSING:
        return f"expected a number, got {cell!r} (missing value)"
    if np.isnan(v):
        return f"expected a number, got {cell!r}"
    return f"expected a finite number, got {cell!r}"


def first_bad_cell(t: Table, numeric: list) -> None:
    """The slow path: find the first row with a cell of ``numeric`` that is not a finite
    number (first of ``numeric`` within that row) and raise its one-line DataError."""
    start = 0
    for chunk in chunks(t, numeric, str):
        first = None
        for c in numeric:
            s = chunk[c].str.strip()
            bad = ~np.isfinite(pd.to_numeric(s, errors="coerce").to_numpy(dtype=float))
            if bad.any() and (first is None or np.argmax(bad) < first[0]):
                first = (int(np.argmax(bad)), c, s.iloc[int(np.argmax(bad))])
        if first is not None:
            k, c, cell = first
            t.fail(cell_problem(cell) or f"expected a number, got {cell!r}", start + k, c)
        start += len(chunk)
    raise DataError(f"{t.path}: not a readable CSV (a numeric column could not be parsed)")


def load(t: Table, numeric: list, text: list = (), finite: bool = False) -> None:
    """Parse the columns ``numeric`` (as float64) and ``text`` (as categoricals) in
    chunks into preallocated arrays: peak memory is the result plus one chunk. A cell
    that is not a number (or, with ``finite``, not a finite number) is found by
    :func:`first_bad_cell`."""
    numeric = list(dict.fromkeys(numeric))
    text = [c for c in dict.fromkeys(text) if c in t.raw and c not in numeric]
    cap = t.n
    nums = {c: np.empty(cap) for c in numeric}
    codes = {c: np.empty(cap, dtype=np.int32) for c in text}
    cats = {c: {} for c in text}
    dtype = {**dict.fromkeys(numeric, np.float64), **dict.fromkeys(text, "category")}
    pos = 0
    try:
        for chunk in chunks(t, numeric + text, dtype):
            m = len(chunk)
            if pos + m > cap:  # more rows than lines (quoted line breaks)
                cap = 2 * (pos + m)
                nums = {c: np.resize(a, cap) for c, a in nums.items()}
                codes = {c: np.resize(a, cap) for c, a in codes.items()}
            for c in numeric:
                nums[c][pos:pos + m] = chunk[c].to_numpy(dtype=np.float64)
            for c in text:
                s = chunk[c].cat
                glob = cats[c]
                local = [glob.setdefault(str(x).strip(), len(glob)) for x in s.categories]
                k = s.codes.to_numpy()
                if np.any(k < 0):  # a missing cell (code -1) is an empty label
                    local.append(glob.setdefault("", len(glob)))
                codes[c][pos:pos + m] = np.asarray(local, dtype=np.int32)[k]
            pos += m
    except DataError:
        raise
    except (ValueError, TypeError, OverflowError):  # a cell that is not a number
        first_bad_cell(t, numeric)
    if pos != t.n:  # rows do not map onto lines (quoted line breaks): data-row numbers
        t.lines = np.arange(pos) + 2
    t.numbers = {c: a[:pos] for c, a in nums.items()}
    if finite and not all(np.isfinite(a).all() for a in t.numbers.values()):
        first_bad_cell(t, numeric)
    t.text = {c: pd.Categorical.from_codes(a[:pos], list(cats[c])) for c, a in codes.items()}
