"""Monte Carlo robustness over the fit's covariance.

Reference: with only tau_phi uncertain, N(mu, sigma^2), the sampled closed loop is stable
for 0 < tau_phi < tau* (tau* found here by bisection on the spectral radius, a different
code path from the Monte Carlo). The expected stable fraction of the valid draws
(tau_phi > 0) is then (Phi((tau* - mu)/sigma) - Phi(-mu/sigma)) / (1 - Phi(-mu/sigma)); the
Monte Carlo fraction must lie within 4 binomial sigmas of it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from ftbsysid.control.closed_loop import ClosedLoopPredictor, ClosedLoopSettings, sampled_loop
from ftbsysid.control.lqr import LQR
from ftbsysid.control.plant import plant_from_dict
from ftbsysid.control.robustness import Robustness, wilson
from ftbsysid.model import linear_matrices


def _only(doc: dict, name: str, sigma: float) -> dict:
    for k, v in doc["parameters"].items():
        if isinstance(v, dict):
            v.pop("stderr", None)
    doc["parameters"][name] = {"value": doc["parameters"][name]["value"], "stderr": sigma}
    return doc


@pytest.mark.slow
def test_fraction_stable_matches_the_exact_probability(paper_doc: dict) -> None:
    plant = plant_from_dict(_only(paper_doc, "tau_phi", 0.06))
    assert plant.cov_names == ("tau_phi",)
    A, B = plant.matrices()
    K = LQR().fit(A, B).K
    pred = ClosedLoopPredictor(ClosedLoopSettings())
    est = pred.estimator(plant.params, plant.blowing)

    def radius(tau: float) -> float:
        A2, B2 = linear_matrices(plant.params.replace(tau_phi=tau), plant.blowing)
        return float(np.max(np.abs(np.linalg.eigvals(sampled_loop(A2, B2, K, est)))))

    lo, hi = 0.035, 1.0
    assert radius(lo) < 1 < radius(hi)
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if radius(mid) < 1 else (lo, mid)
    # stable on the whole of (0, tau*) (spot checks)
    assert all(radius(t) < 1 for t in np.linspace(0.002, lo * 0.99, 15))
    mu, s = 0.035, 0.06
    p_valid = 1 - norm.cdf(-mu / s)
    p = (norm.cdf((lo - mu) / s) - norm.cdf(-mu / s)) / p_valid
    n = 1000
    res = Robustness(n_draws=n, seed=5).fit(plant, K, pred)
    assert res.n_valid == pytest.approx(n * p_valid, abs=4 * math.sqrt(n * p_valid * (1 - p_valid)))
    sd = math.sqrt(p * (1 - p) / res.n_valid)
    assert 0.6 < p < 0.95            # the case is informative: neither all nor none
    assert abs(res.fraction_stable - p) < 4 * sd
    assert res.ci95[0] < res.fraction_stable < res.ci95[1]


@pytest.mark.slow
def test_robustness_of_the_paper_tables(paper_doc: dict) -> None:
    """Table 1's sigmas (some of 80 %) leave most but not all draws stable; without any
    sigma there is nothing to draw; the nonlinear re-evaluation runs and agrees in the
    bulk."""
    plant = plant_from_dict(paper_doc)
    A, B = plant.matrices()
    K = LQR().fit(A, B).K
    pred = ClosedLoopPredictor(ClosedLoopSettings(duration=3.0))
    res = Robustness(n_draws=300, seed=1, n_nonlinear=8).fit(plant, K, pred)
    assert 0.8 < res.fraction_stable < 1.0
    assert res.n_nonlinear == 8 and 0.5 <= res.fraction_stable_nonlinear <= 1.0
    assert res.spectral_radius[0] < res.spectral_radius[1] < 1.0
    d = res.to_dict()
    assert d["varied"][0] == "tau_phi" and d["n_draws"] == 300
    bare = plant_from_dict({"parameters": {"tau_phi": 0.035}})
    none = Robustness(50).fit(bare, K, pred)
    assert none.n_draws == 0 and math.isnan(none.fraction_stable)


def test_wilson_interval() -> None:
    lo, hi = wilson(50, 100)
    assert lo == pytest.approx(0.404, abs=1e-3) and hi == pytest.approx(0.596, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0
