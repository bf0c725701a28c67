"""Fixtures of the control tests: the paper's Tables 1 and 2 as a fit document, and a
small synthetic campaign with closed_loop runs."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

#: The paper's Table 1 and Table 2 (model.md), value and sigma, as a hand-written fit
#: document. The rig constants without a sigma in Table 1 (I_Mxz, k_T "about 0") are plain.
PAPER_DOC = {"parameters": {
    "tau_phi": {"value": 0.035, "stderr": 0.006}, "tau_gamma": {"value": 0.023, "stderr": 0.007},
    "tau_l": {"value": 0.040, "stderr": 0.001}, "tau_n": {"value": 0.023, "stderr": 0.001},
    "C_pd": {"value": -0.44e-3, "stderr": 0.34e-3}, "C_gd": {"value": -1.02e-3, "stderr": 0.02e-3},
    "C_pdd": {"value": 0.4e-4, "stderr": 0.1e-4}, "D_pd": {"value": 1.03e-3, "stderr": 0.7e-3},
    "D_gd": {"value": -2.5e-3, "stderr": 0.7e-3}, "D_gdd": {"value": -1.18e-3, "stderr": 1.0e-3},
    "C_F": {"value": 1.1e-3, "stderr": 0.3e-3}, "D_F": {"value": 8.5e-3, "stderr": 2.6e-3},
    "I_Mx": {"value": 2.60e-4, "stderr": 0.20e-4}, "I_My": {"value": 3.19e-3, "stderr": 0.05e-3},
    "I_Mz": {"value": 3.22e-3, "stderr": 0.02e-3}, "I_Mxz": 0.0, "I_A": {"value": 0.159, "stderr": 0.001},
    "k_T": 0.0, "k_G": {"value": 3.305, "stderr": 0.033},
    "C_phi": -0.025, "C_gamma": 0.022, "D_phi": -0.143, "D_gamma": 0.143,
    "C_mu0": 0.01, "C_B": 0.28, "D_B": 5.05,
}}


@pytest.fixture()
def paper_doc() -> dict:
    return copy.deepcopy(PAPER_DOC)


@pytest.fixture(scope="session")
def closed_loop_campaign(tmp_path_factory: pytest.TempPathFactory, small_plan: dict) -> Path:
    """A short day with two closed_loop runs (LQR on the truth) released near (38, 14) deg."""
    from ftbsysid.datasets import CampaignSpec, make_campaign

    plan = copy.deepcopy(small_plan)
    plan["plan"].update(n_free=0, n_closed_loop=2, closed_loop_s=3.0, step_cmu=[], phi_sweep_cmu=[0.0])
    out = tmp_path_factory.mktemp("closed_loop_campaign")
    make_campaign(out, seed=21, spec=CampaignSpec.from_dict(plan))
    return out
