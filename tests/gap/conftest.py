"""Campaigns for the gap tests: the small test day with 4 free runs and 3 step runs,
one unmodelled effect switched on at a clearly detectable magnitude (fixed seeds)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest


def gap_spec(small_plan: dict, effects: dict | None = None):
    from ftbsysid.datasets import CampaignSpec

    d = copy.deepcopy(small_plan)
    d["plan"]["n_free"] = 4
    d["plan"]["step_cmu"] = [[0.0, 0.02], [0.0, -0.02], [-0.01, 0.01]]
    if effects:
        d["effects"] = effects
    return CampaignSpec.from_dict(d)


def _make(tmp_path_factory: pytest.TempPathFactory, plan: dict, name: str, effects: dict | None,
          seed: int = 5) -> Path:
    from ftbsysid.datasets import make_campaign

    out = tmp_path_factory.mktemp(name)
    make_campaign(out, seed=seed, spec=gap_spec(plan, effects), truth_series=False)
    return out


@pytest.fixture(scope="session")
def null_campaign(tmp_path_factory, small_plan):
    return _make(tmp_path_factory, small_plan, "gap_null", None)


@pytest.fixture(scope="session")
def dead_time_campaign(tmp_path_factory, small_plan):
    return _make(tmp_path_factory, small_plan, "gap_td", {"T_d": 0.02})


@pytest.fixture(scope="session")
def gravity_campaign(tmp_path_factory, small_plan):
    return _make(tmp_path_factory, small_plan, "gap_kg", {"dk_G": 0.05})


@pytest.fixture(scope="session")
def coulomb_campaign(tmp_path_factory, small_plan):
    return _make(tmp_path_factory, small_plan, "gap_cg", {"coulomb_gamma": 0.004})


@pytest.fixture(scope="session")
def big_coulomb_campaign(tmp_path_factory, small_plan):
    """A Coulomb torque of 3.2 typical values in the gamma bearing (0.8 of the realistic
    range's top): beyond the reach of a local refit from the typical value."""
    return _make(tmp_path_factory, small_plan, "gap_cg_big", {"coulomb_gamma": 0.016}, seed=7)


@pytest.fixture(scope="session")
def small_coulomb_roll_campaign(tmp_path_factory, small_plan):
    """A Coulomb torque of 5.62e-6 N m in the phi bearing: visibility 1.68 in phi on
    this plan and seed (``ftbsysid datasets make --effects coulomb_friction_roll
    --visibility 1.7``), 1/180 of the typical value."""
    return _make(tmp_path_factory, small_plan, "gap_cr_small", {"coulomb_roll": 5.623413e-6})


@pytest.fixture(scope="session")
def small_coulomb_gamma_campaign(tmp_path_factory, small_plan):
    """A Coulomb torque of 3.89e-5 N m in the gamma bearing: visibility 1.73 in gamma
    on this plan and seed (``--visibility 1.7``), 1/130 of the typical value."""
    return _make(tmp_path_factory, small_plan, "gap_cg_small", {"coulomb_gamma": 3.886825e-5})


@pytest.fixture(scope="session")
def gravity_dead_time_campaign(tmp_path_factory, small_plan):
    return _make(tmp_path_factory, small_plan, "gap_kg_td", {"dk_G": 0.05, "T_d": 0.02})


@pytest.fixture(scope="session")
def accel_campaign(tmp_path_factory, small_plan):
    """The accelerometers read 3 % high (0.6 of the realistic range's top, 0.05)."""
    return _make(tmp_path_factory, small_plan, "gap_acc", {"accel_scale": 0.03})


def _diagnose(folder, candidates, **settings):
    import ftbsysid
    from ftbsysid.datasets import load_truth
    from ftbsysid.gap import GapDiagnosis, GapSettings

    camp = ftbsysid.load_campaign(folder)
    truth = load_truth(folder)
    res = GapDiagnosis(GapSettings(candidates=candidates, **settings)).fit(camp, base=truth.spec.model,
                                                                           tables=truth.tables())
    json.dumps(res.to_dict(), allow_nan=False)  # the document is JSON-safe
    return res


@pytest.fixture(scope="session")
def diagnose_blind():
    """``diagnose_blind(folder, candidates, **settings)``: the diagnosis of a campaign
    against its true base model and tables (so that a test isolates the diagnosis from
    the identification's errors; the dynamic parameters are refitted anyway), not told
    what the truth holds beyond them."""
    return _diagnose
