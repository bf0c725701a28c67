"""The runs of a diagnosis and the noise floor it measures every residual against
(``gap.data``); the campaign spec's effects section that makes the gap tests' campaigns."""

from __future__ import annotations

import copy
import tempfile
from pathlib import Path

import numpy as np
import pytest

from ftbsysid.datasets import BadSpec, CampaignSpec
from ftbsysid.gap.data import floor_errors, floor_pools, inflation, pooled_sigma, variance_inflation


def _records(rng, sigmas, n=400):
    recs = [rng.normal(0.0, s, (n, 2)) for s in sigmas]
    return [np.std(r, axis=0, ddof=1) for r in recs], recs


def test_pooling_shrinks_the_floor_error_by_the_square_root_of_the_runs():
    """Six runs of one noise (sigma 1, 400 samples): one run's sd scatters by
    1/sqrt(2 * 399) = 3.5 %; the pooled sd of six by 1/sqrt(2 * 2394) = 1.4 %, a ratio of
    sqrt(6) = 2.45. Over 300 draws the measured ratio must be within 20 % of that (a
    floor left per run gives 1)."""
    rng = np.random.default_rng(11)
    own, pooled, apart = [], [], 0
    for _ in range(300):
        sig, recs = _records(rng, [1.0] * 6)
        out = pooled_sigma(sig, recs, [0.0] * 6)
        own.append(sig[0][0])
        pooled.append(out[0][0])
        apart += not all(o[0] == out[0][0] for o in out)
    # the homogeneity test (level 0.01) keeps equal noises apart about 1 % of the time
    assert apart <= 9, apart
    ratio = np.std(own) / np.std(pooled)
    assert abs(ratio / np.sqrt(6) - 1.0) < 0.2, ratio
    assert abs(np.mean(pooled) - 1.0) < 0.005


def test_a_run_with_other_noise_or_another_blowing_level_keeps_its_own_floor():
    rng = np.random.default_rng(3)
    sig, recs = _records(rng, [1.0, 1.0, 1.0, 1.6])
    out = pooled_sigma(sig, recs, [0.0] * 4)
    # the test sees the odd run: nothing is pooled in a channel whose runs disagree
    assert all(np.array_equal(o, s) for o, s in zip(out, sig))
    sig, recs = _records(rng, [1.0, 1.0, 1.3, 1.3])
    out = pooled_sigma(sig, recs, [0.0, 0.0, 0.02, 0.02])
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[2], out[3])
    assert abs(out[0][0] - 1.0) < 0.05 and abs(out[2][0] - 1.3) < 0.07
    # a record too short to test keeps its own
    sig, recs = _records(rng, [1.0, 1.0], n=30)
    out = pooled_sigma(sig, recs, [0.0, 0.0])
    assert all(np.array_equal(o, s) for o, s in zip(out, sig))


def test_step_floor_uses_the_settled_hold_too(null_campaign):
    """A step run's floor rests on the record before the step (about its mean) and on the
    settled part from ``SETTLED_S`` after it (about its linear trend): together some three
    times the pre-step samples, and with those degrees of freedom the floor is their
    pooled scatter (before pooling over runs, which a single run with its own noise keeps)."""
    import ftbsysid
    from ftbsysid.gap.data import SETTLED_S, gap_data

    data = gap_data(ftbsysid.load_campaign(null_campaign))
    assert data.step
    for s in data.step:
        n_pre = int(np.sum(s.t < s.t_step - 0.002))
        n_set = int(np.sum(s.t >= s.t_step + SETTLED_S))
        assert len(s.noise) >= n_pre - 5 + n_set and n_set > n_pre
        pre, settled = s.noise[: len(s.noise) - n_set], s.noise[len(s.noise) - n_set:]
        assert np.allclose(pre.mean(axis=0), 0.0, atol=1e-3 * s.sigma.max())
        k = np.arange(n_set)
        assert np.allclose(np.polyfit(k, settled, 1)[0], 0.0, atol=1e-6 * s.sigma.max())
        own = np.sqrt(np.sum(s.noise ** 2, axis=0) / (len(s.noise) - 3))
        assert np.all(np.abs(s.sigma / own - 1.0) < 0.1)  # pooled over runs: within the runs' scatter


