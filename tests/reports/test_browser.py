"""The demo-style report opened in a real browser (Debian's headless chromium).

Marked ``browser``: the plain test command leaves it out (a fresh developer machine need
not have chromium); ``.ci/run`` installs chromium and runs it, so it is never skipped in CI.
"""

from __future__ import annotations

import html as html_lib
import json
import re
import shutil
import subprocess
import warnings

import h5py
import numpy as np
import pytest

import ftbsysid
from ftbsysid.fits.pipeline import identify
from ftbsysid.reports.html import write_report

pytestmark = pytest.mark.browser

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def report(tmp_path_factory, small_campaign):
    d = tmp_path_factory.mktemp("browser")
    camp_dir = d / "camp"
    shutil.copytree(small_campaign, camp_dir)
    with h5py.File(sorted(camp_dir.glob("*.h5"))[-1], "r+") as f:
        f.attrs["operator_notes"] = "<script>document.title='pwned'</script><img src=x onerror=alert(1)>"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(camp_dir)
    return write_report(d / "report.html", identify(camp), camp, title="browser test"), d


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    assert exe, "chromium is needed for the browser tests (Debian: apt-get install chromium)"
    return exe


def test_loads_without_console_errors_and_hostile_notes_stay_text(report):
    page, d = report
    out = subprocess.run([_chromium(), *FLAGS, f"--user-data-dir={d / 'profile1'}", "--enable-logging=stderr",
                          "--v=0", "--virtual-time-budget=3000", "--dump-dom", page.resolve().as_uri()],
                         capture_output=True, text=True, timeout=120)
    dom = out.stdout
    assert "<title>ftbsysid report: browser test</title>" in dom  # the script did not run
    assert "&lt;script&gt;document.title" in dom and "onerror=alert" in dom.replace("&lt;", "<")
    assert "<img src=\"x\"" not in dom
    console = [ln for ln in out.stderr.splitlines() if "CONSOLE" in ln or "Uncaught" in ln]
    assert not console, console


# A test page (not the report) that loads the report in an iframe and, in the browser,
# decodes every figure onto a canvas: size, how many grey levels, spread of the pixels.
HARNESS = """<!DOCTYPE html><html><head><meta charset="utf-8"><title>pending</title></head><body>
<iframe id="f" src="report.html" style="width:1200px;height:900px"></iframe><pre id="out">none</pre>
<script>
document.getElementById("f").addEventListener("load", function () {
  var doc = document.getElementById("f").contentDocument, res = [];
  doc.querySelectorAll("figure[data-figure]").forEach(function (fig) {
    var img = fig.querySelector("img"), c = document.createElement("canvas");
    c.width = img.naturalWidth; c.height = img.naturalHeight;
    var r = {name: fig.getAttribute("data-figure"), w: img.naturalWidth, h: img.naturalHeight,
             shown: img.getBoundingClientRect().width, std: 0, levels: 0};
    if (c.width > 0) {
      var ctx = c.getContext("2d"); ctx.drawImage(img, 0, 0);
      var d = ctx.getImageData(0, 0, c.width, c.height).data, s = 0, s2 = 0, n = 0, lv = {};
      for (var i = 0; i < d.length; i += 4 * 5) {
        var g = (d[i] + d[i + 1] + d[i + 2]) / 3; s += g; s2 += g * g; n++; lv[Math.round(g / 4)] = 1;
      }
      r.std = Math.sqrt(s2 / n - (s / n) * (s / n)); r.levels = Object.keys(lv).length;
    }
    res.push(r);
  });
  document.getElementById("out").textContent = JSON.stringify(res);
  document.title = "done";
});
</script></body></html>"""


def test_every_figure_present_and_not_blank(report):
    page, d = report
    html = page.read_text()
    names = re.findall(r'<figure data-figure="([\w-]+)">', html)
    assert set(names) == {"correlation-free", "step", "static", "free-motion", "residuals", "autocorrelation"}
    harness = d / "harness.html"
    harness.write_text(HARNESS)
    out = subprocess.run([_chromium(), *FLAGS, f"--user-data-dir={d / 'profile3'}", "--allow-file-access-from-files",
                          "--virtual-time-budget=5000", "--dump-dom", harness.resolve().as_uri()],
                         capture_output=True, text=True, timeout=120)
    m = re.search(r'<pre id="out">(.*?)</pre>', out.stdout, re.DOTALL)
    assert m and m.group(1) != "none", out.stdout[-2000:] + out.stderr[-2000:]
    figs = {f["name"]: f for f in json.loads(html_lib.unescape(m.group(1)))}
    assert set(figs) == set(names)
    for f in figs.values():
        assert f["w"] >= 400 and f["h"] >= 300 and f["shown"] >= 400, f  # decoded and laid out
        # a blank image is one colour; axes, text and curves make many grey levels
        assert f["std"] > 10 and f["levels"] > 15, f
    # the page as a whole, as a screenshot
    shot = d / "shot.png"
    subprocess.run([_chromium(), *FLAGS, f"--user-data-dir={d / 'profile2'}", "--window-size=1200,4000",
                    "--hide-scrollbars", f"--screenshot={shot}", page.resolve().as_uri()],
                   capture_output=True, text=True, timeout=120, check=True)
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)[..., :3]
    assert img.shape[0] >= 3000
    assert float(np.std(img)) > 0.05
    assert len(np.unique(np.round(img.mean(axis=2), 2))) > 30
