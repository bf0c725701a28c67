"""Choosing runs: a greedy selection within a tunnel-time budget, then one exchange pass.

The objective is a function of the predicted sigma of the dynamic parameters (and of
the blowing lags when step runs are candidates): with relative targets, the worst
ratio of predicted to targeted relative sigma (with the mean log ratio as tie-break,
so that the other parameters still count); without, the D-optimal log-determinant of
the covariance. Each step adds the candidate with the largest gain per minute.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ftbsysid.design.basis import LAGS, DesignState, lag_step
from ftbsysid.design.candidates import CandidateSet, FreeRelease, Hold, StepRun
from ftbsysid.design.information import BadDesignInput, Information, RunInfo, hold_columns

#: Weight of the mean log ratio beside the worst ratio in the target objective.
TIE_BREAK = 0.1


@dataclass(frozen=True)
class Objective:
    """How good a predicted set of sigmas is (lower is better).

    Attributes
    ----------
    targets : dict
        Parameter -> targeted relative sigma [-] (empty: D-optimal).
    values : dict
        The estimate per parameter [SI] (relative sigma = sigma / |value|).
    """

    targets: Mapping[str, float]
    values: Mapping[str, float]

    def __call__(self, sig: Mapping[str, float], logdet: float) -> float:
        if not self.targets:
            lags = sum(2.0 * math.log(max(sig[n], 1e-300)) for n in LAGS if n in sig)
            return logdet + lags
        ratios = np.array([sig[n] / max(abs(self.values.get(n, 0.0)), 1e-300) / t for n, t in self.targets.items()])
        return float(math.log(max(ratios.max(), 1e-300)) + TIE_BREAK * np.mean(np.log(np.maximum(ratios, 1e-300))))


@dataclass(frozen=True)
class Choice:
    """One chosen run and why.

    Attributes
    ----------
    candidate : Hold, FreeRelease or StepRun
    cost_min : float
    why : str
    """

    candidate: Any
    cost_min: float
    why: str


@dataclass
class _Current:
    """The design being built: the information and the lags' step signal so far."""

    info: Information
    lag_extra: dict[str, float] = field(default_factory=lambda: {n: 0.0 for n in LAGS})


def predicted(state: DesignState, cur: _Current, Cg: np.ndarray | None = None) -> tuple[dict[str, float], float]:
    """Predicted sigma per parameter (lags included) and the log-determinant of theta's
    scaled covariance (coloured); ``Cg``: theta's white covariance block if known."""
    ng = cur.info.ng
    if Cg is None:
        Cg = cur.info.covariance()[:ng, :ng]
    infl = cur.info.inflation
    sig = infl * np.sqrt(np.clip(np.diag(Cg), 0.0, None))
    out = {n: float(s) for n, s in zip(state.setting.names, sig)}
    if state.steps is not None:
        out.update(state.steps.after(cur.lag_extra))
    sc = _scale(state)
    sign, logdet = np.linalg.slogdet(Cg * np.outer(infl / sc, infl / sc))
    return out, float(logdet if sign > 0 else np.inf)


def _with_hold_block(C: np.ndarray, U: np.ndarray, ng: int) -> np.ndarray:
    """Theta's block of the covariance after adding a hold's rank-two information
    (Woodbury: no inverse of the whole information per candidate)."""
    CU = C @ U
    S = np.eye(U.shape[1]) + U.T @ CU
    return C[:ng, :ng] - CU[:ng] @ np.linalg.solve(S, CU[:ng].T)


def _scale(state: DesignState) -> np.ndarray:
    return np.array([max(abs(state.values.get(n, 1.0)), 1e-12) for n in state.setting.names])


def state_hold_columns(state: DesignState, h: Hold) -> Any:
    """A hold's whitened columns (:func:`hold_columns`), computed once per hold."""
    held = _COLUMNS.get(id(state))
    if held is None or held[0] is not state:  # a new state may reuse a dead one's id
        held = _COLUMNS[id(state)] = (state, {})
    cache = held[1]
    if h not in cache:
        cache[h] = hold_columns(state.setting, math.radians(h.phi_deg), math.radians(h.gamma_deg), h.cmu,
                                state.hold_noise(h.seconds))
    return cache[h]


#: Hold columns per design state (keyed by its id while the state lives: ``greedy`` clears it).
_COLUMNS: dict[int, tuple[DesignState, dict[Hold, Any]]] = {}


def _apply(state: DesignState, cur: _Current, cand: Any, free_infos: Mapping[Any, RunInfo]) -> _Current:
    """The design with ``cand`` added."""
    if isinstance(cand, Hold):
        return _Current(cur.info.with_hold(state_hold_columns(state, cand)), cur.lag_extra)
    if isinstance(cand, FreeRelease):
        return _Current(cur.info.with_run(free_infos[cand]), cur.lag_extra)
    if isinstance(cand, StepRun):
        dm = lag_step(state.setting.tables, math.radians(cand.phi_deg), math.radians(cand.gamma_deg),
                      cand.cmu_from, cand.cmu_to)
        extra = {n: cur.lag_extra[n] + dm[i] ** 2 for n, i in LAGS.items()}
        return _Current(cur.info, extra)
    raise TypeError(f"not a candidate: {cand!r}")


def _why(before: Mapping[str, float], after: Mapping[str, float], cand: Any) -> str:
    """Which parameter the run serves and by how much."""
    gains = sorted(((1.0 - after[n] / before[n], n) for n in before if before[n] > 0), reverse=True)
    (g1, n1), rest = gains[0], gains[1:3]
    more = ", ".join(f"{n} -{100 * g:.0f} %" for g, n in rest if g >= 0.005)
    return f"{cand.label()}: serves {n1} (sigma -{100 * g1:.1f} %{'; ' + more if more else ''})"


