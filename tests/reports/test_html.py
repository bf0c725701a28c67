"""The HTML report: self-contained, every section and figure of what was fitted (and
only that), file text escaped, and the re-simulated histories are the fit's own."""

from __future__ import annotations

import base64
import io
import re
import shutil
import sys
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

import ftbsysid
from ftbsysid.cli import app
from ftbsysid.fits.free import FreeFit
from ftbsysid.fits.pipeline import Identification
from ftbsysid.fits.static import build_static_database
from ftbsysid.fits.step import StepFit
from ftbsysid.reports.data import free_histories
from ftbsysid.reports.html import render_free_report, render_report, render_step_report

HOSTILE = "<script>alert('x')</script> & <b>bold</b>"
FULL_FIGURES = {"correlation-free", "step", "static", "free-motion", "residuals", "autocorrelation"}


@pytest.fixture(scope="module")
def fitted(small_campaign, tmp_path_factory):
    """The small campaign with hostile operator notes, identified by a short free fit (one
    start, the whole horizon only, the static tables as measured): what is tested is the
    report of a fit, which these claims hold for whatever the fit found."""
    camp_dir = tmp_path_factory.mktemp("html") / "camp"
    shutil.copytree(small_campaign, camp_dir)
    with h5py.File(sorted(camp_dir.glob("*.h5"))[-1], "r+") as f:
        f.attrs["operator_notes"] = HOSTILE
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(camp_dir)
        db = build_static_database(camp)
        step = StepFit().fit(camp.step)
        free = FreeFit(starts=1, horizons=(1.0,), refine_static=False).fit(camp, db, blowing=step)
    return camp_dir, camp, Identification(db, step, free)


def _figures(page: str) -> dict[str, bytes]:
    found = re.findall(r'<figure data-figure="([\w-]+)"><img alt="[^"]*" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    return {name: base64.b64decode(b) for name, b in found}


def _not_blank(png: bytes) -> bool:
    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
    return png[:8] == b"\x89PNG\r\n\x1a\n" and float(np.std(img)) > 0.05 and \
        len(np.unique(np.round(img.mean(axis=2), 2))) > 20


def _sections(page: str) -> set[str]:
    return set(re.findall(r'<section id="([\w-]+)">', page))


def test_full_report_escapes_notes_and_has_every_figure(fitted):
    _, camp, ident = fitted
    page = render_report(ident, camp, title="<i>t</i>")
    assert "<script>" not in page and "<b>bold</b>" not in page and "<i>t</i>" not in page
    assert "&lt;script&gt;alert(" in page
    # self-contained: no external resources
    assert not re.search(r'(src|href)="(https?:)?//', page)
    figs = _figures(page)
    assert set(figs) == FULL_FIGURES
    assert page.count("data:image/png;base64,") == len(FULL_FIGURES)
    for name, png in figs.items():
        assert _not_blank(png), name
    assert _sections(page) >= {"summary", "free", "correlation-free", "step", "static", "free-motion",
                               "divergence", "data-quality", "provenance"}
    for run in camp.runs:
        assert run.run_id in page
    # both sigmas, units and the paper's values in the free table
    assert "sigma Cramer-Rao" in page and "sigma white" in page and "paper (Table 1)" in page
    assert "N m s^2" in page
    # residual autocorrelation quoted against its band
    assert re.search(r"Lags outside the 95 % band \(pooled\): phi \d+ %, gamma \d+ %", page)
    assert len(page.encode()) < 3_000_000


def test_resimulated_residuals_are_the_fits_own(fitted):
    """The report re-simulates the free runs; its residual rms must be the fit's."""
    _, camp, ident = fitted
    outputs, hist = free_histories(ident.free, camp.free)
    assert outputs == ("phi", "gamma")
    res = np.concatenate([h.residual for h in hist])
    for i, k in enumerate(outputs):
        assert np.sqrt(np.mean(res[:, i] ** 2)) == pytest.approx(ident.free.result.fit.rms[k], rel=1e-6)
    for h in hist:
        assert np.all(h.sigma > 0) and h.measured.shape == h.simulated.shape


def test_step_report_has_only_what_the_step_fit_made(fitted):
    _, camp, ident = fitted
    page = render_step_report(ident.step, camp.step)
    assert set(_figures(page)) == {"step", "correlation-step"}
    assert _sections(page) == {"summary", "step", "correlation-step", "data-quality", "provenance"}
    assert "tau_l" in page and "sigma Cramer-Rao" in page
    assert all(_not_blank(p) for p in _figures(page).values())


def test_free_report_sections(fitted):
    _, camp, ident = fitted
    page = render_free_report(ident.free, camp, ident.static)
    assert set(_figures(page)) == FULL_FIGURES - {"step"}
    assert "step" not in _sections(page) and "divergence" in _sections(page)
    page = render_free_report(ident.free, camp, ident.static.tables, step=ident.step)
    assert set(_figures(page)) == FULL_FIGURES - {"static"}


def _no_progress(stderr: str) -> None:
    assert "\x1b" not in stderr, repr(stderr)
    assert "fit:" not in stderr and "running" not in stderr and "figures" not in stderr


def test_cli_fit_step_report_quiet_off_a_terminal(fitted, tmp_path):
    camp_dir, _, _ = fitted
    out = tmp_path / "step.html"
    r = CliRunner().invoke(app, ["fit-step", str(camp_dir), "--report", str(out)])
    assert r.exit_code == 0, r.output
    assert f"report: {out}" in r.stdout
    _no_progress(r.stderr)
    assert set(_figures(out.read_text())) == {"step", "correlation-step"}
    out2 = tmp_path / "step2.html"
    r = CliRunner().invoke(app, ["fit-step", str(camp_dir), "--report", str(out2), "--quiet"])
    assert r.exit_code == 0 and r.stdout == "" and out2.exists()
    _no_progress(r.stderr)


def test_cli_fit_free_report(fitted, tmp_path):
    camp_dir, camp, _ = fitted
    # the shortest free run alone keeps the fit cheap; the wiring is what is tested here
    small = tmp_path / "camp"
    shutil.copytree(camp_dir, small)
    longest = max(camp.free, key=lambda r: r.duration)
    (small / Path(longest.meta.path).name).unlink()
    out = tmp_path / "free.html"
    r = CliRunner().invoke(app, ["fit-free", str(small), "--starts", "1", "--no-refine-static",
                                 "--report", str(out), "-q"])
    page = out.read_text()
    # exit 1 would mean "the fit did not converge", and the report says which
    assert r.exit_code == (0 if "(converged)" in page else 1), (r.exit_code, r.exception)
    assert r.stdout == ""
    _no_progress(r.stderr)
    assert set(_figures(page)) == FULL_FIGURES  # the step fit ran as part of fit-free
    assert longest.run_id not in page


def test_progress_only_on_a_terminal_and_not_quiet(monkeypatch):
    """A bar only when stderr is a terminal; ``show=False`` (what --quiet passes) never."""
    from ftbsysid.progress import Progress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    assert not Progress("x").enabled
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert Progress("x").enabled
    assert not Progress("x", show=False).enabled
