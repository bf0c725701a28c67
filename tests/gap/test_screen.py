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


def _gauss_newton(folder, name):
    """The screen of candidate ``name`` from the base refit (the reference), the
    reference and the gap data."""
    from ftbsysid.gap.candidates import folds
    from ftbsysid.gap.diagnose import GapSettings, noise_colour
    from ftbsysid.gap.screen import screen_candidates

    data, tables, ref = _reference(folder)
    s = GapSettings()
    sc = screen_candidates(s, data, tables, ref, {}, [name], folds(data, s.n_folds), noise_colour(data))[name]
    return sc, data, tables, ref


def _within_bound(start, se, truth):
    """The Gauss-Newton start against the truth, with the bound of
    :func:`test_gauss_newton_start_finds_a_small_coulomb_torque_gamma`."""
    from ftbsysid.gap.screen import SECANT_RTOL

    bound = 3.0 * se / truth + 2 * SECANT_RTOL
    assert abs(start / truth - 1.0) <= min(bound, 0.5), (start, se, truth, bound)


def test_gauss_newton_start_finds_a_small_coulomb_torque_gamma(small_coulomb_gamma_campaign):
    """A Coulomb torque in the gamma bearing 1.7 x the noise (1/130 of the typical
    value), the base refitted without it: the Gauss-Newton start is the truth to within
    ``3 se + 2 SECANT_RTOL`` (relative), and to within a factor 1.5 whatever the noise.

    The bound: the base refit absorbs what of the effect's signature its globals and
    initial conditions can mimic and leaves the residual orthogonal to them; the step
    with the effect's column free beside theirs projects the residual on the part of
    the column they cannot mimic, so to first order in the base it is the truth plus
    the noise's projection, whose standard error is ``se`` (the step's white bound
    times the root of the noise colour): 3 se covers it. The column is a secant from 0
    to the step itself, iterated until the step lands within ``SECANT_RTOL`` of the
    secant's end: at the truth the secant's slope differs from the one through the
    truth by at most that share, for its end, once more for the step. What is left is
    the curvature of the base's response over the move the refit made to absorb a
    1.7-noise effect, second order and neglected."""
    sc, *_ = _gauss_newton(small_coulomb_gamma_campaign, "coulomb_friction_gamma")
    assert sc.refitted
    _within_bound(sc.start["coulomb_gamma"], sc.start_se["coulomb_gamma"], 3.886825e-5)
    assert sc.to_dict()["start"] == sc.start


@pytest.mark.slow
def test_gauss_newton_start_finds_a_small_coulomb_torque_roll(small_coulomb_roll_campaign):
    """A Coulomb torque in the phi bearing 1.7 x the noise, 1/180 of the typical value
    and 1/18 of the screen's first secant's end (which alone put it at 2.9e-7 N m, a
    twentieth): the iterated secant within the bound above, the screen's step the same,
    and a refit from it lands on the truth; the full fit with it among its starts is
    as good and names the start that won."""
    from ftbsysid.gap.candidates import Task, run_task
    from ftbsysid.gap.diagnose import GapSettings
    from ftbsysid.gap.starts import projection_starts

    truth = 5.623413e-6
    sc, data, tables, ref = _gauss_newton(small_coulomb_roll_campaign, "coulomb_friction_roll")
    _within_bound(sc.start["coulomb_roll"], sc.start_se["coulomb_roll"], truth)
    assert sc.estimate["coulomb_roll"] == pytest.approx(sc.start["coulomb_roll"], rel=1e-6)  # the gain's column
    s = GapSettings()
    task = Task("coulomb_friction_roll", -1, data.run_ids, (), ref.theta, {}, ref.ics, s.max_nfev, floor=ref,
                horizons=tuple(s.horizons), warm_shifts=ref.shifts,
                projected=projection_starts("coulomb_friction_roll", sc.start))
    from ftbsysid.gap.refit import refit

    gn = refit(data, tables, ref.theta, "coulomb_friction_roll", ics=ref.ics, start=sc.start, max_nfev=s.max_nfev,
               shifts=ref.shifts)
    assert abs(gn.values["coulomb_roll"] / truth - 1.0) < 0.1, gn.values
    assert gn.chi2 < ref.chi2 - 1000.0, (gn.chi2, ref.chi2)  # 1.7 noise in phi over thousands of samples
    fit = run_task(task, data, tables).fit
    # the warm start from a tenth of the typical torque may tie with it on this campaign
    assert fit.start in ("gauss_newton", "warm") and fit.chi2 <= gn.chi2 + 1e-6 * gn.chi2
