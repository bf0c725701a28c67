"""The sim-to-real gap diagnosis: where, which effect, how far it shrinks.

``GapDiagnosis(settings).fit(campaign, base=..., tables=...)`` refits the base model on
all runs, localises the residual against the noise floor
(:mod:`ftbsysid.gap.residuals`), refits every testable candidate effect and scores it on
withheld runs (:mod:`ftbsysid.gap.candidates`) and gives a verdict:

* an effect name: the best held-out candidate that *explains* the gap: its
  likelihood-ratio p-value is below ``alpha``, it lowers the held-out chi-square by more
  than ``min_gain`` noise units (times the noise colour), it closes at least
  ``min_closed`` of the held-out gap above the noise and its fitted magnitude is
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

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from ftbsysid.gap.candidates import (
    CandidateScore,
    Task,
    channel_rms,
    folds,
    p_value,
    param_estimates,
    run_tasks,
    testability,
)
from ftbsysid.gap.data import GapData, GapDataError, chi2_noise_sd, gap_data, inflation
from ftbsysid.gap.refit import effect_fields, effect_start, effect_starts, residuals_by_run
from ftbsysid.gap.residuals import Finding, _free_regions, _step_regions, localise
from ftbsysid.model import ModelParams, StaticTables
from ftbsysid.model.effects import EFFECTS
from ftbsysid.model.params import PACKED_NAMES, UNITS, pack_params

_EFFECT_UNITS = {"coulomb_roll": "N m", "coulomb_gamma": "N m", "tubing_k_roll": "N m/rad", "dI_A": "kg m^2",
                 "dk_G": "N m", "tau_c": "s", "T_d": "s", "blowing_wn": "rad/s", "dC_pd_dcmu": "N m s",
                 "dD_gd_dcmu": "N m s", "hysteresis_phi": "-", "hysteresis_gamma": "-", "bend_phi": "N m/rad^2",
                 "bend_gamma": "N m/rad^2", "sensor_lag": "s", "accel_scale": "-"}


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
        Fraction of the held-out gap above noise a candidate must close [-].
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
        :meth:`GapDiagnosis._second_round`). Doubles the cost of a named diagnosis.
    horizons : tuple of float
        Fractions of each free run fitted in turn by the full refits.
    fold_anchor : float
        The fold refits of the cross-validation carry a Gaussian prior at the full fit,
        this many of its standard errors wide, on the globals and the effect's fields
        (0: none). Half the runs of a small campaign leave directions of the model
        undetermined; unanchored, a fold refit drifts along them wherever its training
        runs do not care, and the held-out score measures that drift, not the model
        (seen: a hysteresis fold refit walking from 0.61 to the bound -0.9 for 0.7 of
        training chi-square, then predicting the withheld run 3800 noise units worse; a
        base-like candidate 1200 worse than the base from the globals alone). Three
        standard errors weigh the full fit at a ninth of its information: the withheld
        runs' share of a fold model stays below a tenth.
    """

    candidates: tuple[str, ...] | None = None
    n_folds: int = 2
    max_nfev: int = 20
    fold_nfev: int = 5
    min_ratio: float = 1.5
    alpha: float = 1e-3
    min_gain: float = 10.0
    min_closed: float = 0.2
    min_z: float = 3.0
    strong_gain: float = 10.0
    tie_tolerance: float = 0.1
    tie_z: float = 3.0
    use_steps: bool = True
    second_round: bool = True
    horizons: tuple[float, ...] = (0.4, 1.0)
    fold_anchor: float = 3.0

    def __post_init__(self) -> None:
        if self.candidates is not None:
            bad = [c for c in self.candidates if c not in EFFECTS]
            if bad:
                raise ValueError(f"unknown effect(s) {bad}; known: {sorted(EFFECTS)}")
            object.__setattr__(self, "candidates", tuple(self.candidates))


