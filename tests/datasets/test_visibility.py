"""Visibility of an effect in a campaign (ftbsysid.datasets.visibility).

Truths from the definition: no effect has no signature; the signature grows with the
effect's strength; a sensor effect of the accelerometer shows mostly in gamma_dd; the bisection returns a magnitude whose visibility, measured again from scratch,
is within 10 % of the one asked (the issue's bound; the bisection's own tolerance is 3 %).
"""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.datasets import BadSpec, CampaignSpec
from ftbsysid.datasets.visibility import (scaled_effects, effect_visibility, magnitude_for_visibility,
                                          with_effects)

SPEC = CampaignSpec().updated({"plan": {"preset": "free-only", "n_free": 2, "free_max_s": 1.5}})


def test_no_effect_has_no_signature():
    v = effect_visibility(SPEC, 3, SPEC.effects)
    assert v.value == 0.0 and v.runs == ()


def test_the_signature_grows_with_the_strength_and_a_sensor_effect_stays_in_its_channel():
    small = effect_visibility(SPEC, 3, scaled_effects("coulomb_friction_roll", 0.05, SPEC.effects))
    large = effect_visibility(SPEC, 3, scaled_effects("coulomb_friction_roll", 0.5, SPEC.effects))
    assert 0.0 < small.value < large.value
    acc = effect_visibility(SPEC, 3, scaled_effects("accel_scale", 1.0, SPEC.effects))
    # refitting the release state spreads a little of it into the other channels
    assert acc.channel == "gamma_dd"
    assert all(acc.value > 5.0 * v for c, v in acc.by_channel.items() if c != "gamma_dd")


@pytest.mark.slow
@pytest.mark.parametrize("name, target", [("coulomb_friction_roll", 2.0), ("blowing_dead_time", 1.5)])
def test_the_bisection_finds_the_asked_visibility(name, target):
    """A dead time acts only where the blowing changes: one step run is planned."""
    spec = SPEC.updated({"plan": {"free_cmu": [0.0, 0.01], "step_cmu": [[0.0, 0.02]], "step_repeats": 1}})
    eff, vis = magnitude_for_visibility(spec, 5, name, target)
    assert abs(vis.value - target) <= 0.03 * target
    again = effect_visibility(spec, 5, eff)
    assert abs(again.value - target) <= 0.10 * target


@pytest.mark.parametrize("effects, visibility, match", [
    ("coulomb_friction_roll,T_d=0.01", 2.0, "exactly one effect"),
    ("nonsense", 2.0, "exactly one effect"),
    ("coulomb_friction_roll", -1.0, "positive"),
])
def test_bad_visibility_requests_name_the_option(effects, visibility, match):
    with pytest.raises(BadSpec, match=match):
        with_effects(SPEC, 0, effects, visibility)


def test_without_a_visibility_the_effects_text_applies_as_given():
    spec, extra = with_effects(SPEC, 0, "coulomb_friction_roll=2e-3", None)
    assert spec.effects.coulomb_roll == 2e-3 and extra == {}
    assert np.isclose(with_effects(SPEC, 0, None, None)[0].effects.coulomb_roll, 0.0)