def greedy(state: DesignState, cands: CandidateSet, free_infos: Mapping[Any, RunInfo], budget_min: float,
           objective: Objective, exchange: bool = True,
           score: Callable[[Any, _Current], float] | None = None) -> tuple[list[Choice], _Current]:
    """Greedy selection within ``budget_min``, then one exchange pass.

    Parameters
    ----------
    state : DesignState
    cands : CandidateSet
    free_infos : mapping
        FreeRelease -> its RunInfo (simulated at the estimate).
    budget_min : float
        Tunnel time [min].
    objective : Objective
    exchange : bool
        After the greedy pass, try once to swap each chosen run for an unchosen one of
        no greater cost that lowers the objective.
    score : callable, optional
        ``score(candidate, current)``: a value to maximise instead (discrimination);
        the gain per minute is then this value per minute.

    Returns
    -------
    choices : list of Choice
    current : the information with them
    """
    if budget_min < cands.cheapest_min:
        raise BadDesignInput(f"--budget-min: {budget_min:g} min cannot buy one run (the cheapest costs "
                             f"{cands.cheapest_min:.2f} min)")
    pool = [c for c in cands.all if not isinstance(c, FreeRelease) or c in free_infos]
    cur = _Current(state.info)
    left = budget_min
    chosen: list[Choice] = []

    def value(c: Any, cu: _Current, C: np.ndarray | None = None) -> float:
        if score is not None:
            return -score(c, cu)
        if isinstance(c, Hold) and C is not None:
            return objective(*predicted(state, cu, _with_hold_block(C, state_hold_columns(state, c), cu.info.ng)))
        return objective(*predicted(state, _apply(state, cu, c, free_infos) if c is not None else cu))

    _COLUMNS.pop(id(state), None)
    f_now = value(None, cur) if score is None else 0.0
    while True:
        best = None
        C = cur.info.covariance() if score is None else None
        for c in pool:
            if c.cost_min > left + 1e-9:
                continue
            gain = (f_now - value(c, cur, C)) / c.cost_min
            if best is None or gain > best[0]:
                best = (gain, c)
        if best is None or best[0] <= 1e-12:
            break
        c = best[1]
        before = predicted(state, cur)[0]
        cur = _apply(state, cur, c, free_infos)
        chosen.append(Choice(c, c.cost_min, _why(before, predicted(state, cur)[0], c)))
        left -= c.cost_min
        f_now = value(None, cur) if score is None else 0.0
        pool = [p for p in pool if p is not c]  # each candidate once: a repeat is a longer hold or a new release
    if exchange and score is None and chosen:
        chosen, cur = _exchange(state, cands, free_infos, chosen, budget_min, objective, pool)
    _COLUMNS.pop(id(state), None)
    return chosen, cur


def rebuild(state: DesignState, runs: Sequence[Any], free_infos: Mapping[Any, RunInfo]) -> _Current:
    """The information with ``runs`` added to the campaign's."""
    cur = _Current(state.info)
    for c in runs:
        cur = _apply(state, cur, c, free_infos)
    return cur


def _exchange(state: DesignState, cands: CandidateSet, free_infos: Mapping[Any, RunInfo], chosen: list[Choice],
              budget_min: float, objective: Objective, pool: Sequence[Any]) -> tuple[list[Choice], _Current]:
    """One pass: swap each chosen free run for an unchosen free run if that is better."""
    runs = [ch.candidate for ch in chosen]
    cur = rebuild(state, runs, free_infos)
    f_best = objective(*predicted(state, cur))
    frees = [c for c in pool if isinstance(c, FreeRelease)]
    for i, c in enumerate(list(runs)):
        if not isinstance(c, FreeRelease):
            continue
        for alt in frees:
            if alt in runs:
                continue
            trial = runs[:i] + [alt] + runs[i + 1:]
            tc = rebuild(state, trial, free_infos)
            f = objective(*predicted(state, tc))
            if f < f_best - 1e-9:
                runs, cur, f_best = trial, tc, f
    if runs == [ch.candidate for ch in chosen]:
        return chosen, cur
    out: list[Choice] = []
    acc = _Current(state.info)
    for c in runs:
        before = predicted(state, acc)[0]
        acc = _apply(state, acc, c, free_infos)
        out.append(Choice(c, c.cost_min, _why(before, predicted(state, acc)[0], c)))
    return out, acc


def parse_targets(text: str | None, names: Sequence[str]) -> dict[str, float]:
    """``NAME=REL,...`` -> {name: relative sigma}; an unknown name, a malformed entry or a
    target that is not a positive number raises BadDesignInput naming ``--target``."""
    if not text:
        return {}
    out: dict[str, float] = {}
    for part in text.split(","):
        if "=" not in part:
            raise BadDesignInput(f"--target: {part.strip()!r}: expected NAME=REL (e.g. D_pd=0.3)")
        n, v = (s.strip() for s in part.split("=", 1))
        if n not in names:
            raise BadDesignInput(f"--target: unknown parameter {n!r} (expected one of {', '.join(names)})")
        try:
            r = float(v)
        except ValueError:
            raise BadDesignInput(f"--target: {n}={v!r}: the relative sigma must be a number") from None
        if not (math.isfinite(r) and r > 0):
            raise BadDesignInput(f"--target: {n}={v}: the relative sigma must be > 0")
        out[n] = r
    return out
