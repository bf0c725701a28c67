"""The calibration study's ``tables="identified"`` chain: the static database from the
campaign's holds and the blowing lags from its step runs, both passed on to the free fit.

The plumbing is checked with stand-ins for the generator and the estimators (no campaign is
made, nothing is fitted), so the test is fast; the study itself runs through
``benchmarks/calibration_free.py --mode identified``.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

import ftbsysid.datasets
import ftbsysid.fits.free
import ftbsysid.fits.static
import ftbsysid.fits.step
import ftbsysid.ingest
from ftbsysid.fits.calibration import TABLE_SOURCES, CalibrationResult, Realisation, calibrate_free_fit

TRUE_LAGS = {"tau_l": 0.04, "tau_n": 0.05}
STEP_LAGS = {"tau_l": 0.041, "tau_n": 0.047}


@pytest.fixture
def chain(monkeypatch):
    """Stand-ins recording what each stage was given; returns the record."""
    seen: dict = {"free": []}
    truth = SimpleNamespace(spec=SimpleNamespace(model=SimpleNamespace(a=1.0, **TRUE_LAGS)),
                            tables=lambda: "TRUE TABLES")
    campaign = SimpleNamespace(step=["STEP RUNS"], free=["FREE RUNS"])

    class FakeStepFit:
        def fit(self, runs):
            seen["step_runs"] = runs
            return dict(STEP_LAGS)

    class FakeFreeFit:
        def __init__(self, **kw):
            seen["kwargs"] = kw

        def fit(self, camp, static, blowing=None):
            seen["free"].append((camp, static, blowing))
            par = {"a": SimpleNamespace(value=1.5, stderr=0.25, fixed=False)}
            return SimpleNamespace(result=SimpleNamespace(parameters=par, fit=SimpleNamespace(converged=True)))

    monkeypatch.setattr(ftbsysid.datasets, "make_campaign", lambda out, **kw: seen.setdefault("seed", kw["seed"]))
    monkeypatch.setattr(ftbsysid.datasets, "load_truth", lambda out: truth)
    monkeypatch.setattr(ftbsysid.ingest, "load_campaign", lambda out: campaign)
    monkeypatch.setattr(ftbsysid.fits.static, "build_static_database", lambda camp: ("DATABASE", camp))
    monkeypatch.setattr(ftbsysid.fits.step, "StepFit", FakeStepFit)
    monkeypatch.setattr(ftbsysid.fits.free, "FreeFit", FakeFreeFit)
    seen["campaign"] = campaign
    return seen


def test_identified_passes_the_database_and_the_step_fit_to_the_free_fit(chain):
    study = calibrate_free_fit(None, [7], tables="identified", names=("a",))
    camp = chain["campaign"]
    assert chain["step_runs"] == camp.step
    assert chain["free"] == [(camp, ("DATABASE", camp), STEP_LAGS)]
    assert chain["kwargs"] == {"divergence": False}
    (r,) = study.realisations
    assert r.ok and r.converged and r.seed == 7 and study.tables == "identified"
    assert r.lags == STEP_LAGS and r.z("a") == pytest.approx(2.0)


@pytest.mark.parametrize("tables, static", [("true", "TRUE TABLES"), ("estimated", "DATABASE")])
def test_true_and_estimated_keep_the_true_lags(chain, tables, static):
    study = calibrate_free_fit(None, [3], tables=tables, names=("a",))
    (camp, given, blowing), = chain["free"]
    assert (given if tables == "true" else given[0]) == static
    assert blowing == TRUE_LAGS and "step_runs" not in chain
    assert study.realisations[0].lags == TRUE_LAGS


def test_a_failing_step_fit_is_a_reported_realisation(chain, monkeypatch):
    class Broken:
        def fit(self, runs):
            raise ValueError("no step found")

    monkeypatch.setattr(ftbsysid.fits.step, "StepFit", Broken)
    study = calibrate_free_fit(None, [5, 6], tables="identified", names=("a",))
    assert [r.ok for r in study.realisations] == [False, False]
    assert study.failures() == ["seed 5: ValueError: no step found", "seed 6: ValueError: no step found"]


def test_unknown_table_source_is_refused():
    assert TABLE_SOURCES == ("true", "estimated", "identified")
    with pytest.raises(ValueError, match="tables must be one of"):
        calibrate_free_fit(None, [1], tables="guessed")


def test_median_worst_and_relative_sigma():
    real = tuple(Realisation(seed=s, ok=True, converged=True, value={"a": 2.0 + z}, stderr={"a": 0.5},
                             truth={"a": 2.0}) for s, z in ((10, 0.25), (11, -1.5), (12, 0.5)))
    study = CalibrationResult(names=("a",), realisations=real + (Realisation(seed=13, ok=False, error="x"),))
    assert study.z_abs_median()["a"] == pytest.approx(1.0)
    assert study.worst()["a"] == (pytest.approx(3.0), 11)
    assert study.relative_sigma()["a"] == pytest.approx(0.25)
    row = study.rows()[0]
    assert row["worst_seed"] == 11 and row["z_abs_worst"] == pytest.approx(3.0)
    assert "(   11)" in study.report()
    empty = CalibrationResult(names=("a",), realisations=(Realisation(seed=1, ok=False, error="x"),))
    assert math.isnan(empty.worst()["a"][0]) and empty.worst()["a"][1] == -1
