"""The accelerometer channel of the gap diagnosis: the free runs' gamma_dd is compared
with the model, so a scale error of the accelerometer is testable, and the step of
gamma_dd at release is not mistaken for a gap."""

from __future__ import annotations

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.gap import candidates as cand
from ftbsysid.gap.data import ACCEL_RELEASE_S, FREE_CHANNELS, FREE_COLUMNS, GapData, gap_data
from ftbsysid.gap.refit import refit, residuals_by_run
from ftbsysid.model.params import pack_params

GDD = FREE_CHANNELS.index("gamma_dd")


def _free_only(folder):
    camp = ftbsysid.load_campaign(folder)
    truth = load_truth(folder)
    data = gap_data(camp)
    return GapData(data.free, (), data.free_noise), truth.tables(), pack_params(truth.spec.model)


@pytest.fixture(scope="module")
def bench_null(tmp_path_factory):
    """The bench's null campaign of seed 0, in which one free run (run_0011) is released
    with gamma_dd at 9.7 rad/s^2 partway through a sample."""
    from ftbsysid.datasets import CampaignSpec, make_campaign
    from ftbsysid.gap.bench import bench_plan

    out = tmp_path_factory.mktemp("bench_null")
    make_campaign(out, seed=0, spec=CampaignSpec.from_dict({"plan": bench_plan()}), truth_series=False)
    return out


def _true_model_gdd(folder):
    data, tables, theta = _free_only(folder)
    fit = refit(data, tables, theta, None, fix_globals=True, max_nfev=20)
    res = residuals_by_run(data, tables, fit)
    return data, {d.run_id: res[d.run_id][:, GDD] for d in data.free}


@pytest.mark.slow
def test_the_true_model_leaves_only_noise_in_gamma_dd(bench_null, monkeypatch):
    """Under the generator's own model (initial conditions fitted) the accelerometer's
    residual is its noise: rms 1 +- 0.15 per run (some 1500 coloured samples: the rms
    scatters by some 3 %, the locked record's floor by as much again), and no sample
    beyond 6 floors (the largest of ~1500 normal samples is about 3.5). Compared from the release itself, the first sample of run_0011 is 16 floors off:
    gamma_dd steps at release and the reader's boxcar smears the step into that sample;
    the test checks that it does, so that it can tell the two apart."""
    data, res = _true_model_gdd(bench_null)
    assert all(d.t[0] == 0.0 and d.y.shape[1] == len(FREE_CHANNELS) for d in data.free)
    for d in data.free:
        r = res[d.run_id]
        assert 0.85 < float(np.sqrt(np.mean(r ** 2))) < 1.15, d.run_id
        assert float(np.max(np.abs(r))) < 6.0, (d.run_id, int(np.argmax(np.abs(r))))
    seg = ftbsysid.load_campaign(bench_null).free[0].free_segment()
    assert data.free[0].t0 == pytest.approx(float(seg["t"].iloc[0]) + ACCEL_RELEASE_S, abs=1.5e-3)
    # from the release itself: the smeared step shows
    import ftbsysid.gap.data as gd

    monkeypatch.setattr(gd, "ACCEL_RELEASE_S", 0.0)
    _data, res0 = _true_model_gdd(bench_null)
    assert max(float(np.max(np.abs(r[:3]))) for r in res0.values()) > 8.0


@pytest.mark.slow
def test_an_accelerometer_scale_error_is_testable_and_recovered(accel_campaign, null_campaign):
    """A 3 % scale error is fitted within 3 of its standard errors (colour-scaled by
    1.5, above the records' measured variance inflation of some 1.3) and resolved (its
    standard error below 0.5 %: the free runs' gamma_dd reaches several rad/s^2 over a
    noise of 0.1); on a campaign without one the fitted scale is within 3 standard
    errors of 0. Measured: 0.0305 and 0.0005, each +- 0.0013 (white)."""
    for folder, truth_value in ((accel_campaign, 0.03), (null_campaign, 0.0)):
        data, tables, theta = _free_only(folder)
        assert cand.testability("accel_scale", data, tables) is None
        fit = refit(data, tables, theta, "accel_scale", max_nfev=20)
        se = float(np.sqrt(fit.cov_effect[0, 0] * 1.5))
        assert 0 < se < 0.005, se
        assert abs(fit.values["accel_scale"] - truth_value) < 3 * se, (fit.values, se)


@pytest.mark.parametrize("column", ["gamma_dd", "M_gamma"])
def test_a_clipped_accelerometer_or_balance_leaves_gaps_without_weight(null_campaign, column):
    """Masked gamma_dd or M_gamma samples in a free segment (an accelerometer or a
    balance that clipped) are not an error: the run is kept, and those samples, and only
    those, carry no weight (their residual is 0 whatever the model); a masked phi is
    still refused."""
    from ftbsysid.fits.free import FreeFitError, prepare_free_runs

    c = FREE_COLUMNS.index(column)
    camp = ftbsysid.load_campaign(null_campaign)
    run = camp.free[0]
    free_t = run.free_segment()["t"].to_numpy()
    hole = (run.data["t"] > free_t[300]) & (run.data["t"] < free_t[320])
    run.data.loc[hole, column] = np.nan
    data = gap_data(camp)
    d = next(x for x in data.free if x.run_id == run.run_id)
    masked = ~np.isfinite(d.y[:, c])
    assert 15 <= masked.sum() <= 25 and np.all(np.isfinite(np.delete(d.y, c, axis=1)))
    truth = load_truth(null_campaign)
    fit = refit(GapData(data.free, (), data.free_noise), truth.tables(), pack_params(truth.spec.model), None,
                fix_globals=True, max_nfev=5)
    r = residuals_by_run(data, truth.tables(), fit)[run.run_id]
    assert np.all(r[masked, c] == 0.0) and np.all(np.isfinite(r))
    assert np.count_nonzero(r[~masked, c]) == (~masked).sum()
    run.data.loc[hole, "phi"] = np.nan
    with pytest.raises(FreeFitError, match="masked"):
        prepare_free_runs([run], ("phi", "gamma", "gamma_dd"), maskable=("gamma_dd",))


def test_a_masked_phi_is_refused_before_the_base_is_identified(null_campaign, monkeypatch):
    """The diagnosis reads the campaign's runs before it identifies the base: a run it
    cannot take is refused at once, not after the static database and the fits."""
    import ftbsysid.gap.diagnose as dg
    from ftbsysid.fits.free import FreeFitError

    def identified(*_a, **_k):
        raise AssertionError("the base was identified before the data were checked")

    monkeypatch.setattr(dg, "resolve_base", identified)
    camp = ftbsysid.load_campaign(null_campaign)
    run = camp.free[0]
    free_t = run.free_segment()["t"].to_numpy()
    run.data.loc[(run.data["t"] > free_t[300]) & (run.data["t"] < free_t[302]), "phi"] = np.nan
    with pytest.raises(FreeFitError, match=f"{run.run_id}: .* masked"):
        dg.GapDiagnosis().fit(camp)
