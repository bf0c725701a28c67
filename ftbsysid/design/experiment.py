"""``design_experiment``: from a campaign and its fits to a plan of runs to add."""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping

import numpy as np

from ftbsysid.design.basis import LAGS, DesignState, anchored_setting, design_state, fit_document
from ftbsysid.design.candidates import CandidateSet, FreeRelease, generate_candidates
from ftbsysid.design.discriminate import discrimination, effect_arrays, fitted_magnitudes, parse_pair
from ftbsysid.design.information import BadDesignInput, candidate_run, run_information
from ftbsysid.design.plan import Objective, _Current, greedy, parse_targets, predicted
from ftbsysid.design.result import DesignResult
from ftbsysid.util import blas_limited

#: Default step pairs (C_mu from, to) of candidate step runs when the campaign has none.
DEFAULT_STEP_PAIRS = ((0.0, 0.02), (0.0, -0.02))


def _equilibrium(doc: Mapping[str, Any]) -> tuple[float, float]:
    """Median release attitude of the fitted runs [deg] (they are released about equilibrium)."""
    per = doc.get("extra", {}).get("per_run", [])
    if not per:
        return 0.0, 0.0
    return (float(np.degrees(np.median([p["phi0"] for p in per]))),
            float(np.degrees(np.median([p["gamma0"] for p in per]))))


def _step_pairs(camp: Any) -> tuple[tuple[float, float], ...]:
    """The (from, to) blowing of the campaign's step runs [-]."""
    pairs = []
    for r in camp.step:
        c = r.data["cmu_command"].to_numpy(float)
        c = c[np.isfinite(c)]
        if c.size >= 2:
            pairs.append((round(float(np.median(c[:20])), 4), round(float(np.median(c[-20:])), 4)))
    return tuple(dict.fromkeys(pairs)) or DEFAULT_STEP_PAIRS


def candidate_set(camp: Any, db: Any, fit: Any, coarse: bool = False) -> CandidateSet:
    """The candidates for a campaign: holds and releases at the table's blowing levels."""
    doc = fit_document(fit)
    pars = doc.get("parameters", {})
    lim = [math.degrees(float(pars[n]["value"])) if n in pars else d
           for n, d in (("phi_limit", 105.0), ("gamma_limit", 30.0))]
    return generate_candidates(run_levels(camp, db), _equilibrium(doc), lim[0], lim[1], _step_pairs(camp),
                               coarse=coarse)


def run_levels(camp: Any, db: Any) -> tuple[float, ...]:
    """Blowing levels of candidate runs [-]: none, those of the campaign's free runs and
    their opposites, where the table holds surfaces for them (a hold at another level
    informs no mode the free runs feel)."""
    cm = np.asarray(db.tables.cmu, float)
    surf = getattr(db, "surfaces", {}) or {}
    # the table's levels are measured means; a plan sets the nominal value
    have = {round(float(cm[k]), 4) for k in surf if abs(cm[k]) > 0}
    used = set()
    for r in camp.free:
        c = r.data["cmu_command"].to_numpy(float)
        c = c[np.isfinite(c)]
        if c.size and abs(float(np.median(c))) > 1e-6:
            used.add(round(float(np.median(c)), 4))
    want = sorted(used | {-u for u in used})
    return (0.0,) + tuple(min(have, key=lambda h: abs(h - w)) for w in want if have and
                          min(abs(h - w) for h in have) <= max(2.5e-4, 0.05 * abs(w)))


def design_experiment(camp: Any, db: Any, fit: Any, step: Any = None, *, targets: str | None = None,
                      discriminate: str | None = None, budget_min: float = 60.0, gap: Any = None,
                      candidates: CandidateSet | None = None, coarse: bool = False, coloured: bool = True,
                      progress: Callable[[int, int, str], None] | None = None) -> DesignResult:
    """Plan the runs to add to a campaign.

    Parameters
    ----------
    camp : Campaign
    db : StaticDatabase
        The campaign's static database.
    fit : FreeFitResult or mapping
        The free fit (result or ``ftbsysid.fit/1`` document): the current estimate.
    step : StepFitResult or mapping, optional
        The step fit: the blowing lags' sigma, which step runs reduce.
    targets : str, optional
        ``NAME=REL,...`` relative sigma targets; default D-optimal.
    discriminate : str, optional
        ``A,B``: two effect names to tell apart instead.
    budget_min : float
        Tunnel time [min].
    gap : mapping, optional
        A gap document: the fitted magnitudes of the effects.
    candidates : CandidateSet, optional
        Default: :func:`candidate_set`.
    coarse : bool
        A coarser candidate grid (fast designs).
    coloured : bool
        Carry the fit's coloured-residual inflation to the prediction (default); off
        for an estimate that is not a fit of the campaign (:func:`design_state`).
    progress : callable, optional
        ``progress(i, n, label)``.

    Returns
    -------
    DesignResult

    Raises
    ------
    BadDesignInput
        A malformed or unknown target, an unknown effect, a budget that buys no run.
    """
    with blas_limited():  # small dense algebra, many times: threads only contend
        return _design(camp, db, fit, step, targets, discriminate, budget_min, gap, candidates, coarse, coloured,
                       progress)