@dataclass(frozen=True)
class GapResult:
    """What :meth:`GapDiagnosis.fit` found (all numbers in SI, residuals in noise units).

    Attributes
    ----------
    findings : tuple of Finding
        Ranked regions (significant first).
    channels : dict
        Per channel: rms ratio, the standard error the floor's own error gives it
        (``floor_rms_se``, relative; None where unknown), whiteness and
        cross-correlation tests.
    candidates : tuple of CandidateScore
        Ranked by held-out chi-square gain over the base (on the runs each effect can
        change; ``heldout_chi2`` is over those runs).
    untestable : dict
        Effect name -> why this campaign cannot test it.
    verdict : dict
        ``effect`` (a name, ``"none"`` or ``"unexplained"``), ``ties``, ``reason``,
        ``parameters`` of the winner.
    shrink : dict
        Held-out rms per channel before and after, overall and in the region of the
        leading finding, and the fraction of the gap above noise closed.
    sindy : dict or None
        The sparse-regression hint (``"unexplained"`` only).
    base : dict
        The refitted base model's parameters and held-out chi-square.
    augmented : dict or None
        The winner's model as a fit document (``ftbsysid.fit/1``), with the second
        round's effect when there is one.
    second_round : dict or None
        The second round (``given``: the winner; ``findings_left``: the regions still
        above the noise under it; ``candidates``: the others scored on top of it;
        ``effect``: the one that explains the rest, or None), when it ran.
    figures : dict
        name -> PNG bytes (before/after), filled by :meth:`figures_png`.
    """

    findings: tuple[Finding, ...]
    channels: Mapping[str, Any]
    candidates: tuple[CandidateScore, ...]
    untestable: Mapping[str, str]
    verdict: Mapping[str, Any]
    shrink: Mapping[str, Any]
    sindy: Mapping[str, Any] | None
    base: Mapping[str, Any]
    augmented: Mapping[str, Any] | None
    settings: Mapping[str, Any] = field(default_factory=dict)
    curves: Mapping[str, Any] = field(default_factory=dict, repr=False)
    second_round: Mapping[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        from ftbsysid._util import jsonable

        return jsonable({
            "schema": "ftbsysid.gap/1",
            "verdict": dict(self.verdict),
            "findings": [f.to_dict() for f in self.findings],
            "channels": dict(self.channels),
            "candidates": [c.to_dict() for c in self.candidates],
            "untestable": dict(self.untestable),
            "shrink": dict(self.shrink),
            "sindy": self.sindy,
            "base": dict(self.base),
            "augmented_fit": self.augmented,
            "second_round": self.second_round,
            "settings": dict(self.settings),
            # figures are drawn on demand (figures_png, the --report page): their names here
            "figures": ["heldout_residuals"] if self.curves else [],
        })

    def report(self) -> str:
        """Plain-text summary: verdict, top findings, ranking, untestable effects."""
        v = self.verdict
        lines = [f"verdict: {v['effect']}" + (f"  (ties with {', '.join(v['ties'])})" if v.get("ties") else "")
                 + (f"  and also {v['also']}" if v.get("also") else ""),
                 f"  {v['reason']}"]
        for n, e in (v.get("parameters") or {}).items():
            s = e.get("stderr")
            lines.append(f"  {n} = {e['value']:.4g}" + (f" +- {s:.2g}" if s is not None else "") + f" {_EFFECT_UNITS.get(n, '')}")
        sig = [f for f in self.findings if f.significant]
        lines.append(f"findings ({len(sig)} significant):")
        for f in (sig or list(self.findings))[:8]:
            lines.append(f"  {'*' if f.significant else ' '} {f.channel:8s} {f.kind:9s} {f.region:34s} rms/noise {f.ratio:5.2f}"
                         f"  p {f.p_value:.1e}  runs {', '.join(f.runs[:3])}")
        lines.append("candidates (held-out chi2 gain [noise units], gap closed, dAIC, p):")
        for c in self.candidates:
            pv = ", ".join(f"{k}={e['value']:.3g}" for k, e in c.parameters.items())
            lines.append(f"  {c.rank:2d}. {c.name:26s} gain {c.heldout_gain:9.1f}  closed {100 * c.gap_closed:5.1f} %"
                         f"  dAIC {c.d_aic:9.1f}  p {c.p_value:.1e}  {pv}{'  <- explains' if c.qualifies else ''}")
        for n, why in self.untestable.items():
            lines.append(f"  untestable: {n}: {why}")
        fse = {k: c.get("floor_rms_se") for k, c in self.channels.items() if c.get("floor_rms_se") is not None}
        if fse:
            # a gap of a few per cent is only as real as the floor under it
            lines.append("noise floor (rms) known to +-: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in fse.items()))
        if self.shrink:
            lines.append("held-out rms/noise before -> after: " + ", ".join(
                f"{k} {b:.2f} -> {self.shrink['rms_after'].get(k, float('nan')):.2f}"
                for k, b in self.shrink.get("rms_before", {}).items()))
        if self.sindy:
            for ch, h in self.sindy.items():
                lines.append(f"  hint: {h['equation']}  (R^2 {h['r2']:.2f})")
        return "\n".join(lines)

    def figures_png(self) -> dict[str, bytes]:
        """Before/after figures of the held-out residuals (PNG bytes)."""
        return _figures(self)


class GapDiagnosis:
    """Diagnose the gap between a fitted model and a campaign (see module doc).

    Parameters
    ----------
    settings : GapSettings, optional
    **kw
        Fields of :class:`GapSettings` (override ``settings``).
    """

    def __init__(self, settings: GapSettings | None = None, **kw: Any):
        self.settings = replace(settings or GapSettings(), **kw) if kw else (settings or GapSettings())

    def fit(self, campaign: Any, base: Any = None, tables: Any = None, *, holdout: Sequence[str] | None = None,
            map: Callable[..., Iterable[Any]] = map, progress: Callable[[str], None] | None = None) -> GapResult:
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
        map : callable
            ``map(fn, tasks)`` used for the independent refits (default builtin).
        """
        s = self.settings
        say = progress or (lambda _m: None)
        params, tables, ics, shifts0 = _resolve_base(campaign, base, tables, say)
        data = gap_data(campaign, use_steps=s.use_steps)
        if holdout:
            unknown = set(holdout) - set(data.run_ids)
            if unknown:
                raise GapDataError(f"--holdout: run(s) {sorted(unknown)} are not free or step runs of this campaign")
        theta = pack_params(params)
        names = s.candidates if s.candidates is not None else tuple(EFFECTS)
        untestable = {n: why for n in names if (why := testability(n, data, tables))}
        testable = [n for n in names if n not in untestable]
        splits = folds(data, s.n_folds, holdout)
        colour = max([inflation(nz[:, c]) for nz in data.free_noise if len(nz) >= 50 for c in range(nz.shape[1])]
                     + [inflation(st.noise[:, c]) for st in data.step if len(st.noise) >= 50 for c in range(2)]
                     + [1.0])

        # phase 1: full fits (base first: every candidate starts from it)
        say("base refit")
        all_ids = data.run_ids
        hz = tuple(s.horizons)
        # the base gets three times the iterations of a candidate: every candidate starts
        # from it and iterates on, so a base left short of its optimum would hand each
        # candidate a "gain" that is only the optimiser's (seen as 500 noise units of
        # held-out gain for effects fitted to zero in a campaign without any)
        base_full = run_tasks([Task(None, -1, all_ids, (), theta, {}, ics, 3 * s.max_nfev, horizons=hz,
                                    warm_shifts=shifts0)], data, tables, map)[0].fit
        say(f"{len(testable)} candidate refits")
        base_res = residuals_by_run(data, tables, base_full)
        findings, channels = localise(data, base_res, min_ratio=s.min_ratio, alpha=s.alpha)
        top = next((f for f in findings if f.significant), None)
        rnd = self._round(data, tables, theta, base_full, None, testable, splits, colour, top, map)
        better = _better_base(data, tables, base_full, base_res, rnd.full, s.min_gain * colour, 3 * s.max_nfev, map)
        if better is not None:
            say("a candidate's path found a better base fit: the round again from it")
            base_full = better
            base_res = residuals_by_run(data, tables, base_full)
            findings, channels = localise(data, base_res, min_ratio=s.min_ratio, alpha=s.alpha)
            top = next((f for f in findings if f.significant), None)
            rnd = self._round(data, tables, theta, base_full, None, testable, splits, colour, top, map)
        full, held, scores, aff_gap, affected = rnd.full, rnd.held, rnd.scores, rnd.aff_gap, rnd.affected
        base_ho = held.get(None, {})
        chi_b = float(sum(np.sum(v ** 2) for v in base_ho.values()))
        n_ho = int(sum(v.size for v in base_ho.values()))
        rms_b = channel_rms(data, base_ho)

        sig = [f for f in findings if f.significant]
        # an effect is named only where there is a gap to explain: a region above the
        # noise, or, where the misfit is spread too thinly for any region to stand out (a
        # dead time the refitted lags mostly absorb), a candidate whose own evidence is a
        # gap above noise by itself: LR p below alpha^2 and a held-out gain of
        # strong_gain noise-colour units. A candidate that only lowers a sub-noise excess
        # (a noise floor a few per cent off, a clock misalignment) is not claimed.
        strong = [c for c in scores if c.qualifies and c.p_value < s.alpha ** 2
                  and c.heldout_gain > s.strong_gain * colour]
        winners = [c for c in scores if c.qualifies] if sig else strong
        unclaimed = next((c for c in scores if c.qualifies), None) if not winners else None
        sindy = None
        augmented = None
        second_round = None
        if winners:
            w = winners[0]
            # a tie: the runner-up's held-out chi-square is within what noise alone moves
            # a chi-square difference by (tie_z standard deviations of 2 n_eff) or within
            # tie_tolerance of the gap the winner leaves
            gap_w, _n_w = aff_gap[w.name]
            left = max(gap_w - w.heldout_gain, 0.0)  # the gap the winner leaves where it acts

            def paired_sd(c: CandidateScore) -> float:
                # sd of the difference of two held-out chi-squares on the same data:
                # r_a^2 - r_b^2 = (r_a - r_b)(r_a + r_b), with r ~ unit noise about 2 sqrt(sum (r_a - r_b)^2)
                d2 = 0.0
                for r in set(affected[w.name]) | set(affected[c.name]):
                    ra = held[w.name][r] if r in affected[w.name] else base_ho[r]
                    rb = held[c.name][r] if r in affected[c.name] else base_ho[r]
                    d2 += float(np.sum((ra - rb) ** 2))
                return 2.0 * math.sqrt(d2 * colour)

            ties = [c.name for c in winners[1:]
                    if w.heldout_gain - c.heldout_gain <= max(s.tie_z * paired_sd(c), s.tie_tolerance * left)]
            reason = (f"{w.name} closes {100 * w.gap_closed:.0f} % of the held-out gap above noise "
                      f"(held-out chi2 -{w.heldout_gain:.0f} noise units, LR p = {w.p_value:.1e})")
            if ties:
                reason += "; " + ", ".join(ties) + " explain(s) the data about as well: these data cannot tell them apart"
            region, reg_shrink = top, w.region_shrink
            if top is None:
                # no region stands out on its own: localise by where the winner's held-out
                # residual shrinks most (the most significant drop of any region)
                region = _effect_region(data, base_ho, held.get(w.name, {}), findings)
                reg_shrink = _region_shrink(data, base_ho, held.get(w.name, {}), region) if region else None
                reason += (" (no region is above the noise on its own: the effect's own evidence names it; "
                           f"it acts most in {region.channel} {region.region})" if region else "")
            verdict = {"effect": w.name, "ties": ties, "reason": reason, "parameters": dict(w.parameters),
                       "region": region.to_dict() if region else None,
                       "localised_by": "finding" if top is not None else "winner's held-out shrink"}
            second = None
            if s.second_round:
                say(f"second round: the other candidates on top of {w.name}")
                second = self._second_round(data, tables, theta, w, rnd, testable, splits, colour, map)
            s2 = next((c for c in second["scores"] if c.name == second["effect"]), None) if second else None
            if s2 is not None:
                verdict["also"] = s2.name
                verdict["also_parameters"] = dict(s2.parameters)
                verdict["reason"] += (f"; given {w.name}, {s2.name} explains the rest (held-out chi2 "
                                      f"-{s2.heldout_gain:.0f} noise units further, LR p = {s2.p_value:.1e})")
            # ranks follow the verdict: the winner first, then what explains the rest
            lead = [w] + [c for c in scores if s2 is not None and c.name == s2.name]
            scores = [replace(c, rank=i + 1) for i, c in enumerate(lead + [c for c in scores if c not in lead])]
            if second is not None:
                second_round = {"given": second["given"], "findings_left": second["findings_left"],
                                "effect": second["effect"], "candidates": [c.to_dict() for c in second["scores"]]}
            augmented = (_augmented_doc(second["fit"], s2, colour, also=w) if s2 is not None
                         else _augmented_doc(full[w.name], w, colour))
            shrink = {"rms_before": w.rms_before, "rms_after": w.rms_after, "gap_closed": w.gap_closed,
                      "region": region.to_dict() if region else None, "shrink_in_region": reg_shrink}
        elif sig:
            from ftbsysid.gap.sindy import sparse_hint

            sindy = sparse_hint(data, base_res)
            verdict = {"effect": "unexplained", "ties": [], "parameters": {},
                       "reason": f"{len(sig)} region(s) above the noise (leading: {sig[0].channel} {sig[0].region}, "
                                 f"rms/noise {sig[0].ratio:.2f}) and no candidate explains them"}
            shrink = {"rms_before": rms_b, "rms_after": rms_b, "gap_closed": 0.0,
                      "region": sig[0].to_dict(), "shrink_in_region": None}
        else:
            reason = "no region of any channel is above the noise floor: no gap beyond the noise"
            if unclaimed is not None:
                reason += (f" (the best candidate, {unclaimed.name}, lowers the held-out chi-square by "
                           f"{unclaimed.heldout_gain:.0f} noise units; with no gap above the noise it is not claimed)")
            else:
                reason += " and no candidate explains anything"
            verdict = {"effect": "none", "ties": [], "parameters": {}, "reason": reason}
            shrink = {"rms_before": rms_b, "rms_after": rms_b, "gap_closed": 0.0, "region": None,
                      "shrink_in_region": None}
        base_doc = {"parameters": {n: float(base_full.theta[PACKED_NAMES.index(n)]) for n in
                                   ("C_pd", "C_gd", "C_pdd", "D_pd", "D_gd", "D_gdd", "tau_phi", "tau_gamma", "tau_l", "tau_n")},
                    "chi2": base_full.chi2, "n": base_full.n, "heldout_chi2": chi_b, "heldout_n": n_ho,
                    "noise_colour": colour, "folds": [{"train": list(a), "test": list(b)} for a, b in splits]}
        curves = {}
        if winners:
            curves = {"before": base_ho, "after": held.get(winners[0].name, {}), "data": data}
        return GapResult(findings=tuple(findings), channels=channels, candidates=tuple(scores),
                         untestable=untestable, verdict=verdict, shrink=shrink, sindy=sindy, base=base_doc,
                         augmented=augmented, settings=_settings_dict(s), curves=curves,
                         second_round=second_round)

    def _round(self, data: GapData, tables: StaticTables, theta: np.ndarray, base_fit: Any,
               base_held: Mapping[str, np.ndarray] | None, names: Sequence[str],
               splits: Sequence[tuple[tuple[str, ...], tuple[str, ...]]], colour: float, top: Finding | None,
               map: Callable[..., Iterable[Any]]) -> "_Round":
        """Refit every effect of ``names`` on top of ``base_fit`` (the base refit, or a
        first round's winner, whose fields stay fixed), cross-validate and score it
        against ``base_fit``'s held-out residuals (``base_held``; None: computed here)."""
        s = self.settings
        all_ids = data.run_ids
        hz = tuple(s.horizons)
        fixed = {**dict(base_fit.fixed), **dict(base_fit.values)}
        full_tasks = [Task(n, -1, all_ids, (), base_fit.theta, effect_start(n), base_fit.ics, s.max_nfev,
                           floor=base_fit, starts=effect_starts(n), horizons=hz, warm_shifts=base_fit.shifts,
                           scan=True, given_theta=theta, fixed=fixed)
                      for n in names]
        full = {r.task.effect: r.fit for r in run_tasks(full_tasks, data, tables, map)}
        # (candidate, fold) refits and held-out evaluation
        cv = [n for n in names if not full[n].floored]
        cv_tasks = [Task(n, k, tr, te, full[n].theta, dict(full[n].values), full[n].ics, s.fold_nfev,
                         warm_shifts=full[n].shifts, fixed=fixed, anchor=full[n].anchor(s.fold_anchor, colour))
                    for n in cv for k, (tr, te) in enumerate(splits)]
        if base_held is None:
            cv_tasks = [Task(None, k, tr, te, base_fit.theta, {}, base_fit.ics, s.fold_nfev,
                             warm_shifts=base_fit.shifts, anchor=base_fit.anchor(s.fold_anchor, colour))
                        for k, (tr, te) in enumerate(splits)] + cv_tasks
        held: dict[str | None, dict[str, np.ndarray]] = {}
        for r in run_tasks(cv_tasks, data, tables, map):
            held.setdefault(r.task.effect, {}).update(r.heldout)
        if base_held is not None:
            held[None] = dict(base_held)
        for n in names:
            if full[n].floored:
                # the candidate is the base model (its refit found nothing better): its
                # held-out score is the base's, not the scatter of another short refit
                # (seen: 4e4 noise units either way for effects fitted to zero)
                held[n] = dict(held.get(None, {}))
        base_ho = held.get(None, {})
        rms_b = channel_rms(data, base_ho)
        base_res = residuals_by_run(data, tables, base_fit)  # once: every candidate's reference
        scores = []
        aff_gap: dict[str, tuple[float, int]] = {}
        affected: dict[str, set[str]] = {}
        for n in names:
            ho = held.get(n, {})
            # held-out score on the runs the effect can change at all: on the others the
            # two models differ only by the refit's own scatter, which in a large free-run
            # misfit would drown a step-run effect (or invent one)
            aff = _affected_runs(data, tables, base_fit, n, base_res)
            affected[n] = aff
            aff_gap[n] = (float(sum(np.sum(v ** 2) - v.size for r, v in base_ho.items() if r in aff)),
                          int(sum(v.size for r, v in base_ho.items() if r in aff)))
            chi = float(sum(np.sum(v ** 2) for r, v in ho.items() if r in aff))
            gain = float(sum(np.sum(v ** 2) for r, v in base_ho.items() if r in aff)) - chi
            f = full[n]
            k = len(f.fitted) or len(effect_fields(n))  # a floored fit: the effect's own count
            lr = (base_fit.chi2 - f.chi2) / colour
            p, note = p_value(n, lr, k)
            closed = _closed(data, {r: v for r, v in base_ho.items() if r in aff},
                             {r: v for r, v in ho.items() if r in aff}, colour, alpha=s.alpha)
            shrink = _region_shrink(data, base_ho, ho, top) if top else None
            est = param_estimates(f, colour)
            # the fitted magnitude must be resolved (|value| >= min_z sigma in one field at
            # least): an effect fitted to zero explains nothing, whatever the scores say
            zs = [abs(e["value"]) / e["stderr"] for e in est.values() if e["stderr"]]
            resolved = (max(zs) >= s.min_z) if zs else True
            q = bool(p < s.alpha and gain > s.min_gain * colour and closed >= s.min_closed and resolved)
            scores.append(CandidateScore(
                name=n, parameters=est, heldout_chi2=chi, heldout_n=int(sum(v.size for r, v in ho.items() if r in aff)),
                heldout_gain=gain, gap_closed=closed, d_aic=(f.chi2 + 2 * k) - base_fit.chi2,
                d_bic=(f.chi2 + k * math.log(max(f.n, 1))) - base_fit.chi2, lr=lr, p_value=p, p_value_note=note,
                region_shrink=shrink, rms_before=rms_b, rms_after=channel_rms(data, ho), qualifies=q))
        # held-out gains are comparable between candidates (unaffected runs add 0)
        scores.sort(key=lambda c: (not c.qualifies, -c.heldout_gain))
        scores = [replace(c, rank=i + 1) for i, c in enumerate(scores)]
        return _Round(full=full, held=held, scores=scores, aff_gap=aff_gap, affected=affected)

    def _second_round(self, data: GapData, tables: StaticTables, theta: np.ndarray, w: CandidateScore,
                      rnd: "_Round", names: Sequence[str], splits: Any, colour: float,
                      map: Callable[..., Iterable[Any]]) -> dict[str, Any] | None:
        """Forward selection's second step: every other testable candidate is refitted on
        top of the winner (its fields held) and scored against the winner's held-out
        residuals, with the first round's tests: one that qualifies is named where the
        winner's own fit still leaves a region above the noise, or, without one, on
        strong evidence of its own (LR p below ``alpha**2``, held-out gain above
        ``strong_gain`` noise-colour units), as in the first round. A campaign with two
        effects gets both named; after a winner that closes the gap, nothing qualifies."""
        s = self.settings
        win_fit = rnd.full[w.name]
        left, _ = localise(data, residuals_by_run(data, tables, win_fit), min_ratio=s.min_ratio, alpha=s.alpha)
        left_sig = [f for f in left if f.significant]
        others = [n for n in names if n != w.name]
        if not others:
            return None
        r2 = self._round(data, tables, theta, win_fit, rnd.held[w.name], others, splits, colour,
                         left_sig[0] if left_sig else None, map)
        q = [c for c in r2.scores if c.qualifies and (left_sig or (c.p_value < s.alpha ** 2
                                                                     and c.heldout_gain > s.strong_gain * colour))]
        return {"given": w.name, "findings_left": [f.to_dict() for f in left_sig[:5]], "scores": r2.scores,
                "effect": q[0].name if q else None, "fit": r2.full[q[0].name] if q else None}


@dataclass(frozen=True)
class _Round:
    """One round of candidate refits: full fits, held-out residuals, ranked scores."""

    full: Mapping[str | None, Any]
    held: Mapping[str | None, Mapping[str, np.ndarray]]
    scores: list[CandidateScore]
    aff_gap: Mapping[str, tuple[float, int]]
    affected: Mapping[str, set[str]]


def _settings_dict(s: GapSettings) -> dict[str, Any]:
    from dataclasses import asdict

    d = asdict(s)
    d["candidates"] = list(s.candidates) if s.candidates is not None else None
    return d


def _better_base(data: GapData, tables: StaticTables, base: Any, base_res: Mapping[str, np.ndarray],
                 full: Mapping[str, Any], margin: float, max_nfev: int,
                 map: Callable[..., Iterable[Any]]) -> Any | None:
    """A better fit of the base model than ``base``, from the candidates' full fits.

    Each candidate's fit starts three ways (warm, through the horizons, from a scan) and
    can reach a basin of the globals and initial conditions that the base's own fit
    missed; with its effect set to zero it is then a base model better than ``base``,
    and the candidate's whole chi-square "gain" (and its LR p) is the basin's, not the
    effect's (seen: a Coulomb torque of 2e-6 N m with LR p 1e-66 and 535 noise units of
    held-out gain; the base's own fit had converged, 400 chi-square units higher). So
    every candidate's fit is evaluated with its effect removed, and the best one, when
    it beats ``base`` by more than ``margin`` [chi-square units], is refitted as the
    base (warm). None when no candidate's path is better.
    """
    from ftbsysid.gap.refit import RefitResult

    def chi2(r: Mapping[str, np.ndarray]) -> float:
        return float(sum(np.sum(v ** 2) for v in r.values()))

    c_base = chi2(base_res)
    best, c_best = None, c_base - margin
    for f in full.values():
        if f.floored:
            continue
        nil = RefitResult(None, f.theta, {}, f.ics, f.chi2, f.n, f.n_params, np.zeros((0, 0)), True, 0, f.shifts,
                          fixed=dict(f.fixed))
        c = chi2(residuals_by_run(data, tables, nil))
        if np.isfinite(c) and c < c_best:
            best, c_best = nil, c
    if best is None:
        return None
    task = Task(None, -1, data.run_ids, (), best.theta, {}, best.ics, max_nfev, warm_shifts=best.shifts,
                fixed=dict(base.fixed))
    new = run_tasks([task], data, tables, map)[0].fit
    return new if new.chi2 < base.chi2 - margin else None


def _affected_runs(data: GapData, tables: StaticTables, fit: Any, name: str,
                   r0: Mapping[str, np.ndarray] | None = None, threshold: float = 0.5) -> set[str]:
    """Runs on which effect ``name`` at its typical magnitude moves the model's output by
    more than ``threshold`` noise floors somewhere (initial conditions held); ``r0``:
    ``fit``'s own residuals, when the caller has them."""
    from ftbsysid.gap.refit import RefitResult
    from ftbsysid.model.effects import Effects

    on = Effects.only(name)
    vals = {f: float(getattr(on, f)) for f in EFFECTS[name].fields}
    alt = RefitResult(name, fit.theta, vals, fit.ics, fit.chi2, fit.n, fit.n_params, np.zeros((0, 0)), True, 0,
                      fit.shifts, fixed={**dict(fit.fixed), **dict(fit.values)})
    r0 = residuals_by_run(data, tables, fit) if r0 is None else r0
    r1 = residuals_by_run(data, tables, alt)
    return {k for k in r0 if np.nanmax(np.abs(r0[k] - r1[k])) > threshold}


def _closed(data: GapData, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray],
            colour: float = 1.0, z: float = 2.0, alpha: float = 1e-3) -> float:
    """Fraction of the held-out gap above noise closed, over the channels where the
    candidate lowers the held-out chi-square demonstrably.

    A channel counts when its gain ``sb - sa`` exceeds ``z`` standard deviations of a
    paired difference on the same samples (``2 sqrt(colour sum (b - a)^2)``, as for the
    ties): a channel the candidate does not demonstrably change would add only its floor
    error to the gap (the floor of some 3600 coloured samples is uncertain by some 100
    chi-square units, of the order of a small effect's whole gap). On a channel that
    counts, the gap is the gain plus what is left above the floor, ``sa - n``, when that
    is significant at ``alpha`` (one-sided, the level of the findings): beyond
    ``norm.isf(alpha)`` standard deviations of the chi-square that a model without
    error would leave there (:func:`ftbsysid.gap.data.chi2_noise_sd`: the noise's own
    scatter and its floor's error). What is left within them, or below the floor, is
    not a gap the data can show, and counts as closed (seen: a 4 ms sensor lag whose
    held-out gamma residual went from 1.050 to 1.045 noise units, the null campaign of
    the same seed at 1.046, its in-motion noise against the truth at 1.049: the floor
    9 % low in chi-square, 2.2 of its standard errors; the lag's gain a tenth of that
    excess, and a fraction over the whole excess read 27 %).
    """
    from scipy import stats

    z_left = float(stats.norm.isf(alpha))
    gain = gap = 0.0
    for run_ids in ([d.run_id for d in data.free], [s.run_id for s in data.step]):
        ids = [r for r in run_ids if r in before and r in after]
        if not ids:
            continue
        for c in range(before[ids[0]].shape[1]):
            b = [before[r][:, c] for r in ids]
            a = [after[r][:, c] for r in ids]
            sb = float(sum(np.sum(x ** 2) for x in b))
            sa = float(sum(np.sum(x ** 2) for x in a))
            d2 = float(sum(np.sum((x - y) ** 2) for x, y in zip(b, a)))
            n = sum(x.size for x in b)
            g = sb - sa
            if g > 0 and g > z * 2.0 * math.sqrt(max(colour, 1.0) * d2):
                left = sa - n
                if left <= z_left * chi2_noise_sd(data.floor_error, ids, [x.size for x in b], c):
                    left = 0.0
                gain += g
                gap += g + max(left, 0.0)
    return float(min(gain / gap, 1.0)) if gap > 0 else 0.0


def _region_shrink(data: GapData, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray],
                   f: Finding) -> float | None:
    """Fraction of the excess mean square of region ``f`` (held out) that is closed."""
    if f.kind == "frequency":
        return None
    ss_b, ss_a, n = _region_sums(data, before, after, f)
    if n == 0 or ss_b <= n:
        return None
    return float((ss_b - ss_a) / (ss_b - n))


def _effect_region(data: GapData, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray],
                   findings: Sequence[Finding]) -> Finding | None:
    """The region (time or state) where ``after`` improves most on ``before``, by the
    significance of the drop of the held-out sum of squares, ``(ss_b - ss_a) / sqrt(n)``."""
    best, best_z = None, 0.0
    for f in findings:
        if f.kind == "frequency":
            continue
        ss_b, ss_a, n = _region_sums(data, before, after, f)
        z = (ss_b - ss_a) / np.sqrt(n) if n else 0.0
        if z > best_z:
            best, best_z = f, z
    return best


