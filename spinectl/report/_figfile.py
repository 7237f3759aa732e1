"""A figure's bytes: PNG or SVG (:func:`save`), their MIME type and the data URI the
page embeds them with."""

from __future__ import annotations

import base64
import io as _io
import re
from urllib.parse import quote

import matplotlib

#: Resolution of the PNGs [dots per inch]: a figure of
#: :data:`spinectl.report._figures.WIDTH_IN` (6.4 in) is 640 px wide.
DPI = 100
#: Resolution of the data lines an SVG figure holds as an image (long time series).
RASTER_DPI = 150
#: Formats :func:`save` writes.
FORMATS = ("png", "svg")


def save(fig, fmt: str = "png") -> bytes:
    """A figure's bytes.

    Parameters
    ----------
    fig : Figure
        The figure.
    fmt : {"png", "svg"}
        PNG at :data:`DPI`, or SVG with its text as text (the lines drawn
        ``rasterized`` as an image at :data:`RASTER_DPI`); the images in
        :data:`COLORS` colours (a sixth of the bytes); the same input gives the same
        bytes.

    Returns
    -------
    bytes
    """
    buf = _io.BytesIO()
    if fmt == "png":
        fig.savefig(buf, format="png", dpi=DPI)
        return _few_colours(buf.getvalue())
    if fmt != "svg":
        raise ValueError(f"figure format {fmt!r}: one of {FORMATS}")
    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "spinectl"}):
        fig.savefig(buf, format="svg", dpi=RASTER_DPI, metadata={"Date": None})
    return re.sub(rb"data:image/png;base64,([A-Za-z0-9+/=\s]+)",
                  lambda m: b"data:image/png;base64," + base64.b64encode(
                      _few_colours(base64.b64decode(m.group(1)))), buf.getvalue())


#: Colours of a figure's image (antialiased lines on white: 128 look the same).
COLORS = 128


def _few_colours(png: bytes) -> bytes:
    """A PNG in at most :data:`COLORS` colours (a palette, its transparency kept)."""
    from PIL import Image

    im = Image.open(_io.BytesIO(png))
    im = im.convert("RGBA" if "A" in im.getbands() else "RGB")
    out = _io.BytesIO()
    im.quantize(COLORS, method=Image.Quantize.FASTOCTREE).save(out, format="PNG", optimize=True)
    return out.getvalue() if out.tell() < len(png) else png


def mime_type(data: bytes) -> str:
    """The MIME type of a figure's bytes (:func:`save`).

    Parameters
    ----------
    data : bytes
        PNG or SVG.

    Returns
    -------
    str
        ``"image/png"`` or ``"image/svg+xml"``.
    """
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "image/png"
    if b"<svg" in data[:2000]:
        return "image/svg+xml"
    raise ValueError("a figure is PNG or SVG")


#: Characters an SVG data URI keeps as they are inside a double-quoted HTML attribute
#: (``"``, ``&``, ``#``, ``%``, ``<``, ``>``, line ends and non-ASCII are escaped).
_URI_SAFE = " /:=;,'()!*+?@[]{}$~"


def data_uri(data: bytes) -> str:
    """A figure as a data URI for an ``<img src="...">`` of the page.

    Parameters
    ----------
    data : bytes
        PNG or SVG (:func:`save`).

    Returns
    -------
    str
        ``data:image/png;base64,...``, or for SVG the shorter of its percent-escaped
        text and base64.
    """
    mt = mime_type(data)
    b64 = f"data:{mt};base64," + base64.b64encode(data).decode()
    if mt != "image/svg+xml":
        return b64
    text = f"data:{mt}," + quote(data.decode("utf-8"), safe=_URI_SAFE)
    return text if len(text) < len(b64) else b64
