"""The documentation: the model page covers every equation the code cites and every
parameter of the shipped spine, nothing cites a file outside the repository, the
docstrings' examples run, and the Sphinx site builds without a warning."""

from __future__ import annotations

import doctest
import importlib
import io
import json
import pkgutil
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import identification
import spinectl

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
MODEL_PAGE = DOCS / "model.md"
#: Where the code cites the paper: the two packages' sources, templates and data.
CODE = [ROOT / "spinectl", ROOT / "identification"]
CODE_SUFFIXES = {".py", ".j2", ".toml", ".md", ".css"}
#: "eq 16", "eq-20", "Eq. 17", "eqs 12-14", "eq 10, 11", "eq (16)", "equation 5".
EQ = re.compile(r"\b(?:eqs?|equations?)\b\.?[ -]?\(?(\d+)\)?((?:\s*(?:[-–]|,|and)\s*\d+)*)",
                re.I)
#: "Fig 16", "Figs 13-14", "Fig. 8"; "Table III".
FIG = re.compile(r"\bFigs?\.? ?(\d+)((?:\s*(?:[-–]|,|and)\s*\d+)*)")
TABLE = re.compile(r"\bTable (I{1,3}|IV)\b")
#: Modules the doctest collection does not import (as tests/test_docstrings.py).
SKIP_MODULES = ("spinectl.fea.mesh", "spinectl.fea.solve", "spinectl.fea.sweep",
                "spinectl.cli.__main__", "spinectl.gains._ship")
#: Entry points whose docstrings must carry a runnable example.
ENTRY_POINTS = [
    "spinectl.params._load.load_params", "spinectl.params._load.SpineParams",
    "spinectl.model.Spine", "spinectl.simulate.run", "spinectl.controllers",
    "identification.fit.fit_flux", "identification.steps.fit_steps",
    "spinectl.lookup.TorqueTable", "spinectl.linearize._linear.linearize",
    "spinectl.linearize._trim.trim", "spinectl.gains._schedule.schedule",
    "spinectl.gains._check.certify_schedule", "spinectl.export._export.export_c",
    "spinectl.mpc._controller.NMPC",
]
#: The spine file's tables that describe the plant and its fixed controllers: every key
#: is on the model page with its status ([gains] and [mpc] are settings, documented by
#: their records).
MODEL_TABLES = ("mechanics", "load", "electrical", "flux", "geometry", "timing", "control")


def numbers(pattern: re.Pattern, text: str) -> set[int]:
    """Every number a citation pattern names in ``text``, ranges expanded (``eq 12-14``
    is 12, 13 and 14; ``eq 10, 11`` is 10 and 11)."""
    out: set[int] = set()
    for m in pattern.finditer(text):
        first = int(m.group(1))
        out.add(first)
        prev = first
        for sep, num in re.findall(r"\s*([-–]|,|and)\s*(\d+)", m.group(2)):
            k = int(num)
            if sep in "-–" and k > prev:
                out.update(range(prev, k + 1))
            else:
                out.add(k)
            prev = k
    return out


def single_numbers(pattern: re.Pattern, text: str) -> set[int]:
    """The numbers a page names one by one (``eq 13``), not only inside a range."""
    return {int(m.group(1)) for m in pattern.finditer(text)} | {
        int(k) for m in pattern.finditer(text)
        for k in re.findall(r"(?:,|and)\s*(\d+)", m.group(2))}


def code_text() -> str:
    parts = []
    for top in CODE:
        for path in sorted(top.rglob("*")):
            if path.suffix in CODE_SUFFIXES and "__pycache__" not in path.parts:
                parts.append(path.read_text(errors="replace"))
    return "\n".join(parts)


def doc_pages() -> dict[str, str]:
    return {str(p.relative_to(DOCS)): p.read_text() for p in sorted(DOCS.rglob("*.md"))
            if "_build" not in p.parts}


def test_citation_patterns_read_the_forms_the_code_writes():
    text = "eq 16; eq-20 table; Eq. 17; eqs 12-14; (eq 10, 11); eq (21); Figs 13-14, Fig 8"
    assert numbers(EQ, text) == {10, 11, 12, 13, 14, 16, 17, 20, 21}
    assert numbers(FIG, text) == {8, 13, 14}
    assert single_numbers(EQ, "eq 12-14 and eq 16") == {12, 16}


def test_model_page_covers_every_equation_the_code_cites():
    cited = numbers(EQ, code_text())
    assert {16, 19, 20} <= cited  # the collection reads the code's citations
    page = MODEL_PAGE.read_text()
    missing = sorted(cited - single_numbers(EQ, page))
    assert not missing, f"docs/model.md does not give eq {missing}, which the code cites"


def test_the_check_sees_an_equation_the_page_lacks():
    page = MODEL_PAGE.read_text()
    assert 99 not in single_numbers(EQ, page)
    assert 99 in numbers(EQ, code_text() + "\n# the eq 99 term")


