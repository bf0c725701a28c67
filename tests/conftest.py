"""Shared fixtures: small synthetic campaigns generated on the fly (never committed)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _samples(repo: Path) -> Path:
    """``shared/reference/samples`` beside the repository, or beside a folder holding it (a
    git worktree under ``wt/``): the first ancestor that has it."""
    for d in repo.parents:
        p = d / "shared" / "reference" / "samples"
        if p.is_dir():
            return p
    return repo.parent / "shared" / "reference" / "samples"


SAMPLES = _samples(REPO)

#: A short test day: one of each kind of run, enough for the round trip.
SMALL_PLAN = {
    "plan": {
        "phi_sweep_deg": [-20, -10, 0, 10, 20],
        "gamma_sweep_deg": [-10, 0, 10],
        "grid_phi_deg": [],
        "grid_gamma_deg": [],
        "phi_sweep_cmu": [0.0, 0.02],
        "gamma_sweep_cmu": [],
        "cmu_sweep": [],
        "cmu_sweep_phi_deg": [],
        "grid_cmu": [],
        "step_cmu": [[0.0, 0.02]],
        "step_repeats": 1,
        "n_free": 2,
        "hold_s": 0.6,
        "move_s": 0.4,
    }
}


@pytest.fixture(scope="session")
def small_plan() -> dict:
    """Overrides that make a short test day (see ``SMALL_PLAN``)."""
    return SMALL_PLAN


@pytest.fixture(scope="session")
def small_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small campaign with the default truth, seed 11."""
    from ftbsysid.datasets import CampaignSpec, make_campaign

    out = tmp_path_factory.mktemp("small_campaign")
    make_campaign(out, seed=11, spec=CampaignSpec.from_dict(SMALL_PLAN))
    return out
