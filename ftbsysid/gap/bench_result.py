"""What a gap bench found: its campaigns (:class:`BenchCase`), their summary and table
(:class:`BenchResult`), and a saved bench read back."""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ftbsysid.util import jsonable, read_json_object

__all__ = ["BenchCase", "BenchError", "BenchResult", "case_key", "code_digest", "read_bench"]


class BenchError(ValueError):
    """Bad bench settings (unknown effect, bad seed count, bad base, unusable --out)."""


@dataclass(frozen=True)
class BenchCase:
    """One bench campaign and what the diagnosis said about it.

    Attributes
    ----------
    injected : tuple of str
        Effects in the truth (empty: the null case).
    values : dict
        Their magnitudes (``Effects`` field -> value) [the fields' units]: drawn within the
        registry's range, or sized to ``visibility``.
    seed : int
    diagnosed : str
        Verdict (an effect name, ``"none"`` or ``"unexplained"``).
    also : str or None
        The second round's effect (``verdict["also"]``), if any.
    ties : tuple of str
    ranks : dict
        Injected effect -> its rank among the candidates (1 best), None if the campaign
        could not test it.
    explains : dict
        Injected effect -> whether its candidate passed the tests that name a winner.
    untestable : tuple of str
        Injected effects the diagnosis called untestable on this campaign.
    top_channel, top_region, top_key : str or None
        The leading significant finding (None: no significant finding).
    localised : bool
        The leading finding is where the injected effect acts (null: no significant
        finding at all).
    gap_closed : dict
        Injected effect -> fraction of the held-out gap above noise its candidate
        closes [-].
    shrink_in_region : dict
        Injected effect -> the same inside the leading finding's region [-] (None where
        not defined).
    rms_before, rms_after : dict
        Held-out rms/noise per channel, base and the injected effect's candidate (first
        injected) [-].
    fitted : dict
        Injected effect -> its fitted fields ``{"value", "stderr"}``.
    seconds : float
        Wall time of the diagnosis [s].
    error : str or None
        Set when the campaign could not be diagnosed (then the verdict is ``"error"``).
    plan : str
        Tag of the plan's additions (:data:`PLAN_REACH`; empty: the bench plan).
    code : str
        Digest of the package's source that diagnosed the campaign (:func:`code_digest`;
        empty if not recorded): a resumed bench says which campaigns which code ran.
    findings : tuple of dict
        The first significant findings, leading first (``channel``, ``key``, ``ratio``,
        ``share``, ``n``; at most :data:`KEEP_FINDINGS`): enough to judge another way of
        choosing the leading one without diagnosing again (empty if not recorded).
    visibility : float or None
        The visibility the injected effect was sized to (its rms signature over the noise,
        :func:`ftbsysid.datasets.visibility.magnitude_for_visibility`) [-]; None: its
        magnitude was drawn from the registry's range.
    visibility_channel : str or None
        The channel where that signature is largest.
    """

    injected: tuple[str, ...]
    values: Mapping[str, float]
    seed: int
    diagnosed: str
    also: str | None = None
    ties: tuple[str, ...] = ()
    ranks: Mapping[str, int | None] = field(default_factory=dict)
    explains: Mapping[str, bool] = field(default_factory=dict)
    untestable: tuple[str, ...] = ()
    top_channel: str | None = None
    top_region: str | None = None
    top_key: str | None = None
    localised: bool = False
    gap_closed: Mapping[str, float | None] = field(default_factory=dict)
    shrink_in_region: Mapping[str, float | None] = field(default_factory=dict)
    rms_before: Mapping[str, float] = field(default_factory=dict)
    rms_after: Mapping[str, float] = field(default_factory=dict)
    fitted: Mapping[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    error: str | None = None
    plan: str = ""
    code: str = ""
    findings: tuple[Mapping[str, Any], ...] = ()
    visibility: float | None = None
    visibility_channel: str | None = None

    @property
    def label(self) -> str:
        lab = "+".join(self.injected) if self.injected else "none"
        return f"{lab}@{self.plan}" if self.plan else lab

    def to_dict(self) -> dict[str, Any]:
        return jsonable({
            "injected": list(self.injected), "values": dict(self.values), "seed": self.seed,
            "diagnosed": self.diagnosed, "also": self.also, "ties": list(self.ties), "ranks": dict(self.ranks),
            "explains": dict(self.explains), "untestable": list(self.untestable),
            "top_channel": self.top_channel, "top_region": self.top_region, "top_key": self.top_key,
            "localised": self.localised, "gap_closed": dict(self.gap_closed),
            "shrink_in_region": dict(self.shrink_in_region), "rms_before": dict(self.rms_before),
            "rms_after": dict(self.rms_after), "fitted": dict(self.fitted), "seconds": self.seconds,
            "error": self.error, "plan": self.plan, "code": self.code,
            "findings": [dict(f) for f in self.findings], "visibility": self.visibility,
            "visibility_channel": self.visibility_channel,
        })

    @property
    def key(self) -> tuple:
        """What makes a campaign (:func:`case_key`)."""
        return case_key(self.injected, self.plan, self.seed, self.values, self.visibility)


def case_key(injected: Sequence[str], plan_tag: str, seed: int, values: Mapping[str, float],
             visibility: float | None = None) -> tuple:
    """What makes a campaign: injected effects, plan tag, seed and drawn magnitudes, or the
    drawn visibility when the magnitude is sized to one (then it is found on the campaign
    itself, after the key is known); a resumed bench matches its campaigns by it."""
    if visibility is not None:
        return (tuple(injected), plan_tag, int(seed), (("visibility", float(visibility)),))
    return (tuple(injected), plan_tag, int(seed), tuple(sorted(values.items())))


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """First 12 hex digits of the SHA-256 of the package's Python source (file names and
    contents, in sorted order): which code diagnosed a campaign. Read once per process,
    when first asked: the source it imported, not an edit made while it runs."""
    import hashlib

    import ftbsysid

    root = Path(ftbsysid.__file__).parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def _rate(hits: int, n: int) -> float | None:
    return hits / n if n else None


@dataclass(frozen=True)
class BenchResult:
    """All bench campaigns and their summary (see module doc).

    Attributes
    ----------
    cases : tuple of BenchCase
    settings : dict
        effects, seeds, base, pairs, min_fraction, plan, family, plan_preset, visibility.
    not_injected : dict
        Effects left out of the bench -> why.
    """

    cases: tuple[BenchCase, ...]
    settings: Mapping[str, Any]
    not_injected: Mapping[str, str] = field(default_factory=dict)

    # -- pieces ------------------------------------------------------------------------
    @property
    def singles(self) -> tuple[BenchCase, ...]:
        return tuple(c for c in self.cases if len(c.injected) == 1)

    @property
    def nulls(self) -> tuple[BenchCase, ...]:
        return tuple(c for c in self.cases if not c.injected)

    @property
    def pairs(self) -> tuple[BenchCase, ...]:
        return tuple(c for c in self.cases if len(c.injected) > 1)

    def confusion(self) -> dict[str, dict[str, int]]:
        """Injected (null and single-effect campaigns) -> diagnosed -> count."""
        out: dict[str, Counter] = {}
        for c in self.nulls + self.singles:
            out.setdefault(c.label, Counter())[c.diagnosed] += 1
        return {k: dict(v) for k, v in out.items()}

    def summary(self) -> dict[str, Any]:
        """The done-when figures: rates and shrink."""
        s = self.singles
        first = sum(c.diagnosed == c.injected[0] for c in s)
        first_tied = sum(c.diagnosed == c.injected[0] or c.injected[0] in c.ties for c in s)
        loc = sum(c.localised for c in s)
        closed = [c.gap_closed.get(c.injected[0]) for c in s]
        closed = [v for v in closed if v is not None]
        hits_closed = [c.gap_closed.get(c.injected[0]) for c in s if c.diagnosed == c.injected[0]]
        hits_closed = [v for v in hits_closed if v is not None]
        pr = self.pairs
        both = sum(all(c.ranks.get(e) is not None and c.ranks[e] <= len(c.injected) for e in c.injected) for c in pr)
        return {
            "single_campaigns": len(s),
            "ranked_first": first, "ranked_first_rate": _rate(first, len(s)),
            "ranked_first_or_tied": first_tied,
            "localised": loc, "localised_rate": _rate(loc, len(s)),
            "null_campaigns": len(self.nulls), "null_none": sum(c.diagnosed == "none" for c in self.nulls),
            "null_localised": sum(c.localised for c in self.nulls),
            "gap_closed_median": float(np.median(closed)) if closed else None,
            "gap_closed_min": float(np.min(closed)) if closed else None,
            "gap_closed_at_least_70": sum(v >= 0.7 for v in closed), "gap_closed_n": len(closed),
            "gap_closed_hits_min": float(np.min(hits_closed)) if hits_closed else None,
            "pair_campaigns": len(pr), "pairs_both_top": both,
            "errors": sum(c.error is not None for c in self.cases),
            # the bench passes with >= 90 % ranked first, no effect claimed in a null
            # case, every localisation right and >= 70 % of every held-out gap closed
            "passed": bool((not s or first >= 0.9 * len(s)) and all(c.diagnosed == "none" for c in self.nulls)
                           and loc == len(s) and all(v >= 0.7 for v in closed)
                           and all(c.error is None for c in self.cases)
                           and (not pr or both == len(pr))),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> BenchResult:
        """Read back :meth:`to_dict` (e.g. a saved ``--json``, to print its table again)."""
        cases = []
        for c in d.get("cases", []):
            kw = dict(c)
            kw["injected"] = tuple(kw.get("injected", ()))
            kw["ties"] = tuple(kw.get("ties", ()))
            kw["untestable"] = tuple(kw.get("untestable", ()))
            kw["findings"] = tuple(kw.get("findings", ()))
            cases.append(BenchCase(**kw))
        return cls(tuple(cases), dict(d.get("settings", {})), dict(d.get("not_injected", {})))

    def to_dict(self) -> dict[str, Any]:
        return jsonable({"schema": "ftbsysid.gap-bench/1", "settings": dict(self.settings),
                         "not_injected": dict(self.not_injected), "summary": self.summary(),
                         "confusion": self.confusion(), "cases": [c.to_dict() for c in self.cases]})

    def case_lines(self, c: BenchCase) -> list[str]:
        """The two lines of one campaign in :meth:`report`."""
        vals = ", ".join(f"{k}={v:.3g}" for k, v in c.values.items()) or "-"
        if c.visibility is not None:
            vals += f"; visibility {c.visibility:.3g}" + (f" in {c.visibility_channel}" if c.visibility_channel else "")
        rk = ", ".join(f"{e}:{c.ranks.get(e) if c.ranks.get(e) is not None else 'untestable'}" for e in c.injected)
        gc = ", ".join(_pct(c.gap_closed.get(e)) + "/" + _pct(c.shrink_in_region.get(e)) for e in c.injected)
        top = f"{c.top_channel} {c.top_region}" if c.top_channel else "no significant finding"
        mark = "ok  " if _correct(c) else "MISS"
        return [f"  {mark} {c.label:42s} seed {c.seed}  -> {c.diagnosed:26s} "
                f"{('also ' + c.also + ' ') if c.also else ''}{('ties ' + ','.join(c.ties)) if c.ties else ''}".rstrip(),
                f"        [{vals}]  rank {rk or '-'}; {top}{' (localised)' if c.localised else ' (NOT localised)'}"
                f"; closed {gc or '-'}; {c.seconds:.0f} s" + (f"; error: {c.error}" if c.error else "")]

    def report(self) -> str:
        """The bench table: confusion matrix, per-case lines, rates, shrink, pairs."""
        s0, ns = self.settings.get("first_seed", 0), self.settings.get("seeds")
        span = f" ({s0}..{s0 + ns - 1})" if s0 and isinstance(ns, int) else ""
        spec = "".join(f", {k.replace('_', ' ')} = {v}" for k, v in
                       ((k, self.settings.get(k)) for k in ("family", "plan_preset")) if v is not None)
        vis = self.settings.get("visibility")
        spec += f", visibility {vis[0]:g}..{vis[1]:g}" if vis else ""
        lines = [(f"gap bench: base = {self.settings.get('base')}{spec}, seeds = {ns}{span}, "
                  f"{len(self.cases)} campaigns")]
        conf = self.confusion()
        # every case label (an effect on an extended plan is its own row: "tubing_stiffness_roll@roll45"),
        # in the bench's order
        rows = list(dict.fromkeys(c.label for c in self.cases if c.label in conf))
        # columns: the verdicts, the injected effects first (a row's effect without its plan tag)
        known = list(dict.fromkeys(r.split("@")[0] for r in rows))
        cols = sorted({d for v in conf.values() for d in v} | set(known),
                      key=lambda x: (x not in known, known.index(x) if x in known else 0, x))
        abbrev = {c: _abbrev(c) for c in cols}
        lines.append("")
        lines.append("confusion matrix (rows: injected, columns: diagnosed):")
        w = max([26, *map(len, rows)])
        lines.append(f"{'':{w}s} " + " ".join(f"{abbrev[c]:>6s}" for c in cols))
        for r in rows:
            lines.append(f"{r:{w}s} " + " ".join(f"{conf[r].get(c, 0) or '.':>6}" for c in cols))
        lines.append("  columns: " + ", ".join(f"{abbrev[c]} = {c}" for c in cols))
        lines.append("")
        lines.append("campaigns (injected = drawn value; rank of the injected effect; leading finding; "
                     "gap closed by the injected effect held out, overall / in region):")
        for c in self.cases:
            lines += self.case_lines(c)
        sm = self.summary()
        lines.append("")
        if sm["single_campaigns"]:
            lines.append(f"ranked first: {sm['ranked_first']}/{sm['single_campaigns']} "
                         f"({100 * sm['ranked_first_rate']:.0f} %; with ties {sm['ranked_first_or_tied']})")
            lines.append(f"localised (channel and region of the leading finding): {sm['localised']}/"
                         f"{sm['single_campaigns']} ({100 * sm['localised_rate']:.0f} %)")
            if sm["gap_closed_n"]:
                lines.append(f"held-out gap above noise closed by the injected effect: median "
                             f"{100 * sm['gap_closed_median']:.0f} %, min {100 * sm['gap_closed_min']:.0f} %, "
                             f">= 70 % in {sm['gap_closed_at_least_70']}/{sm['gap_closed_n']}")
        if sm["null_campaigns"]:
            lines.append(f"null: verdict none in {sm['null_none']}/{sm['null_campaigns']}, no significant finding in "
                         f"{sm['null_localised']}/{sm['null_campaigns']}")
        if sm["pair_campaigns"]:
            lines.append(f"pairs: both injected effects ranked in the top {2} in {sm['pairs_both_top']}/"
                         f"{sm['pair_campaigns']}")
        if sm["errors"]:
            lines.append(f"errors: {sm['errors']} campaign(s) could not be diagnosed")
        codes = Counter(c.code or "unrecorded" for c in self.cases)
        if len(codes) > 1:
            lines.append("diagnosed by code: " + ", ".join(f"{k} ({v})" for k, v in codes.items()))
        for n, why in self.not_injected.items():
            lines.append(f"not injected: {n}: {why}")
        return "\n".join(lines)


def _abbrev(name: str) -> str:
    if name in ("none", "unexplained", "error"):
        return {"none": "none", "unexplained": "unexpl", "error": "error"}[name]
    return "".join(w[0] for w in name.split("_"))[:3] + name.split("_")[-1][:3]


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.0f}%"


def _correct(c: BenchCase) -> bool:
    if not c.injected:
        return c.diagnosed == "none"
    if len(c.injected) == 1:
        return c.diagnosed == c.injected[0] and c.localised
    return all(c.ranks.get(e) is not None and c.ranks[e] <= len(c.injected) for e in c.injected)


def read_bench(path: str | Path) -> BenchResult:
    """A bench's ``--json`` read back (:meth:`BenchResult.from_dict`).

    Raises
    ------
    BenchError
        The file is missing, not JSON, or not a gap-bench document (one line, naming it).
    """
    p = Path(path)
    d = read_json_object(p, "gap-bench --json", BenchError)
    if d.get("schema") != "ftbsysid.gap-bench/1":
        raise BenchError(f"{p}: not a gap-bench --json (schema ftbsysid.gap-bench/1)")
    try:
        return BenchResult.from_dict(d)
    except (TypeError, ValueError, AttributeError) as e:
        raise BenchError(f"{p}: cases: not a gap-bench case list ({e})") from None
