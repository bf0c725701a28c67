"""Named overrides for :meth:`CampaignSpec.updated`: run plans and a truth off the paper.

>>> spec = CampaignSpec().updated({"model": OFF_PAPER_MODEL, "plan": FREE_ONLY_PLAN})  # doctest: +SKIP
"""

from __future__ import annotations

#: Dynamic parameters away from the paper's Table 1: studies and tests use them so that
#: nothing can pass by echoing Table 1.
OFF_PAPER_MODEL: dict[str, float] = {
    "C_pd": -0.8e-3, "C_gd": -1.3e-3, "C_pdd": 0.6e-4, "D_pd": 0.8e-3, "D_gd": -3.2e-3,
    "D_gdd": -0.9e-3, "tau_phi": 0.045, "tau_gamma": 0.03,
}

#: A plan of four free runs and nothing else (for fits given the true static tables).
FREE_ONLY_PLAN: dict[str, object] = {
    "phi_sweep_deg": [], "gamma_sweep_deg": [], "grid_phi_deg": [], "grid_gamma_deg": [],
    "phi_sweep_cmu": [], "gamma_sweep_cmu": [], "cmu_sweep": [], "cmu_sweep_phi_deg": [], "grid_cmu": [],
    "step_cmu": [], "step_repeats": 0, "n_free": 4,
}
