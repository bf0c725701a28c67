"""The noise floor the gap diagnosis measures every residual against (``gap.data``)."""

from __future__ import annotations

import numpy as np

from ftbsysid.gap.data import pooled_sigma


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
