"""The sim-to-real gap diagnosis: where, which effect, how far it shrinks.

``GapDiagnosis(settings).fit(campaign, base=..., tables=...)`` refits the base model on
all runs, localises the residual against the noise floor
(:mod:`ftbsysid.gap.residuals`), refits every testable candidate effect and scores it on
withheld runs (:mod:`ftbsysid.gap.candidates`) and gives a verdict:

* an effect name: the best held-out candidate that *explains* the gap: its
  likelihood-ratio p-value is below ``alpha``, it lowers the held-out chi-square by more
  than ``min_gain`` noise units (times the noise colour), it removes at least
  ``min_closed`` of the held-out excess variance above the noise floor in the leading
  finding's channel (``rms^2 - 1``, the gap closed) and its fitted magnitude is
  resolved (``min_z``); and there is a gap to explain: a significant region, or (a
  misfit spread too thinly for any region, such as a dead time the refitted lags mostly
  absorb) the candidate's own evidence is strong (LR p below ``alpha**2``, held-out gain
  above ``strong_gain`` colour units), when the region where its held-out residual
  shrinks most localises it;
* ``"none"``: no region of any channel is above the noise and no candidate has strong
  evidence: the model is as good as the data can tell, and no effect is invented (a
  candidate that only lowers a sub-noise excess is mentioned in the reason, not named);
* ``"unexplained"``: a gap is there but no candidate explains it; the sparse regression
  (:mod:`ftbsysid.gap.sindy`) hints at the missing term.

After a winner, a second round refits the other candidates on top of it (its fields held)
and scores them against its held-out residuals with the same tests: one that passes is
named too (``verdict["also"]``), so a campaign with two effects gets both.

Two candidates tie when the runner-up also explains the gap and its held-out gain is
within noise of the winner's (a paired test on the same held-out samples, ``tie_z``) or
within ``tie_tolerance`` of the gap the winner leaves.
"""

from __future__ import annotations

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ftbsysid.gap.basefit import DYNAMIC_NAMES, augmented_doc, better_base, resolve_base
from ftbsysid.gap.candidates import CandidateScore, Task, channel_rms, folds, run_tasks, testability
from ftbsysid.gap.data import GapData, GapDataError, gap_data, inflation
from ftbsysid.gap.refit import RefitResult, residuals_by_run
from ftbsysid.gap.residuals import Finding, localise
from ftbsysid.gap.result import GapResult
from ftbsysid.gap.rounds import Round, run_round
from ftbsysid.gap.verdict import (
    candidates_that_explain,
    none_verdict,
    ties,
    unexplained_verdict,
    winner_verdict,
)
from ftbsysid.model import StaticTables
from ftbsysid.model.effects import EFFECTS
from ftbsysid.model.params import PACKED_NAMES, pack_params

__all__ = ["GapDiagnosis", "GapResult", "GapSettings", "noise_colour"]