def _ar1(rng, a, shape):
    w = rng.standard_normal(shape)
    x = np.empty(shape)
    x[0] = w[0] / np.sqrt(1 - a * a)
    for i in range(1, shape[0]):
        x[i] = a * x[i - 1] + w[i]
    return x


def test_floor_error_predicts_the_scatter_of_a_pooled_floor():
    """Four runs of AR(1) noise (coefficient 0.6, 400 samples, 2 channels), two at each of
    two blowing levels: each floor is pooled over the two runs of its level, 798 degrees
    of freedom, and a sample variance of this noise is inflated by (1 + a^2) / (1 - a^2)
    = 2.125 (Bartlett), so the floor's variance is uncertain by sqrt(2 x 2.125 / 798) =
    7.3 %. Over 400 draws the predicted error must match the measured scatter of run 0's
    floor within 15 % (the sd of a sd from 400 draws is 3.5 %). Ignoring the colour
    predicts 5.0 % (ratio 1.46), ignoring the pooling 10.3 % (0.71), pooling across the
    levels 5.2 % (1.41)."""
    rng = np.random.default_rng(21)
    a, levels = 0.6, [0.0, 0.0, 0.02, 0.02]
    true_var = 1.0 / (1 - a * a)
    rel, pred, phis = [], [], []
    for _ in range(400):
        recs = [_ar1(rng, a, (400, 2)) for _ in range(4)]
        recs = [r - r.mean(axis=0) for r in recs]
        sig = [np.std(r, axis=0, ddof=1) for r in recs]
        pools = floor_pools(recs, levels)
        out = pooled_sigma(sig, recs, levels, pools=pools)
        err = floor_errors(recs, pools, "free")
        rel.append(out[0][0] ** 2 / true_var - 1.0)
        pred.append(err[0].rel_se[0])
        phis.append(err[0].phi[0])
        if len(pools[0]) == 2:  # pooled by level (the homogeneity test splits ~1 % of draws)
            assert err[0].pool[0] == err[1].pool[0] != err[2].pool[0] == err[3].pool[0]
    ratio = np.std(rel) / np.mean(pred)
    assert 0.85 < ratio < 1.15, (ratio, np.std(rel), np.mean(pred))
    assert np.mean(pred) == pytest.approx(np.sqrt(2 * 2.125 / 798), rel=0.1)
    assert np.mean(phis) == pytest.approx(2.125, rel=0.1)


def test_variance_inflation_of_white_and_coloured_noise():
    """White noise: 1 (within the truncation's noise); AR(1) 0.8: (1 + 0.64) / 0.36 = 4.56."""
    rng = np.random.default_rng(5)
    assert variance_inflation(rng.standard_normal(5000)) < 1.05
    assert variance_inflation(_ar1(rng, 0.8, (20000,))) == pytest.approx(4.56, rel=0.1)


def test_a_short_record_has_an_unknown_floor_error():
    rng = np.random.default_rng(6)
    recs = [rng.standard_normal((30, 2)), rng.standard_normal((400, 2))]
    err = floor_errors(recs, floor_pools(recs, [0.0, 0.0]), "free")
    assert np.all(np.isnan(err[0].rel_se)) and np.all(err[0].phi == 1.0)
    # white noise, its own 399 degrees of freedom: sqrt(2 / 399) = 7.1 %
    assert np.allclose(err[1].rel_se, np.sqrt(2 / 399), rtol=0.1)
    assert err[0].pool != err[1].pool


