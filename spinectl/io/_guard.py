"""The guard every command passes before any work: its inputs and outputs checked
together, and its outputs locked.

* Inputs are regular files or folders (a FIFO, device or socket is refused: reading it
  could block or never end). The files a TOML input names (``[flux] file`` and ``map``,
  ``[sweep] params``, a scenario's ``file``, a perturbation's ``se_file``) are inputs
  too, followed at most :data:`MAX_DEPTH` deep and refused when they form a cycle.
  Their integers are checked for size (at most :data:`MAX_INT`) and their seeds for
  range before any library reads them.
* No output is an input, nor a folder holding one (with or without ``force``), by
  their real paths (symbolic links resolved). An output that is a dangling symbolic
  link is refused; one that points to a file or folder is written through.
* An output's name and its temporary siblings fit the file system's name limit.
* Two commands cannot write one output at once: each output is locked for as long as
  the command runs (:func:`lock`).

During a :func:`session` (one command) every file read through :mod:`spinectl.io` is
remembered, and no output may replace one of them (:func:`check_replace`): a last check
for inputs the command could not name up front.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import socket
import stat
import sys
import tomllib
from contextlib import contextmanager
from pathlib import Path

from .. import _signals
from ..errors import ConfigError, SpinectlError

#: Deepest chain of file references (a parameter file naming a coefficient file naming
#: a flux-map file is 3).
MAX_DEPTH = 8
#: Largest integer magnitude accepted in a TOML input (2^53: exact as a float).
MAX_INT = 2 ** 53
#: Seeds: 0 .. 2^32 - 1 (numpy's legacy seed range, which every generator accepts).
MAX_SEED = 2 ** 32 - 1
#: Keys of a TOML input whose string value names another input file.
REFERENCE_KEYS = ("file", "map", "params", "se_file")
#: The longest temporary sibling of an output ``NAME``: ``.NAME.XXXXXXXX`` plus its suffix.
_TMP_EXTRA = len("..") + 8
_KINDS = {stat.S_IFIFO: "a FIFO", stat.S_IFCHR: "a character device",
          stat.S_IFBLK: "a block device", stat.S_IFSOCK: "a socket"}


def real(path: str | Path) -> Path:
    """The real path (every symbolic link resolved, absolute).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Path
    """
    return Path(os.path.realpath(path))


def check_regular(path: str | Path, what: str = "file") -> None:
    """Refuse an input that is a FIFO, a device or a socket (before it is opened: opening
    a FIFO blocks). A missing path is left to the reader's own message.

    Parameters
    ----------
    path : str or Path
    what : str
        What the input is (in the message).

    Raises
    ------
    ConfigError
    """
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return
    kind = _KINDS.get(stat.S_IFMT(mode))
    if kind is not None:
        raise ConfigError(f"{path}: {kind}, expected a regular {what}")


class _Session:
    def __init__(self):
        self.read: dict[Path, Path] = {}
        self.locks: list = []  # (address or lock file, socket or descriptor)


_SESSION: _Session | None = None


@contextmanager
def session():
    """One command: the files read through :mod:`spinectl.io` are remembered (see
    :func:`check_replace`) and the locks of :func:`guard` are held until the end."""
    global _SESSION
    outer, _SESSION = _SESSION, _Session()
    try:
        yield _SESSION
    finally:
        s, _SESSION = _SESSION, outer
        for key, handle in reversed(s.locks):
            _unlock(key, handle)


def note_read(path: str | Path) -> None:
    """Remember ``path`` as an input of the running command (no-op outside a session).

    Parameters
    ----------
    path : str or Path
    """
    if _SESSION is not None:
        _SESSION.read.setdefault(real(path), Path(path))


def check_replace(dest: str | Path) -> None:
    """Refuse to replace ``dest`` when it is, or holds, a file this command read.

    Parameters
    ----------
    dest : str or Path
        The file or folder about to be replaced.

    Raises
    ------
    SpinectlError
    """
    if _SESSION is None:
        return
    r = real(dest)
    for src, given in _SESSION.read.items():
        if src == r or r in src.parents:
            raise SpinectlError(_clash(dest, given, src == r))


def _clash(out, given, same: bool) -> str:
    where = "is this output" if same else "is inside this output folder"
    return (f"{out}: the input {given} {where}; write the output elsewhere (inputs are "
            "never replaced, with or without --force)")


# --------------------------------------------------------------------------- inputs

def _check_numbers(doc, where: str, prefix: str = "") -> None:
    """Integers of a TOML document within :data:`MAX_INT`; seeds within 0..MAX_SEED."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc)
    for k, v in items:
        key = f"{prefix}.{k}" if isinstance(k, str) and prefix else \
            (k if isinstance(k, str) else f"{prefix}[{k}]")
        if isinstance(v, dict | list):
            _check_numbers(v, where, key)
        elif isinstance(v, int) and not isinstance(v, bool) and abs(v) > MAX_INT:
            raise ConfigError(f"{where}: field '{key}': an integer of {len(str(abs(v)))} "
                              f"digits, out of range (expected |x| <= 2^53)")
    if not isinstance(doc, dict):
        return
    for k, v in doc.items():
        if not isinstance(k, str) or not (k in ("seed", "seeds") or k.endswith("_seed")):
            continue
        key = f"{prefix}.{k}" if prefix else k
        for s in (v if isinstance(v, list) else [v]):
            if isinstance(s, int) and not isinstance(s, bool) and not 0 <= s <= MAX_SEED:
                raise ConfigError(f"{where}: field '{key}': expected seeds 0..{MAX_SEED}, "
                                  f"got {s}")


