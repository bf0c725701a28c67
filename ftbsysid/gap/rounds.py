"""One round of candidate refits: full fits, the cross-validation by run, and the scores
of every candidate against the base on the withheld runs.

The first round scores every testable effect on top of the base refit; the second
(after a winner) the others on top of the winner, its fields held. The work is a list
of independent :class:`~ftbsysid.gap.candidates.Task` s run by an executor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.gap.candidates import (
    CandidateScore,
    Task,
    channel_rms,
    p_value,
    param_estimates,
    run_tasks,
)
from ftbsysid.gap.data import GapData
from ftbsysid.gap.problem import effect_fields
from ftbsysid.gap.refit import RefitResult, residuals_by_run
from ftbsysid.gap.residuals import Finding
from ftbsysid.gap.screen import screen_candidates, screened_out
from ftbsysid.gap.scoring import affected_runs, channel_shrink, gap_closed, region_shrink
from ftbsysid.gap.starts import effect_start, effect_starts, projection_starts
from ftbsysid.model import StaticTables

__all__ = ["Round", "run_round", "score_candidate"]

Splits = Sequence[tuple[tuple[str, ...], tuple[str, ...]]]


@dataclass(frozen=True)
class Round:
    """One round of candidate refits.

    Attributes
    ----------
    full : dict
        Effect -> its full fit on all runs.
    held : dict
        Effect (None: the reference) -> run_id -> held-out normalised residuals.
    scores : list of CandidateScore
        Ranked (qualifying first, then by held-out gain).
    aff_gap : dict
        Effect -> (the reference's held-out chi-square above noise, its samples) on the
        runs the effect can change.
    affected : dict
        Effect -> the runs it can change (:func:`ftbsysid.gap.scoring.affected_runs`).
    """

    full: Mapping[str | None, RefitResult]
    held: Mapping[str | None, Mapping[str, np.ndarray]]
    scores: list[CandidateScore]
    aff_gap: Mapping[str, tuple[float, int]]
    affected: Mapping[str, set[str]]


def run_round(settings: Any, data: GapData, tables: StaticTables, theta: np.ndarray, base_fit: RefitResult,
              base_held: Mapping[str, np.ndarray] | None, names: Sequence[str], splits: Splits, colour: float,
              top: Finding | None, executor: Any = None) -> Round:
    """Refit every effect of ``names`` on top of ``base_fit`` (the base refit, or a first
    round's winner, whose fields stay fixed), cross-validate and score it against
    ``base_fit``'s held-out residuals (``base_held``; None: computed here).

    ``settings`` is the diagnosis's :class:`~ftbsysid.gap.diagnose.GapSettings`,
    ``theta`` the base model as given (where the scanned starts begin), ``top`` the
    leading significant finding (the region whose shrink is scored)."""
    s = settings
    fixed = {**dict(base_fit.fixed), **dict(base_fit.values)}
    # full refits only for the candidates whose screened held-out gain could matter; the
    # others are the reference model (ftbsysid.gap.screen). The screen's Gauss-Newton
    # step is every refit's first start (a small effect the base partly absorbed lies
    # in the basin of 0 from the small and typical starts), so it runs without the
    # screening too.
    screens = screen_candidates(s, data, tables, base_fit, fixed, names, splits, colour)
    refitted = [n for n in names if not s.screen or screens[n].refitted]
    full_tasks = [Task(n, -1, data.run_ids, (), base_fit.theta, effect_start(n), base_fit.ics, s.max_nfev,
                       floor=base_fit, starts=effect_starts(n), horizons=tuple(s.horizons),
                       warm_shifts=base_fit.shifts, scan=True, given_theta=theta, fixed=fixed,
                       projected=projection_starts(n, screens[n].start))
                  for n in refitted]
    # the reference's own folds need only the reference: they run beside the full fits
    base_cv = [] if base_held is not None else _reference_folds(s, base_fit, splits, colour)
    done = run_tasks(full_tasks + base_cv, data, tables, executor)
    full = {r.task.effect: r.fit for r in done[:len(full_tasks)]}
    if base_cv:
        base_held = {}
        for r in done[len(full_tasks):]:
            base_held.update(r.heldout)
    full.update({n: screened_out(base_fit, n, fixed) for n in names if n not in full})
    held = _heldout(s, data, tables, base_fit, base_held, names, full, splits, colour, fixed, executor)
    base_ho = held.get(None, {})
    rms_b = channel_rms(data, base_ho)
    base_res = residuals_by_run(data, tables, base_fit)  # once: every candidate's reference
    scores = []
    aff_gap: dict[str, tuple[float, int]] = {}
    affected: dict[str, set[str]] = {}
    for n in names:
        # held-out score on the runs the effect can change at all: on the others the
        # two models differ only by the refit's own scatter, which in a large free-run
        # misfit would drown a step-run effect (or invent one)
        aff = affected_runs(data, tables, base_fit, n, base_res)
        affected[n] = aff
        aff_gap[n] = (float(sum(np.sum(v ** 2) - v.size for r, v in base_ho.items() if r in aff)),
                      int(sum(v.size for r, v in base_ho.items() if r in aff)))
        scores.append(score_candidate(s, data, n, full[n], base_fit, base_ho, held.get(n, {}), aff, rms_b, colour,
                                      top))
    # held-out gains are comparable between candidates (unaffected runs add 0)
    if s.screen:
        scores = [replace(c, screen=screens[c.name].to_dict()) if c.name in screens else c for c in scores]
    scores.sort(key=lambda c: (not c.qualifies, -c.heldout_gain))
    scores = [_ranked(c, i + 1) for i, c in enumerate(scores)]
    return Round(full=full, held=held, scores=scores, aff_gap=aff_gap, affected=affected)


def _ranked(c: CandidateScore, rank: int) -> CandidateScore:
    return replace(c, rank=rank)


def _heldout(s: Any, data: GapData, tables: StaticTables, base_fit: RefitResult,
             base_held: Mapping[str, np.ndarray] | None, names: Sequence[str], full: Mapping[str, RefitResult],
             splits: Splits, colour: float, fixed: Mapping[str, float],
             executor: Any) -> dict[str | None, dict[str, np.ndarray]]:
    """The (candidate, fold) refits and their held-out residuals; the reference's too
    when ``base_held`` is None. A floored candidate (its refit found nothing better than
    the base) is the base model and gets the base's held-out residuals, not the scatter
    of another short refit."""
    cv = [n for n in names if not full[n].floored]
    cv_tasks = [Task(n, k, tr, te, full[n].theta, dict(full[n].values), full[n].ics, s.fold_nfev,
                     warm_shifts=full[n].shifts, fixed=fixed, anchor=full[n].anchor(s.fold_anchor, colour))
                for n in cv for k, (tr, te) in enumerate(splits)]
    if base_held is None:
        cv_tasks = _reference_folds(s, base_fit, splits, colour) + cv_tasks
    held: dict[str | None, dict[str, np.ndarray]] = {}
    for r in run_tasks(cv_tasks, data, tables, executor):
        held.setdefault(r.task.effect, {}).update(r.heldout)
    if base_held is not None:
        held[None] = dict(base_held)
    for n in names:
        if full[n].floored:
            held[n] = dict(held.get(None, {}))
    return held


def _reference_folds(s: Any, base_fit: RefitResult, splits: Splits, colour: float) -> list[Task]:
    """The fold refits of the reference ``base_fit`` (its held-out residuals)."""
    return [Task(None, k, tr, te, base_fit.theta, {}, base_fit.ics, s.fold_nfev, warm_shifts=base_fit.shifts,
                 anchor=base_fit.anchor(s.fold_anchor, colour)) for k, (tr, te) in enumerate(splits)]


def score_candidate(s: Any, data: GapData, name: str, f: RefitResult, base_fit: RefitResult,
                    base_ho: Mapping[str, np.ndarray], ho: Mapping[str, np.ndarray], aff: set[str],
                    rms_b: Mapping[str, float], colour: float, top: Finding | None) -> CandidateScore:
    """The scores of candidate ``name`` (full fit ``f``, held-out residuals ``ho``) against
    the reference ``base_fit`` (held-out ``base_ho``) on the runs ``aff`` it can change,
    and whether it explains the gap (``qualifies``: the tests of the module doc of
    :mod:`ftbsysid.gap.diagnose`)."""
    chi = float(sum(np.sum(v ** 2) for r, v in ho.items() if r in aff))
    gain = float(sum(np.sum(v ** 2) for r, v in base_ho.items() if r in aff)) - chi
    k = len(f.fitted) or len(effect_fields(name))  # a floored fit: the effect's own count
    lr = (base_fit.chi2 - f.chi2) / colour
    p, note = p_value(name, lr, k)
    # the gap closed is the held-out rms's, in the leading finding's channel
    closed, closed_ch = gap_closed(data, base_ho, ho, top.channel if top else None)
    shrink = region_shrink(data, base_ho, ho, top) if top else None
    est = param_estimates(f, colour)
    # the fitted magnitude must be resolved (|value| >= min_z sigma in one field at
    # least): an effect fitted to zero explains nothing, whatever the scores say
    zs = [abs(e["value"]) / e["stderr"] for e in est.values() if e["stderr"]]
    resolved = (max(zs) >= s.min_z) if zs else True
    q = bool(p < s.alpha and gain > s.min_gain * colour and closed >= s.min_closed and resolved)
    return CandidateScore(
        name=name, parameters=est, heldout_chi2=chi, heldout_n=int(sum(v.size for r, v in ho.items() if r in aff)),
        heldout_gain=gain, gap_closed=closed, d_aic=(f.chi2 + 2 * k) - base_fit.chi2,
        d_bic=(f.chi2 + k * math.log(max(f.n, 1))) - base_fit.chi2, lr=lr, p_value=p, p_value_note=note,
        region_shrink=shrink, rms_before=rms_b, rms_after=channel_rms(data, ho), qualifies=q,
        gap_closed_channel=closed_ch, shrink_by_channel=channel_shrink(data, base_ho, ho), start=f.start)
