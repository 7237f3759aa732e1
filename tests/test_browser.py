"""The default comparison report in a real browser: headless Chromium (Debian's
``chromium`` package; the test is skipped, saying so, where it is missing).

At 400 px and 1400 px: the page does not scroll sideways and no element outside a
scroll container is wider than the viewport, the summary tables fit their container
(no hidden columns), the page logs no console error, every image is decoded and every
link points at a file of the report folder. Screenshots go to the test's folder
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
  var vw = document.documentElement.clientWidth, wide = [], hidden = [], broken = [];
  function scrolled(el) {
    for (var p = el.parentElement; p; p = p.parentElement) {
      var o = getComputedStyle(p).overflowX;
      if (o === "auto" || o === "scroll") return true;
    }
    return false;
  }
  document.querySelectorAll("body *").forEach(function (el) {
    var r = el.getBoundingClientRect();
    if (r.width > 0 && r.right > vw + 1 && !scrolled(el))
      wide.push(el.tagName + (el.id ? "#" + el.id : "") + " " + Math.round(r.right));
  });
  document.querySelectorAll("table.summary").forEach(function (t) {
    var box = t.parentElement.getBoundingClientRect();
    if (t.getBoundingClientRect().right > box.right + 1) hidden.push(t.id);
  });
  document.querySelectorAll("img").forEach(function (im) {
    if (!im.complete || im.naturalWidth === 0) broken.push(im.alt);
  });
  var out = document.createElement("pre");
  out.id = "layout-check";
  out.textContent = JSON.stringify({viewport: vw, scrollWidth: document.documentElement.scrollWidth,
                                    wide: wide.slice(0, 20), hidden: hidden, broken: broken,
                                    images: document.images.length});
  document.body.appendChild(out);
  if (window.parent !== window) window.parent.postMessage(out.textContent, "*");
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
    assert not got["hidden"], f"summary tables with hidden columns: {got['hidden']}"
    assert got["images"] > 5 and not got["broken"], got["broken"]
    # the page logs nothing (Chromium's log shows every console message at one level,
    # so any message counts: an error, an uncaught exception, a resource that failed)
    console = [ln for ln in r.stderr.splitlines() if "CONSOLE" in ln]
    assert not console, console[:10]
    # every link and image of the page resolves to a file of the report folder
    refs = _Refs()
    refs.feed(html)
    assert any(x.endswith(".png") for x in refs.refs) and any(x.endswith(".csv")
                                                              for x in refs.refs)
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