@dataclass(frozen=True)
class GapSettings:
    """Settings of the diagnosis.

    Attributes
    ----------
    candidates : tuple of str or None
        Effects to try (stable names); None: the whole registry.
    n_folds : int
        Folds of the cross-validation by run.
    max_nfev : int
        Iterations of the full refits (warm-started from the base).
    fold_nfev : int
        Iterations of the fold refits (warm-started from the full fit).
    min_ratio : float
        rms/noise above which a region is a gap [-].
    alpha : float
        Significance level of findings and of the likelihood-ratio test.
    min_gain : float
        Held-out chi-square gain, in units of the noise colour, a candidate must bring.
    min_closed : float
        Share of the held-out excess variance above the noise floor (``rms^2 - 1``) in
        the leading finding's channel a candidate must remove [-]: an effect that
        leaves most of the gap where the user sees it does not explain it.
    isolated_share : float
        A candidate whose held-out gain comes this much or more from one run must show
        its signature beyond that run's own freedom (a gain on the other runs, or more
        than the base refitted on that run alone) to be named
        (:mod:`ftbsysid.gap.isolation`) [-].
    min_z : float
        The fitted magnitude must be at least this many standard errors from zero (in
        one of its fields) [-].
    strong_gain : float
        Without a significant region, a candidate is named only with an LR p below
        ``alpha**2`` and a held-out gain above this many noise-colour units [-].
    tie_tolerance : float
        Fraction of the gap the winner leaves (held-out chi-square above noise) within
        which a runner-up ties [-].
    tie_z : float
        ... or within this many standard deviations of the paired difference of the two
        held-out chi-squares (``2 sqrt(c sum (r_a - r_b)^2)``, c the noise colour) [-].
    use_steps : bool
        Include the step runs (moment increments).
    second_round : bool
        After a winner, refit the other candidates on top of it (its fields held) and
        name the best that explains the rest (``verdict["also"]``; see
        :meth:`GapDiagnosis.second_round`). Doubles the cost of a named diagnosis.
    horizons : tuple of float
        Fractions of each free run fitted in turn by the full refits.
    fold_anchor : float
        The fold refits of the cross-validation carry a Gaussian prior at the full fit,
        this many of its standard errors wide, on the globals and the effect's fields
        (0: none). Half the runs of a small campaign leave directions of the model
        undetermined; unanchored, a fold refit drifts along them wherever its training
        runs do not care, and the held-out score measures that drift, not the model.
        Three standard errors weigh the full fit at a ninth of its information: the
        withheld runs' share of a fold model stays below a tenth.
    screen : bool
        Refit only the candidates whose held-out gain, predicted by one linearised step
        from the reference fit, could matter (:mod:`ftbsysid.gap.screen`); the others
        are the reference model. False: every candidate is refitted.
    """

    candidates: tuple[str, ...] | None = None
    n_folds: int = 2
    max_nfev: int = 20
    fold_nfev: int = 5
    min_ratio: float = 1.5
    alpha: float = 1e-3
    min_gain: float = 10.0
    min_closed: float = 0.5
    isolated_share: float = 0.6
    min_z: float = 3.0
    strong_gain: float = 10.0
    tie_tolerance: float = 0.1
    tie_z: float = 3.0
    use_steps: bool = True
    second_round: bool = True
    horizons: tuple[float, ...] = (0.4, 1.0)
    fold_anchor: float = 3.0
    screen: bool = True

    def __post_init__(self) -> None:
        if self.candidates is not None:
            bad = [c for c in self.candidates if c not in EFFECTS]
            if bad:
                raise ValueError(f"unknown effect(s) {bad}; known: {sorted(EFFECTS)}")
            object.__setattr__(self, "candidates", tuple(self.candidates))



def settings_dict(s: GapSettings) -> dict[str, Any]:
    """The settings as a JSON-safe dict (the document's ``settings``)."""
    d = asdict(s)
    d["candidates"] = list(s.candidates) if s.candidates is not None else None
    return d


def noise_colour(data: GapData) -> float:
    """The largest variance inflation of any noise record of 50 samples or more (at least
    1): the noise colour every chi-square threshold of the diagnosis is scaled by."""
    return max([inflation(nz[:, c]) for nz in data.free_noise if len(nz) >= 50 for c in range(nz.shape[1])]
               + [inflation(st.noise[:, c]) for st in data.step if len(st.noise) >= 50 for c in range(2)]
               + [1.0])


@dataclass(frozen=True)
class Localised:
    """A base fit, where it misses (its findings) and the round of candidates on top of it."""

    base: RefitResult
    residuals: Mapping[str, np.ndarray]
    findings: list[Finding]
    channels: Mapping[str, Any]
    top: Finding | None
    round: Round


@dataclass(frozen=True)
class Decision:
    """The verdict of a diagnosis and what the document says with it."""

    verdict: dict[str, Any]
    shrink: dict[str, Any]
    scores: list[CandidateScore]
    sindy: Mapping[str, Any] | None = None
    augmented: Mapping[str, Any] | None = None
    second_round: Mapping[str, Any] | None = None
    curves: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class Context:
    """What every step of one diagnosis shares."""

    data: GapData
    tables: StaticTables
    theta: np.ndarray
    testable: Sequence[str]
    splits: Sequence[tuple[tuple[str, ...], tuple[str, ...]]]
    colour: float
    executor: Any
    say: Callable[[str], None]
    db: Any = None  # the static database (its uncertainty modes), None with tables alone


