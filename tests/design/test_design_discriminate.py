"""The value of a run for telling two effects apart: zero for one effect against itself,
well above the noise for two effects at their typical magnitudes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import ftbsysid
from ftbsysid.design import BadDesignInput, parse_pair
from ftbsysid.design.basis import make_setting
from ftbsysid.design.discriminate import discrimination, effect_arrays, fitted_magnitudes
from ftbsysid.fits.static import build_static_database

from test_design_plan import truth_document


@pytest.fixture(scope="module")
def setting(small_campaign: Path):
    camp = ftbsysid.load_campaign(small_campaign)
    db = build_static_database(camp)
    return make_setting(camp, db, truth_document(small_campaign), with_modes=False)[0]


def test_discrimination_value(setting) -> None:
    same = effect_arrays(("blowing_dead_time", "blowing_dead_time"))
    assert discrimination(setting, math.radians(5.0), 0.0, 0.02, same) == pytest.approx(0.0, abs=1e-9)
    pair = effect_arrays(("coulomb_friction_roll", "cancellation_inertia"))
    v = discrimination(setting, math.radians(5.0), 0.0, 0.0, pair)
    assert np.isfinite(v) and v > 1.0  # typical magnitudes are well above the noise


def test_pair_and_magnitudes() -> None:
    assert parse_pair("blowing_dead_time, coulomb_friction_roll") == ("blowing_dead_time", "coulomb_friction_roll")
    with pytest.raises(BadDesignInput, match="sensors"):
        parse_pair("sensor_lag,blowing_dead_time")
    gap = {"candidates": [{"name": "blowing_dead_time", "fitted": {"T_d": {"value": 0.012}}}]}
    assert fitted_magnitudes(gap) == {"blowing_dead_time": {"T_d": 0.012}}
    a = effect_arrays(("blowing_dead_time", "coulomb_friction_roll"), fitted_magnitudes(gap))
    b = effect_arrays(("blowing_dead_time", "coulomb_friction_roll"))
    assert not np.allclose(a[0], b[0])
