"""Which unmodelled effect causes the gap: augmented refits, scored on withheld runs.

Each candidate is the base model plus one effect of the registry
(:data:`ftbsysid.model.effects.EFFECTS`, stable names), its magnitude fields fitted
jointly with the dynamic parameters and the initial conditions. The work is a list of
independent tasks, ``(candidate, fold)``, run by an executor (an
:class:`ftbsysid.parallel.Executor`, or any object with an ordered ``map``; serially
by default):

1. full fits: the base model and every testable candidate on all runs (warm-started
   from the base refit at the screen's Gauss-Newton step of the effect and its mirror
   when the effect's sign is free (:func:`ftbsysid.gap.starts.projection_starts`), at
   a small and at a typical magnitude; and from the base model as given, at the best
   point of a coarse scan of the magnitude; the lowest cost kept, and which start it
   came from, ``start``);
2. fold fits: the same on the training runs of each fold (warm-started from the full
   fit of that candidate), then on every withheld run only its initial conditions are
   fitted with the model held, and its residual is kept. The folds are by run,
   stratified by blowing level (:func:`folds`); a candidate whose full fit found nothing
   better than the base is the base, and gets the base's held-out residuals.

Scores (all in units of the noise floor, so the cost is a chi-square):

* held-out chi-square summed over the folds, and its gain over the base model's;
* AIC and BIC differences of the full fits (Gaussian likelihood, ``-2 log L = chi2``);
* likelihood-ratio test against the base: ``LR = (chi2_base - chi2_cand) / c`` with ``c``
  the variance inflation of the noise records (coloured noise makes raw chi-square
  differences too large). Where the effect's magnitude sits on a boundary of its
  range in the base model (Coulomb torques, tubing stiffness, delays, lags: >= 0), the
  null distribution is the 50:50 mixture of chi2(0) and chi2(1) (Self and Liang 1987),
  so ``p = 0.5 sf_chi2(LR, 1)``; signed magnitudes use ``chi2(k)``; the second-order
  blowing response contains the base only as ``wn -> infinity`` (not nested in the
  regular sense): its ``chi2(1)`` p-value is approximate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np
from scipy import stats

from ftbsysid.gap.data import GapData
from ftbsysid.gap.problem import effect_fields
from ftbsysid.gap.refit import RefitResult, refit, residuals_by_run
from ftbsysid.gap.starts import scan_start, unfitted_fields
from ftbsysid.model import StaticTables
from ftbsysid.model.effects import EFFECTS, Effects

DEG = math.pi / 180.0

#: Effects whose magnitudes are one-sided (>= 0): LR null is the 50:50 chi-square mixture.
BOUNDARY_EFFECTS = frozenset({"coulomb_friction_roll", "coulomb_friction_gamma", "tubing_stiffness_roll",
                              "cancellation_delay", "blowing_dead_time", "sensor_lag"})


def testability(name: str, data: GapData, tables: StaticTables) -> str | None:
    """Why the campaign cannot test effect ``name`` (None if it can)."""
    free = data.free
    has_steps = bool(data.step)
    cmu_changes = any(np.ptp(d.cmu) > 1e-6 for d in free)
    free_blowing = any(np.any(np.abs(d.cmu) > 1e-6) for d in free)
    phis = np.concatenate([d.eq.get("phi", d.y[:, 0]) for d in free]) if free else np.zeros(0)
    needs_free = {"coulomb_friction_roll", "coulomb_friction_gamma", "tubing_stiffness_roll",
                  "cancellation_inertia", "cancellation_gravity", "cancellation_delay", "sensor_lag",
                  "aero_hysteresis", "static_extrapolation", "blowing_dependent_damping", "accel_scale"}
    if name in needs_free and not free:
        return "no free runs: the effect acts on the free motion only"
    if name == "tubing_stiffness_roll":
        phi_t = Effects().tubing_phi_t
        frac = float(np.mean(np.abs(phis) > phi_t + 1.0 * DEG))
        if frac < 0.02:
            return (f"no free run goes beyond |phi| = {math.degrees(phi_t):.0f} deg, where the tubing moment "
                    f"acts (largest |phi| {math.degrees(np.max(np.abs(phis))) if phis.size else 0:.1f} deg)")
    if name == "static_extrapolation":
        if len(unfitted_fields(name, data, tables)) == len(EFFECTS[name].magnitude_fields):
            return ("no free run leaves the static table's range "
                    f"(phi {math.degrees(tables.phi[0]):.0f}..{math.degrees(tables.phi[-1]):.0f} deg, "
                    f"gamma {math.degrees(tables.gamma[0]):.0f}..{math.degrees(tables.gamma[-1]):.0f} deg)")
    if name == "blowing_dependent_damping" and not free_blowing:
        return "no free run with blowing on: damping that depends on C_mu cannot show"
    if name in ("blowing_dead_time", "blowing_second_order") and not (has_steps or cmu_changes):
        return "no step runs and no free run with a change of blowing: the blowing transient is never seen"
    return None


@dataclass(frozen=True)
class Task:
    """One independent unit of work: fit ``effect`` (None: the base) on ``train``, then
    evaluate it on ``test`` (initial conditions refitted there, model held)."""

    effect: str | None
    fold: int  # -1: the full fit
    train: tuple[str, ...]
    test: tuple[str, ...]
    warm_theta: np.ndarray
    warm_values: Mapping[str, float]
    warm_ics: Mapping[str, np.ndarray]
    max_nfev: int
    floor: RefitResult | None = None  # the base fit on the same runs (full fits only)
    starts: tuple[Mapping[str, float], ...] = ()  # several starting values of the effect (lowest wins)
    # starts tried before ``starts``, each (label, values): the screen's Gauss-Newton step
    # (starts.projection_starts); plain warm starts, like the first of ``starts``
    projected: tuple[tuple[str, Mapping[str, float]], ...] = ()
    horizons: tuple[float, ...] = (1.0,)
    warm_shifts: Mapping[str, float] = field(default_factory=dict)  # run_id -> clock offset [s]
    scan: bool = False  # one more start: the best point of a coarse scan (refit.scan_start)
    given_theta: np.ndarray | None = None  # the base model as given (not refitted): where the scanned start begins
    fixed: Mapping[str, float] = field(default_factory=dict)  # other effects' fields held (second round)
    anchor: Mapping[str, tuple[float, float]] = field(default_factory=dict)  # prior of the fold refit (refit's anchor)
    only: int | None = None  # one start of a full fit (its index, the scan's last): a part of split_starts


def _starts(task: Task) -> list[tuple[np.ndarray, Mapping[str, float], str]]:
    """The (theta, effect values, label) starts of ``task`` before the scan's: the
    projected ones, then ``starts`` (or the warm values)."""
    n = len(task.starts)
    labels = ("small", "typical") if n == 2 else tuple(f"start_{i}" for i in range(n))
    plain = [(task.warm_theta, st, lab) for st, lab in zip(task.starts, labels)] or \
        [(task.warm_theta, task.warm_values, "warm")]
    return [(task.warm_theta, st, lab) for lab, st in task.projected] + plain


def split_starts(task: Task) -> list[Task]:
    """``task`` as one task per start (the scan's last), to run side by side: the starts
    of a full fit are independent refits, and :func:`merge_starts` keeps the lowest as
    :func:`run_task` does in turn. A task with one start, or one that evaluates
    withheld runs, stays whole."""
    n = len(_starts(task)) + int(task.scan and task.effect is not None)
    if n < 2 or task.test or task.only is not None:
        return [task]
    return [replace(task, only=i) for i in range(n)]


@dataclass(frozen=True)
class TaskResult:
    task: Task
    fit: RefitResult
    heldout: Mapping[str, np.ndarray] = field(default_factory=dict)  # run_id -> normalised residuals


def run_task(task: Task, data: GapData, tables: StaticTables) -> TaskResult:
    """Do one task (pure function of its arguments: safe to ship to a worker); with
    ``task.only`` set, that start's refit alone (its ``fit`` None when the scan finds
    nothing to start from)."""
    train = data.subset(task.train)
    starts = _starts(task)
    if task.scan and task.effect is not None and task.only in (None, len(starts)):
        # one more start, in the basin a coarse scan over the realistic range picks (the
        # model held): a large effect moves the motion so much that a local refit from a
        # small or a typical start can end in a wrong basin. It begins at the base model
        # as given, not at its refit: a base refitted without the effect compensates for
        # it, at times far from any physical value, and from there no path downhill leads
        # to the effect. An extra start, not a replacement: with the initial conditions
        # held at a base far off, the scan's pick can be wrong where the typical start
        # finds the effect.
        given = task.given_theta if task.given_theta is not None else task.warm_theta
        best, _c = scan_start(train, tables, given, task.effect, task.warm_ics, task.warm_shifts, fixed=task.fixed)
        if any(v != 0.0 for v in best.values()):
            starts.append((given, best, "scan"))
    fits = [_start_fit(task, train, tables, i, th0, start, label) for i, (th0, start, label) in enumerate(starts)
            if task.only is None or i == task.only]
    if task.only is not None:
        return TaskResult(task, fits[0] if fits else None)  # type: ignore[arg-type]
    return _finish(task, data, tables, fits)


def _start_fit(task: Task, train: GapData, tables: StaticTables, i: int, th0: np.ndarray,
               start: Mapping[str, float], label: str) -> RefitResult:
    """The refit of ``task``'s start number ``i`` (from ``th0`` and the effect's ``start``),
    named ``label``."""
    # the projected starts and the first of ``starts`` are plain warm starts (a small
    # effect on top of a fitted base); the others go through the horizons (an effect that
    # changes the motion a lot: fit the first part of each run first). Horizons on a
    # plain start would move a base fitted on whole runs off its optimum for nothing.
    hz = task.horizons if (i > len(task.projected) or not task.starts) else (1.0,)
    f = refit(train, tables, th0, task.effect, ics=task.warm_ics, start=start or None,
              max_nfev=task.max_nfev, horizons=hz, shifts=task.warm_shifts, fixed=task.fixed,
              anchor=task.anchor or None)
    return replace(f, start=label)


def _finish(task: Task, data: GapData, tables: StaticTables, fits: Sequence[RefitResult | None]) -> TaskResult:
    """The result of ``task`` from its starts' refits, in order: the lowest cost (the
    first of equal ones), floored at the base, then its withheld runs evaluated."""
    fit = None
    for f in fits:
        if f is not None and (fit is None or f.chi2 < fit.chi2):
            fit = f
    assert fit is not None
    if task.effect is not None and task.floor is not None and fit.chi2 > task.floor.chi2:
        # the augmented model contains the base (magnitudes 0): its optimum cannot be
        # worse; the refit ended in a worse basin, so the best it can do is the base
        off = {f: 0.0 for f in effect_fields(task.effect)}
        fit = RefitResult(task.effect, task.floor.theta, off, task.floor.ics, task.floor.chi2, task.floor.n,
                          task.floor.n_params + len(off), np.full((len(off), len(off)), np.nan), task.floor.converged,
                          fit.nfev, task.floor.shifts, floored=True, fixed=dict(task.fixed), start="base")
    held: dict[str, np.ndarray] = {}
    if task.test:
        test = data.subset(task.test)
        # the withheld runs' initial conditions (and clock offsets) are nuisances refitted
        # with the model held; they start from the full fit's, which saw those runs: from
        # the rough guess of the data a divergent run's output-error fit can end in another
        # basin, and the held-out score would measure that, not the model
        ev = refit(test, tables, fit.theta, task.effect, start=dict(fit.values), fix_globals=True,
                   max_nfev=10, ics=task.warm_ics, shifts=task.warm_shifts, fixed=task.fixed)
        held = residuals_by_run(test, tables, ev)
    return TaskResult(task, fit, held)


def merge_starts(task: Task, parts: Sequence[TaskResult], data: GapData, tables: StaticTables) -> TaskResult:
    """The result of ``task`` from the results of its :func:`split_starts` parts (in
    their order): what :func:`run_task` of the whole task returns."""
    return _finish(task, data, tables, [p.fit for p in parts])


class _Runner:
    """Picklable callable for an executor's ``map``: a task in, its result out."""

    def __init__(self, data: GapData, tables: StaticTables):
        self.data = data
        self.tables = tables

    def __call__(self, task: Task) -> TaskResult:
        return run_task(task, self.data, self.tables)