def test_site_names_every_figure_and_table_the_code_cites():
    code = code_text()
    site = "\n".join(doc_pages().values())
    missing = sorted(numbers(FIG, code) - numbers(FIG, site))
    assert not missing, f"no docs page names Fig {missing}"
    tables = set(TABLE.findall(code)) - set(TABLE.findall(site))
    assert not tables, f"no docs page names Table {sorted(tables)}"


def test_model_page_names_the_paper():
    assert ("Modeling and Control of a Bioinspired, Distributed Electromechanical Actuator "
            "System Emulating a Biological Spine") in " ".join(MODEL_PAGE.read_text().split())


def test_model_page_gives_every_parameter_of_the_plant_with_its_status():
    spine = tomllib.loads((ROOT / "data" / "spine_p1.toml").read_text())
    rows = {m.group(1): m.group(0) for m in re.finditer(r"^\| `(\w+)` \|.*$",
                                                           MODEL_PAGE.read_text(), re.M)}
    for table in MODEL_TABLES:
        for key in spine[table]:
            assert key in rows, f"[{table}] {key} is not on the model page"
            cells = [c.strip() for c in rows[key].strip("|").split("|")]
            assert len(cells) == 5, rows[key]  # key, value, unit, status, why
            assert re.search(r"sourced|derived|assumed", cells[3]), rows[key]
            assert cells[2] and cells[4], f"{key}: unit and reason are stated"


def test_nothing_cites_a_file_outside_the_repository():
    outside = ("DESIGN" + ".md", "/work/" + "shared")
    hits = []
    for top in ("spinectl", "identification", "tests", "data", "notebooks", "docs"):
        for path in (ROOT / top).rglob("*"):
            if path.is_file() and "_build" not in path.parts and "generated" not in path.parts \
                    and path.suffix not in {".pyc", ".so", ".png"}:
                text = path.read_text(errors="replace")
                hits += [f"{path.relative_to(ROOT)}: {s}" for s in outside if s in text]
    readme = (ROOT / "README.md").read_text()
    hits += [f"README.md: {s}" for s in outside if s in readme]
    assert not hits, hits


def test_readme_is_short_and_says_where_the_docs_are():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    assert "docs/" in readme and "sphinx-build" in readme and "CHANGELOG.md" in readme


def test_docs_hold_no_history_of_earlier_versions():
    for name, text in doc_pages().items():
        for word in ("old path", "new path", "earlier version", "previously"):
            assert word not in text.lower(), f"docs/{name}: '{word}'"


# ------------------------------------------------------------------ doctests

def modules():
    for pkg in (spinectl, identification):
        yield pkg.__name__
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if info.name not in SKIP_MODULES:
                yield info.name


def collect_doctests() -> dict[str, doctest.DocTest]:
    finder = doctest.DocTestFinder(exclude_empty=True)
    found: dict[str, doctest.DocTest] = {}
    for name in modules():
        try:
            mod = importlib.import_module(name)
        except ImportError:  # an optional extra that is not installed
            continue
        for test in finder.find(mod, name):
            if test.examples:
                found.setdefault(test.name, test)
    return found


DOCTESTS = collect_doctests()


def test_at_least_fifteen_doctests_and_every_entry_point_has_one():
    assert len(DOCTESTS) >= 15, sorted(DOCTESTS)
    missing = [name for name in ENTRY_POINTS if name not in DOCTESTS]
    assert not missing, f"no Examples section: {missing}"


@pytest.mark.parametrize("name", sorted(DOCTESTS))
def test_docstring_example_runs(name):
    test = DOCTESTS[name]
    out = io.StringIO()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    runner.run(test, out=out.write, clear_globs=True)
    assert runner.failures == 0, out.getvalue()


# ------------------------------------------------------------------ the site

@pytest.mark.slow
def test_docs_build_without_warnings(tmp_path):
    pytest.importorskip("sphinx")
    pytest.importorskip("myst_nb")
    html = tmp_path / "html"
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-d", str(tmp_path / "doctrees"), str(DOCS), str(html)],
        capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0 and "WARNING" not in proc.stderr, proc.stderr[-4000:]
    assert (html / "model.html").is_file() and (html / "api" / "index.html").is_file()
    assert (html / "_static" / "mathjax" / "tex-chtml.js").is_file()  # math without a network
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        page = (html / "notebooks" / f"{nb.stem}.html").read_text()
        assert page.count("<img") >= stored_images(nb), f"{nb.name}: figures missing on the site"


def stored_images(path: Path) -> int:
    """Image outputs stored in a notebook (the site shows them; the build runs nothing)."""
    nb = json.loads(path.read_text())
    return sum("image/png" in out.get("data", {}) for cell in nb["cells"]
               for out in cell.get("outputs", []))


def test_every_notebook_is_stored_with_its_figures():
    """The site shows the notebooks as stored: each must be stored executed, figures and
    all (tests/test_notebooks.py executes them afresh)."""
    empty = [p.name for p in sorted((ROOT / "notebooks").glob("*.ipynb")) if not stored_images(p)]
    assert not empty, f"stored without figures: {empty}"
