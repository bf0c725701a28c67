"""The one result surface (ResultView) and the fit statistics of FitInfo.

lmfit's statistics from the weighted residual's sum of squares chisqr, n data and
nvarys varied parameters: nfree = n - nvarys, redchi = chisqr / nfree,
aic = n ln(chisqr / n) + 2 nvarys, bic = n ln(chisqr / n) + ln(n) nvarys.

By hand for n = 4, chisqr = 2, nvarys = 1: nfree = 3, redchi = 2/3,
n ln(chisqr / n) = 4 ln(1/2) = -4 ln 2, so aic = 2 - 4 ln 2 (= -0.7726) and
bic = -4 ln 2 + ln 4 = -2 ln 2 (= -1.3863).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest

from ftbsysid.fits.result import Estimate, FitInfo, FitResult, ResultView


def test_fit_statistics_by_hand():
    info = FitInfo(chisqr=2.0, nvarys=1, n_data=4)
    assert info.nfree == 3
    assert info.redchi == pytest.approx(2.0 / 3.0, rel=1e-15)
    assert info.aic == pytest.approx(2.0 - 4.0 * math.log(2.0), rel=1e-14)
    assert info.bic == pytest.approx(-2.0 * math.log(2.0), rel=1e-14)
    d = info.to_dict()
    assert (d["chisqr"], d["nvarys"], d["nfree"]) == (2.0, 1, 3)
    assert d["aic"] == pytest.approx(-0.7725887, abs=1e-7) and d["bic"] == pytest.approx(-1.3862944, abs=1e-7)


def test_fit_statistics_missing_or_degenerate():
    assert FitInfo(n_data=4).aic is None and FitInfo(n_data=4).redchi is None
    assert FitInfo(chisqr=2.0, n_data=4).nfree is None and FitInfo(chisqr=2.0, n_data=4).bic is None
    assert FitInfo(chisqr=1.0, nvarys=4, n_data=4).redchi is None  # no degree of freedom left
    assert FitInfo(chisqr=0.0, nvarys=1, n_data=4).aic is None  # log of zero
    assert FitInfo().to_dict()["redchi"] is None


def test_fit_statistics_survive_the_document():
    res = FitResult(kind="test", parameters={"a": Estimate(1.0, 0.1)},
                    fit=FitInfo(cost=1.0, chisqr=2.0, nvarys=1, n_data=4))
    back = FitResult.from_dict(json.loads(res.to_json()))
    assert (back.fit.chisqr, back.fit.nvarys, back.fit.n_data) == (2.0, 1, 4)
    assert back.fit.aic == res.fit.aic


@dataclass(frozen=True)
class _Result(ResultView):
    result: FitResult


def _view() -> _Result:
    corr = np.array([[1.0, -0.5], [-0.5, 1.0]])
    doc = FitResult(
        kind="test",
        parameters={"tau_l": Estimate(0.04, 0.002, "s"), "C_pd": Estimate(-1e-3, 1e-4, "N m s"),
                    "C_F": Estimate(2e-4, unit="N m s", fixed=True)},
        correlation_names=("tau_l", "C_pd"), correlation=corr,
        fit=FitInfo(cost=1.5, chisqr=3.0, nvarys=2, n_data=10, warnings=("look here",)),
    )
    return _Result(doc)


def test_result_view_shows_the_document():
    v = _view()
    assert list(v.parameters) == ["tau_l", "C_pd", "C_F"]
    assert v.stderr == {"tau_l": 0.002, "C_pd": 1e-4, "C_F": None}
    names, matrix = v.correlation
    assert names == ("tau_l", "C_pd") and matrix[0, 1] == -0.5
    assert v.warnings == ("look here",)
    assert (v.chisqr, v.nvarys, v.nfree) == (3.0, 2, 8)
    assert v.redchi == pytest.approx(3.0 / 8.0)
    assert v.aic == pytest.approx(10 * math.log(0.3) + 4.0)
    assert v.bic == pytest.approx(10 * math.log(0.3) + 2.0 * math.log(10.0))
    assert v.value("C_pd") == -1e-3
    assert v.to_dict() == v.result.to_dict()
    assert json.loads(v.to_json())["parameters"]["tau_l"]["stderr"] == 0.002
    assert "tau_l" in v.report() and "warning: look here" in v.report()
    assert "<table>" in v._repr_html_() and "C_pd" in v._repr_html_()
