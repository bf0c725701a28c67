"""Calibration of the free fit's sigmas: a statistical test on 50 synthetic campaigns.

Each realisation is the same design (four free runs of the rig released near the
equilibrium, the truth moved off the paper's Table 1 by ``OFF_PAPER_MODEL``) made with
its own seed: new noise, instrument constants, clock offsets and drifts, release
attitudes. Every campaign goes through the whole measurement chain (three computers,
sync line, quantisation, calibration matrix) and is read back by ``ingest``; the fit is
given the campaign's true static tables so that this test isolates the output-error fit
and its Cramer-Rao bound (the table part has its own test, test_calibration_tables.py).

Bounds: for every parameter the truth within +-1 sigma in 55 to 80 % of the
realisations and within +-2 sigma in at least 90 %. For honest sigmas the expected
fractions are 68.3 % and 95.4 %; with 50 realisations the binomial spread of the first
is +-6.6 %, so the band is about +-2 spreads. Sigmas 1.5 times too small would give
about 50 % (fails); 1.5 times too large about 82 % (fails).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftbsysid.datasets import CampaignSpec
from ftbsysid.datasets.presets import FREE_ONLY_PLAN, OFF_PAPER_MODEL
from ftbsysid.model.params import FREE_FIT_NAMES
from ftbsysid.parallel import Executor
from ftbsysid.fits.calibration import CalibrationResult, Realisation, calibrate_free_fit

N_REALISATIONS = 50
FIRST_SEED = 5000


@pytest.fixture(scope="module")
def study():
    spec = CampaignSpec().updated({"model": OFF_PAPER_MODEL, "plan": FREE_ONLY_PLAN})
    with Executor(workers=2, progress=False) as ex:
        return calibrate_free_fit(spec, range(FIRST_SEED, FIRST_SEED + N_REALISATIONS), tables="true", executor=ex)


def test_coverage_counts_z_scores_of_converged_realisations():
    """|z| = |estimate - truth| / stderr, counted over the fitted and converged
    realisations only; the failed ones are listed, not counted."""
    real = [Realisation(seed=s, ok=True, converged=True, value={"a": 1.0 + z}, stderr={"a": 1.0}, truth={"a": 1.0})
            for s, z in enumerate((0.5, -1.5, 2.5, -0.2))]
    real.append(Realisation(seed=9, ok=True, converged=False, value={"a": 0.0}, stderr={"a": 1.0}, truth={"a": 1.0}))
    real.append(Realisation(seed=10, ok=False, error="ValueError: no free runs"))
    study = CalibrationResult(names=("a",), realisations=tuple(real))
    np.testing.assert_allclose(study.z()[:, 0], [0.5, -1.5, 2.5, -0.2])
    assert study.coverage(1) == {"a": 0.5}
    assert study.coverage(2) == {"a": 0.75}
    assert study.z_mean()["a"] == pytest.approx(0.325)
    assert study.failures() == ["seed 9: not converged", "seed 10: ValueError: no free runs"]
    d = study.to_dict()
    assert d["n_realisations"] == 6 and d["n_good"] == 4 and d["seeds"] == [0, 1, 2, 3, 9, 10]
    assert math.isnan(Realisation(seed=0, ok=True, value={"a": 1.0}, stderr={}, truth={"a": 0.0}).z("a"))
    assert "a" in study.report() and "failed: seed 10" in study.report()


@pytest.mark.slow
def test_every_realisation_is_fitted(study):
    assert not study.failures(), study.failures()
    assert len(study.good) == N_REALISATIONS


@pytest.mark.slow
@pytest.mark.parametrize("name", FREE_FIT_NAMES)
def test_sigma_covers_the_truth(study, name):
    c1, c2 = study.coverage(1)[name], study.coverage(2)[name]
    print(study.report())
    assert 0.55 <= c1 <= 0.80, f"{name}: truth within 1 sigma in {c1:.0%} of realisations\n{study.report()}"
    assert c2 >= 0.90, f"{name}: truth within 2 sigma in {c2:.0%} of realisations\n{study.report()}"


@pytest.mark.slow
def test_result_document(study):
    d = study.to_dict()
    assert d["n_good"] == N_REALISATIONS
    assert [p["name"] for p in d["parameters"]] == list(FREE_FIT_NAMES)
    assert all(0.0 <= p["within_1_sigma"] <= p["within_2_sigma"] <= 1.0 for p in d["parameters"])
