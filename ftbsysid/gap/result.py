"""What a gap diagnosis found: :class:`GapResult`, its document and its views."""

from __future__ import annotations

import html
import json
from dataclasses import dataclass, field
from typing import Any, Mapping

from ftbsysid.util import jsonable
from ftbsysid.fits.result import Estimate, FitInfo
from ftbsysid.gap.candidates import CandidateScore
from ftbsysid.gap.refit import EFFECT_UNITS
from ftbsysid.gap.residuals import Finding

__all__ = ["GapResult"]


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
    settings : dict
        The :class:`~ftbsysid.gap.diagnose.GapSettings` the diagnosis ran with.
    curves : dict
        The held-out residuals before and after the winner, and the data, for the
        figures (``ftbsysid.reports.gap_figures``); empty without a winner.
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
        """The JSON-safe document (schema ``ftbsysid.gap/1``)."""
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
            # the reports layer draws the figures from the curves: their names here
            "figures": ["heldout_residuals"] if self.curves else [],
        })

    # -- the result surface of the fits (ResultView's names) ----------------------------
    @property
    def parameters(self) -> dict[str, Estimate]:
        """The named effects' fitted fields (the winner's, then the second round's) [their
        units]; empty when the verdict names no effect."""
        out: dict[str, Estimate] = {}
        for key in ("parameters", "also_parameters"):
            for n, e in (self.verdict.get(key) or {}).items():
                out[n] = Estimate(value=float(e["value"]), stderr=e.get("stderr"), unit=EFFECT_UNITS.get(n, ""),
                                  fixed=bool(e.get("fixed", False)))
        return out

    @property
    def stderr(self) -> dict[str, float | None]:
        """One-sigma uncertainty per named effect field [its unit] (None where not fitted)."""
        return {k: e.stderr for k, e in self.parameters.items()}

    def _fit_info(self) -> FitInfo | None:
        fit = (self.augmented or {}).get("fit")
        if not fit:
            return None
        return FitInfo(n_data=fit.get("n_data"), chisqr=fit.get("chisqr"), nvarys=fit.get("nvarys"))

    @property
    def chisqr(self) -> float | None:
        """The augmented model's chi-square over all runs [noise units]; None without a winner."""
        info = self._fit_info()
        return None if info is None else info.chisqr

    @property
    def nfree(self) -> int | None:
        info = self._fit_info()
        return None if info is None else info.nfree

    @property
    def redchi(self) -> float | None:
        info = self._fit_info()
        return None if info is None else info.redchi

    @property
    def aic(self) -> float | None:
        info = self._fit_info()
        return None if info is None else info.aic

    @property
    def bic(self) -> float | None:
        info = self._fit_info()
        return None if info is None else info.bic

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, ensure_ascii=False, allow_nan=False)

    # -- views: text and HTML from one builder ----------------------------------------
    def summary_blocks(self) -> list[tuple[str, list[str]]]:
        """(heading, lines) of the summary: verdict, findings, candidates, noise floor,
        shrink and hint; the one builder of :meth:`report` and :meth:`_repr_html_`."""
        v = self.verdict
        head = (f"verdict: {v['effect']}" + (f"  (ties with {', '.join(v['ties'])})" if v.get("ties") else "")
                + (f"  and also {v['also']}" if v.get("also") else ""))
        verdict = [f"  {v['reason']}"]
        for n, e in (v.get("parameters") or {}).items():
            s = e.get("stderr")
            verdict.append(f"  {n} = {e['value']:.4g}" + (f" +- {s:.2g}" if s is not None else "")
                           + f" {EFFECT_UNITS.get(n, '')}")
        blocks = [(head, verdict)]
        sig = [f for f in self.findings if f.significant]
        blocks.append((f"findings ({len(sig)} significant):", [
            f"  {'*' if f.significant else ' '} {f.channel:8s} {f.kind:9s} {f.region:34s} rms/noise {f.ratio:5.2f}"
            f"  p {f.p_value:.1e}  runs {', '.join(f.runs[:3])}" for f in (sig or list(self.findings))[:8]]))
        cands = []
        for c in self.candidates:
            pv = ", ".join(f"{k}={e['value']:.3g}" for k, e in c.parameters.items())
            cands.append(f"  {c.rank:2d}. {c.name:26s} gain {c.heldout_gain:9.1f}  closed {100 * c.gap_closed:5.1f} %"
                         f" {c.gap_closed_channel or '':8s}  dAIC {c.d_aic:9.1f}  p {c.p_value:.1e}  {pv}"
                         f"{'  (start ' + c.start + ')' if c.start else ''}"
                         f"{'  <- explains' if c.qualifies else ''}{'  (' + c.note + ')' if c.note else ''}")
        cands += [f"  untestable: {n}: {why}" for n, why in self.untestable.items()]
        blocks.append(("candidates (held-out chi2 gain [noise units], share of the held-out excess above noise "
                       "removed and its channel, dAIC, p):", cands))
        fse = {k: c.get("floor_rms_se") for k, c in self.channels.items() if c.get("floor_rms_se") is not None}
        if fse:
            # a gap of a few per cent is only as real as the floor under it
            known = ", ".join(f"{k} {100 * v:.1f} %" for k, v in fse.items())
            blocks.append((f"noise floor (rms) known to +-: {known}", []))
        if self.shrink:
            blocks.append(("held-out rms/noise before -> after: " + ", ".join(
                f"{k} {b:.2f} -> {self.shrink['rms_after'].get(k, float('nan')):.2f}"
                for k, b in self.shrink.get("rms_before", {}).items()), []))
        if self.sindy:
            blocks.append(("", [f"  hint: {h['equation']}  (R^2 {h['r2']:.2f})" for h in self.sindy.values()]))
        return blocks

    def report(self) -> str:
        """Plain-text summary: verdict, top findings, ranking, untestable effects."""
        lines: list[str] = []
        for head, body in self.summary_blocks():
            lines += ([head] if head else []) + body
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        parts = []
        for head, body in self.summary_blocks():
            items = "".join(f"<li>{html.escape(b.strip())}</li>" for b in body)
            parts.append((f"<b>{html.escape(head)}</b>" if head else "") + (f"<ul>{items}</ul>" if items else "<br>"))
        return "<div>" + "".join(parts) + "</div>"