def _region_sums(data: GapData, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray],
                 f: Finding) -> tuple[float, float, int]:
    """Held-out sums of squares before and after, and the samples, in region ``f``."""
    from ftbsysid.gap.data import FREE_CHANNELS, STEP_CHANNELS

    ss_b = ss_a = 0.0
    n = 0
    for runs, chans, regs in ((data.free, FREE_CHANNELS, _free_regions), (data.step, STEP_CHANNELS, _step_regions)):
        if f.channel not in chans:
            continue
        c = chans.index(f.channel)
        for d in runs:
            if d.run_id not in before or d.run_id not in after:
                continue
            m = next((m for (kind, key, _l), m in regs(d).items() if key == f.key), None)
            if m is None:
                continue
            m = np.asarray(m, bool)
            ss_b += float(np.sum(before[d.run_id][m, c] ** 2))
            ss_a += float(np.sum(after[d.run_id][m, c] ** 2))
            n += int(m.sum())
    return ss_b, ss_a, n


def _resolve_base(campaign: Any, base: Any, tables: Any, say: Callable[[str], None]):
    """(ModelParams, StaticTables, initial conditions) of the base model."""
    from ftbsysid.fits.free import FreeFitResult, base_params_from_run

    ics: dict[str, Any] = {}
    shifts: dict[str, float] = {}
    runs = list(getattr(campaign, "free", ())) or list(getattr(campaign, "step", ()))
    rig = base_params_from_run(runs[0]) if runs else ModelParams()
    if base is None:
        from ftbsysid.fits.pipeline import identify

        say("identifying the base model")
        ident = identify(campaign)
        base = ident
    if hasattr(base, "free") and hasattr(base, "static"):  # Identification
        ident = base
        if ident.free is not None:
            base = ident.free
        else:
            tables = tables if tables is not None else ident.static
            base = rig.replace(**{k: ident.step.value(k) for k in ("tau_l", "tau_n")}) if ident.step else rig
    if isinstance(base, FreeFitResult):
        params = base.params
        tables = tables if tables is not None else (base.tables if base.tables is not None else None)
        ics = {k: np.asarray(v, float) for k, v in base.initial_conditions.items()}
        for r in (getattr(base.result, "extra", None) or {}).get("per_run", []):
            if isinstance(r, Mapping) and r.get("clock_offset_s") is not None and "run_id" in r:
                shifts[str(r["run_id"])] = float(r["clock_offset_s"])
    elif isinstance(base, ModelParams):
        params = base
    elif isinstance(base, Mapping):
        src = base.get("parameters", base)
        vals = {}
        for k, v in src.items():
            if k in PACKED_NAMES:
                vals[k] = float(v["value"] if isinstance(v, Mapping) else v)
        params = rig.replace(**vals)
    else:
        raise TypeError(f"cannot use {type(base).__name__} as the base model")
    if tables is None:
        from ftbsysid.fits.static import build_static_database

        say("static database")
        tables = build_static_database(campaign)
    tables = tables.tables if hasattr(tables, "tables") and not isinstance(tables, StaticTables) else tables
    return params, tables, ics, shifts


