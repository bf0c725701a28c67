"""Scores of a candidate against the base on the withheld runs: the runs it can change,
the fraction of the gap above noise it closes, and its shrink in a region.

All residuals are normalised by the noise floor, so sums of squares are chi-squares in
noise units.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
from scipy import stats

from ftbsysid.gap.data import FREE_CHANNELS, STEP_CHANNELS, GapData, chi2_noise_sd
from ftbsysid.gap.refit import RefitResult, residuals_by_run
from ftbsysid.gap.residuals import Finding, free_regions, step_regions
from ftbsysid.model import StaticTables
from ftbsysid.model.effects import EFFECTS, Effects

__all__ = ["affected_runs", "effect_region", "gap_closed", "region_shrink", "region_sums"]


def affected_runs(data: GapData, tables: StaticTables, fit: Any, name: str,
                  r0: Mapping[str, np.ndarray] | None = None, threshold: float = 0.5) -> set[str]:
    """Runs on which effect ``name`` at its typical magnitude moves the model's output by
    more than ``threshold`` noise floors somewhere (initial conditions held); ``r0``:
    ``fit``'s own residuals, when the caller has them."""
    on = Effects.only(name)
    vals = {f: float(getattr(on, f)) for f in EFFECTS[name].fields}
    alt = RefitResult(name, fit.theta, vals, fit.ics, fit.chi2, fit.n, fit.n_params, np.zeros((0, 0)), True, 0,
                      fit.shifts, fixed={**dict(fit.fixed), **dict(fit.values)})
    r0 = residuals_by_run(data, tables, fit) if r0 is None else r0
    r1 = residuals_by_run(data, tables, alt)
    return {k for k in r0 if np.nanmax(np.abs(r0[k] - r1[k])) > threshold}


def gap_closed(data: GapData, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray],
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
    not a gap the data can show, and counts as closed: a floor a few per cent low would
    otherwise read as a gap that no candidate can close.
    """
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


def region_shrink(data: GapData, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray],
                  f: Finding) -> float | None:
    """Fraction of the excess mean square of region ``f`` (held out) that is closed."""
    if f.kind == "frequency":
        return None
    ss_b, ss_a, n = region_sums(data, before, after, f)
    if n == 0 or ss_b <= n:
        return None
    return float((ss_b - ss_a) / (ss_b - n))


def effect_region(data: GapData, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray],
                  findings: Sequence[Finding]) -> Finding | None:
    """The region (time or state) where ``after`` improves most on ``before``, by the
    significance of the drop of the held-out sum of squares, ``(ss_b - ss_a) / sqrt(n)``."""
    best, best_z = None, 0.0
    for f in findings:
        if f.kind == "frequency":
            continue
        ss_b, ss_a, n = region_sums(data, before, after, f)
        z = (ss_b - ss_a) / np.sqrt(n) if n else 0.0
        if z > best_z:
            best, best_z = f, z
    return best


def region_sums(data: GapData, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray],
                f: Finding) -> tuple[float, float, int]:
    """Held-out sums of squares before and after, and the samples, in region ``f``."""
    ss_b = ss_a = 0.0
    n = 0
    for runs, chans, regs in ((data.free, FREE_CHANNELS, free_regions), (data.step, STEP_CHANNELS, step_regions)):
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