def folds(data: GapData, n_folds: int, holdout: Sequence[str] | None = None) -> list[tuple[tuple[str, ...], tuple[str, ...]]]:
    """(train, test) run-id pairs: round robin over the free runs and over the step
    runs, so every fold keeps both kinds; or the one split given by ``holdout``."""
    ids = data.run_ids
    if holdout:
        test = tuple(r for r in ids if r in set(holdout))
        return [(tuple(r for r in ids if r not in set(holdout)), test)]
    k = max(2, int(n_folds))
    groups: list[list[str]] = [[] for _ in range(k)]
    # stratified by blowing: dealt round robin after sorting by the run's mean C_mu, so
    # every fold trains on each blowing level. A plan that alternates blowing off and on
    # would otherwise put all blowing runs in one fold, and a model fitted on one
    # condition is scored on extrapolation to the other (and an effect that depends on
    # C_mu is not estimable at all from runs of one constant C_mu)
    order = sorted(range(len(data.free)), key=lambda i: round(float(np.mean(data.free[i].cmu)), 4))
    for j, i in enumerate(order):
        groups[j % k].append(data.free[i].run_id)
    for i, s in enumerate(data.step):
        groups[(i + 1) % k].append(s.run_id)  # offset: a fold is rarely all steps
    out = []
    for g in groups:
        if not g:
            continue
        train = tuple(r for r in ids if r not in g)
        if not any(d.run_id in train for d in data.free) and data.free:
            continue
        out.append((train, tuple(g)))
    return out


