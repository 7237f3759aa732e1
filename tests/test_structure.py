"""The package's structure: layers that import downwards only, no import circle between
components nor between modules (imports for type checking and inside functions count), no
module over 600 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("spinectl", "identification")

#: Layers: a module may import from its own layer or lower ones, never from a higher one.
LAYERS = {
    0: ("errors", "io", "fingerprint", "config", "data", "templates", "_watch", "_signals"),
    1: ("params", "flux", "lookup", "mechanics", "fluxmap"),
    2: ("model", "codegen", "scenarios", "scenario_limits", "metrics"),
    3: ("simulate", "linearize"),
    4: ("registry", "controllers", "cascaded", "gains", "mpc"),
    5: ("sweep", "report", "export", "design", "fea", "plots", "identification"),
    6: ("cli",),
}
LAYER = {name: k for k, names in LAYERS.items() for name in names}


def component(module: str) -> str | None:
    """``spinectl.gains._design`` -> ``gains``; ``identification.fit`` -> ``identification``."""
    parts = module.split(".")
    if parts[0] == "identification":
        return "identification"
    if parts[0] == "spinectl" and len(parts) > 1:
        return parts[1]
    return None


def modules(root: Path = ROOT, packages=PACKAGES):
    """(dotted name, path) of every module of ``packages`` under ``root``."""
    for pkg in packages:
        for f in sorted((root / pkg).rglob("*.py")):
            rel = f.relative_to(root).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join(parts), f


def imports(name: str, path: Path):
    """Every spinectl / identification module that ``name`` imports (anywhere in it)."""
    tree = ast.parse(path.read_text())
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[:len(base) - node.level + 1]
                mod = ".".join(stem + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if node.module is None or node.level:  # "from . import x": x may be a module
                for a in node.names:
                    yield f"{mod}.{a.name}", node.lineno
            yield mod, node.lineno


def edges():
    out = []
    for name, path in modules():
        src = component(name)
        if src is None:
            continue
        for target, line in imports(name, path):
            dst = component(target)
            if dst is not None and dst != src and dst in LAYER:
                out.append((src, dst, f"{path.relative_to(ROOT)}:{line}"))
    return out


def test_every_component_has_a_layer():
    comps = {component(n) for n, _ in modules()} - {None}
    assert comps <= set(LAYER), f"components without a layer: {sorted(comps - set(LAYER))}"


def test_imports_go_down_the_layers():
    bad = [f"{where}: {src} (layer {LAYER[src]}) imports {dst} (layer {LAYER[dst]})"
           for src, dst, where in edges() if LAYER[dst] > LAYER[src]]
    assert not bad, "\n".join(bad)


def module_imports(name: str, path: Path, known):
    """(module, line) of every module of ``known`` that module ``name`` imports: the module
    an import reads from (``from .a import f``: ``a``; ``from . import a``: ``a``, not the
    package; ``from . import f``: the package's ``__init__``); every import statement, those
    under ``if TYPE_CHECKING:`` and inside functions too."""
    base = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                hit = next((".".join(parts[:k]) for k in range(len(parts), 0, -1)
                            if ".".join(parts[:k]) in known), None)
                if hit:
                    yield hit, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[:len(base) - node.level + 1]
                mod = ".".join(stem + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                if f"{mod}.{a.name}" in known:
                    yield f"{mod}.{a.name}", node.lineno
                elif mod in known:
                    yield mod, node.lineno


def module_graph(root: Path = ROOT, packages=PACKAGES) -> dict[str, dict[str, str]]:
    """Module -> {module it imports: where (``file:line`` of the first import)}."""
    found = dict(modules(root, packages))
    graph: dict[str, dict[str, str]] = {}
    for name, path in found.items():
        out = graph.setdefault(name, {})
        for target, line in module_imports(name, path, found):
            if target != name:
                out.setdefault(target, f"{path.relative_to(root)}:{line}")
    return graph


def circles(graph: dict[str, dict[str, str]]) -> list[list[str]]:
    """The import circles of ``graph``: its strongly connected components of more than one
    module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while not comp or comp[-1] != v:
                comp.append(stack.pop())
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def describe(graph, circle) -> str:
    """A circle as the imports that close it: ``a -> b (file:line)``."""
    inside = set(circle)
    return "; ".join(f"{a} -> {b} ({where})" for a in circle
                     for b, where in sorted(graph[a].items()) if b in inside)


def test_no_import_circle_between_modules():
    graph = module_graph()
    found = [describe(graph, c) for c in circles(graph)]
    assert not found, "\n".join(found)


def test_the_module_circle_check_finds_a_circle_through_type_checking(tmp_path):
    """Negative control: two modules that import each other, one of them only for type
    checking, are a circle; importing a sibling through the package (``from . import a``)
    and the package's ``__init__`` importing its modules are not."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from .a import A\nfrom .c import C\n")
    (pkg / "a.py").write_text("from .b import B\n\n\nclass A(B):\n    pass\n")
    (pkg / "b.py").write_text("from __future__ import annotations\n\n"
                              "from typing import TYPE_CHECKING\n\n"
                              "if TYPE_CHECKING:\n    from .a import A\n\n\n"
                              "class B:\n    def copy(self) -> A: ...\n")
    (pkg / "c.py").write_text("from . import a\n\n\nclass C(a.A):\n    pass\n")
    graph = module_graph(tmp_path, ("pkg",))
    assert graph["pkg.c"] == {"pkg.a": "pkg/c.py:1"}
    assert circles(graph) == [["pkg.a", "pkg.b"]]
    assert describe(graph, ["pkg.a", "pkg.b"]) == ("pkg.a -> pkg.b (pkg/a.py:1); "
                                                   "pkg.b -> pkg.a (pkg/b.py:6)")
    (pkg / "b.py").write_text("class B:\n    pass\n")
    assert circles(module_graph(tmp_path, ("pkg",))) == []


def test_no_import_circle():
    """Between components (packages of spinectl, and identification)."""
    graph: dict[str, set] = {}
    for src, dst, _ in edges():
        graph.setdefault(src, set()).add(dst)

    def reach(a, seen):
        for b in graph.get(a, ()):
            if b not in seen:
                seen.add(b)
                reach(b, seen)
        return seen

    circles = sorted(f"{a} <-> {b}" for a in graph for b in graph[a]
                     if a < b and a in reach(b, set()))
    assert not circles, circles


@pytest.mark.parametrize("name, path", list(modules()), ids=lambda v: str(v))
def test_no_module_over_600_lines(name, path):
    n = len(path.read_text().splitlines())
    assert n <= 600, f"{path.relative_to(ROOT)} has {n} lines"


#: Modules allowed to parse CSV text with pandas directly, and why.
CSV_PARSERS = {
    "spinectl.io._csv": "the one CSV reader",
    "spinectl.gains._files": "reads back its own cache of a designed schedule (a bad file "
                             "is a cache miss, not an input error)",
}


def test_one_csv_reader():
    """Every CSV input is read by :mod:`spinectl.io` (one set of row and column messages);
    no other module calls pandas' CSV parser."""
    def parses_csv(path):
        return any(isinstance(n, ast.Call) and getattr(n.func, "attr", None) == "read_csv"
                   for n in ast.walk(ast.parse(path.read_text())))

    found = sorted(name for name, path in modules()
                   if name not in CSV_PARSERS and parses_csv(path))
    assert not found, f"modules that parse CSV themselves: {found}"


def test_library_errors_name_no_flags():
    """Library errors name fields, files and parameters (``force=True``), never the
    command line's flags (``--force``): the CLI shows its flags (``errors.as_flags``)."""
    import re

    flag = re.compile(r"(?<![\w-])--[a-z][a-z-]+")
    found = []
    for name, path in modules():
        if name.startswith("spinectl.cli") or name == "identification.synthetic":
            continue  # the command lines themselves
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Raise) and node.exc is not None:
                for c in ast.walk(node.exc):
                    if isinstance(c, ast.Constant) and isinstance(c.value, str) \
                            and flag.search(c.value):
                        found.append(f"{name}:{node.lineno}: {flag.search(c.value)[0]}")
    assert not found, found


