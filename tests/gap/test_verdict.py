"""The verdict's rules on constructed scores: a candidate is named only where there is a
gap to explain, or on strong evidence of its own; otherwise it is mentioned, not named."""

from __future__ import annotations

import pytest

from ftbsysid.gap.candidates import CandidateScore
from ftbsysid.gap.diagnose import GapSettings
from ftbsysid.gap.residuals import Finding
from ftbsysid.gap.verdict import candidates_that_explain, none_verdict, unexplained_verdict


def _score(name: str, p: float, gain: float, qualifies: bool = True) -> CandidateScore:
    return CandidateScore(name, {}, 0.0, 100, gain, 0.9, -gain, -gain, gain, p, "LR", None, {}, {}, qualifies)


def _finding() -> Finding:
    return Finding("gamma", "time", "near the stop", "time:near_stop", 2.0, 300, 20.0, 1e-20, 0.5, ("r",), True)


def test_a_candidate_is_named_where_a_region_is_above_the_noise():
    s = GapSettings()  # alpha 1e-3, strong_gain 10
    weak = _score("sensor_lag", 1e-4, 15.0)  # qualifies, but not strong evidence (p > alpha^2)
    winners, unclaimed = candidates_that_explain(s, [weak], [_finding()], colour=1.0)
    assert winners == [weak] and unclaimed is None
    # without a region it is only mentioned, and the verdict is none
    winners, unclaimed = candidates_that_explain(s, [weak], [], colour=1.0)
    assert winners == [] and unclaimed is weak
    verdict, shrink = none_verdict(unclaimed, {"gamma": 1.01})
    assert verdict["effect"] == "none" and "sensor_lag" in verdict["reason"] and "not claimed" in verdict["reason"]
    assert shrink["gap_closed"] == 0.0


def test_strong_evidence_names_a_candidate_without_a_region():
    s = GapSettings()
    strong = _score("blowing_dead_time", 1e-9, 50.0)
    assert candidates_that_explain(s, [strong], [], colour=2.0)[0] == [strong]  # 50 > 10 x colour 2
    assert candidates_that_explain(s, [strong], [], colour=6.0)[0] == []  # 50 < 10 x colour 6
    assert candidates_that_explain(s, [_score("x", 1e-9, 50.0, qualifies=False)], [], 1.0) == ([], None)


def test_a_gap_no_candidate_explains_is_unexplained():
    verdict, shrink = unexplained_verdict([_finding()], {"gamma": 2.0})
    assert verdict["effect"] == "unexplained" and "gamma near the stop" in verdict["reason"]
    assert shrink["region"]["key"] == "time:near_stop" and shrink["rms_after"] == {"gamma": 2.0}


def _halving(share: float):
    """Held-out residuals of two runs: base ``e + m`` in phi (rms/noise 1.5), a candidate
    that removes ``share`` of phi's excess variance; the other three channels noise alone."""
    import math
    import types

    import numpy as np

    rng = np.random.default_rng(8)
    n = 4000
    e = rng.standard_normal((n, 4))
    e *= np.sqrt(n / np.sum(e ** 2, axis=0))
    v = rng.standard_normal(n)
    v -= (v @ e[:, 0]) / (e[:, 0] @ e[:, 0]) * e[:, 0]
    m = v * math.sqrt(5000 / (v @ v))
    before = np.column_stack([e[:, 0] + m, e[:, 1:]])
    after = np.column_stack([e[:, 0] + math.sqrt(1 - share) * m, e[:, 1:]])
    data = types.SimpleNamespace(free=[types.SimpleNamespace(run_id="a"), types.SimpleNamespace(run_id="b")],
                                 step=[], floor_error={})
    split = lambda x: {"a": x[: n // 2], "b": x[n // 2:]}  # noqa: E731
    return data, split(before), split(after)


def test_explains_needs_half_the_excess_in_the_leading_channel_and_says_the_same_number():
    """A candidate with every other test passed (LR p 1e-30, gain 2000 noise units,
    resolved) qualifies only when it removes at least half of the held-out excess above
    noise in the leading finding's channel: 40 % does not, 60 % does; the verdict's reason,
    its ``gap_closed``, the candidate's and the text report say the same 60 %."""
    import numpy as np

    from ftbsysid.gap.candidates import channel_rms
    from ftbsysid.gap.refit import RefitResult
    from ftbsysid.gap.result import GapResult
    from ftbsysid.gap.rounds import Round, score_candidate
    from ftbsysid.gap.verdict import winner_verdict
    from ftbsysid.model import ModelParams
    from ftbsysid.model.params import pack_params

    theta = pack_params(ModelParams())
    base = RefitResult(None, theta, {}, {}, 9000.0, 8000, 10, np.zeros((0, 0)), True, 5)
    cand = RefitResult("cancellation_gravity", theta, {"dk_G": 0.05}, {}, 7000.0, 8000, 11, np.array([[1e-6]]),
                       True, 5)
    s = GapSettings()
    assert s.min_closed == 0.5
    scores = {}
    for share in (0.4, 0.6):
        data, b, a = _halving(share)
        # without a leading finding the channel is the one it acts in (phi)
        c = score_candidate(s, data, "cancellation_gravity", cand, base, b, a, {"a", "b"}, channel_rms(data, b),
                            1.0, None)
        assert c.gap_closed_channel == "phi" and c.gap_closed == pytest.approx(share, abs=1e-3)
        scores[share] = (c, data, b, a)
    assert not scores[0.4][0].qualifies and scores[0.6][0].qualifies
    c, data, b, a = scores[0.6]
    rnd = Round(full={}, held={None: b, c.name: a}, scores=[c], aff_gap={}, affected={})
    verdict, region, _ = winner_verdict(data, rnd, c, [], None, [])
    assert verdict["gap_closed"] == c.gap_closed and verdict["gap_closed_channel"] == "phi"
    assert "removes 60 % of the held-out excess above noise in phi" in verdict["reason"]
    assert "rms/noise 1.50 -> 1.22" in verdict["reason"]  # sqrt(1 + 0.4 x 1.25) = 1.2247
    g = GapResult(findings=(), channels={}, candidates=(c,), untestable={}, verdict=verdict,
                  shrink={"gap_closed": verdict["gap_closed"], "rms_before": c.rms_before,
                          "rms_after": c.rms_after}, sindy=None, base={}, augmented=None)
    assert "closed  60.0 % phi" in g.report() and "60 %" in g.report()