def run_tasks(tasks: Sequence[Task], data: GapData, tables: StaticTables, executor: Any = None) -> list[TaskResult]:
    """Do ``tasks`` in order, on ``executor`` (an :class:`ftbsysid.parallel.Executor` or
    any object whose ``map(fn, items)`` returns the results in order; None: serially)."""
    runner = _Runner(data, tables)
    # the starts of a full fit side by side: on several workers a round's wall time is
    # its longest start, not its longest candidate (the same refits, merged in order)
    parts = [split_starts(t) for t in tasks]
    flat = [p for ps in parts for p in ps]
    done = list(executor.map(runner, flat) if executor is not None else map(runner, flat))
    out, at = [], 0
    for t, ps in zip(tasks, parts):
        out.append(done[at] if ps[0] is t else merge_starts(t, done[at:at + len(ps)], data, tables))
        at += len(ps)
    return out


# ---------------------------------------------------------------------------------------
# scoring
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CandidateScore:
    """Scores of one candidate (see module doc); ``rank`` 1 is best."""

    name: str
    parameters: Mapping[str, Mapping[str, float]]
    heldout_chi2: float
    heldout_n: int
    heldout_gain: float  # base held-out chi2 minus this one's [noise units]
    gap_closed: float  # share of the held-out excess above noise removed in gap_closed_channel [-]
    d_aic: float
    d_bic: float
    lr: float
    p_value: float
    p_value_note: str
    region_shrink: float | None
    rms_before: Mapping[str, float]
    rms_after: Mapping[str, float]
    qualifies: bool
    rank: int = 0
    gap_closed_channel: str | None = None  # the channel gap_closed is measured in
    shrink_by_channel: Mapping[str, float | None] = field(default_factory=dict)  # channel -> share removed [-]
    note: str = ""  # why a candidate that passed the tests does not qualify
    screen: Mapping[str, Any] | None = None  # the screen's prediction (ftbsysid.gap.screen.Screen.to_dict)
    start: str = ""  # which start of the full fit won (ftbsysid.gap.starts.START_LABELS)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "rank": self.rank, "parameters": dict(self.parameters),
            "heldout_chi2": self.heldout_chi2, "heldout_n": self.heldout_n, "heldout_gain": self.heldout_gain,
            "gap_closed": self.gap_closed, "d_aic": self.d_aic, "d_bic": self.d_bic,
            "lr": self.lr, "p_value": self.p_value, "p_value_note": self.p_value_note,
            "shrink_in_region": self.region_shrink, "rms_before": dict(self.rms_before),
            "rms_after": dict(self.rms_after), "explains": self.qualifies,
            "gap_closed_channel": self.gap_closed_channel, "shrink_by_channel": dict(self.shrink_by_channel),
            "note": self.note, "screen": self.screen, "start": self.start,
        }


