"""The gap closed (``gap_closed``): the share of the held-out excess variance above the
noise floor that a candidate removes, in a channel, on constructed residuals whose
chi-squares are exact."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

N = 4000


def _unit_orth(rng, *others):
    """A unit-variance vector (sum of squares N) orthogonal to ``others``."""
    v = rng.standard_normal(N)
    for o in others:
        v -= (v @ o) / (o @ o) * o
    return v * math.sqrt(N / (v @ v))


def _data():
    return types.SimpleNamespace(free=[types.SimpleNamespace(run_id="a"), types.SimpleNamespace(run_id="b")],
                                 step=[], floor_error={})


def _split(x):
    return {"a": x[: N // 2], "b": x[N // 2:]}


def test_a_candidate_that_leaves_the_rms_where_it_was_closes_nothing_there():
    """Channel phi (the leading finding's), a real gap: base ``e + m`` (sum m^2 = 5000,
    rms/noise 1.5), the candidate leaves it exactly as it was. Channel gamma, a small
    excess the candidate removes demonstrably: base ``e + m2`` (sum m2^2 = 400), candidate
    ``e``: a gain of 400, 10 paired standard deviations (2 sqrt(400)).

    The paired-test figure counted only the channels the candidate demonstrably changes
    (gamma) and said 400 / 400 = 100 % closed; the rms in phi did not move, so the gap
    closed in phi is 0, and 1 only in gamma, the channel where it acts."""
    from ftbsysid.gap.scoring import channel_shrink, gap_closed

    rng = np.random.default_rng(3)
    e = rng.standard_normal((N, 2))
    e *= np.sqrt(N / np.sum(e ** 2, axis=0))
    m = _unit_orth(rng, e[:, 0]) * math.sqrt(5000 / N)
    m2 = _unit_orth(rng, e[:, 1]) * math.sqrt(400 / N)
    before = np.column_stack([e[:, 0] + m, e[:, 1] + m2])
    after = np.column_stack([e[:, 0] + m, e[:, 1]])
    closed, ch = gap_closed(_data(), _split(before), _split(after), "phi")
    assert ch == "phi" and closed == pytest.approx(0.0, abs=1e-9)
    # without a leading channel: the channel where the candidate acts
    assert gap_closed(_data(), _split(before), _split(after)) == (pytest.approx(1.0), "gamma")
    assert channel_shrink(_data(), _split(before), _split(after)) == {"phi": pytest.approx(0.0, abs=1e-9),
                                                                       "gamma": pytest.approx(1.0)}


def test_a_candidate_that_halves_the_excess_closes_half_of_it():
    """Base ``e + m`` (sum m^2 = 5000: rms/noise sqrt(2.25) = 1.5), candidate ``e + m /
    sqrt(2)`` (excess 2500: rms/noise sqrt(1.625)): half the excess variance is removed,
    (2.25 - 1.625) / (2.25 - 1) = 0.5, what the rms figures before and after say. A
    candidate that goes below the floor has removed all the data can show (1); one that
    adds to the excess has a negative share; a channel without excess has nothing to
    close (0)."""
    from ftbsysid.gap.scoring import excess_shrink, gap_closed

    rng = np.random.default_rng(4)
    e = rng.standard_normal(N)
    e *= math.sqrt(N / (e @ e))
    m = _unit_orth(rng, e) * math.sqrt(5000 / N)
    before, half = (e + m)[:, None], (e + m / math.sqrt(2))[:, None]
    closed, ch = gap_closed(_data(), _split(before), _split(half), "phi")
    rb, ra = math.sqrt(np.mean(before ** 2)), math.sqrt(np.mean(half ** 2))
    assert ch == "phi" and closed == pytest.approx(0.5, abs=1e-3)
    assert closed == pytest.approx((rb ** 2 - ra ** 2) / (rb ** 2 - 1), rel=1e-9)
    assert gap_closed(_data(), _split(before), _split(0.9 * e[:, None]), "phi")[0] == 1.0
    assert gap_closed(_data(), _split(before), _split((e + 1.2 * m)[:, None]), "phi")[0] == pytest.approx(-0.44)
    assert gap_closed(_data(), _split(e[:, None]), _split(0.9 * e[:, None]), "phi")[0] == 0.0
    assert excess_shrink(100.0, 90.0, 100) is None


def test_without_a_leading_channel_the_channel_is_one_with_a_gap():
    """Channel phi below the floor (0.95 e) that the candidate lowers further (0.9 e, the
    largest drop), channel gamma with an excess (e + m, sum m^2 = 400) it halves: the
    figure is gamma's 50 %, not phi's (which has nothing to close); nothing has an
    excess: 0 and no channel."""
    from ftbsysid.gap.scoring import gap_closed

    rng = np.random.default_rng(5)
    e = rng.standard_normal((N, 2))
    e *= np.sqrt(N / np.sum(e ** 2, axis=0))
    m = _unit_orth(rng, e[:, 1]) * math.sqrt(400 / N)
    before = np.column_stack([0.95 * e[:, 0], e[:, 1] + m])
    after = np.column_stack([0.9 * e[:, 0], e[:, 1] + m / math.sqrt(2)])
    closed, ch = gap_closed(_data(), _split(before), _split(after))
    assert ch == "gamma" and closed == pytest.approx(0.5, abs=1e-3)
    assert gap_closed(_data(), _split(before[:, :1]), _split(after[:, :1])) == (0.0, None)
