"""Runs added to a campaign's plan (``PlanSpec.added_*``, ``datasets make --plan-add``).

They are flown after every run of the plan and drawn from a random stream of their
own, so that a campaign with them is the campaign without them plus these runs: the
same seed gives the other runs byte for byte.
"""

from __future__ import annotations

import numpy as np

from ftbsysid.datasets.spec import DEG, CampaignSpec

from .scripts import Script, free_script, locked_script, step_script

#: Second entropy word of the added runs' random stream (beside the campaign's seed).
ADDED_STREAM = 0xADD


def added_rng(seed: int) -> np.random.Generator:
    """The random stream of the added runs of a campaign of seed ``seed``."""
    return np.random.default_rng((int(seed), ADDED_STREAM))


def added_scripts(spec: CampaignSpec, rng: np.random.Generator, first: int) -> list[Script]:
    """The added runs in flying order: a wind_off and a static run of the added holds,
    the added free runs, the added step runs; numbered from ``first``.

    Parameters
    ----------
    spec : CampaignSpec
    rng : numpy.random.Generator
        The added runs' own stream (:func:`added_rng`).
    first : int
        Number of the first added run (``run_NNNN``).

    Returns
    -------
    list of Script
    """
    p = spec.plan
    scripts: list[Script] = []
    counter = iter(range(first, 10_000))

    def rid() -> str:
        return f"run_{next(counter):04d}"

    def t0() -> float:
        return float(rng.uniform(-1.0, 3.0))

    if p.added_holds:
        pts = [(ph * DEG, ga * DEG, c) for ph, ga, c, _ in p.added_holds]
        secs = [s for *_, s in p.added_holds]
        scripts.append(locked_script(rid(), "wind_off", [(a, g, 0.0) for a, g, _ in pts], spec, rng, t0(), secs))
        scripts.append(locked_script(rid(), "static", pts, spec, rng, t0(), secs))
    for ph, ga, c in p.added_free:
        scripts.append(free_script(rid(), ph * DEG, ga * DEG, c, spec, rng, t0()))
    for ph, ga, before, after in p.added_steps:
        scripts.append(step_script(rid(), before, after, spec, rng, t0(), attitude_deg=(ph, ga)))
    return scripts