def channel_rms(data: GapData, res: Mapping[str, np.ndarray]) -> dict[str, float]:
    """rms of normalised residuals per channel over the runs in ``res`` (1 = noise)."""
    from ftbsysid.gap.data import FREE_CHANNELS, STEP_CHANNELS

    out = {}
    for runs, chans in ((data.free, FREE_CHANNELS), (data.step, STEP_CHANNELS)):
        rs = [res[d.run_id] for d in runs if d.run_id in res]
        if rs:
            a = np.concatenate(rs)
            for c, ch in enumerate(chans):
                out[ch] = float(np.sqrt(np.mean(a[:, c] ** 2)))
    return out


def p_value(name: str, lr: float, k: int) -> tuple[float, str]:
    lr = max(lr, 0.0)
    if name in BOUNDARY_EFFECTS and k == 1:
        return float(0.5 * stats.chi2.sf(lr, 1)) if lr > 0 else 1.0, "LR, 50:50 mixture chi2(0)/chi2(1) (boundary)"
    if name == "blowing_second_order":
        return float(stats.chi2.sf(lr, 1)), "LR, chi2(1), approximate (base is the limit wn -> infinity)"
    return float(stats.chi2.sf(lr, k)), f"LR, chi2({k})"


def param_estimates(fit: RefitResult, colour: float) -> dict[str, dict[str, float]]:
    """Fitted effect fields with +-sigma (white bound times sqrt of the colour inflation);
    a field held at 0 because no run informs it (``fit.unfitted``) has ``"fixed": True``
    and no sigma."""
    out = {}
    for i, f in enumerate(effect_fields(fit.effect)):
        if f in fit.unfitted:
            out[f] = {"value": float(fit.values[f]), "stderr": None, "fixed": True}
            continue
        var = float(fit.cov_effect[i, i]) if fit.cov_effect.size else float("nan")
        out[f] = {"value": float(fit.values[f]), "stderr": math.sqrt(max(var, 0.0) * colour) if var == var else None}
    return out