def _augmented_doc(fit: Any, score: CandidateScore, colour: float, also: CandidateScore | None = None) -> dict[str, Any]:
    """The winner's model as a fit document (schema ftbsysid.fit/1); ``fit`` and
    ``score`` of the second round's effect with ``also`` the first round's winner (held
    in that fit)."""
    from ftbsysid.fits.result import Estimate, FitInfo, FitResult

    params = {n: Estimate(value=float(fit.theta[PACKED_NAMES.index(n)]), unit=UNITS.get(n, ""))
              for n in ("C_pd", "C_gd", "C_pdd", "D_pd", "D_gd", "D_gdd", "tau_phi", "tau_gamma", "tau_l", "tau_n")}
    for sc in ([also] if also is not None else []) + [score]:
        for n, e in sc.parameters.items():
            params[n] = Estimate(value=e["value"], stderr=e["stderr"], unit=_EFFECT_UNITS.get(n, ""),
                                 fixed=bool(e.get("fixed", False)),
                                 note=f"effect {sc.name}" + (" (first round, held in the second)" if sc is also else "")
                                 + (" (held at 0: no run reaches where it acts)" if e.get("fixed") else ""))
    names = ([also.name] if also is not None else []) + [score.name]
    res = FitResult(kind="gap_augmented", parameters=params,
                    fit=FitInfo(cost=float(fit.chi2) / 2, iterations=int(fit.nfev), converged=bool(fit.converged),
                                status="ok" if fit.converged else "not converged", n_data=int(fit.n)),
                    extra={"effect": "+".join(names), "effects": fit.effects().to_dict(), "noise_colour": colour})
    return res.to_dict()


def _figures(res: GapResult) -> dict[str, bytes]:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out: dict[str, bytes] = {}
    if not res.curves:
        return out
    data: GapData = res.curves["data"]
    before, after = res.curves["before"], res.curves["after"]
    ids = [r for r in data.run_ids if r in before and r in after]
    fig, axes = plt.subplots(len(ids), 2, figsize=(9, 1.8 * max(1, len(ids))), squeeze=False)
    for i, rid in enumerate(ids):
        for c in range(2):
            ax = axes[i, c]
            ax.plot(before[rid][:, c], lw=0.6, label="base")
            ax.plot(after[rid][:, c], lw=0.6, label=res.verdict["effect"])
            ax.set_ylabel(f"{rid} [noise]", fontsize=7)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("held-out residuals before and after (units of the noise floor)", fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    out["heldout_residuals"] = buf.getvalue()
    return out