def _help_commands():
    from spinectl.cli import COMMANDS

    return [[]] + [[c] for c in ["simulate", *COMMANDS]]


@pytest.mark.parametrize("command", _help_commands(), ids=lambda c: " ".join(c) or "spinectl")
def test_the_help_and_the_package_import_are_light(command):
    """``spinectl --help``, every ``spinectl COMMAND --help`` and ``import spinectl`` load
    no numerics (CasADi, SciPy, numpy): a command's library is imported only when that
    command runs."""
    import subprocess
    import sys

    code = "\n".join([
        "import contextlib, io, sys",
        "import spinectl",
        "from spinectl.cli import main",
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):",
        f"    main({[*command, '--help']!r})",
        "print(sorted({'casadi', 'scipy', 'numpy'} & set(sys.modules)))"])
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=ROOT, check=False)
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout + r.stderr


def test_the_export_options_offer_what_the_exporter_builds():
    """``spinectl export-c``'s --arch and --precision choices, spelled out for a light
    ``--help``, are the exporter's architectures and precisions."""
    from spinectl.cli.export import ARCH_CHOICES, PRECISION_CHOICES
    from spinectl.export import ARCHS, PRECISIONS

    assert sorted(ARCH_CHOICES) == sorted(ARCHS)
    assert sorted(PRECISION_CHOICES) == sorted(PRECISIONS)
