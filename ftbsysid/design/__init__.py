"""Experiment design: which runs to add to a campaign to reach a sigma, or to tell two
effects apart, within a tunnel-time budget.

``candidates``
    Holds, free releases and step runs with their tunnel time; the candidate set.
``information``
    Fisher information of the free fit's parameters from simulated runs and holds.
``basis``
    The current estimate and its campaign's information (:func:`design_state`).
``plan``
    Objectives and the greedy selection with one exchange pass.
``discriminate``
    The value of a run for telling two effects apart.
``experiment``
    :func:`design_experiment`, the whole design.
``result``
    :class:`DesignResult` and its ``ftbsysid.design/1`` document.
"""

from __future__ import annotations

import math
from typing import Sequence

from ftbsysid.design.basis import LAGS, DesignState, design_state
from ftbsysid.design.candidates import CandidateSet, FreeRelease, Hold, StepRun, generate_candidates
from ftbsysid.design.discriminate import parse_pair
from ftbsysid.design.experiment import candidate_set, design_experiment
from ftbsysid.design.information import BadDesignInput
from ftbsysid.design.plan import parse_targets
from ftbsysid.design.result import SCHEMA, DesignResult
from ftbsysid.model.params import PACKED_NAMES


def check_options(target: str | None, discriminate: str | None, budget_min: float,
                  names: Sequence[str] | None = None) -> None:
    """Check the options that need no campaign: the targets (against ``names``, default
    every model parameter), the effect pair, the budget against the cheapest run kind.

    Raises
    ------
    BadDesignInput
    """
    parse_targets(target, list(names or PACKED_NAMES) + list(LAGS))
    if discriminate:
        parse_pair(discriminate)
    cheapest = min(Hold(0.0, 0.0, 0.0).cost_min, FreeRelease(0.0, 0.0, 0.0).cost_min,
                   StepRun(0.0, 0.0, 0.0, 0.0).cost_min)
    if not (math.isfinite(budget_min) and budget_min > 0):
        raise BadDesignInput(f"--budget-min: must be a positive number of minutes, got {budget_min:g}")
    if budget_min < cheapest:
        raise BadDesignInput(f"--budget-min: {budget_min:g} min cannot buy one run (the cheapest costs "
                             f"{cheapest:.2f} min)")


__all__ = ["LAGS", "SCHEMA", "BadDesignInput", "CandidateSet", "DesignResult", "DesignState", "FreeRelease", "Hold",
           "StepRun", "candidate_set", "check_options", "design_experiment", "design_state", "generate_candidates",
           "parse_pair", "parse_targets"]
