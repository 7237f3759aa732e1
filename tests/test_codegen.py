"""The compiled-library cache: owner-only, and a library is loaded only if its content
is the one that was built."""

from __future__ import annotations

import casadi as ca
import pytest

from spinectl import codegen

pytestmark = pytest.mark.skipif(not codegen.compile_enabled(), reason="no C compiler")


def square() -> ca.Function:
    x = ca.SX.sym("x")
    return ca.Function("sq_test", [x], [x * x])


def test_cache_folder_is_owner_only(tmp_path, monkeypatch):
    monkeypatch.setenv("SPINECTL_CACHE", str(tmp_path / "c"))
    assert codegen.cache_dir().stat().st_mode & 0o777 == 0o700


def test_a_tampered_library_is_rebuilt_not_loaded(tmp_path, monkeypatch):
    monkeypatch.setenv("SPINECTL_CACHE", str(tmp_path))
    lib = codegen.library_path(square())
    good = lib.read_bytes()
    assert lib.with_name(lib.name + ".sha256").read_text().strip() == codegen._digest(lib)
    lib.write_bytes(good[:-64] + b"\0" * 64)  # someone else's code in its place
    with pytest.warns(UserWarning, match="not the library that was built here"):
        again = codegen.library_path(square())
    assert again == lib and lib.read_bytes() != good[:-64] + b"\0" * 64
    assert codegen._trusted(lib)
    f = ca.external("sq_test", str(again))
    assert float(f(3.0)) == pytest.approx(9.0)
