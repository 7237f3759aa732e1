"""Every public function, class and method has a numpydoc docstring that documents its
parameters (in the manner of python-control's docstring tests). Public: the names of
public modules, and those of private modules (``_name``) that their package re-exports."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re

import pytest

import identification
import spinectl

#: Modules not imported here: optional heavy dependencies or entry points with side effects.
SKIP_MODULES = ("spinectl.fea.mesh", "spinectl.fea.solve", "spinectl.fea.sweep",
                "spinectl.cli.__main__", "spinectl.gains._ship")


def public_modules():
    """Every module of the two packages, private ones included (their public names are the
    ones the packages re-export)."""
    for pkg in (spinectl, identification):
        yield pkg.__name__
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if info.name not in SKIP_MODULES:
                yield info.name


def exported(modname: str, name: str) -> bool:
    """A name of a public module, or of a private one (``_name``) that its package
    re-exports: the package's API. Helpers private modules keep to themselves are not."""
    parts = modname.split(".")
    if not any(p.startswith("_") for p in parts):
        return True
    k = next(i for i, p in enumerate(parts) if p.startswith("_"))
    parent = importlib.import_module(".".join(parts[:k]))
    return getattr(parent, name, None) is getattr(importlib.import_module(modname), name)


def public_objects():
    """(qualified name, object) of every public function, class and method defined in the
    package (private modules included: their public names are re-exported)."""
    seen = set()
    for modname in public_modules():
        try:
            mod = importlib.import_module(modname)
        except ImportError:  # an optional extra that is not installed
            continue
        for name, obj in vars(mod).items():
            if name.startswith("_") or id(obj) in seen:
                continue
            if not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue
            if getattr(obj, "__module__", "") != modname:
                continue
            if not exported(modname, name):
                continue
            seen.add(id(obj))
            yield f"{modname}.{name}", obj
            if inspect.isclass(obj):
                for mname, m in vars(obj).items():
                    if mname.startswith("_"):
                        continue
                    f = m.__func__ if isinstance(m, classmethod | staticmethod) else m
                    if inspect.isfunction(f):
                        yield f"{modname}.{name}.{mname}", f


OBJECTS = dict(public_objects())


def documented_names(doc: str) -> set[str]:
    """Names in the "Parameters" (and "Other Parameters") sections of a numpydoc docstring."""
    names = set()
    for sec in re.finditer(r"^\s*(?:Other )?Parameters\n\s*-+\n(.*?)(?:\n\s*\n\s*[A-Z][a-z]+"
                           r"(?: [A-Z][a-z]+)?\n\s*-+\n|\Z)", doc, flags=re.S | re.M):
        for line in sec.group(1).splitlines():
            m = re.match(r"^\s*(\*{0,2}[A-Za-z_][\w, *]*?)\s*(?::|$)", line)
            if m and not line.startswith("        "):
                for n in m.group(1).split(","):
                    names.add(n.strip().lstrip("*"))
    return names


def parameters(f) -> list[str]:
    try:
        sig = inspect.signature(f)
    except (TypeError, ValueError):
        return []
    return [p for p in sig.parameters if p not in ("self", "cls")]


@pytest.mark.parametrize("name", sorted(OBJECTS))
def test_public_name_has_a_docstring(name):
    obj = OBJECTS[name]
    doc = inspect.getdoc(obj) if inspect.isclass(obj) else obj.__doc__
    assert doc and doc.strip(), f"{name} has no docstring"


@pytest.mark.parametrize("name", sorted(n for n, o in OBJECTS.items()
                                        if inspect.isfunction(o) and len(parameters(o)) > 0))
def test_parameters_are_documented(name):
    f = OBJECTS[name]
    doc = inspect.cleandoc(f.__doc__ or "")
    missing = [p for p in parameters(f) if p not in documented_names(doc)]
    assert not missing, f"{name}: parameters not in its Parameters section: {missing}"
