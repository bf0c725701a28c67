"""The fraction of the held-out gap above noise a candidate closes (``gap_closed``), on
constructed residuals whose chi-squares are exact."""

from __future__ import annotations

import math

import numpy as np
import pytest


def test_gap_closed_counts_only_channels_the_candidate_demonstrably_changes():
    """``gap_closed`` on constructed held-out residuals (4000 samples per channel, unit noise
    ``e`` scaled to sum e^2 = N exactly, model errors orthogonal to it, so every chi-square
    is exact):

    * channel 0, a real gap: base ``e + m`` (sum m^2 = 5000), candidate ``e + 0.3 m``:
      closes 4550 of 5000, and the 450 it leaves are significant (beyond
      norm.isf(1e-3) = 3.09 times the sd sqrt(2 N) = 89.4 of white noise's chi-square: 276);
    * channel 1, a floor 3 % low in sd and nothing to close: base ``1.03 e`` (a "gap" of
      0.0609 N = 243.6), candidate ``1.03 e - 0.05 u`` with u a unit noise correlated 0.039
      with e: gain 2 x 1.03 x 0.05 x 0.039 N - 0.05^2 N = 6.1, one paired sd (2 sqrt(10) = 6.3);
    * channel 2, a floor 2 % high: base ``0.98 e + m2`` (sum m2^2 = 120, below N in all),
      candidate ``0.98 e``: gain 120, 5.5 paired sd.

    Counting every channel that improves at all gives (4550 + 6.1) / (5000 + 243.6) =
    0.869 and leaves channel 2 out; the fraction over what the candidate demonstrably
    changes, the gap of channel 2 taken as its gain, is (4550 + 120) / (5000 + 120) =
    0.912. Channel 1 alone: nothing demonstrable, 0. Channel 0 with a candidate ``e + 0.1
    m`` (it leaves 50, within the noise): all the data can show is closed, 1."""
    import types

    from ftbsysid.gap.scoring import gap_closed

    rng = np.random.default_rng(3)
    n = 4000

    def unit_orth(e, *others):
        v = rng.standard_normal(n)
        for o in (e,) + others:
            v -= (v @ o) / (o @ o) * o
        return v * math.sqrt(n / (v @ v))

    e = rng.standard_normal((n, 3))
    e *= np.sqrt(n / np.sum(e ** 2, axis=0))
    m = unit_orth(e[:, 0]) * math.sqrt(5000 / n)
    rho = 0.039
    u = rho * e[:, 1] + math.sqrt(1 - rho ** 2) * unit_orth(e[:, 1])
    m2 = unit_orth(e[:, 2]) * math.sqrt(120 / n)
    before = np.column_stack([e[:, 0] + m, 1.03 * e[:, 1], 0.98 * e[:, 2] + m2])
    after = np.column_stack([e[:, 0] + 0.3 * m, 1.03 * e[:, 1] - 0.05 * u, 0.98 * e[:, 2]])
    g1 = float(np.sum(before[:, 1] ** 2) - np.sum(after[:, 1] ** 2))
    assert 0 < g1 < 2 * 2 * math.sqrt(float(np.sum((before[:, 1] - after[:, 1]) ** 2)))  # not demonstrable
    data = types.SimpleNamespace(free=[types.SimpleNamespace(run_id="a"), types.SimpleNamespace(run_id="b")],
                                 step=[], floor_error={})
    split = lambda x: {"a": x[: n // 2], "b": x[n // 2:]}  # noqa: E731
    assert gap_closed(data, split(before), split(after)) == pytest.approx(4670 / 5120, abs=1e-3)
    assert gap_closed(data, split(before[:, 1:2]), split(after[:, 1:2])) == 0.0
    assert gap_closed(data, split(before[:, :1]), split(after[:, :1])) == pytest.approx(0.91, abs=1e-3)
    close = (e[:, 0] + 0.1 * m)[:, None]
    assert gap_closed(data, split(before[:, :1]), split(close)) == 1.0


def test_gap_closed_leaves_what_the_floor_error_allows():
    """What a candidate leaves above the floor counts as gap only beyond the floor's own
    error. Channel 0 of the test above (4000 white samples, base ``e + m``, sum m^2 =
    5000), the candidate ``e + sqrt(0.12) m`` leaving 600. Without a floor error the sd of
    the chi-square is sqrt(2 N) = 89.4 and 600 > 3.09 x 89.4: closed 4400 / 5000 = 0.88.
    With the floor of runs a and b one pooled estimate, 5 % uncertain in variance, it moves
    their chi-square by 0.05 x 4000 = 200 together: sd sqrt(8000 + 200^2) = 219, and 600 <
    3.09 x 219 = 677: closed 1. Taken as two independent floors (100 each) the sd would be
    sqrt(8000 + 2 x 100^2) = 167 and 600 > 518 (0.88): the pooling must be known."""
    import types

    from ftbsysid.gap.data import FloorError, chi2_noise_sd
    from ftbsysid.gap.scoring import gap_closed

    rng = np.random.default_rng(4)
    n = 4000
    e = rng.standard_normal(n)
    e *= math.sqrt(n / (e @ e))
    v = rng.standard_normal(n)
    v -= (v @ e) / (e @ e) * e
    m = v * math.sqrt(5000 / (v @ v))
    before, after = (e + m)[:, None], (e + math.sqrt(0.12) * m)[:, None]
    split = lambda x: {"a": x[: n // 2], "b": x[n // 2:]}  # noqa: E731
    runs = [types.SimpleNamespace(run_id="a"), types.SimpleNamespace(run_id="b")]
    bare = types.SimpleNamespace(free=runs, step=[], floor_error={})
    assert gap_closed(bare, split(before), split(after)) == pytest.approx(0.88, abs=1e-3)

    def errs(pools):
        return {r: FloorError(np.array([0.05]), np.array([1.0]), (p,)) for r, p in zip("ab", pools)}

    pooled = types.SimpleNamespace(free=runs, step=[], floor_error=errs(["f:0:0", "f:0:0"]))
    assert chi2_noise_sd(pooled.floor_error, ["a", "b"], [2000, 2000], 0) == pytest.approx(math.sqrt(48000))
    assert gap_closed(pooled, split(before), split(after)) == 1.0
    apart = types.SimpleNamespace(free=runs, step=[], floor_error=errs(["f:0:0", "f:1:0"]))
    assert gap_closed(apart, split(before), split(after)) == pytest.approx(0.88, abs=1e-3)
