"""Scores of a candidate against the base on the withheld runs: the runs it can change,
the share of the held-out excess above noise it removes per channel and in a region.

All residuals are normalised by the noise floor, so sums of squares are chi-squares in
noise units.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.gap.data import FREE_CHANNELS, STEP_CHANNELS, GapData
from ftbsysid.gap.refit import RefitResult, residuals_by_run
from ftbsysid.gap.residuals import Finding, free_regions, step_regions
from ftbsysid.model import StaticTables
from ftbsysid.model.effects import EFFECTS, Effects

__all__ = ["affected_runs", "channel_shrink", "channel_sums", "effect_region", "excess_shrink", "gap_closed",
           "region_shrink", "region_sums"]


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


def excess_shrink(ss_b: float, ss_a: float, n: int) -> float | None:
    """Share of the excess mean square above the noise floor (``ms - 1``, residuals in
    noise units) that ``after`` removes: ``(ss_b - ss_a) / (ss_b - n)``, at most 1 (below
    the floor is all the data can show); None where the reference has no excess, an
    excess within the sums' rounding (1e-9 of the floor) included, since a share of it
    would be a ratio of rounding errors.

    It is the rms before and after, rms_b^2 - rms_a^2 over rms_b^2 - 1, so that the
    figure a user reads is the one the held-out rms figures give."""
    if n == 0 or ss_b - n <= 1e-9 * n:
        return None
    return float(min((ss_b - ss_a) / (ss_b - n), 1.0))


def channel_sums(data: GapData, before: Mapping[str, np.ndarray],
                 after: Mapping[str, np.ndarray]) -> dict[str, tuple[float, float, int]]:
    """Channel -> held-out sums of squares before and after, and the samples, over the
    runs in both (residuals in noise units)."""
    out: dict[str, tuple[float, float, int]] = {}
    for runs, chans in ((data.free, FREE_CHANNELS), (data.step, STEP_CHANNELS)):
        ids = [d.run_id for d in runs if d.run_id in before and d.run_id in after]
        if not ids:
            continue
        for c, ch in enumerate(chans):
            if before[ids[0]].shape[1] <= c:
                continue
            ss_b = float(sum(np.sum(before[r][:, c] ** 2) for r in ids))
            ss_a = float(sum(np.sum(after[r][:, c] ** 2) for r in ids))
            out[ch] = (ss_b, ss_a, int(sum(before[r].shape[0] for r in ids)))
    return out


def channel_shrink(data: GapData, before: Mapping[str, np.ndarray],
                   after: Mapping[str, np.ndarray]) -> dict[str, float | None]:
    """Channel -> share of its held-out excess above the noise floor removed
    (:func:`excess_shrink`; None where the reference has no excess)."""
    return {ch: excess_shrink(*v) for ch, v in channel_sums(data, before, after).items()}


def gap_closed(data: GapData, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray],
               channel: str | None = None) -> tuple[float, str | None]:
    """The gap closed: the share of the held-out excess above the noise floor that
    ``after`` removes in ``channel`` (the leading finding's; 0 where it has no excess),
    and that channel.

    Without a channel, the one with an excess where ``after`` lowers the held-out sum of
    squares most significantly (``(ss_b - ss_a) / sqrt(n)``): the channel where the
    candidate acts on a gap. The figure is the rms's, so a candidate that leaves the rms
    where it was reports 0 however many tests say it changed something elsewhere."""
    sums = channel_sums(data, before, after)
    if channel is None:
        drops = {ch: (b - a) / math.sqrt(n) for ch, (b, a, n) in sums.items() if n and b > n}
        channel = max(drops, key=drops.get) if drops else None
    if channel is None or channel not in sums:
        return 0.0, channel
    v = excess_shrink(*sums[channel])
    return (0.0 if v is None else v), channel


def region_shrink(data: GapData, before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray],
                  f: Finding) -> float | None:
    """Share of the excess mean square of region ``f`` (held out) above the noise floor
    that is removed (:func:`excess_shrink`)."""
    if f.kind == "frequency":
        return None
    return excess_shrink(*region_sums(data, before, after, f))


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
