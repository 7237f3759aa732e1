"""The README's Python examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_has_a_python_example():
    assert python_blocks()


@pytest.mark.slow
@pytest.mark.parametrize("k", range(len(python_blocks())))
def test_readme_python_block_runs(k, capsys):
    exec(compile(python_blocks()[k], f"README.md python block {k + 1}", "exec"), {})
    out = capsys.readouterr().out
    assert out.strip(), "the example prints its results"
