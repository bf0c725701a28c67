"""Calibration of the free fit's sigmas: a statistical test on 50 synthetic campaigns.

Each realisation is the same design (four free runs of the rig released near the
equilibrium, the truth moved off the paper's Table 1 by ``OFF_PAPER_MODEL``) made with
its own seed: new noise, instrument constants, clock offsets and drifts, release
attitudes. Every campaign goes through the whole measurement chain (three computers,
sync line, quantisation, calibration matrix) and is read back by ``ingest``; the fit is
given the campaign's true static tables so that this test isolates the output-error fit
and its Cramer-Rao bound (the table part has its own test in tests/fits).

Bounds (issue 3): for every parameter the truth within +-1 sigma in 55 to 80 % of the
realisations and within +-2 sigma in at least 90 %. For honest sigmas the expected
fractions are 68.3 % and 95.4 %; with 50 realisations the binomial spread of the first
is +-6.6 %, so the band is about +-2 spreads. Sigmas 1.5 times too small would give
about 50 % (fails); 1.5 times too large about 82 % (fails). Without the per-run clock
offset of the suspension channels the roll derivatives C_pd and C_gd covered the truth
in only about 30 % of 41 realisations (measured while building it), which this test
would catch.
"""

from __future__ import annotations

import pytest

from ftbsysid.datasets import CampaignSpec
from ftbsysid.datasets.presets import FREE_ONLY_PLAN, OFF_PAPER_MODEL
from ftbsysid.model.params import FREE_FIT_NAMES
from ftbsysid.parallel import Executor
from ftbsysid.uncertainty.calibration import calibrate_free_fit

N_REALISATIONS = 50
FIRST_SEED = 5000


@pytest.fixture(scope="module")
def study():
    spec = CampaignSpec().updated({"model": OFF_PAPER_MODEL, "plan": FREE_ONLY_PLAN})
    with Executor(workers=2, progress=False) as ex:
        return calibrate_free_fit(spec, range(FIRST_SEED, FIRST_SEED + N_REALISATIONS), tables="true", executor=ex)


def test_every_realisation_is_fitted(study):
    assert not study.failures(), study.failures()
    assert len(study.good) == N_REALISATIONS


@pytest.mark.parametrize("name", FREE_FIT_NAMES)
def test_sigma_covers_the_truth(study, name):
    c1, c2 = study.coverage(1)[name], study.coverage(2)[name]
    print(study.report())
    assert 0.55 <= c1 <= 0.80, f"{name}: truth within 1 sigma in {c1:.0%} of realisations\n{study.report()}"
    assert c2 >= 0.90, f"{name}: truth within 2 sigma in {c2:.0%} of realisations\n{study.report()}"


def test_result_document(study):
    d = study.to_dict()
    assert d["n_good"] == N_REALISATIONS
    assert [p["name"] for p in d["parameters"]] == list(FREE_FIT_NAMES)
    assert all(0.0 <= p["within_1_sigma"] <= p["within_2_sigma"] <= 1.0 for p in d["parameters"])
