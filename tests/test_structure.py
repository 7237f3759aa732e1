"""The package's structure: layers that import downwards only, no import circle, no module
over 600 lines."""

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


def modules():
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            rel = f.relative_to(ROOT).with_suffix("")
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


def test_no_import_circle():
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
