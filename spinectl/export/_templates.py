"""The C and Markdown templates of the exported folder (``spinectl/templates/export``).

Plain-text jinja2 templates (no HTML escaping), rendered with every field required
(a missing one raises). Two filters reproduce Python's format specs: ``g`` is
``format(value, "g")`` and ``repr`` is ``repr(value)`` (a float's shortest round-trip
digits, e.g. for the sample time in seconds).
"""

from __future__ import annotations

from pathlib import Path

import jinja2

#: Folder of the exporter's templates (package data).
TEMPLATE_DIR = Path(__file__).resolve().parents[1] / "templates" / "export"

_ENV = jinja2.Environment(
    loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)), autoescape=False,
    undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
_ENV.filters["g"] = lambda v: format(v, "g")
_ENV.filters["repr"] = repr


def render(template: str, **fields) -> str:
    """Text of one template of the exported folder.

    Parameters
    ----------
    template : str
        File name under :data:`TEMPLATE_DIR` (``header.h.j2``, ``wrapper.c.j2``,
        ``harness.c.j2``, ``README.md.j2``).
    **fields
        The values the template names (sizes, names, formatted numbers).

    Returns
    -------
    str
        The rendered text.
    """
    return _ENV.get_template(template).render(**fields)
