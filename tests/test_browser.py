"""The default comparison report in a real browser: headless Chromium (Debian's
``chromium`` package; the test is skipped, saying so, where it is missing).

At 400 px and 1400 px: the page does not scroll sideways and no element outside a
scroll container is wider than the viewport, every table and every figure ends inside
its container and the viewport (a wide table scrolls inside its own box), the verdict
(``id="verdict"``) starts within the first 900 px of the page, no figure is shown at
less than half its own width at 400 px (a PNG's pixels, an SVG's size: its text stays
legible), the page logs no console error, every image is decoded and every link points
at a file of the report folder. Printed, every table has a ``<thead>`` that repeats on
each page (the print rules' computed styles, and a long table printed to PDF with the
page's stylesheet: its header on every page). Screenshots go to the test's folder
(``SPINECTL_SCREENSHOTS`` names another one to keep them).

The checks run in the page: a copy of ``index.html`` with a small script that writes
its findings into the DOM, read back with ``--dump-dom`` (the page is shown in an
iframe of the viewport's width: Chromium's headless window is at least 500 px wide);
console messages come from Chromium's log on stderr.
"""

import json
import os
import re
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import pytest

CHROMIUM = next((p for p in ("/usr/bin/chromium", shutil.which("chromium") or "",
                             shutil.which("chromium-browser") or "") if p and Path(p).exists()),
                None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not installed "
                                "(Debian: apt-get install chromium)")
WIDTHS = (400, 1400)

CHECK = """
<script>
window.addEventListener("load", function () {
  var vw = document.documentElement.clientWidth, wide = [], hidden = [], broken = [],
      small = [], figs = [];
  function scrolled(el) {
    for (var p = el.parentElement; p; p = p.parentElement) {
      var o = getComputedStyle(p).overflowX;
      if (o === "auto" || o === "scroll") return true;
    }
    return false;
  }
  function name(el) {
    return el.tagName + (el.id ? "#" + el.id : "") + (el.alt ? "[" + el.alt + "]" : "");
  }
  document.querySelectorAll("body *").forEach(function (el) {
    var r = el.getBoundingClientRect();
    if (r.width > 0 && r.right > vw + 1 && !scrolled(el))
      wide.push(name(el) + " " + Math.round(r.right));
  });
  // every table and figure ends inside its container and the viewport
  document.querySelectorAll("table, figure, img.plot").forEach(function (t) {
    var c = t.tagName === "IMG" ? (t.closest("figure") || t.parentElement) : t.parentElement;
    var r = t.getBoundingClientRect(), box = c.getBoundingClientRect();
    if (r.width > 0 && (r.right > box.right + 1 || r.right > vw + 1))
      hidden.push(name(t) + " " + Math.round(r.right) + " > "
                  + Math.round(Math.min(box.right, vw)));
  });
  document.querySelectorAll("img").forEach(function (im) {
    if (!im.complete || im.naturalWidth === 0) broken.push(im.alt);
  });
  document.querySelectorAll("img.plot").forEach(function (im) {
    var src = im.getAttribute("src") || "", svg = /^data:image\\/svg\\+xml|\\.svg$/.test(src);
    var shown = im.getBoundingClientRect().width, own = im.naturalWidth;
    figs.push({alt: im.alt, svg: svg, shown: Math.round(shown), own: own});
    if (own > 0 && shown < own / 2)
      small.push(im.alt + " " + Math.round(shown) + " of " + own + " px");
  });
  var v = document.getElementById("verdict");
  var out = document.createElement("pre");
  out.id = "layout-check";
  out.textContent = JSON.stringify({
    viewport: vw, scrollWidth: document.documentElement.scrollWidth, wide: wide.slice(0, 20),
    hidden: hidden, broken: broken, images: document.images.length, small: small,
    figures: figs, verdict: v ? v.getBoundingClientRect().top + window.scrollY : null});
  document.body.appendChild(out);
  if (window.parent !== window) window.parent.postMessage(out.textContent, "*");
});
</script>
"""
#: The page's print rules read on screen (the test's copy turns ``@media print`` into
#: ``@media all`` and screen rules off): what each table's parts compute to in print.
PRINT_CHECK = """
<script>
window.addEventListener("load", function () {
  var bad = [], n = 0;
  document.querySelectorAll("table").forEach(function (t, k) {
    var id = t.id || ("table " + (k + 1)), th = t.tHead;
    n += 1;
    var d = getComputedStyle(t).display;
    if (d !== "table") bad.push(id + ": display " + d);
    if (!th) { bad.push(id + ": no <thead>"); return; }
    d = getComputedStyle(th).display;
    if (d !== "table-header-group") bad.push(id + ": thead " + d);
    var tr = t.querySelector("tbody tr");
    if (tr && getComputedStyle(tr).breakInside !== "avoid") bad.push(id + ": rows break");
  });
  var out = document.createElement("pre");
  out.id = "layout-check";
  out.textContent = JSON.stringify({tables: n, bad: bad});
  document.body.appendChild(out);
});
</script>
"""
#: Chromium's headless window is at least 500 px wide: narrower viewports are an iframe
#: of that width in a page that receives the check's findings.
FRAME = """<!DOCTYPE html><html><head><meta charset="utf-8"></head>
<body style="margin:0"><iframe src="{src}" style="border:0;width:{w}px;height:{h}px"></iframe>
<script>
window.addEventListener("message", function (e) {{
  var p = document.createElement("pre"); p.id = "layout-check"; p.textContent = e.data;
  document.body.appendChild(p);
}});
</script></body></html>
"""


