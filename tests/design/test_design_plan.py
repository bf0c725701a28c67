"""Experiment design on a small campaign, at its true parameters (no fit needed): the
budget, where holds help, the plan document and its round trip through the generator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.design import (
    SCHEMA,
    BadDesignInput,
    CandidateSet,
    FreeRelease,
    Hold,
    candidate_set,
    design_experiment,
    design_state,
)
from ftbsysid.design.plan import Objective, greedy, parse_targets
from ftbsysid.design.candidates import candidate_from_dict, generate_candidates
from ftbsysid.datasets.plan_add import plan_runs
from ftbsysid.fits.static import build_static_database

NAMES = ["C_pd", "C_gd", "C_pdd", "D_pd", "D_gd", "D_gdd", "tau_phi", "tau_gamma"]


def truth_document(folder: Path) -> dict:
    """A free-fit document holding the campaign's true parameters (stderr 1: only ratios matter)."""
    tr = load_truth(folder)
    return {"kind": "free", "parameters": {n: {"value": getattr(tr.spec.model, n), "stderr": 1.0} for n in NAMES},
            "correlation": {"names": NAMES}, "extra": {"outputs": ["phi", "gamma"]}}


@pytest.fixture(scope="module")
def setup(small_campaign: Path) -> tuple:
    camp = ftbsysid.load_campaign(small_campaign)
    db = build_static_database(camp)
    return camp, db, truth_document(small_campaign)


@pytest.fixture(scope="module")
def state(setup: tuple):
    camp, db, doc = setup
    return design_state(camp, db, doc, coloured=False)


def test_candidates_cost_and_envelope() -> None:
    c = generate_candidates((0.0, 0.01), equilibrium_deg=(0.0, 0.0), phi_limit_deg=105.0, gamma_limit_deg=30.0)
    assert all(abs(h.gamma_deg) <= 25.0 and abs(h.phi_deg) <= 55.0 for h in c.holds)
    assert {h.cmu for h in c.holds} == {0.0, 0.01}
    assert min(h.cost_min for h in c.holds) == pytest.approx(c.cheapest_min)
    assert all(r.cost_min > h.cost_min for r in c.releases for h in c.holds[:1])
    assert candidate_from_dict("hold", c.holds[0].to_dict()) == c.holds[0]


def test_now_is_the_summed_information(state) -> None:
    """Sigma now from the runs' information: finite, positive and larger than with the
    table known (the table share is part of it)."""
    s = state.sigma_now
    assert np.all(np.isfinite(s)) and np.all(s > 0)
    share = state.info.table_share()
    assert np.all(share <= s * (1 + 1e-9))
    assert np.any(share > 0.1 * s)


def test_hold_where_table_uncertain_beats_existing_hold(state) -> None:
    """A hold off the small plan's sweeps lowers the table's share of the sigmas far more
    than one repeating a campaign hold (the sweeps already pin the table there); the
    holds compared last as long as the campaign's."""
    from ftbsysid.design.plan import state_hold_columns

    info = state.info
    rel = info.sigma()

    def gain(h: Hold) -> float:
        after = info.with_hold(state_hold_columns(state, h)).table_share()
        return float(np.sum((info.table_share() / rel) ** 2) - np.sum((after / rel) ** 2))

    held = {(round(math.degrees(p)), round(math.degrees(g))) for p, g, _ in state.holds}
    g_old = max(gain(Hold(float(p), float(g), 0.0, state.hold_ref_s)) for p, g in held)
    grid = [(p, g) for p in range(-30, 31, 5) for g in range(-25, 26, 5) if (p, g) not in held]
    g_new = max(gain(Hold(float(p), float(g), 0.0, state.hold_ref_s)) for p, g in grid)
    assert g_old >= 0.0
    assert g_new > 5.0 * g_old
    assert g_new > 0.1  # a tenth of one parameter's variance moved from the table


def test_greedy_never_exceeds_budget(setup: tuple, state) -> None:
    camp, db, doc = setup
    cands = candidate_set(camp, db, doc, coarse=True)
    cands = CandidateSet(cands.holds, (), cands.steps)
    for budget in (1.0, 3.3, 7.9):
        choices, _ = greedy(state, cands, {}, budget, Objective({}, state.values))
        assert choices
        assert sum(c.cost_min for c in choices) <= budget + 1e-9
    with pytest.raises(BadDesignInput, match="--budget-min"):
        greedy(state, cands, {}, 0.5, Objective({}, state.values))


def test_target_objective_serves_the_worst_parameter(setup: tuple, state) -> None:
    """With one target the first run chosen reduces that parameter's sigma."""
    camp, db, doc = setup
    cands = candidate_set(camp, db, doc, coarse=True)
    cands = CandidateSet(cands.holds, (), ())
    choices, cur = greedy(state, cands, {}, 2.0, Objective({"D_gd": 0.01}, state.values))
    i = NAMES.index("D_gd")
    assert cur.info.sigma()[i] < state.sigma_now[i]
    assert "D_gd" in choices[0].why or "serves" in choices[0].why


@pytest.mark.slow
def test_design_document_round_trip(setup: tuple, tmp_path: Path) -> None:
    """A whole design (free releases included): the document follows the schema, its runs
    read back as the generator's plan additions, and after <= now for every parameter."""
    camp, db, doc = setup
    res = design_experiment(camp, db, doc, None, budget_min=12.0, coarse=True, coloured=False)
    d = json.loads(res.to_json())
    assert set(d) == {"schema", "holds", "free_releases", "step_runs", "predicted_stderr", "cost_min", "why"}
    assert d["schema"] == SCHEMA
    assert d["cost_min"] <= 12.0 + 1e-9 and len(d["why"]) == len(res.choices)
    for n, v in d["predicted_stderr"].items():
        assert v["after"] <= v["now"] * (1 + 1e-9), n
    runs = plan_runs(d, "plan.json")
    assert len(runs["added_holds"]) == len(d["holds"]) and len(runs["added_free"]) == len(d["free_releases"])
    assert any(isinstance(c.candidate, FreeRelease) for c in res.choices)


def test_parse_targets_errors() -> None:
    assert parse_targets("C_pd=0.3, D_pd=0.5", NAMES) == {"C_pd": 0.3, "D_pd": 0.5}
    for bad, what in (("X_y=0.3", "unknown parameter"), ("C_pd", "NAME=REL"), ("C_pd=abc", "number"),
                      ("C_pd=-1", "> 0")):
        with pytest.raises(BadDesignInput, match=what):
            parse_targets(bad, NAMES)
