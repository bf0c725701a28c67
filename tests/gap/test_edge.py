"""Static moments beyond the tables' range (``static_extrapolation``): campaigns whose
truth is tabulated only over the static sweeps, so that the free runs' divergence leaves
the tables, make the bend testable, and its refit recovers it."""

from __future__ import annotations

import math

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import load_truth, make_campaign
from ftbsysid.gap import candidates as cand
from ftbsysid.gap.bench import NOT_INJECTED, PLAN_REACH, bench_tasks
from ftbsysid.gap.data import GapData, gap_data
from ftbsysid.gap.refit import refit
from ftbsysid.model.params import pack_params

EDGE = PLAN_REACH["static_extrapolation"][1]["aero"]


def _campaign(tmp_path_factory, small_plan, name, effects):
    """The gap tests' small day (4 free runs), its truth tabulated over the bench's edge."""
    from ftbsysid.datasets import CampaignSpec

    spec = CampaignSpec.from_dict({"plan": {**small_plan["plan"], "n_free": 4}, "aero": EDGE,
                                   "effects": effects or {}})
    out = tmp_path_factory.mktemp(name)
    make_campaign(out, seed=5, spec=spec, truth_series=False)
    return out


@pytest.fixture(scope="module")
def bent(tmp_path_factory, small_plan):
    """M_gamma bends by 1.0 e|e| beyond |gamma| = 10 deg (half the realistic range's top)."""
    return _campaign(tmp_path_factory, small_plan, "edge_bent", {"bend_gamma": 1.0})


@pytest.fixture(scope="module")
def straight(tmp_path_factory, small_plan):
    """The same tables, continued straight (no bend)."""
    return _campaign(tmp_path_factory, small_plan, "edge_straight", None)


def test_the_bench_tabulates_the_truth_only_over_its_sweeps_for_this_effect(tmp_path):
    """The effect is injected by the bench (no longer in ``NOT_INJECTED``); its campaigns,
    and a null case beside them, get truth tables that stop at the bench's sweeps
    (phi +-20, gamma +-10 deg), the other campaigns keep the wide ones."""
    assert "static_extrapolation" not in NOT_INJECTED
    tasks = bench_tasks(["static_extrapolation", "sensor_lag"], 1, out=tmp_path / "b")
    by = {(t.injected, t.plan_tag): t for t in tasks}
    assert set(by) == {((), ""), (("static_extrapolation",), "edge"), (("sensor_lag",), ""), ((), "edge")}
    for key in ((("static_extrapolation",), "edge"), ((), "edge")):
        assert math.degrees(by[key].aero["table_phi_max"]) == pytest.approx(20.0)
        assert math.degrees(by[key].aero["table_gamma_max"]) == pytest.approx(10.0)
    assert by[((), "")].aero == {} and by[(("sensor_lag",), "")].aero == {}
    sweeps = by[((), "edge")].plan
    assert max(map(abs, sweeps["phi_sweep_deg"])) <= 20 and max(map(abs, sweeps["gamma_sweep_deg"])) <= 10


def test_a_bend_beyond_the_tables_is_testable_and_recovered(bent, straight):
    """On the narrowed tables the free runs' divergence leaves the gamma range (testable);
    the refit finds the bend within 3 of its standard errors (colour-scaled by 1.5) and
    resolves it (se below a tenth of the value), and on
    the straight campaign both bends are within 3 standard errors of 0. The bent
    campaign's runs stay within phi +-20 deg: its roll bend is held at 0, not fitted (a
    field without data would keep its start, -0.02 here, and act on any withheld run that
    goes there), and reported without a sigma; the straight one's go beyond 21 deg in 4 %
    of the samples, and it is fitted. With the wide tables the campaign cannot test the
    effect at all."""
    from ftbsysid.datasets import CampaignSpec, truth_tables
    from ftbsysid.gap.starts import beyond_tables

    for folder, truth_gamma, unfitted in ((bent, 1.0, ("bend_phi",)), (straight, 0.0, ())):
        camp = ftbsysid.load_campaign(folder)
        truth = load_truth(folder)
        d = gap_data(camp)
        data, tables = GapData(d.free, (), d.free_noise), truth.tables()
        assert math.degrees(tables.gamma[-1]) == pytest.approx(10.0)
        f_phi, f_gam = beyond_tables(data, tables)
        assert (f_phi < 0.02) == bool(unfitted) and f_gam > 0.2, (folder, f_phi, f_gam)
        assert cand.testability("static_extrapolation", data, tables) is None
        fit = refit(data, tables, pack_params(truth.spec.model), "static_extrapolation",
                    start={"bend_phi": -0.02, "bend_gamma": 0.1}, max_nfev=20)
        assert fit.unfitted == unfitted and fit.fitted == tuple(f for f in ("bend_phi", "bend_gamma")
                                                                 if f not in unfitted)
        se = np.sqrt(np.diag(fit.cov_effect) * 1.5)
        assert 0 < se[1] < 0.1, se
        assert abs(fit.values["bend_gamma"] - truth_gamma) < 3 * se[1], (fit.values, se)
        est = cand.param_estimates(fit, 1.5)
        assert est["bend_gamma"]["stderr"] == pytest.approx(se[1])
        if unfitted:
            assert fit.values["bend_phi"] == 0.0 and fit.effects().bend_phi == 0.0
            assert est["bend_phi"] == {"value": 0.0, "stderr": None, "fixed": True}
        else:
            assert abs(fit.values["bend_phi"]) < 3 * se[0], (fit.values, se)
    wide = truth_tables(CampaignSpec())
    assert "range" in cand.testability("static_extrapolation", data, wide)