def chromium(*args, width: int, height: int = 1000, timeout: float = 120
             ) -> subprocess.CompletedProcess:
    profile = tempfile.mkdtemp(prefix="chromium-profile-")
    try:
        return subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--no-first-run", "--hide-scrollbars", f"--user-data-dir={profile}",
             f"--window-size={max(width, 500)},{height}", "--enable-logging=stderr", "--v=0",
             "--virtual-time-budget=10000", *args],
            capture_output=True, text=True, timeout=timeout)
    finally:
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture(scope="module")
def default_report(default_comparison):
    assert default_comparison.status == 0, default_comparison.stderr
    return default_comparison.out


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for k in ("href", "src"):
            v = a.get(k)
            if v and not v.startswith(("#", "data:")):
                self.refs.append(v)


@pytest.mark.slow
@pytest.mark.parametrize("width", WIDTHS)
def test_default_report_in_chromium(default_report, width, tmp_path):
    html = (default_report / "index.html").read_text()
    page = default_report / f"_check_{width}.html"
    page.write_text(html.replace("</body>", CHECK + "</body>"))
    frame = default_report / f"_frame_{width}.html"
    frame.write_text(FRAME.format(src=page.name, w=width, h=1000))
    try:
        r = chromium("--dump-dom", frame.as_uri(), width=width)
    finally:
        page.unlink()
        frame.unlink()
    assert r.returncode == 0, r.stderr[-2000:]
    m = re.search(r'<pre id="layout-check">(.*?)</pre>', r.stdout, re.S)
    assert m, "the check script did not run:\n" + r.stderr[-2000:]
    got = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert got["viewport"] <= width
    assert got["scrollWidth"] <= got["viewport"], got  # no page-wide sideways scroll
    assert not got["wide"], got["wide"]
    assert not got["hidden"], f"tables or figures wider than their box: {got['hidden']}"
    assert got["images"] > 5 and not got["broken"], got["broken"]
    # figures drawn for the width they are shown at: their text stays legible on a phone
    assert len(got["figures"]) > 5
    if width == min(WIDTHS):
        assert not got["small"], f"figures shown at under half their width: {got['small']}"
    # the page logs nothing (Chromium's log shows every console message at one level,
    # so any message counts: an error, an uncaught exception, a resource that failed)
    console = [ln for ln in r.stderr.splitlines() if "CONSOLE" in ln]
    assert not console, console[:10]
    # every link and image of the page resolves to a file of the report folder
    refs = _Refs()
    refs.feed(html)
    assert any(x.endswith(".csv") for x in refs.refs)  # the figures are embedded only
    missing = [x for x in refs.refs if not (default_report / x).is_file()]
    assert not missing, missing[:10]
    # a screenshot of the page, looked at by a person
    shots = Path(os.environ.get("SPINECTL_SCREENSHOTS", tmp_path))
    shots.mkdir(parents=True, exist_ok=True)
    shot = shots / f"report_{width}px.png"
    frame = default_report / f"_shot_{width}.html"
    frame.write_text(FRAME.format(src="index.html", w=width, h=4000))
    try:
        r = chromium(f"--screenshot={shot}", frame.as_uri(), width=width, height=4000)
    finally:
        frame.unlink()
    assert r.returncode == 0 and shot.stat().st_size > 10_000, r.stderr[-2000:]
    import matplotlib.image as mpimg
    img = mpimg.imread(shot)
    mpimg.imsave(shot, img[:, :width])  # the viewport's width only
    # the first screen answers: the verdict table (id="verdict") near the top
    assert got["verdict"] is not None, 'no element with id="verdict" (the verdict table)'
    assert got["verdict"] < 900, f"the verdict starts {got['verdict']:.0f} px down the page"


def _print_rules(html: str) -> str:
    """The page with its print rules applied on screen: ``@media print`` read as
    ``@media all``, the screen-only rules off."""
    html = re.sub(r"@media\s+screen[^{]*", "@media not all ", html)
    return re.sub(r"@media\s+print\b", "@media all", html)


