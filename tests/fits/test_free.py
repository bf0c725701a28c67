"""Free-motion fit and divergence check against the truth of synthetic campaigns.

The truth is changed away from the paper's Table 1 (so that nothing passes by echoing
it) and the fit is given the campaign's TRUE static tables: these tests check the
output-error machinery (equation-error start, continuation over horizons, Jacobian,
Cramer-Rao bound); the static tables' own uncertainty is the static database's business.
"""

from __future__ import annotations

import warnings

import pytest

import ftbsysid
from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
from ftbsysid.datasets.presets import FREE_ONLY_PLAN, OFF_PAPER_MODEL
from ftbsysid.fits.free import FreeFit, FreeFitError
from ftbsysid.fits.result import ResultView
from ftbsysid.model.params import FREE_FIT_NAMES


def _fit(folder, **kw):
    truth = load_truth(folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(folder)
    m = truth.spec.model
    res = FreeFit(**kw).fit(camp, truth.tables(), blowing={"tau_l": m.tau_l, "tau_n": m.tau_n})
    return res, truth


@pytest.fixture(scope="module")
def unstable(tmp_path_factory):
    out = tmp_path_factory.mktemp("free_unstable")
    make_campaign(out, seed=21, spec=CampaignSpec().updated({"model": OFF_PAPER_MODEL, "plan": FREE_ONLY_PLAN}))
    return _fit(out)


@pytest.fixture(scope="module")
def stable(tmp_path_factory):
    """D_gamma < 0 and a weak D_phi make the truth stable: model.md's A then has all
    eigenvalues in the left half plane (about -0.5 1/s for the slowest with Table 1's
    dynamic values); released runs drift back instead of running to a stop."""
    out = tmp_path_factory.mktemp("free_stable")
    spec = CampaignSpec().updated({
        "model": OFF_PAPER_MODEL, "plan": {**FREE_ONLY_PLAN, "n_free": 3, "free_max_s": 2.5},
        "aero": {"D_gamma": -0.10, "D_phi": -0.02, "D_kink": 0.0, "D_phi3": 0.0},
    })
    make_campaign(out, seed=22, spec=spec)
    return _fit(out)


def test_estimates_within_3_sigma(unstable):
    res, truth = unstable
    assert res.result.fit.converged
    for n in FREE_FIT_NAMES:
        e = res.result.parameters[n]
        true = getattr(truth.spec.model, n)
        assert e.value != pytest.approx(getattr(ftbsysid.ModelParams(), n), rel=1e-3)  # not the paper's
        assert abs(e.value - true) < 3 * e.stderr, f"{n}: {e.value:.4g} vs {true:.4g} +- {e.stderr:.3g}"


def test_residuals_at_noise_floor(unstable):
    """The output-error residual of a correct model is the potentiometer noise:
    0.02 deg = 3.5e-4 rad on phi, 2.5e-4 rad on gamma (two 2 kHz samples averaged)."""
    res, _ = unstable
    rms = res.result.fit.rms
    assert rms["phi"] < 1.2 * 3.49e-4 and rms["gamma"] < 1.2 * 2.47e-4


def test_json_schema(unstable):
    res, _ = unstable
    d = res.to_dict()
    assert d["schema"] == "ftbsysid.fit/1" and d["kind"] == "free"
    for n in FREE_FIT_NAMES:
        p = d["parameters"][n]
        assert {"value", "stderr", "unit", "stderr_white"} <= set(p)
    assert d["correlation"]["names"] == list(res.names)
    assert {"cost", "rms", "iterations", "converged", "warnings", "chisqr", "nvarys", "aic", "bic"} <= set(d["fit"])
    assert {"package", "version", "inputs", "command"} <= set(d["provenance"])
    assert len(d["provenance"]["inputs"][0]["sha256"]) == 64


def test_divergence_predicted_on_unstable_truth(unstable):
    """Truth with Table 2's static derivatives: eigenvalue about +2.4 1/s; every free run
    reached its stop, and the fitted model's simulations must reach it within 20 %."""
    res, truth = unstable
    div = res.result.divergence
    assert div["predicted"] is True
    assert div["eigenvalue"]["re"] == pytest.approx(truth.derived["max_real_eigenvalue"], rel=0.1)
    for r in div["per_run"]:
        assert r["t_stop_measured"] is not None and r["agrees"], r


def test_divergence_not_predicted_on_stable_truth(stable):
    res, truth = stable
    assert truth.derived["max_real_eigenvalue"] < 0
    div = res.result.divergence
    assert div["predicted"] is False
    assert div["eigenvalue"]["re"] < 0
    assert all(r["t_stop_measured"] is None and r["t_stop_predicted"] is None for r in div["per_run"])


def test_fixed_parameter_stays_fixed(unstable, tmp_path):
    """Any parameter can be fixed: D_gdd held at a value stays there exactly and is
    reported as fixed (lmfit-style settings mapping)."""
    res0, truth = unstable
    folder = truth.folder
    res, _ = _fit(folder, params={"D_gdd": {"value": -1.0e-3, "vary": False}}, divergence=False)
    assert "D_gdd" not in res.names
    assert res.params.D_gdd == -1.0e-3


def test_fit_sets_result_and_the_common_surface(small_campaign):
    """``fit`` returns its result and keeps it as ``result_``; the result shows the
    common surface, with chisqr the minimised sum of squares (2 x cost) and nvarys every
    unknown varied (globals, four initial conditions per run, clock offsets)."""
    truth = load_truth(small_campaign)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(small_campaign)
    m = truth.spec.model
    est = FreeFit(starts=1, horizons=(1.0,), divergence=False, refine_static=False, max_nfev=20)
    res = est.fit(camp, truth.tables(), blowing={"tau_l": m.tau_l, "tau_n": m.tau_n})
    assert est.result_ is res and isinstance(res, ResultView)
    n_runs = len(camp.free)
    fit = res.result.fit
    assert fit.n_runs == n_runs
    assert fit.chisqr == 2.0 * fit.cost and res.chisqr == fit.chisqr
    assert res.nvarys == len(res.names) + 4 * n_runs + n_runs
    assert res.nfree == fit.n_data - res.nvarys
    assert set(res.stderr) == set(res.parameters) and res.stderr["tau_l"] is None
    for n in res.names:
        assert res.stderr[n] == res.parameters[n].stderr > 0
    assert res.value("C_pd") == res.params.C_pd
    assert res.correlation[0] == res.names


def test_refuses_non_free_runs(small_campaign):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(small_campaign)
    truth = load_truth(small_campaign)
    with pytest.raises(FreeFitError, match="not a free run"):
        FreeFit().fit(camp.static, truth.tables())


@pytest.mark.slow
def test_second_start_escapes_a_local_minimum(tmp_path):
    """Seed 129 of the calibration study: from the equation-error start alone the fit
    settles in a local minimum (tau_gamma far below its truth of 30 ms); the generic
    second start finds the lower minimum, near the truth. Without the clock-offset
    nuisances, because they change the optimiser's path and with it which minimum one
    start reaches."""
    make_campaign(tmp_path, seed=129, spec=CampaignSpec().updated({"model": OFF_PAPER_MODEL, "plan": FREE_ONLY_PLAN}),
                  truth_series=False)
    one, truth = _fit(tmp_path, starts=1, divergence=False, clock_offsets=False)
    two, _ = _fit(tmp_path, starts=2, divergence=False, clock_offsets=False)
    assert two.result.fit.cost < one.result.fit.cost - 10.0
    e = two.result.parameters["tau_gamma"]
    assert abs(e.value - truth.spec.model.tau_gamma) < 3 * e.stderr


def test_a_model_that_misses_the_motion_is_warned(unstable, tmp_path):
    """The fit of the right model leaves the noise (rms about 1 x the floor: no
    warning); the same runs with a Coulomb torque of 0.004 N m in the gamma bearing,
    which the model lacks, leave several times the noise in gamma, and the warning names
    that channel and its worst run."""
    res, _ = unstable
    assert not [w for w in res.result.fit.warnings if "misses the free motion" in w]
    spec = CampaignSpec().updated({"model": OFF_PAPER_MODEL, "plan": {**FREE_ONLY_PLAN, "n_free": 3},
                                   "effects": {"coulomb_gamma": 0.004}})
    make_campaign(tmp_path, seed=21, spec=spec, truth_series=False)
    fric, _ = _fit(tmp_path, starts=1, divergence=False)
    miss = [w for w in fric.result.fit.warnings if "misses the free motion" in w]
    assert miss and "in gamma" in miss[0] and "run_" in miss[0], fric.result.fit.warnings
