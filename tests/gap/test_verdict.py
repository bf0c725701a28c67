"""The verdict's rules on constructed scores: a candidate is named only where there is a
gap to explain, or on strong evidence of its own; otherwise it is mentioned, not named."""

from __future__ import annotations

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
