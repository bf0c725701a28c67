"""The result surface of the gap refits and diagnosis (ResultView's names): a refit's
fit document, and a diagnosis's parameters, statistics and its two views from one
builder."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ftbsysid.fits.result import ResultView
from ftbsysid.gap.candidates import CandidateScore
from ftbsysid.gap.refit import RefitResult
from ftbsysid.gap.result import GapResult
from ftbsysid.gap.residuals import Finding
from ftbsysid.model import ModelParams
from ftbsysid.model.params import PACKED_NAMES, pack_params


def _refit() -> RefitResult:
    theta = pack_params(ModelParams())
    cov = np.diag([4e-4, 9e-6])
    return RefitResult("cancellation_gravity", theta, {"dk_G": 0.05}, {"r": np.zeros(4)}, chi2=1200.0, n=1000,
                       n_params=14, cov_effect=cov[1:, 1:], converged=True, nfev=7, cov_model=cov,
                       model_names=("tau_phi", "dk_G"))


def test_a_refit_is_a_result_view_of_its_fit_document():
    r = _refit()
    assert isinstance(r, ResultView)
    assert list(r.parameters) == ["tau_phi", "dk_G"]
    assert r.value("tau_phi") == r.theta[PACKED_NAMES.index("tau_phi")]
    assert r.stderr == pytest.approx({"tau_phi": 0.02, "dk_G": 0.003})
    assert r.parameters["dk_G"].unit == "N m"
    # chisqr is the cost minimised, nvarys every fitted parameter (nuisances too)
    assert r.chisqr == 1200.0 and r.nvarys == 14 and r.nfree == 986
    assert r.redchi == pytest.approx(1200.0 / 986)
    assert r.aic == pytest.approx(1000 * np.log(1.2) + 28)
    doc = json.loads(r.to_json())
    assert doc["kind"] == "gap_refit" and doc["fit"]["nvarys"] == 14
    assert "dk_G" in r.report() and "dk_G" in r._repr_html_()


def _gap(with_winner: bool) -> GapResult:
    f = Finding("gamma", "state", "|gamma| >= 20 deg", "state:gamma_abs:20-inf", 3.0, 500, 40.0, 1e-30, 0.6,
                ("run_1",), True)
    est = {"dk_G": {"value": 0.05, "stderr": 0.001}}
    c = CandidateScore("cancellation_gravity", est, 900.0, 800, 5000.0, 0.9, -4000.0, -3990.0, 4100.0, 1e-90,
                       "LR, chi2(1)", 0.95, {"gamma": 3.0}, {"gamma": 1.05}, True, rank=1)
    verdict = {"effect": "cancellation_gravity" if with_winner else "none", "ties": [], "reason": "because",
               "parameters": est if with_winner else {}}
    aug = {"fit": {"n_data": 1000, "chisqr": 1100.0, "nvarys": 15}} if with_winner else None
    return GapResult(findings=(f,), channels={}, candidates=(c,), untestable={"tubing_stiffness_roll": "never there"},
                     verdict=verdict, shrink={}, sindy=None, base={}, augmented=aug)


def test_a_diagnosis_shows_the_named_effect_and_its_fit_statistics():
    g = _gap(True)
    assert g.stderr == {"dk_G": 0.001} and g.parameters["dk_G"].value == 0.05
    assert g.chisqr == 1100.0 and g.nfree == 985 and g.redchi == pytest.approx(1100.0 / 985)
    assert g.aic is not None and g.bic is not None and g.bic > g.aic
    none = _gap(False)
    assert none.parameters == {} and none.stderr == {} and none.chisqr is None and none.nfree is None


def test_report_and_html_come_from_the_same_blocks():
    g = _gap(True)
    text, page = g.report(), g._repr_html_()
    for head, body in g.summary_blocks():
        assert head in text
        for line in body:
            assert line in text and line.strip().split()[0] in page
    assert "untestable: tubing_stiffness_roll" in text and "tubing_stiffness_roll" in page
    assert json.loads(g.to_json())["verdict"]["effect"] == "cancellation_gravity"