class GapDiagnosis:
    """Diagnose the gap between a fitted model and a campaign (see module doc).

    Parameters
    ----------
    settings : GapSettings, optional
    **kw
        Fields of :class:`GapSettings` (override ``settings``).

    Attributes
    ----------
    result_ : GapResult
        Set by :meth:`fit`.
    """

    def __init__(self, settings: GapSettings | None = None, **kw: Any):
        self.settings = replace(settings or GapSettings(), **kw) if kw else (settings or GapSettings())

    def fit(self, campaign: Any, base: Any = None, tables: Any = None, *, holdout: Sequence[str] | None = None,
            executor: Any = None, progress: Callable[[str], None] | None = None) -> GapResult:
        """Run the diagnosis.

        Parameters
        ----------
        campaign : Campaign
            Loaded campaign (free and step runs are used).
        base : ModelParams, FreeFitResult, Identification, fit document or None
            The fitted base model; None: identified here (``fits.pipeline.identify``).
        tables : StaticTables or StaticDatabase, optional
            Static tables of the base model (default: those of the fit, or the static
            database built from the campaign).
        holdout : sequence of str, optional
            Run ids withheld (one split instead of the folds).
        executor : Executor, optional
            Runs the independent refits (an :class:`ftbsysid.parallel.Executor` or any
            object with an ordered ``map(fn, items)``; default: serially).
        progress : callable, optional
            Called with a short message at each phase.

        Returns
        -------
        GapResult
            Also kept as ``self.result_``.
        """
        ctx, untestable, shifts0, ics = self._context(campaign, base, tables, holdout, executor, progress)
        ctx.say("base refit")
        # the base gets three times the iterations of a candidate: every candidate starts
        # from it and iterates on, so a base left short of its optimum would hand each
        # candidate a "gain" that is only the optimiser's
        task = Task(None, -1, ctx.data.run_ids, (), ctx.theta, {}, ics, 3 * self.settings.max_nfev,
                    horizons=tuple(self.settings.horizons), warm_shifts=shifts0)
        base_full = run_tasks([task], ctx.data, ctx.tables, ctx.executor)[0].fit
        ctx.say(f"{len(ctx.testable)} candidate refits")
        first = self.first_round(ctx, base_full)
        decision = self.decide(ctx, first)
        self.result_ = self._document(ctx, first, decision, untestable)
        return self.result_

    def _context(self, campaign: Any, base: Any, tables: Any, holdout: Sequence[str] | None, executor: Any,
                 progress: Callable[[str], None] | None) -> tuple[Context, dict[str, str], dict[str, float], dict]:
        """The diagnosis's shared context, the effects it cannot test (name -> why), and
        the base fit's clock offsets and initial conditions."""
        s = self.settings
        say = progress or (lambda _m: None)
        # the campaign's data first: a run the diagnosis cannot take is refused before
        # minutes of identifying the base
        data = gap_data(campaign, use_steps=s.use_steps)
        params, tables, ics, shifts0, db = resolve_base(campaign, base, tables, say)
        if holdout:
            unknown = set(holdout) - set(data.run_ids)
            if unknown:
                raise GapDataError(f"--holdout: run(s) {sorted(unknown)} are not free or step runs of this campaign")
        names = s.candidates if s.candidates is not None else tuple(EFFECTS)
        untestable = {n: why for n in names if (why := testability(n, data, tables))}
        ctx = Context(data=data, tables=tables, theta=pack_params(params),
                      testable=[n for n in names if n not in untestable], splits=folds(data, s.n_folds, holdout),
                      colour=noise_colour(data), executor=executor, say=say, db=db)
        return ctx, untestable, shifts0, ics

    def localised_round(self, ctx: Context, base_fit: RefitResult) -> Localised:
        """Localise ``base_fit``'s residual and run the first round of candidates on it."""
        s = self.settings
        res = residuals_by_run(ctx.data, ctx.tables, base_fit)
        findings, channels = localise(ctx.data, res, min_ratio=s.min_ratio, alpha=s.alpha)
        top = next((f for f in findings if f.significant), None)
        rnd = run_round(s, ctx.data, ctx.tables, ctx.theta, base_fit, None, ctx.testable, ctx.splits, ctx.colour,
                        top, ctx.executor)
        return Localised(base_fit, res, findings, channels, top, rnd)

    def first_round(self, ctx: Context, base_fit: RefitResult) -> Localised:
        """The first round on ``base_fit``; again on a better base fit when a candidate's
        path found one (:func:`ftbsysid.gap.basefit.better_base`)."""
        s = self.settings
        first = self.localised_round(ctx, base_fit)
        better = better_base(ctx.data, ctx.tables, base_fit, first.residuals, first.round.full,
                             s.min_gain * ctx.colour, 3 * s.max_nfev, ctx.executor)
        if better is None:
            return first
        ctx.say("a candidate's path found a better base fit: the round again from it")
        return self.localised_round(ctx, better)

    def decide(self, ctx: Context, first: Localised) -> Decision:
        """The verdict (see the module doc) from the first round."""
        rnd = first.round
        base_ho = rnd.held.get(None, {})
        rms_b = channel_rms(ctx.data, base_ho)
        sig = [f for f in first.findings if f.significant]
        winners, unclaimed = candidates_that_explain(self.settings, rnd.scores, sig, ctx.colour)
        first, winners, aside = self.set_aside(ctx, first, winners, own_evidence=not sig)
        if aside and not winners:
            unclaimed = None
        d = self._decide_named(ctx, first, winners, sig, unclaimed, rms_b)
        if aside:
            d.verdict["set_aside"] = {k.name: k.to_dict() for k in aside}
            d.verdict["reason"] += "; set aside: " + "; ".join(f"{k.name}: {k.reason}" for k in aside)
        return d

    def _decide_named(self, ctx: Context, first: Localised, winners: Sequence[CandidateScore],
                      sig: Sequence[Finding], unclaimed: CandidateScore | None, rms_b: Mapping[str, float]) -> Decision:
        """The verdict once the candidates that may be named are known."""
        rnd = first.round
        if winners:
            return self.name_winner(ctx, first, winners)
        if sig:
            from ftbsysid.gap.sindy import sparse_hint

            verdict, shrink = unexplained_verdict(sig, rms_b)
            return Decision(verdict, shrink, rnd.scores, sindy=sparse_hint(ctx.data, first.residuals))
        verdict, shrink = none_verdict(unclaimed, rms_b)
        return Decision(verdict, shrink, rnd.scores)

    def set_aside(self, ctx: Context, first: Localised, winners: Sequence[CandidateScore],
                  own_evidence: bool) -> tuple[Localised, list[CandidateScore], list[Any]]:
        """The winners whose evidence holds against what the base is unsure of: not one
        run's misfit (:func:`ftbsysid.gap.isolation.check_isolation`) and not a change of
        the static table within its uncertainty (:func:`ftbsysid.gap.tablemodes.check_table`);
        the round with the others no longer qualifying (their ``note`` says why), and the
        failed checks."""
        from ftbsysid.gap.isolation import check_isolation
        from ftbsysid.gap.tablemodes import check_table, mode_sensitivity, region_table_modes

        rnd = first.round
        base_ho = rnd.held.get(None, {})
        aside, keep, tm = [], [], None
        for c in winners:
            chk = check_isolation(self.settings, ctx.data, ctx.tables, first.base, rnd.full[c.name], c, base_ho,
                                  rnd.held.get(c.name, {}), set(rnd.affected[c.name]), ctx.colour, ctx.executor)
            if (chk is None or chk.passed) and ctx.db is not None:
                if tm is None:
                    ctx.say("the static table's uncertainty beside the candidates")
                    tm = mode_sensitivity(ctx.data, ctx.tables, first.base, region_table_modes(ctx.db, ctx.data))
                if tm.n_modes:
                    chk = check_table(self.settings, ctx.data, ctx.tables, tm, first.base, rnd.full[c.name], c,
                                      ctx.colour, own_evidence)
            if chk is not None and not chk.passed:
                aside.append(chk)
            else:
                keep.append(c)
        if not aside:
            return first, list(winners), []
        out = {k.name: k for k in aside}
        scores = [replace(c, qualifies=False, note=out[c.name].reason) if c.name in out else c for c in rnd.scores]
        scores.sort(key=lambda c: (not c.qualifies, -c.heldout_gain))
        scores = [replace(c, rank=i + 1) for i, c in enumerate(scores)]
        by_name = {c.name: c for c in scores}
        rnd = replace(rnd, scores=scores)
        return replace(first, round=rnd), [by_name[c.name] for c in keep], aside

    def name_winner(self, ctx: Context, first: Localised, winners: Sequence[CandidateScore]) -> Decision:
        """The verdict naming ``winners[0]``, its ties, and the second round on top of it."""
        rnd = first.round
        w = winners[0]
        verdict, region, reg_shrink = winner_verdict(ctx.data, rnd, w, ties(self.settings, rnd, winners, ctx.colour),
                                                     first.top, first.findings)
        # one gap-closed figure: the verdict's channel's, in the candidates' list too
        named = replace(w, gap_closed=verdict["gap_closed"], gap_closed_channel=verdict["gap_closed_channel"])
        rnd = replace(rnd, scores=[named if c is w else c for c in rnd.scores])
        w = named
        second = None
        if self.settings.second_round:
            ctx.say(f"second round: the other candidates on top of {w.name}")
            second = self.second_round(ctx, w, rnd)
        s2 = next((c for c in second["scores"] if c.name == second["effect"]), None) if second else None
        if s2 is not None:
            verdict["also"] = s2.name
            verdict["also_parameters"] = dict(s2.parameters)
            verdict["reason"] += (f"; given {w.name}, {s2.name} explains the rest (held-out chi2 "
                                  f"-{s2.heldout_gain:.0f} noise units further, LR p = {s2.p_value:.1e})")
        # ranks follow the verdict: the winner first, then what explains the rest
        lead = [w] + [c for c in rnd.scores if s2 is not None and c.name == s2.name]
        scores = [replace(c, rank=i + 1) for i, c in enumerate(lead + [c for c in rnd.scores if c not in lead])]
        second_doc = None
        if second is not None:
            second_doc = {"given": second["given"], "findings_left": second["findings_left"],
                          "effect": second["effect"], "candidates": [c.to_dict() for c in second["scores"]]}
        augmented = (augmented_doc(second["fit"], s2, ctx.colour, also=w) if s2 is not None
                     else augmented_doc(rnd.full[w.name], w, ctx.colour))
        shrink = {"rms_before": w.rms_before, "rms_after": w.rms_after, "gap_closed": verdict["gap_closed"],
                  "gap_closed_channel": verdict["gap_closed_channel"], "shrink_by_channel": dict(w.shrink_by_channel),
                  "region": region.to_dict() if region else None, "shrink_in_region": reg_shrink}
        curves = {"before": rnd.held.get(None, {}), "after": rnd.held.get(w.name, {}), "data": ctx.data}
        return Decision(verdict, shrink, scores, augmented=augmented, second_round=second_doc, curves=curves)

    def second_round(self, ctx: Context, w: CandidateScore, rnd: Round) -> dict[str, Any] | None:
        """Forward selection's second step: every other testable candidate is refitted on
        top of the winner (its fields held) and scored against the winner's held-out
        residuals, with the first round's tests: one that qualifies is named where the
        winner's own fit still leaves a region above the noise, or, without one, on
        strong evidence of its own (LR p below ``alpha**2``, held-out gain above
        ``strong_gain`` noise-colour units), as in the first round. A campaign with two
        effects gets both named; after a winner that closes the gap, nothing qualifies."""
        s = self.settings
        win_fit = rnd.full[w.name]
        left, _ = localise(ctx.data, residuals_by_run(ctx.data, ctx.tables, win_fit), min_ratio=s.min_ratio,
                           alpha=s.alpha)
        left_sig = [f for f in left if f.significant]
        others = [n for n in ctx.testable if n != w.name]
        if not others:
            return None
        r2 = run_round(s, ctx.data, ctx.tables, ctx.theta, win_fit, rnd.held[w.name], others, ctx.splits,
                       ctx.colour, left_sig[0] if left_sig else None, ctx.executor)
        q = [c for c in r2.scores if c.qualifies and (left_sig or (c.p_value < s.alpha ** 2
                                                                     and c.heldout_gain > s.strong_gain * ctx.colour))]
        return {"given": w.name, "findings_left": [f.to_dict() for f in left_sig[:5]], "scores": r2.scores,
                "effect": q[0].name if q else None, "fit": r2.full[q[0].name] if q else None}

    def _document(self, ctx: Context, first: Localised, d: Decision, untestable: Mapping[str, str]) -> GapResult:
        """The :class:`GapResult` of a decided diagnosis."""
        base_full = first.base
        base_ho = first.round.held.get(None, {})
        base_doc = {"parameters": {n: float(base_full.theta[PACKED_NAMES.index(n)]) for n in DYNAMIC_NAMES},
                    "chi2": base_full.chi2, "n": base_full.n,
                    "heldout_chi2": float(sum(np.sum(v ** 2) for v in base_ho.values())),
                    "heldout_n": int(sum(v.size for v in base_ho.values())),
                    "noise_colour": ctx.colour, "folds": [{"train": list(a), "test": list(b)} for a, b in ctx.splits]}
        return GapResult(findings=tuple(first.findings), channels=first.channels, candidates=tuple(d.scores),
                         untestable=untestable, verdict=d.verdict, shrink=d.shrink, sindy=d.sindy, base=base_doc,
                         augmented=d.augmented, settings=settings_dict(self.settings), curves=d.curves or {},
                         second_round=d.second_round)
