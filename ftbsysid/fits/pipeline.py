"""The paper's Section V as one call: static database, step fit, free fit, divergence."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from ftbsysid.fits.free import FreeFit, FreeFitResult
from ftbsysid.fits.static import StaticDatabase, build_static_database
from ftbsysid.fits.step import StepFit, StepFitResult


@dataclass(frozen=True)
class Identification:
    """Everything identified from one campaign.

    Attributes
    ----------
    static : StaticDatabase
    step : StepFitResult or None
        None when the campaign has no step runs.
    free : FreeFitResult or None
        None when it has no free runs.
    """

    static: StaticDatabase
    step: StepFitResult | None
    free: FreeFitResult | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "static": self.static.result.to_dict(),
            "step": self.step.to_dict() if self.step else None,
            "free": self.free.to_dict() if self.free else None,
        }


def identify(campaign: Any, *, refine_static: bool = True, bootstrap: int = 0, seed: int = 0,
             progress: Callable[[str], None] | None = None) -> Identification:
    """Static database, then the blowing lags, then the free-motion fit with its
    divergence check, on a loaded :class:`~ftbsysid.ingest.Campaign`."""
    say = progress or (lambda _msg: None)
    say("static database")
    db = build_static_database(campaign)
    step = None
    if campaign.step:
        say("step fit")
        step = StepFit().fit(campaign.step)
    free = None
    if campaign.free:
        say("free-motion fit")
        free = FreeFit(refine_static=refine_static, bootstrap=bootstrap, seed=seed).fit(campaign, db, blowing=step)
    return Identification(db, step, free)
