"""The code fingerprint: a hash of every file whose content determines a result (the
sweep cache and the default gain schedules' cache are keyed by it)."""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path

from .io import data_path

_CODE_FP: str | None = None
def fingerprint_files() -> list[Path]:
    """Every file whose content determines a run's numbers: each source and template file
    of the installed package, its subpackages included, and the shipped data (the
    parameter files and tables). Controllers given as module:Class are user code and not
    part of it: pass --recompute after changing them."""
    here = Path(__file__).parent
    files = [f for f in here.rglob("*") if f.is_file() and "__pycache__" not in f.parts
             and f.suffix in (".py", ".j2", ".c", ".h", ".toml", ".csv")]
    try:
        data = Path(str(data_path("")))
        files += [f for f in data.glob("*") if f.suffix in (".toml", ".csv")
                  and not f.name.startswith("compare_")]  # sweep specs define tasks
    except Exception:  # pragma: no cover - data package missing
        pass
    return sorted(set(files))


def code_fingerprint() -> str:
    """Hash of the names and contents of :func:`fingerprint_files` (relative to the
    package)."""
    global _CODE_FP
    if _CODE_FP is None:
        _CODE_FP = hash_files(fingerprint_files(), Path(__file__).parent)
    return _CODE_FP


def hash_files(files, root: Path) -> str:
    """Hash (16 hex digits) of the names (relative to ``root``, else ``data/NAME``) and the
    contents of ``files``.

    Parameters
    ----------
    files : iterable of str or pathlib.Path
        The files to hash (in sorted order).
    root : pathlib.Path
        Directory the recorded names are relative to.

    Returns
    -------
    str
        The first 16 hex digits of the SHA-256 of names and contents.
    """
    h = hashlib.sha256()
    for p in sorted(files):
        try:
            name = str(Path(p).relative_to(root))
        except ValueError:
            name = "data/" + Path(p).name
        h.update(name.encode())
        h.update(Path(p).read_bytes())
    return h.hexdigest()[:16]


def _code_of(text: str, name: str) -> str:
    """The syntax tree of Python source without its docstrings (comments and layout are
    not in a tree), as text."""
    tree = ast.parse(text, filename=name)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(
                    getattr(body[0], "value", None), ast.Constant) and isinstance(
                    body[0].value.value, str):
                node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def hash_code(files, root: Path) -> str:
    r"""Hash (16 hex digits) of the names (relative to ``root``) and the code of Python
    ``files``: their docstrings, comments and layout left out, so that documentation
    does not change it.

    Parameters
    ----------
    files : iterable of str or pathlib.Path
        Python source files.
    root : pathlib.Path
        Directory the recorded names are relative to.

    Returns
    -------
    str
        The first 16 hex digits of the SHA-256 of names and code.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / "m.py").write_text("def f(x):\n    'Twice x.'\n    return 2 * x  # double\n")
    >>> a = hash_code([d / "m.py"], d)
    >>> _ = (d / "m.py").write_text("def f(x):\n    'Two times x.'\n    return 2*x\n")
    >>> hash_code([d / "m.py"], d) == a
    True
    >>> _ = (d / "m.py").write_text("def f(x):\n    return 3 * x\n")
    >>> hash_code([d / "m.py"], d) == a
    False
    """
    h = hashlib.sha256()
    for p in sorted(files):
        name = str(Path(p).relative_to(root))
        h.update(name.encode())
        h.update(_code_of(Path(p).read_text(), name).encode())
    return h.hexdigest()[:16]

