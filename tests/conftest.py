"""Fixtures shared across test modules."""

from types import SimpleNamespace

import pytest


@pytest.fixture(scope="session")
def default_comparison(tmp_path_factory):
    """The default comparison (``spinectl compare --out DIR``, no spec), run once for the
    whole session: ``out`` (the report folder), ``cache`` (its run cache), ``stderr``
    (what the command printed) and ``status`` (its exit status)."""
    import contextlib
    import io

    from spinectl import cli

    tmp = tmp_path_factory.mktemp("default-comparison")
    out, cache = tmp / "report", tmp / "cache"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = cli.main(["compare", "--out", str(out), "--cache", str(cache), "--quiet"])
    return SimpleNamespace(out=out, cache=cache, stderr=err.getvalue(), status=status)
