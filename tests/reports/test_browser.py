"""The demo-style report opened in a real browser (Debian's headless chromium).

Marked ``browser``: the plain test command leaves it out (a fresh developer machine need
not have chromium); ``.ci/run`` installs chromium and runs it, so it is never skipped in CI.
"""

from __future__ import annotations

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


def test_every_figure_present_and_not_blank(report):
    page, d = report
    shot = d / "shot.png"
    subprocess.run([_chromium(), *FLAGS, f"--user-data-dir={d / 'profile2'}", "--window-size=1200,4000",
                    "--hide-scrollbars", f"--screenshot={shot}", page.resolve().as_uri()],
                   capture_output=True, text=True, timeout=120, check=True)
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)[..., :3]
    assert img.shape[0] >= 3000
    # a blank page is one colour; figures and tables make many distinct grey levels
    assert float(np.std(img)) > 0.05
    assert len(np.unique(np.round(img.mean(axis=2), 2))) > 30
    html = page.read_text()
    assert html.count('src="data:image/png;base64,') == 2
