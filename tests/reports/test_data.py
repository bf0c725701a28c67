"""What the report computes before drawing: residual autocorrelation and its band,
the sigma-disagreement note, the parameter table with both sigmas.

Reference values: for white noise the normalised sample autocorrelation at lag k >= 1
is approximately N(0, 1/N) (Bartlett), so about 5 % of the lags leave +-1.96/sqrt(N);
for an AR(1) process e[i] = a e[i-1] + w[i] it is a^k.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftbsysid.fits.result import Estimate, FitInfo, FitResult
from ftbsysid.reports.data import residual_acf, sigma_note
from ftbsysid.reports.sections import parameter_table


def _ar1(rng: np.random.Generator, n: int, a: float) -> np.ndarray:
    w = rng.standard_normal(n)
    e = np.empty(n)
    e[0] = w[0] / math.sqrt(1 - a * a)
    for i in range(1, n):
        e[i] = a * e[i - 1] + w[i]
    return e


def test_white_residuals_stay_in_the_band_and_coloured_ones_leave_it():
    rng = np.random.default_rng(5)
    white = [rng.standard_normal((n, 2)) for n in (3000, 2000, 2500)]
    acf = residual_acf(white, dt=1e-3, max_lag=200)
    assert acf.bound == pytest.approx(1.96 / math.sqrt(7500))
    assert acf.lags[-1] == pytest.approx(0.2) and acf.pooled.shape == (201, 2)
    assert np.allclose(acf.pooled[0], 1.0)
    # binomial(200, 0.05): mean 10 lags, 3 sigma = 9 lags
    assert np.all(acf.outside < 0.10), acf.outside
    coloured = [np.column_stack([_ar1(rng, n, 0.8), _ar1(rng, n, 0.95)]) for n in (3000, 2000, 2500)]
    acf = residual_acf(coloured, dt=1e-3, max_lag=200)
    assert acf.pooled[1, 0] == pytest.approx(0.8, abs=0.03)
    assert acf.pooled[5, 1] == pytest.approx(0.95 ** 5, abs=0.08)
    assert np.all(acf.outside > 0.10)
    assert acf.outside[1] > 0.5


def test_pooled_estimate_weights_runs_by_their_samples():
    """Derivation: pooled(k) = sum_r sum_i e_r[i+k] e_r[i] / sum_r sum_i e_r[i]^2."""
    rng = np.random.default_rng(1)
    runs = [rng.standard_normal(50), 3.0 * rng.standard_normal(80)]
    acf = residual_acf(runs, dt=0.01, max_lag=4)
    for k in range(5):
        num = sum(float(np.dot(e[k:], e[: e.size - k])) for e in runs)
        den = sum(float(np.dot(e, e)) for e in runs)
        assert acf.pooled[k, 0] == pytest.approx(num / den)
        assert acf.per_run[1][k, 0] == pytest.approx(np.dot(runs[1][k:], runs[1][: 80 - k]) / np.dot(runs[1], runs[1]))
    assert acf.run_bound(0) == pytest.approx(1.96 / math.sqrt(50))
    assert residual_acf(runs, dt=0.01).lags.size == 50 // 4 + 1  # default: a quarter of the shortest run


def test_sigma_note_flags_disagreement_only():
    assert sigma_note(Estimate(1.0, 0.1, stderr_bootstrap=0.12)) == ""
    assert "3.0x" in sigma_note(Estimate(1.0, 0.1, stderr_bootstrap=0.3))
    assert "0.25x" in sigma_note(Estimate(1.0, 0.1, stderr_bootstrap=0.025))
    assert sigma_note(Estimate(1.0, 0.1)) == ""
    assert sigma_note(Estimate(1.0, None, stderr_bootstrap=0.3, fixed=True)) == ""


def test_parameter_table_shows_both_sigmas_and_the_note():
    res = FitResult("free", {
        "C_pd": Estimate(-4.4e-4, 3e-5, "N m s", stderr_bootstrap=1e-4, stderr_white=2e-5),
        "tau_phi": Estimate(0.035, 0.002, "s", stderr_bootstrap=0.0021, stderr_white=0.0015),
        "C_F": Estimate(1.1e-3, None, "N m s", fixed=True),
    }, fit=FitInfo())
    t = parameter_table(res)
    assert t.columns[:6] == ("parameter", "value", "sigma Cramer-Rao", "%", "sigma white", "sigma bootstrap")
    rows = {r[0]: r for r in t.rows}
    assert rows["C_pd"][2] == "3e-05" and rows["C_pd"][5] == "0.0001"
    assert "3.3x" in rows["C_pd"][-1] and rows["tau_phi"][-1] == ""
    assert rows["C_F"][2] == "fixed" and rows["C_pd"][-2] == "-0.00044"  # paper Table 1
    no_boot = parameter_table(FitResult("free", {"C_pd": Estimate(-4.4e-4, 3e-5, "N m s")}, fit=FitInfo()))
    assert "sigma bootstrap" not in no_boot.columns and "no bootstrap" in no_boot.caption
