"""The verdict of a diagnosis from its first round: a named effect (with its ties and the
region it acts in), ``"unexplained"`` or ``"none"``.

The rules are the module doc's of :mod:`ftbsysid.gap.diagnose`; each function here is
one branch, and returns the verdict and the shrink figures of the document.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.gap.candidates import CandidateScore
from ftbsysid.gap.data import GapData
from ftbsysid.gap.residuals import Finding
from ftbsysid.gap.rounds import Round
from ftbsysid.gap.scoring import effect_region, gap_closed, region_shrink

__all__ = ["candidates_that_explain", "none_verdict", "paired_sd", "ties", "unexplained_verdict",
           "winner_verdict"]


def candidates_that_explain(settings: Any, scores: Sequence[CandidateScore], sig: Sequence[Finding],
                            colour: float) -> tuple[list[CandidateScore], CandidateScore | None]:
    """The candidates that may be named, best first, and (when none may) the best that
    qualifies anyway, to be mentioned.

    An effect is named only where there is a gap to explain: a region above the noise,
    or, where the misfit is spread too thinly for any region to stand out (a dead time
    the refitted lags mostly absorb), a candidate whose own evidence is a gap above
    noise by itself: LR p below ``alpha**2`` and a held-out gain of ``strong_gain``
    noise-colour units. A candidate that only lowers a sub-noise excess (a noise floor a
    few per cent off, a clock misalignment) is not claimed."""
    s = settings
    strong = [c for c in scores if c.qualifies and c.p_value < s.alpha ** 2
              and c.heldout_gain > s.strong_gain * colour]
    winners = [c for c in scores if c.qualifies] if sig else strong
    unclaimed = next((c for c in scores if c.qualifies), None) if not winners else None
    return winners, unclaimed


def paired_sd(rnd: Round, a: str, b: str, colour: float) -> float:
    """Standard deviation of the difference of the held-out chi-squares of candidates
    ``a`` and ``b`` on the same data: ``r_a^2 - r_b^2 = (r_a - r_b)(r_a + r_b)``, with
    ``r`` about unit noise, is about ``2 sqrt(colour sum (r_a - r_b)^2)``."""
    base_ho = rnd.held.get(None, {})
    d2 = 0.0
    for r in set(rnd.affected[a]) | set(rnd.affected[b]):
        ra = rnd.held[a][r] if r in rnd.affected[a] else base_ho[r]
        rb = rnd.held[b][r] if r in rnd.affected[b] else base_ho[r]
        d2 += float(np.sum((ra - rb) ** 2))
    return 2.0 * math.sqrt(d2 * colour)


def ties(settings: Any, rnd: Round, winners: Sequence[CandidateScore], colour: float) -> list[str]:
    """The runners-up that tie with the winner ``winners[0]``: their held-out chi-square
    is within what noise alone moves a chi-square difference by (``tie_z`` paired
    standard deviations) or within ``tie_tolerance`` of the gap the winner leaves."""
    w = winners[0]
    gap_w, _n_w = rnd.aff_gap[w.name]
    left = max(gap_w - w.heldout_gain, 0.0)  # the gap the winner leaves where it acts
    return [c.name for c in winners[1:]
            if w.heldout_gain - c.heldout_gain <= max(settings.tie_z * paired_sd(rnd, w.name, c.name, colour),
                                                      settings.tie_tolerance * left)]


def winner_verdict(data: GapData, rnd: Round, w: CandidateScore, tied: Sequence[str], top: Finding | None,
                   findings: Sequence[Finding]) -> tuple[dict[str, Any], Finding | None, float | None]:
    """The verdict naming ``w``, the region it is localised in and the shrink there.

    With a significant region (``top``) that is the region; without one, the region of
    the winner's gap-closed channel where its held-out residual shrinks most (the most
    significant drop), so that the gap closed and the region are of one channel."""
    region, reg_shrink = top, w.region_shrink
    closed, channel = w.gap_closed, w.gap_closed_channel
    base_ho, w_ho = rnd.held.get(None, {}), rnd.held.get(w.name, {})
    if top is None:
        own = [f for f in findings if f.channel == channel] or list(findings)
        region = effect_region(data, base_ho, w_ho, own)
        reg_shrink = region_shrink(data, base_ho, w_ho, region) if region else None
        if region is not None and region.channel != channel:
            closed, channel = gap_closed(data, base_ho, w_ho, region.channel)
    rb, ra = w.rms_before.get(channel or ""), w.rms_after.get(channel or "")
    rms = f", held-out rms/noise {rb:.2f} -> {ra:.2f}" if rb is not None and ra is not None else ""
    reason = (f"{w.name} removes {100 * closed:.0f} % of the held-out excess above noise in {channel}{rms} "
              f"(held-out chi2 -{w.heldout_gain:.0f} noise units, LR p = {w.p_value:.1e})")
    if tied:
        reason += "; " + ", ".join(tied) + " explain(s) the data about as well: these data cannot tell them apart"
    if top is None and region is not None:
        reason += (" (no region is above the noise on its own: the effect's own evidence names it; "
                   f"it acts most in {region.channel} {region.region})")
    verdict = {"effect": w.name, "ties": list(tied), "reason": reason, "parameters": dict(w.parameters),
               "region": region.to_dict() if region else None, "gap_closed": closed, "gap_closed_channel": channel,
               "localised_by": "finding" if top is not None else "winner's held-out shrink"}
    return verdict, region, reg_shrink


def unexplained_verdict(sig: Sequence[Finding], rms_b: Mapping[str, float]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Verdict and shrink when regions are above the noise and no candidate explains them."""
    verdict = {"effect": "unexplained", "ties": [], "parameters": {},
               "reason": f"{len(sig)} region(s) above the noise (leading: {sig[0].channel} {sig[0].region}, "
                         f"rms/noise {sig[0].ratio:.2f}) and no candidate explains them"}
    shrink = {"rms_before": rms_b, "rms_after": rms_b, "gap_closed": 0.0, "gap_closed_channel": sig[0].channel,
              "region": sig[0].to_dict(), "shrink_in_region": None}
    return verdict, shrink


def none_verdict(unclaimed: CandidateScore | None, rms_b: Mapping[str, float]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Verdict and shrink when no region is above the noise and no candidate has strong
    evidence; a candidate that qualified on a sub-noise excess is mentioned, not named."""
    reason = "no region of any channel is above the noise floor: no gap beyond the noise"
    if unclaimed is not None:
        reason += (f" (the best candidate, {unclaimed.name}, lowers the held-out chi-square by "
                   f"{unclaimed.heldout_gain:.0f} noise units; with no gap above the noise it is not claimed)")
    else:
        reason += " and no candidate explains anything"
    verdict = {"effect": "none", "ties": [], "parameters": {}, "reason": reason}
    shrink = {"rms_before": rms_b, "rms_after": rms_b, "gap_closed": 0.0, "gap_closed_channel": None,
              "region": None, "shrink_in_region": None}
    return verdict, shrink
