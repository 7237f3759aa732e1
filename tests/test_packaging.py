"""pyproject.toml lists every package, so an installed (non-editable) spinectl is whole."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_subpackage_is_installed():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(cfg["tool"]["setuptools"]["packages"])
    for top in ("spinectl", "identification"):
        for init in (ROOT / top).rglob("__init__.py"):
            name = ".".join(init.parent.relative_to(ROOT).parts)
            assert name in listed, f"{name} is missing from [tool.setuptools] packages"
    assert "spinectl.data" in listed


def test_every_template_is_package_data():
    """The jinja2 templates (report page, exported C and README) ship in the wheel: each
    file under spinectl/templates matches a package-data pattern of "spinectl"."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = cfg["tool"]["setuptools"]["package-data"]["spinectl"]
    pkg = ROOT / "spinectl"
    files = [p for p in (pkg / "templates").rglob("*") if p.is_file()]
    assert any(p.parent.name == "export" for p in files)
    for p in files:
        rel = p.relative_to(pkg)
        assert any(rel.match(pat) for pat in patterns), f"{rel} is not package data"
