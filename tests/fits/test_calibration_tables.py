"""The free fit's sigmas with the static tables estimated from sparse holds.

The design is the default test day's static plan without blowing: the phi sweep at
gamma = 0 and the gamma sweep at phi = 0 (5 deg apart), a coarse 4 x 4 grid of off-axis
holds (phi +-15, +-30 deg; gamma +-10, +-20 deg), the wind-off tares, and four free runs
released near the equilibrium. The tables come from ``build_static_database`` (a GP
surface between the holds, whose posterior is the tables' uncertainty); the free fit
refines them jointly along the directions the free runs inform and propagates the rest.
The truth is moved off the paper's Table 1 (``OFF_PAPER_MODEL``).

Bounds. With honest sigmas |z| <= 2 holds for 95.4 % of the estimates and |z| <= 1 for
68.3 %. The 8 parameters of one fit are correlated, so the pooled count over R
realisations is worth fewer than 8 R independent draws; with R = 8 the band for the
pooled |z| <= 1 fraction is taken as 0.45 to 0.90, at least 0.85 within 2 sigma, and no
estimate beyond 5 sigma. Sigmas 2 times too small give about 38 % and 68 % (fail);
sigmas 3 times too large give 99 % within 1 sigma (fails the upper bound).
"""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.datasets import CampaignSpec
from ftbsysid.datasets.presets import OFF_PAPER_MODEL
from ftbsysid.model.params import FREE_FIT_NAMES
from ftbsysid.parallel import Executor
from ftbsysid.fits.calibration import calibrate_free_fit

#: The default plan's sweeps and coarse grid, without blowing; four free runs.
SPARSE_PLAN = {"phi_sweep_cmu": [0.0], "cmu_sweep": [], "cmu_sweep_phi_deg": [], "grid_cmu": [0.0],
               "step_cmu": [], "step_repeats": 0, "n_free": 4}
N_REALISATIONS = 8
FIRST_SEED = 300


@pytest.fixture(scope="module")
def study():
    spec = CampaignSpec().updated({"model": OFF_PAPER_MODEL, "plan": SPARSE_PLAN})
    with Executor(workers=2, progress=False) as ex:
        return calibrate_free_fit(spec, range(FIRST_SEED, FIRST_SEED + N_REALISATIONS), tables="estimated",
                                  executor=ex)


@pytest.mark.slow
def test_sigma_covers_the_truth_with_estimated_tables(study):
    print(study.report())
    assert not study.failures(), study.failures()
    z = np.array([[r.z(n) for n in FREE_FIT_NAMES] for r in study.good])
    assert z.shape == (N_REALISATIONS, len(FREE_FIT_NAMES)) and np.all(np.isfinite(z))
    c1, c2 = float(np.mean(np.abs(z) <= 1)), float(np.mean(np.abs(z) <= 2))
    msg = f"pooled |z|<=1 {c1:.2f}, |z|<=2 {c2:.2f}\n{study.report()}"
    print(msg, "\n", np.array2string(z, precision=2))
    assert 0.45 <= c1 <= 0.90, msg
    assert c2 >= 0.85, msg
    assert np.max(np.abs(z)) < 5.0, msg