def _references(doc, prefix: str = ""):
    """(dotted key, value) of every string under a key of :data:`REFERENCE_KEYS`."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc)
    for k, v in items:
        key = f"{prefix}.{k}" if isinstance(k, str) and prefix else \
            (k if isinstance(k, str) else f"{prefix}[{k}]")
        if isinstance(v, dict | list):
            yield from _references(v, key)
        elif isinstance(v, str) and isinstance(k, str) and k in REFERENCE_KEYS and v:
            yield key, v


def expand(path: str | Path, chain: tuple = ()) -> list[Path]:
    """An input and every file it names, as given (relative references resolved against
    the folder of the file that names them); TOML files are read and checked.

    Parameters
    ----------
    path : str or Path
    chain : tuple of Path
        The real paths of the files that led here (cycle check).

    Returns
    -------
    list of Path

    Raises
    ------
    ConfigError
        A FIFO, device or socket; a cycle of references or a chain deeper than
        :data:`MAX_DEPTH`; an integer out of range; a seed out of range.
    """
    path = Path(path)
    check_regular(path)
    out = [path]
    if path.suffix.lower() != ".toml" or not path.is_file():
        return out
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return out  # the command's reader gives the message
    _check_numbers(doc, str(path))
    here = (*chain, real(path))
    for key, ref in _references(doc):
        target = path.parent / ref if not Path(ref).is_absolute() else Path(ref)
        if not target.exists():
            continue  # the reader names the missing file
        r = real(target)
        if r in here:
            whom = "its own file" if r == here[-1] else f"{target}, which names it back"
            raise ConfigError(f"{path}: field '{key}': names {whom} (a cycle of file "
                              "references)")
        if len(here) >= MAX_DEPTH:
            raise ConfigError(f"{path}: field '{key}': file references nested more than "
                              f"{MAX_DEPTH} deep")
        out += expand(target, here)
    return out


# --------------------------------------------------------------------------- outputs

def name_max(folder: Path) -> int:
    """The file system's longest file name in ``folder`` (or its nearest existing
    ancestor), in bytes; 255 where it cannot be asked.

    Parameters
    ----------
    folder : Path

    Returns
    -------
    int
    """
    d = _existing_dir(folder)
    try:
        return int(os.pathconf(d, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):
        return 255


def _existing_dir(p: Path) -> Path:
    while not p.is_dir() and p != p.parent:
        p = p.parent
    return p


def check_name(path: str | Path) -> None:
    """Refuse an output whose name, or a temporary sibling of it, exceeds the file
    system's name limit (before any work, not when the result is written).

    Parameters
    ----------
    path : str or Path

    Raises
    ------
    SpinectlError
    """
    path = Path(path)
    limit = name_max(path.parent)
    for part in path.parts[:-1]:
        if len(os.fsencode(part)) > limit:
            raise SpinectlError(f"{path}: the folder name {part[:40]}... is "
                                f"{len(os.fsencode(part))} bytes, over the file system's "
                                f"{limit}-byte limit")
    n = len(os.fsencode(path.name))
    longest = n + _TMP_EXTRA + len(os.fsencode(path.suffix))
    if longest > limit:
        raise SpinectlError(f"{path}: the name is {n} bytes; its temporary sibling would be "
                            f"{longest}, over the file system's {limit}-byte limit (expected "
                            f"a name of at most {limit - _TMP_EXTRA - len(path.suffix)} "
                            "bytes)")


def check_link(path: str | Path) -> Path:
    """An output that is a symbolic link: refused when dangling, else written through
    (the real path is returned).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Path
        ``path`` itself, or the real path of the link's target.

    Raises
    ------
    SpinectlError
    """
    path = Path(path)
    if path.is_symlink():
        if not path.exists():
            raise SpinectlError(f"{path}: a symbolic link to {os.readlink(path)}, which does "
                                "not exist; remove the link or give the path to write")
        return real(path)
    return path


def _lock_path(out: Path) -> Path:
    r = real(out)
    tag = hashlib.sha256(os.fsencode(str(r))).hexdigest()[:16]
    return _existing_dir(r.parent) / f".spinectl-{tag}.lock"


def lock_address(out: str | Path) -> str:
    """The Linux abstract socket address that locks the output ``out`` (by its real
    path): bound while a command writes ``out``, gone with the process however it ends.

    Parameters
    ----------
    out : str or Path

    Returns
    -------
    str
    """
    return "\0spinectl-output-" + hashlib.sha256(os.fsencode(str(real(out)))).hexdigest()[:40]


def _busy(out) -> SpinectlError:
    return SpinectlError(f"{out}: another spinectl command is writing this output now; wait "
                         "for it to end or write elsewhere")


def lock(out: str | Path) -> None:
    """Lock the output ``out`` for the running session (no-op outside one). On Linux the
    lock is an abstract socket (nothing on disk, released when the process ends, even
    by SIGKILL); elsewhere an ``flock`` on a small file beside the output, removed at
    the end.

    Parameters
    ----------
    out : str or Path

    Raises
    ------
    SpinectlError
        Another command holds the lock.
    """
    if _SESSION is None:
        return
    if sys.platform.startswith("linux"):
        addr = lock_address(out)
        if any(k == addr for k, _ in _SESSION.locks):
            return
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.bind(addr)
        except OSError:
            sock.close()
            raise _busy(out) from None
        _SESSION.locks.append((addr, sock))
        return
    _lock_file(out)


def _lock_file(out) -> None:
    lp = _lock_path(Path(out))
    if any(k == lp for k, _ in _SESSION.locks):
        return
    for _ in range(10):
        try:
            fd = os.open(lp, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError:
            return  # no lock file can be made here: the command's checks name the folder
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise _busy(out) from None
        try:  # the file may have been removed by the command that held it: lock anew
            same = os.fstat(fd).st_ino == os.stat(lp).st_ino
        except OSError:
            same = False
        if same:
            _SESSION.locks.append((lp, fd))
            _signals.register(lp)
            return
        os.close(fd)


def _unlock(key, handle) -> None:
    if isinstance(handle, socket.socket):
        handle.close()
        return
    try:
        key.unlink(missing_ok=True)
    except OSError:
        pass
    _signals.forget(key)
    os.close(handle)


def guard(outputs, inputs, protected=()) -> None:
    """Check a command's outputs against its inputs, before any work, and lock them.

    Parameters
    ----------
    outputs : iterable of path
        Files or folders the command writes (None entries skipped).
    inputs : iterable of path
        Files or folders it reads (None skipped; TOML files are followed, see
        :func:`expand`).
    protected : iterable of path
        Folders no output may be, or hold (the shipped data and code).

    Raises
    ------
    SpinectlError
        One line naming the output, or the input, that is wrong.
    """
    ins: dict[Path, Path] = {}
    for p in inputs:
        if p is not None:
            for q in expand(p):
                if q.exists():
                    ins.setdefault(real(q), q)
    outs = [Path(o) for o in outputs if o is not None]
    seen: dict[Path, Path] = {}
    for o in outs:
        check_link(o)
        check_name(o)
        r = real(o)
        if r in seen:
            raise SpinectlError(f"{o}: given twice as an output (also as {seen[r]})")
        seen[r] = o
        for src, given in ins.items():
            if src == r or r in src.parents:
                raise SpinectlError(_clash(o, given, src == r))
        for d in protected:
            d = real(d)
            if d == r or r in d.parents:
                raise SpinectlError(f"{o}: holds spinectl's own files ({d}); write the "
                                    "output elsewhere")
    for o in outs:
        lock(o)
