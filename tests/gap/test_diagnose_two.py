"""Truth-based test of the gap diagnosis on a campaign with two effects (the second
round). Apart from ``test_diagnose.py`` so that the two heaviest diagnoses of the suite
run on different test workers (``--dist loadfile`` keeps a file on one)."""

from __future__ import annotations

import pytest

#: Whole diagnoses: tens of seconds to minutes each.
pytestmark = pytest.mark.slow


def test_two_effects_are_both_named(gravity_dead_time_campaign, diagnose_blind):
    """Residual gravity (0.05 N m) in the free runs and a 20 ms blowing dead time at the
    steps: the first round names the gravity (its gap is 10^2 times larger), the second,
    refitted on top of it, the dead time; both rank in the top two and the augmented
    model holds both at their true values (the tolerances of the single-effect tests)."""
    res = diagnose_blind(gravity_dead_time_campaign,
                         ("cancellation_gravity", "blowing_dead_time", "coulomb_friction_gamma"))
    assert res.verdict["effect"] == "cancellation_gravity", res.report()
    assert res.verdict.get("also") == "blowing_dead_time", res.report()
    assert [c.name for c in res.candidates[:2]] == ["cancellation_gravity", "blowing_dead_time"]
    assert abs(res.verdict["parameters"]["dk_G"]["value"] - 0.05) < 0.005
    assert abs(res.verdict["also_parameters"]["T_d"]["value"] - 0.02) < 0.005
    eff = res.augmented["extra"]["effects"]
    assert abs(eff["dk_G"] - 0.05) < 0.005 and abs(eff["T_d"] - 0.02) < 0.005
