"""Whether a candidate's held-out gain is one run's misfit: the check before it is named.

An effect that acts in one run only (a blowing-dependent damping in a campaign with one
blown free run) can absorb that run's misfit, whatever its cause (that run's static
table, its blowing). So when most of a candidate's held-out gain comes from one run, the
candidate must show its signature beyond what that run's own freedom gives: either a
gain on the other runs, or, in that run, more than the base model refitted on that run
alone (all its dynamic parameters that run's own: the nuisance freedom a per-run offset
of the damping or a per-run table error would need). An effect nested in that freedom
(the blowing-dependent damping at one constant blowing is a damping offset of that run)
cannot beat it, and is not named.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ftbsysid.gap.candidates import CandidateScore, Task, run_tasks
from ftbsysid.gap.data import GapData
from ftbsysid.gap.refit import RefitResult, residuals_by_run
from ftbsysid.model import StaticTables

__all__ = ["IsolationCheck", "check_isolation", "isolation_verdict", "run_gains"]


@dataclass(frozen=True)
class IsolationCheck:
    """The one-run check of a candidate (chi-squares in noise units).

    Attributes
    ----------
    name : str
        The candidate.
    run : str
        The run its held-out gain comes from most.
    share : float
        That run's share of the held-out gain [-].
    gain_elsewhere : float
        The held-out gain on the other runs it acts on.
    gain_in_run : float
        The candidate's full fit's chi-square gain over the base's in ``run``.
    own_gain : float
        The same for the base refitted on ``run`` alone (its own dynamic parameters).
    passed : bool
        The signature shows beyond the run's own freedom (or the gain is not one run's).
    reason : str
        Why it did not pass (empty when it did).
    """

    name: str
    run: str
    share: float
    gain_elsewhere: float
    gain_in_run: float
    own_gain: float
    passed: bool
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "run": self.run, "share": self.share, "gain_elsewhere": self.gain_elsewhere,
                "gain_in_run": self.gain_in_run, "own_gain": self.own_gain, "passed": self.passed,
                "reason": self.reason}


def run_gains(before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray], runs: set[str]) -> dict[str, float]:
    """Run -> held-out chi-square gain of ``after`` over ``before`` (all channels), over
    ``runs`` held out in both."""
    return {r: float(np.sum(before[r] ** 2) - np.sum(after[r] ** 2)) for r in sorted(runs)
            if r in before and r in after}


def isolation_verdict(name: str, run: str, share: float, gain_elsewhere: float, gain_in_run: float,
                      own_gain: float, min_gain: float) -> IsolationCheck:
    """The check's decision from its figures: it passes with a gain above ``min_gain`` on
    the other runs, or with a gain in ``run`` more than ``min_gain`` above what the run's
    own freedom gives."""
    elsewhere = gain_elsewhere > min_gain
    beyond = gain_in_run - own_gain > min_gain
    reason = "" if (elsewhere or beyond) else (
        f"{100 * share:.0f} % of its held-out gain is in run {run}, {gain_elsewhere:.0f} noise units on the other "
        f"runs it acts on, and in {run} it gains {gain_in_run:.0f} where that run's own parameters alone gain "
        f"{own_gain:.0f}: these data cannot tell it from that run's own misfit (its table, its blowing); "
        f"a second run where it acts would")
    return IsolationCheck(name, run, share, gain_elsewhere, gain_in_run, own_gain, elsewhere or beyond, reason)


def _chi2(res: Mapping[str, np.ndarray], run: str) -> float:
    return float(np.sum(res[run] ** 2))


def check_isolation(settings: Any, data: GapData, tables: StaticTables, base_fit: RefitResult,
                    cand_fit: RefitResult, c: CandidateScore, base_ho: Mapping[str, np.ndarray],
                    cand_ho: Mapping[str, np.ndarray], affected: set[str], colour: float,
                    executor: Any = None) -> IsolationCheck | None:
    """The one-run check of candidate ``c`` (see the module doc); None when its held-out
    gain is not mostly one run's (``settings.isolated_share``)."""
    gains = run_gains(base_ho, cand_ho, affected)
    total = sum(gains.values())
    if not gains or total <= 0:
        return None
    run = max(gains, key=gains.get)
    share = gains[run] / total
    if share < settings.isolated_share:
        return None
    task = Task(None, -1, (run,), (), base_fit.theta, {}, base_fit.ics, 3 * settings.max_nfev,
                warm_shifts=base_fit.shifts)
    own = run_tasks([task], data, tables, executor)[0].fit
    one = data.subset((run,))
    b0 = _chi2(residuals_by_run(one, tables, base_fit), run)
    own_gain = b0 - _chi2(residuals_by_run(one, tables, own), run)
    gain_in_run = b0 - _chi2(residuals_by_run(one, tables, cand_fit), run)
    return isolation_verdict(c.name, run, share, total - gains[run], gain_in_run, own_gain,
                             settings.min_gain * colour)
