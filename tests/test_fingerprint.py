"""The sweep cache key covers every source file of the package, subpackages included."""

import shutil
from pathlib import Path

import spinectl
from spinectl import sweep


def test_every_source_file_of_the_package_is_in_the_cache_key():
    root = Path(spinectl.__file__).parent
    listed = set(sweep.fingerprint_files())
    sources = {p for p in root.rglob("*.py") if "__pycache__" not in p.parts}
    assert sources and sources <= listed
    assert any(p.parent.name == "gains" for p in listed)  # a subpackage's modules
    assert any(p.suffix == ".j2" for p in listed)  # templates
    assert any(p.name == "spine_p1.toml" for p in listed)  # the data it reads


def test_editing_a_module_of_a_subpackage_misses_the_cache(tmp_path):
    root = Path(spinectl.__file__).parent
    copy = tmp_path / "spinectl"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("__pycache__"))
    files = [copy / p.relative_to(root) for p in sweep.fingerprint_files()
             if root in p.parents]
    before = sweep.hash_files(files, copy)
    assert before == sweep.hash_files(files, copy)  # deterministic
    target = copy / "gains" / "_coupled.py"
    target.write_text(target.read_text() + "\n# edited\n")
    assert sweep.hash_files(files, copy) != before
