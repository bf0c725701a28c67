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

#: What one tunnel day affords: phi sweeps at gamma = 0 and gamma sweeps at phi = 0, both
#: with and without blowing; an off-axis grid at phi in {+-15, +-30} x gamma in {+-10, +-20}
#: deg without blowing; the step runs of the default plan; six free runs that diverge to
#: the gamma stop, the last one blowing at C_mu = 0.01, so that blowing is carried through
#: attitudes no blown hold covers.
TUNNEL_DAY_PLAN: dict[str, object] = {
    "phi_sweep_deg": [float(x) for x in range(-30, 31, 5)],
    "gamma_sweep_deg": [float(x) for x in range(-25, 26, 5)],
    "grid_phi_deg": [-30.0, -15.0, 15.0, 30.0],
    "grid_gamma_deg": [-20.0, -10.0, 10.0, 20.0],
    "grid_cmu": [0.0],
    "phi_sweep_cmu": [0.0, 0.01, -0.01, 0.02, -0.02],
    "gamma_sweep_cmu": [0.0, 0.01, -0.01],
    "n_free": 6,
    "free_cmu": [0.0, 0.0, 0.0, 0.0, 0.0, 0.01],
    "free_release_deg": [],
}

#: The tunnel day with dense off-axis holds over the free runs' envelope: every 5 deg
#: in phi (+-55 deg, as far as the divergent runs roll) and gamma (+-30 deg, to the
#: stops), with and without the free runs' blowing; the same free runs. Where the data
#: are this good the free fit's sigma should not grow.
TUNNEL_DAY_DENSE_PLAN: dict[str, object] = {
    **TUNNEL_DAY_PLAN,
    "grid_phi_deg": [float(x) for x in range(-55, 56, 5)],
    "grid_gamma_deg": [float(x) for x in range(-30, 31, 5)],
    "grid_cmu": [0.0, 0.01],
}

#: Named plans for ``{"plan": {"preset": NAME}}`` (the other plan fields apply on top).
PLAN_PRESETS: dict[str, dict[str, object]] = {
    "default": {},
    "tunnel-day": TUNNEL_DAY_PLAN,
    "tunnel-day-dense": TUNNEL_DAY_DENSE_PLAN,
    "free-only": FREE_ONLY_PLAN,
}