#: A 1x1 PNG: the mark in a probe table's header that the PDF names on each page it is on.
_MARK = ("data:image/png;base64,iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAIAAACQd1PeAAAADElEQVR4nGP4"
         "z8AAAAMBAQDJ/pLvAAAAAElFTkSuQmCC")


def _long_table(head: str, thead: bool = True, rows: int = 160) -> str:
    """A page of ``head`` (e.g. the report's, its stylesheet) and one table longer than a
    printed page whose header holds :data:`_MARK`."""
    hdr = f'<tr><th class="l"><img alt="" src="{_MARK}" width="8" height="8"> controller</th>' \
          "<th>value</th></tr>"
    body = "".join(f'<tr><th class="l">c{i}</th><td>{i}</td></tr>' for i in range(rows))
    table = (f"<table><thead>{hdr}</thead><tbody>{body}</tbody></table>" if thead
             else f"<table><tbody>{hdr}{body}</tbody></table>")
    return f"<!DOCTYPE html><html>{head}<body>{table}</body></html>"


def _printed(page: Path) -> tuple[int, int]:
    """(pages, pages that show the header's mark) of a page printed to PDF."""
    pdf = page.with_suffix(".pdf")
    r = chromium("--no-pdf-header-footer", f"--print-to-pdf={pdf}", page.as_uri(), width=1400)
    assert r.returncode == 0 and pdf.is_file(), r.stderr[-2000:]
    data = pdf.read_bytes().decode("latin-1")
    pdf.unlink()
    objs = [o.split("endobj")[0] for o in re.split(r"/Type /Page(?![s\w])", data)[1:]]
    return len(objs), sum("/XObject" in o for o in objs)


@pytest.mark.slow
def test_default_report_printed_keeps_its_table_headers(default_report, tmp_path):
    html = (default_report / "index.html").read_text()
    page = default_report / "_print_check.html"
    page.write_text(_print_rules(html).replace("</body>", PRINT_CHECK + "</body>"))
    try:
        r = chromium("--dump-dom", page.as_uri(), width=1400)
    finally:
        page.unlink()
    m = re.search(r'<pre id="layout-check">(.*?)</pre>', r.stdout, re.S)
    assert m, "the check script did not run:\n" + r.stderr[-2000:]
    got = json.loads(m.group(1).replace("&quot;", '"').replace("&lt;", "<").replace("&gt;", ">")
                     .replace("&amp;", "&"))
    assert got["tables"] > 5
    assert not got["bad"], f"tables whose header would not repeat in print: {got['bad']}"
    # a table longer than a page, printed with the report's stylesheet: its header on
    # every page
    head = re.search(r"<head>.*?</head>", html, re.S)
    assert head, "the report has no <head>"
    probe = tmp_path / "long_table.html"
    probe.write_text(_long_table(head.group(0)))
    pages, headed = _printed(probe)
    assert pages >= 2 and headed == pages, (pages, headed)


def test_the_print_check_sees_a_header_that_does_not_repeat(tmp_path):
    page = tmp_path / "no_thead.html"
    page.write_text(_long_table("<head></head>", thead=False))
    pages, headed = _printed(page)
    assert pages >= 2 and headed == 1
    page.write_text(_long_table("<head></head>", thead=True))
    assert _printed(page) == (pages, pages)
    css = "<style>@media print { table { display: block } } @media screen and (max-width: " \
          "700px) { p { color: red } }</style>"
    assert "@media all" in _print_rules(css) and "@media not all" in _print_rules(css)


def test_the_checks_see_a_wide_element_a_broken_image_and_a_console_error(tmp_path):
    page = tmp_path / "_check.html"
    page.write_text('<!DOCTYPE html><html><head><meta name="viewport" content="width=device-'
                    'width"></head><body><div id="wide" style="width:900px">x</div>'
                    '<div style="overflow-x:auto"><table id="ok" style="width:900px"><tr><td>'
                    'in a scroll container</td></tr></table></div><img alt="gone" '
                    'src="missing.png"><script>console.error("boom")</script>' + CHECK
                    + "</body></html>")
    frame = tmp_path / "_frame.html"
    frame.write_text(FRAME.format(src=page.name, w=400, h=600))
    r = chromium("--dump-dom", frame.as_uri(), width=400)
    m = re.search(r'<pre id="layout-check">(.*?)</pre>', r.stdout, re.S)
    assert m, r.stderr[-2000:]
    got = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert got["viewport"] == 400
    assert any(w.startswith("DIV#wide") for w in got["wide"])
    assert not any("#ok" in w for w in got["wide"])  # inside its scroll container: fine
    assert got["broken"] == ["gone"]
    assert any('"boom"' in ln for ln in r.stderr.splitlines() if "CONSOLE" in ln)