@pytest.mark.slow
def test_floor_error_matches_the_in_motion_noise(small_plan):
    """Truth-based: the generator knows the noiseless histories, so the chi-square of the
    free runs' real in-motion noise (measured minus true, over the floor) is known. Its
    departure from N, over the sd of :func:`chi2_noise_sd` (the noise's own scatter and
    the floor's error), must be a standard normal: over 12 campaigns of 4 free runs,
    phi, gamma and gamma_dd (the suspension's clock offset fitted, within +-1 ms), a mean
    within 0.6 (3 of its standard errors) and an sd within 0.6 to 1.6, and per channel
    a mean within 0.9 and an sd within 0.5 to 1.7. Without the
    floor's error, the sd of the chi-square is some half of what it is (the floor from
    ~2000 coloured locked samples against ~4000 in motion) and the z-scores scatter with
    sd 2. With the locked record taken up to the release itself, the step of gamma_dd
    that the reader's boxcar smears into its last samples puts the floor high (on the
    bench's plan: mean z -0.99, sd 1.85 for gamma_dd; here -1.26, 1.94)."""
    import ftbsysid
    from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
    from ftbsysid.gap.data import chi2_noise_sd, gap_data

    d = copy.deepcopy(small_plan)
    d["plan"].update({"phi_sweep_deg": [0], "gamma_sweep_deg": [0], "phi_sweep_cmu": [0.0], "n_free": 4,
                      "free_cmu": [0.0, 0.02]})
    spec = CampaignSpec.from_dict(d)
    zs = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(12):
            folder = Path(tmp) / f"c{seed}"
            make_campaign(folder, seed=seed, spec=spec, truth_series=True)
            data, truth = gap_data(ftbsysid.load_campaign(folder)), load_truth(folder)
            for c, name in ((0, "phi"), (1, "gamma"), (3, "gamma_dd")):
                chi, sizes = 0.0, []
                for run in data.free:
                    s = truth.series(run.run_id)
                    # gamma and gamma_dd come from the suspension's computer: its clock's
                    # residual offset after the reader's alignment is fitted in the
                    # diagnosis, and here
                    shifts = np.linspace(-1e-3, 1e-3, 41) if c else [0.0]
                    chi += min(float(np.sum(((run.y[:, c] - np.interp(run.t0 + run.t + dt, s["t"], s[name]))
                                             / run.sigma[c]) ** 2)) for dt in shifts)
                    sizes.append(run.t.size)
                sd = chi2_noise_sd(data.floor_error, [r.run_id for r in data.free], sizes, c)
                zs.append((chi - sum(sizes)) / sd)
    zs = np.array(zs).reshape(-1, 3)
    assert np.all(np.abs(zs.mean(axis=0)) < 0.9), zs  # 3 standard errors of a mean of 12
    assert np.all((0.5 < zs.std(axis=0, ddof=1)) & (zs.std(axis=0, ddof=1) < 1.7)), zs
    assert abs(zs.mean()) < 0.6 and 0.6 < zs.std(ddof=1) < 1.6, zs


def test_significant_acf_is_the_sample_autocorrelation_up_to_the_white_bound():
    """The correlation of an MA(4) record (rho_k = (5 - k) / 5 up to lag 4, 0 beyond)
    is the direct sum ``sum x_i x_(i+k) / sum x_i^2`` at every lag it keeps, and it stops
    at the first lag inside the white-noise bound ``2 / sqrt(n)``."""
    from ftbsysid.gap.data import significant_acf

    x = np.convolve(np.random.default_rng(7).standard_normal(4004), np.ones(5), "valid")
    rho, window = significant_acf(x)
    xc = x - x.mean()
    direct = np.array([xc[:-k] @ xc[k:] for k in range(1, 60)]) / (xc @ xc)
    assert window == 51
    assert 4 <= rho.size <= 8 and abs(direct[rho.size]) < 2 / np.sqrt(x.size) <= np.min(np.abs(direct[:rho.size]))
    np.testing.assert_allclose(rho, direct[:rho.size], rtol=0, atol=1e-12)


def test_spec_effects_section_round_trips():
    spec = CampaignSpec.from_dict({"effects": {"T_d": 0.005}})
    assert spec.effects.T_d == 0.005 and spec.effects.active() == ("blowing_dead_time",)
    assert spec.to_dict()["effects"]["T_d"] == 0.005
    assert CampaignSpec().updated(spec.to_dict()).effects == spec.effects
    with pytest.raises(BadSpec, match="T_d"):
        CampaignSpec.from_dict({"effects": {"T_d": -1.0}})
    with pytest.raises(BadSpec, match="bogus"):
        CampaignSpec.from_dict({"effects": {"bogus": 1.0}})


def test_inflation_of_white_and_coloured_noise():
    rng = np.random.default_rng(1)
    w = rng.standard_normal(5000)
    assert inflation(w) < 1.2
    ar = np.zeros(5000)
    for i in range(1, 5000):  # AR(1), rho = 0.8: inflation (1 + rho) / (1 - rho) = 9
        ar[i] = 0.8 * ar[i - 1] + w[i]
    assert 5.0 < inflation(ar) < 12.0
