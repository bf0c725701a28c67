"""The screen before the candidates' refits: its prediction against the truth of the
campaign, and the rule of which candidates are refitted."""

from __future__ import annotations

import numpy as np
import pytest


def _reference(folder):
    """The gap data, the true tables and the diagnosis's base refit of the true base
    model (without the campaign's effect): the reference a diagnosis screens from."""
    import ftbsysid
    from ftbsysid.datasets import load_truth
    from ftbsysid.gap.data import gap_data
    from ftbsysid.gap.refit import refit
    from ftbsysid.model.params import pack_params

    camp = ftbsysid.load_campaign(folder)
    truth = load_truth(folder)
    data, tables = gap_data(camp), truth.tables()
    ref = refit(data, tables, pack_params(truth.spec.model), None, max_nfev=60, horizons=(0.4, 1.0))
    return data, tables, ref


def _screen(folder, names):
    from ftbsysid.gap.candidates import folds
    from ftbsysid.gap.diagnose import GapSettings, noise_colour
    from ftbsysid.gap.screen import screen_candidates

    data, tables, ref = _reference(folder)
    colour = noise_colour(data)
    s = GapSettings()
    return screen_candidates(s, data, tables, ref, {}, names, folds(data, s.n_folds), colour), s.min_gain * colour


NAMES = ("cancellation_gravity", "coulomb_friction_gamma", "cancellation_inertia", "blowing_dead_time",
         "accel_scale")


@pytest.mark.slow
def test_screen_refits_every_candidate_where_the_linear_step_fails(gravity_campaign):
    # a residual gravity of 1.5 typical values: the base refit without it is far from
    # the data (rms/noise of tens), the linear step from there is no prediction, and
    # the screen must not drop a candidate on it
    sc, bar = _screen(gravity_campaign, NAMES)
    assert all(c.refitted for c in sc.values()), sc
    assert sorted(c.rank for c in sc.values()) == list(range(1, len(NAMES) + 1))
    assert np.isfinite([c.gain for c in sc.values()]).all()


@pytest.mark.slow
def test_screen_on_a_null_campaign_predicts_no_gain_above_the_bar(null_campaign):
    sc, bar = _screen(null_campaign, NAMES)
    # the truth holds no effect: every predicted held-out gain and every simulated step
    # is within the noise, and every linear estimate is below half the typical
    # magnitude
    assert all(c.gain < bar and c.lr < bar and c.checked < bar for c in sc.values()), (bar, sc)
    from ftbsysid.model.effects import EFFECTS

    for c in sc.values():
        typ = dict(EFFECTS[c.name].typical)
        assert all(abs(v) < 0.5 * abs(typ[f]) for f, v in c.estimate.items()), c
    # so only the top three are refitted
    assert sum(c.refitted for c in sc.values()) == 3, sc
    assert {c.name for c in sc.values() if c.refitted} == {c.name for c in sc.values() if c.rank <= 3}


def test_keep_rule():
    from ftbsysid.gap.screen import KEEP_BAR, KEEP_FACTOR, KEEP_TOP, keep

    assert KEEP_TOP == 3
    # top three always; then the bar's fraction (0.5 x 40 = 20) or a tenth of the best
    assert keep([500.0, 60.0, 45.0, 21.0, 19.0, -3.0], 40.0) == [True, True, True, True, False, False]
    # within a tenth of a best above half the bar
    assert keep([5000.0, 600.0, 550.0, 501.0, 499.0], 1000.0) == [True, True, True, True, False]
    # ... but not of a best below it (noise): only the top three
    assert keep([15.0, 6.0, 3.0, 2.0, 1.6], 40.0) == [True, True, True, False, False]
    assert keep([-1.0, -2.0, -3.0, -4.0], 40.0) == [True, True, True, False]
    assert keep([], 40.0) == []
    assert KEEP_BAR == pytest.approx(0.5) and KEEP_FACTOR == pytest.approx(0.1)


def test_screened_out_candidate_is_the_reference():
    from ftbsysid.gap.refit import RefitResult
    from ftbsysid.gap.screen import screened_out

    ref = RefitResult(None, np.arange(3.0), {}, {"r1": np.ones(4)}, 123.0, 400, 13, np.zeros((0, 0)), True, 7,
                      {"r1": 1e-4})
    f = screened_out(ref, "aero_hysteresis", {"dk_G": 0.01})
    assert f.floored and f.chi2 == ref.chi2 and f.nfev == 0
    assert f.values == {"hysteresis_phi": 0.0, "hysteresis_gamma": 0.0}
    assert np.array_equal(f.theta, ref.theta) and f.fixed == {"dk_G": 0.01}
