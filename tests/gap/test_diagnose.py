"""Truth-based tests of the gap diagnosis.

Each campaign's truth is the paper's model plus one effect (conftest); the diagnosis gets
the base model *without* it (the true parameters and tables, so that the test isolates
the diagnosis from the identification's own errors; the diagnosis refits the dynamic
parameters anyway) and is not told what was injected. Competitors are the effects that
look most alike on the same channel (a dead time against a second-order response and a
sensor lag; residual gravity against bearing friction and residual inertia), so a
diagnosis that names whatever fits best by chance fails.
"""

from __future__ import annotations

import pytest

#: Whole diagnoses: tens of seconds to minutes each.
pytestmark = pytest.mark.slow


def test_blowing_dead_time_is_named(dead_time_campaign, diagnose_blind):
    res = diagnose_blind(dead_time_campaign, ("blowing_dead_time", "blowing_second_order", "sensor_lag"),
                         second_round=False)
    assert res.verdict["effect"] == "blowing_dead_time", res.report()
    assert res.candidates[0].name == "blowing_dead_time"
    T_d = res.verdict["parameters"]["T_d"]
    # truth 20 ms; the first-order lag tau_l is refitted with it and takes a part
    assert abs(T_d["value"] - 0.02) < 0.005, T_d
    assert T_d["stderr"] is not None and 0 < T_d["stderr"] < 0.005
    # where: the step channels, at the step
    sig = [f for f in res.findings if f.channel in ("M_phi", "M_gamma")]
    assert sig and sig[0].ratio > 1.0
    assert res.candidates[0].p_value < 1e-6


def test_cancellation_gravity_is_named_and_closes_the_gap(gravity_campaign, diagnose_blind):
    res = diagnose_blind(gravity_campaign, ("cancellation_gravity", "coulomb_friction_gamma", "cancellation_inertia"))
    assert res.verdict["effect"] == "cancellation_gravity", res.report()
    dk = res.verdict["parameters"]["dk_G"]["value"]
    assert abs(dk - 0.05) < 0.005
    # the gap was in the free motion, far above the noise
    top = next(f for f in res.findings if f.significant)
    assert top.channel in ("phi", "gamma") and top.ratio > 10
    w = res.candidates[0]
    assert w.gap_closed > 0.7  # the bench's bar: >= 70 % of the held-out excess above noise in the leading channel
    assert w.rms_after["gamma"] < 2.0 < w.rms_before["gamma"]
    assert res.augmented["parameters"]["dk_G"]["value"] == pytest.approx(dk)
    # one effect in the truth: the second round, on top of the winner, names nothing
    assert res.second_round is not None and res.second_round["given"] == "cancellation_gravity"
    assert res.second_round["effect"] is None and "also" not in res.verdict, res.report()


def test_coulomb_friction_gamma_is_named(coulomb_campaign, diagnose_blind):
    # (the second round is the gravity test's and the two-effect test's concern; off here for time)
    res = diagnose_blind(coulomb_campaign, ("coulomb_friction_gamma", "cancellation_gravity", "aero_hysteresis"),
                         second_round=False)
    assert res.verdict["effect"] == "coulomb_friction_gamma", res.report()
    c = res.verdict["parameters"]["coulomb_gamma"]["value"]
    # the scanned start from the base model as given must reach it: from the refitted
    # base, whose damping takes up part of the friction, no path leads on
    assert abs(c - 0.004) < 0.0003
    assert res.candidates[0].gap_closed > 0.7  # the bench's bar


def test_no_effect_gives_none(null_campaign, diagnose_blind):
    res = diagnose_blind(null_campaign, ("coulomb_friction_gamma", "cancellation_gravity", "blowing_dead_time"))
    assert res.verdict["effect"] == "none", res.report()
    assert not any(c.qualifies for c in res.candidates)
    assert not any(f.significant for f in res.findings)
    # the base model is at the noise floor on every channel (held out)
    assert all(0.8 < v < 1.3 for v in res.shrink["rms_before"].values()), res.shrink
    # a candidate whose refit found nothing better than the base is the base: same score
    for c in res.candidates:
        if all(e["value"] == 0.0 for e in c.parameters.values()):
            assert c.heldout_gain == 0.0, c
