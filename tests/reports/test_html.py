"""The HTML report: self-contained, figures present, file text escaped."""

from __future__ import annotations

import base64
import re
import shutil
import warnings

import h5py

import ftbsysid
from ftbsysid.fits.pipeline import identify
from ftbsysid.reports.html import render_report


def test_report_escapes_notes_and_inlines_figures(small_campaign, tmp_path):
    camp_dir = tmp_path / "camp"
    shutil.copytree(small_campaign, camp_dir)
    free_file = sorted(camp_dir.glob("*.h5"))[-1]
    with h5py.File(free_file, "r+") as f:
        f.attrs["operator_notes"] = "<script>alert('x')</script> & <b>bold</b>"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(camp_dir)
    page = render_report(identify(camp), camp, title="<i>t</i>")
    assert "<script>" not in page and "<b>bold</b>" not in page and "<i>t</i>" not in page
    assert "&lt;script&gt;alert(" in page
    # self-contained: no external resources, figures inlined as PNG
    assert not re.search(r'(src|href)="(https?:)?//', page)
    imgs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(imgs) == 2
    for b in imgs:
        png = base64.b64decode(b)
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000  # a real, non-blank figure
    for run in camp.runs:
        assert run.run_id in page
