"""Sphinx configuration of the spinectl documentation.

Built offline: no intersphinx inventories are fetched, and the notebooks are rendered
from their stored outputs (they are not executed by the build).
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MPLBACKEND", "Agg")

import spinectl  # noqa: E402

project = "spinectl"
author = "the spinectl developers"
copyright = "the spinectl developers"  # noqa: A001
release = version = spinectl.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",  # MathJax served from the site itself (readable offline)
    "numpydoc",
    "myst_nb",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "notebooks/.ipynb_checkpoints"]
templates_path = ["_templates"]

# notebooks: shown as stored (they are stored executed), never run by the build
nb_execution_mode = "off"
nb_merge_streams = True
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

# API reference: one page per public name, from the numpydoc docstrings
autosummary_generate = True
autosummary_ignore_module_all = False
autosummary_imported_members = True
autodoc_typehints = "none"
autodoc_default_options = {"members": False}
numpydoc_show_class_members = True
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_attributes_as_param_list = False


def _api() -> dict:
    """What each module page of the API reference documents.

    A module lists the names of its ``__all__`` (or, without one, the functions and
    classes it defines). Each object gets one page, under the listed module that is the
    longest prefix of the module defining it (``spinectl.gains`` for ``PIGains``, defined
    in ``spinectl.gains._pigains``); the other modules that list it link to that page.
    Names from other packages (``pathlib.Path``) are left to their own documentation.
    """
    import importlib
    import inspect

    mods = re.findall(r"^   ((?:spinectl|identification)[\w.]*)$",
                      (HERE / "api" / "index.rst").read_text(), flags=re.M)
    listed: dict[str, dict[str, object]] = {}
    for name in mods:
        mod = importlib.import_module(name)
        names = getattr(mod, "__all__", None)
        if names is None:
            names = [k for k, v in vars(mod).items()
                     if not k.startswith("_") and (inspect.isfunction(v) or inspect.isclass(v))
                     and getattr(v, "__module__", "") == name]
        listed[name] = {k: getattr(mod, k) for k in names}

    def home(obj, candidates):
        where = getattr(obj, "__module__", "") or ""
        inside = [m for m in candidates if where == m or where.startswith(m + ".")]
        return max(inside, key=len) if inside else None

    homes: dict[int, str] = {}
    for members in listed.values():
        for obj in members.values():
            if inspect.isfunction(obj) or inspect.isclass(obj):
                owners = [m for m, mem in listed.items() if any(o is obj for o in mem.values())]
                h = home(obj, owners)
                if h is not None:
                    homes[id(obj)] = h
    api = {}
    for name, members in listed.items():
        page = {"functions": [], "classes": [], "exceptions": [], "elsewhere": []}
        for key, obj in sorted(members.items()):
            if not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue
            h = homes.get(id(obj))
            if h is None:
                continue
            if h != name:
                page["elsewhere"].append(f"{h}.{key}" if hasattr(importlib.import_module(h), key)
                                         else f"{obj.__module__}.{obj.__qualname__}")
            elif inspect.isclass(obj) and issubclass(obj, BaseException):
                page["exceptions"].append(key)
            elif inspect.isclass(obj):
                page["classes"].append(key)
            else:
                page["functions"].append(key)
        api[name] = page
    return api


#: Plain-text math that reStructuredText would read as markup: a bar (``|tau*|``, an
#: absolute value, not a substitution) and a subscript's underscore before a sign or a
#: space (``d_-1``, not a hyperlink reference).
_PLAIN = re.compile(r"(\|)|(?<=\w)(_)(?=[-+\s,.;:)]|$)")


def _escape_plain_math(app, what, name, obj, options, lines):
    """The docstrings write their formulas as plain text (``|tau*|``, ``d_-1``); outside
    literal text and doctest blocks, the characters reStructuredText would take for markup
    are escaped."""
    literal = doctest = False
    indent = 0
    for k, line in enumerate(lines):
        stripped = line.strip()
        if literal and stripped and len(line) - len(line.lstrip()) <= indent:
            literal = False
        if stripped.startswith(">>>"):
            doctest = True
        elif not stripped:
            doctest = False
        if literal or doctest:
            continue
        parts = re.split(r"(``.*?``|`[^`]*`_{0,2})", line)
        lines[k] = "".join(p if p.startswith("`") else _PLAIN.sub(lambda m: "\\" + m.group(0), p)
                           for p in parts)
        if stripped.endswith("::"):
            literal, indent = True, len(line) - len(line.lstrip())


def setup(app):
    app.connect("autodoc-process-docstring", _escape_plain_math)


HERE = Path(__file__).resolve().parent
autosummary_context = {"api": _api()}

html_theme = "furo"
html_title = f"spinectl {release}"
html_static_path: list[str] = []