def _design(camp: Any, db: Any, fit: Any, step: Any, targets: str | None, discriminate: str | None,
            budget_min: float, gap: Any, candidates: CandidateSet | None, coarse: bool, coloured: bool,
            progress: Callable[[int, int, str], None] | None) -> DesignResult:
    """The body of :func:`design_experiment`."""
    if not (math.isfinite(budget_min) and budget_min > 0):
        raise BadDesignInput(f"--budget-min: must be a positive number of minutes, got {budget_min:g}")
    doc = fit_document(fit)
    names0 = [n for n in doc.get("correlation", {}).get("names", [])]
    tgt = parse_targets(targets, names0 + (list(LAGS) if step is not None else []))
    pair = parse_pair(discriminate) if discriminate else ()
    cands = candidates or candidate_set(camp, db, fit, coarse)
    if budget_min < cands.cheapest_min:
        raise BadDesignInput(f"--budget-min: {budget_min:g} min cannot buy one run (the cheapest costs "
                             f"{cands.cheapest_min:.2f} min)")
    tick = progress or (lambda i, n, s: None)
    tick(0, 3, "candidate paths")
    anchored = anchored_setting(camp, db, fit)
    setting0 = anchored[0]
    sims = {c: candidate_run(setting0, f"cand_{i:03d}", math.radians(c.phi_deg), math.radians(c.gamma_deg), c.cmu)
            for i, c in enumerate(cands.releases)}
    tick(1, 3, "information of the campaign")
    state = design_state(camp, db, fit, step, extra_paths=[d for d, _ in sims.values()], coloured=coloured,
                         anchored=anchored)
    tick(2, 3, "information of the candidates")
    rels = list(sims)
    infos = run_information(state.setting, [sims[c][0] for c in rels], np.array([sims[c][1] for c in rels]),
                            np.zeros(len(rels)), sandwich=False)
    free_infos = dict(zip(rels, infos))
    objective = Objective(tgt, {**state.values, **(state.steps.value if state.steps else {})})
    score, separation = None, {}
    if pair:
        arrays = effect_arrays(pair, fitted_magnitudes(gap))
        values = {c: discrimination(state.setting, math.radians(c.phi_deg), math.radians(c.gamma_deg), c.cmu,
                                    arrays) for c in rels}
        score = lambda c, cur: values.get(c, 0.0)  # noqa: E731 - the greedy's value of a run
        cands = CandidateSet((), tuple(rels), ())
    choices, cur = greedy(state, cands, free_infos, budget_min, objective, score=score)
    if pair:
        separation = {"added": float(sum(values.get(c.candidate, 0.0) for c in choices))}
    tick(3, 3, "done")
    return _result(state, cur, choices, budget_min, tgt, pair, separation, [sims[c.candidate] for c in choices
                                                                             if isinstance(c.candidate, FreeRelease)])


def _result(state: DesignState, cur: _Current, choices: list, budget_min: float, tgt: Mapping[str, float],
            pair: tuple, separation: Mapping[str, float], planned: list) -> DesignResult:
    """The result: the sigmas now and after, scaled to the fit's reported ones."""
    now, _ = predicted(state, _Current(state.info))
    after, _ = predicted(state, cur)
    rep = {**state.reported, **(state.steps.sigma if state.steps else {})}
    scale = {n: (rep[n] / now[n] if n in rep and now[n] > 0 else 1.0) for n in now}
    tn = dict(zip(state.setting.names, state.info.table_share()))
    ta = dict(zip(state.setting.names, cur.info.table_share()))
    names = state.setting.names
    return DesignResult(
        choices=tuple(choices), now={n: now[n] * scale[n] for n in now}, after={n: after[n] * scale[n] for n in now},
        table_now={n: tn[n] * scale[n] for n in names}, table_after={n: ta[n] * scale[n] for n in names},
        reported=rep, values={**state.values, **(state.steps.value if state.steps else {})},
        budget_min=budget_min, targets=dict(tgt), discriminate=tuple(pair), separation=dict(separation),
        paths=tuple((r.phi, r.gamma, r.cmu) for r in state.runs),
        planned_paths=tuple((d.y[:, 0], d.y[:, 1], d.cmu0) for d, _ in planned), holds=state.holds,
        predicted_now={n: now[n] for n in now},
        table_sigma=table_sigma_map(state, cur),
    )


def table_sigma_map(state: DesignState, cur: _Current) -> dict[str, Any]:
    """Sigma of the no-blowing table at its nodes, from the modes' covariance now and
    after (NaN where no mode reaches: outside the region the runs visit) [N m]."""
    modes = state.setting.modes
    tb = state.setting.tables
    k0 = int(np.flatnonzero(np.asarray(tb.cmu) == 0.0)[0])
    ng = state.info.ng
    out: dict[str, Any] = {"phi": np.degrees(np.asarray(tb.phi, float)),
                           "gamma": np.degrees(np.asarray(tb.gamma, float))}
    for when, info in (("now", state.info), ("after", cur.info)):
        C = info.covariance()[ng:, ng:]
        out[when] = {}
        for ch in ("M_phi", "M_gamma"):
            D = np.stack([np.asarray(getattr(m, ch), float)[:, :, k0] for m in modes]) if modes else \
                np.zeros((0, len(tb.phi), len(tb.gamma)))
            var = np.einsum("kij,kl,lij->ij", D, C, D) if modes else np.zeros(D.shape[1:])
            reach = np.any(np.abs(D) > 0, axis=0) if modes else np.zeros(D.shape[1:], bool)
            out[when][ch] = np.where(reach, np.sqrt(np.clip(var, 0.0, None)), np.nan)
    return out
