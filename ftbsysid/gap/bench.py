"""The blind bench of the gap diagnosis (issue 4): inject effects, diagnose, score.

For every effect of the registry (and a null case with none) and every seed, a small
campaign (4 free runs, half of them blowing, 6 step runs) is generated whose truth holds the effect at a magnitude drawn at
random within the registry's realistic range (``EffectSpec.ranges``; at least
``min_fraction`` of the range's largest magnitude, so that it is there to find); an
effect that acts only where a run goes gets a plan that goes there (:data:`PLAN_REACH`),
and the null case is run on that plan too. The
diagnosis gets the base model, which lacks the effect, and every candidate of the
registry; it is not told what was injected. Campaigns with two effects at once check
that both are ranked.

``base="truth"`` gives the diagnosis the generator's own parameters and tables without
the effect (it isolates the diagnosis from the identification's errors; the diagnosis
refits the dynamic parameters anyway); ``base="identify"`` runs the toolkit's
identification on the campaign first (static tables from the campaign's own sweeps).

Every campaign is an independent task (:func:`run_case`), run by any ``map`` (a
:class:`ftbsysid.parallel.Executor`); randomness only through
``numpy.random.default_rng``: campaign ``seed`` draws the sensors, the magnitudes are
drawn from ``default_rng([seed, crc32(case)])``.

Scores (:class:`BenchResult`):

* confusion matrix, injected x diagnosed (``none``, ``unexplained`` or an effect);
* ranked first: single-effect campaigns whose verdict is the injected effect (a tie
  that includes it counts as a hit only in ``ranked_first_or_tied``);
* null: the null campaigns whose verdict is ``none``;
* localisation: the leading significant finding lies on a channel, and in a region, where
  the injected effect acts (:data:`EXPECTED`);
* shrink: the fraction of the held-out residual above noise that the injected effect's
  candidate closes (``gap_closed``), and in the leading finding's region;
* pairs: the rank of each injected effect among the candidates.

Effects the bench does not inject (:data:`NOT_INJECTED`), with the reason, are listed in
the result.
"""

from __future__ import annotations

import functools
import math
import shutil
import tempfile
import time
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ftbsysid._util import read_json_object
from ftbsysid.model.effects import EFFECTS

_FREE = frozenset({"phi", "gamma", "M_gamma_free", "gamma_dd"})
_STEP = frozenset({"M_phi", "M_gamma"})

#: Where each effect must show: (channels, region keys or None for any region of those
#: channels). A leading finding elsewhere is a localisation miss.
EXPECTED: dict[str, tuple[frozenset[str], frozenset[str] | None]] = {
    "coulomb_friction_roll": (_FREE, None),
    "coulomb_friction_gamma": (_FREE, None),
    "tubing_stiffness_roll": (_FREE, frozenset({"state:phi_abs:40-inf", "state:phi_abs:30-40", "time:after_release",
                                                "state:rate:0.5-2.0", "state:rate:2.0-inf"})),
    "cancellation_inertia": (_FREE, None),
    "cancellation_gravity": (_FREE, None),
    "cancellation_delay": (_FREE, None),
    "blowing_dead_time": (_STEP | _FREE, frozenset({"time:at_step", "frequency:2-10", "frequency:10-50",
                                                    "frequency:50-inf", "state:blowing:on"})),
    "blowing_second_order": (_STEP | _FREE, frozenset({"time:at_step", "frequency:2-10", "frequency:10-50",
                                                       "frequency:50-inf", "state:blowing:on"})),
    "blowing_dependent_damping": (_FREE, None),
    "aero_hysteresis": (_FREE, None),
    # beyond the bench's edge (phi 20, gamma 10 deg: PLAN_REACH), where the divergence
    # runs fast on its way to the stop
    "static_extrapolation": (_FREE, frozenset({"state:phi_abs:15-30", "state:phi_abs:30-40", "state:phi_abs:40-inf",
                                               "state:gamma_abs:10-20", "state:gamma_abs:20-inf", "time:near_stop",
                                               "state:rate:0.5-2.0", "state:rate:2.0-inf"})),
    "sensor_lag": (_FREE, None),
    "accel_scale": (frozenset({"gamma_dd"}), None),
}

#: Significant findings a bench case keeps (``BenchCase.findings``).
KEEP_FINDINGS = 8

#: Effects that act only where a run goes, and what the bench changes in their campaigns'
#: spec so that the data go there: (tag, {section: fields}) over the ``plan`` and
#: ``aero`` sections of :class:`~ftbsysid.datasets.CampaignSpec`. The null case is run on
#: each such spec too (``BenchCase.plan``), so that runs that go there are shown not to
#: invent the effect.
#:
#: * The bench's free runs are released within 3 deg of equilibrium and stay within
#:   |phi| < 25 deg (the divergence takes gamma to its stop first): the tubing moment
#:   beyond 40 deg of roll never acts there, so one more run is released at 45 deg.
#: * The generator's truth tables reach beyond the rig's stops, so a bend beyond the
#:   tables' range would never act. Its campaigns tabulate the truth only over the bench's
#:   static sweeps (phi +-20 deg, gamma +-10 deg: what a lab's database would cover); the
#:   free runs' divergence goes beyond them, to the gamma stop.
PLAN_REACH: dict[str, tuple[str, dict[str, dict[str, Any]]]] = {
    "tubing_stiffness_roll": ("roll45", {"plan": {"free_release_deg": [[45.0, 0.0]]}}),
    "static_extrapolation": ("edge", {"aero": {"table_phi_max": math.radians(20.0),
                                               "table_gamma_max": math.radians(10.0)}}),
}

#: Effects of the registry the bench does not inject by default, and why (none today;
#: kept for effects a generator cannot make act).
NOT_INJECTED: dict[str, str] = {}

#: Two-effect campaigns run by ``pairs=True``: effects on different channels and on the
#: same one.
DEFAULT_PAIRS: tuple[tuple[str, str], ...] = (
    ("coulomb_friction_roll", "blowing_dead_time"),
    ("cancellation_gravity", "blowing_second_order"),
    ("coulomb_friction_gamma", "aero_hysteresis"),
    ("cancellation_inertia", "sensor_lag"),
)


class BenchError(ValueError):
    """Bad bench settings (unknown effect, bad seed count, bad base, unusable --out)."""


#: Marker file of a bench's campaign folder: only such a folder is written into again.
MARKER = ".ftbsysid-gap-bench"


def prepare_out(out: str | Path) -> Path:
    """Create (or reuse) the bench's campaign folder ``out``.

    A folder that exists, is not empty and was not made by a bench (no :data:`MARKER`)
    is refused: the bench replaces ``<case>_<seed>`` sub-folders and must never
    overwrite a real campaign.

    Raises
    ------
    BenchError
        ``out`` is a file, or a foreign non-empty folder.
    """
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise BenchError(f"--out {out}: is a file, not a folder")
    if p.is_dir() and any(p.iterdir()) and not (p / MARKER).exists():
        raise BenchError(f"--out {out}: folder is not empty and was not made by gap-bench; give a new folder")
    p.mkdir(parents=True, exist_ok=True)
    (p / MARKER).touch()
    return p


def bench_plan() -> dict[str, Any]:
    """The bench campaigns' run plan (``PlanSpec`` fields): 4 free runs (every other one
    blowing at C_mu = 0.02), 6 step runs (3 steps, twice), short static sweeps (for ``base="identify"``)."""
    return {"phi_sweep_deg": [-20, -10, 0, 10, 20], "gamma_sweep_deg": [-10, 0, 10], "grid_phi_deg": [],
            "grid_gamma_deg": [], "phi_sweep_cmu": [0.0, 0.02], "gamma_sweep_cmu": [], "cmu_sweep": [],
            "cmu_sweep_phi_deg": [], "grid_cmu": [], "step_cmu": [[0.0, 0.02], [0.0, -0.02], [-0.01, 0.01]],
            "step_repeats": 2, "n_free": 4, "free_cmu": [0.0, 0.02], "hold_s": 0.6, "move_s": 0.4}


def draw_magnitudes(names: Sequence[str], rng: np.random.Generator, min_fraction: float = 0.3) -> dict[str, float]:
    """Magnitudes of the effects ``names``, uniform within their realistic ranges.

    Parameters
    ----------
    names : sequence of str
        Effect names (keys of ``EFFECTS``).
    rng : numpy.random.Generator
    min_fraction : float
        Smallest |value| as a fraction of the range's largest |value| [-] (redrawn below
        it). For ``blowing_wn``, whose "off" is infinity, the same rule holds for its time
        scale ``1/wn``: uniform in ``[min_fraction / lo, 1 / lo]`` [s/rad].

    Returns
    -------
    dict
        ``Effects`` field -> value [the field's unit].
    """
    out: dict[str, float] = {}
    for name in names:
        for f, lo, hi in EFFECTS[name].ranges:
            if f == "blowing_wn":
                # the size of a second-order response is its time scale 1/wn ("off" is
                # wn -> infinity): 1/wn uniform, at least min_fraction of the largest 1/lo
                out[f] = float(1.0 / rng.uniform(min_fraction / lo, 1.0 / lo))
                continue
            big = max(abs(lo), abs(hi))
            for _ in range(1000):
                v = float(rng.uniform(lo, hi))
                if abs(v) >= min_fraction * big:
                    break
            out[f] = v
    return out


@dataclass(frozen=True)
class BenchCase:
    """One bench campaign and what the diagnosis said about it.

    Attributes
    ----------
    injected : tuple of str
        Effects in the truth (empty: the null case).
    values : dict
        Their drawn magnitudes (``Effects`` field -> value) [the fields' units].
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

    @property
    def label(self) -> str:
        lab = "+".join(self.injected) if self.injected else "none"
        return f"{lab}@{self.plan}" if self.plan else lab

    def to_dict(self) -> dict[str, Any]:
        from ftbsysid._util import jsonable

        return jsonable({
            "injected": list(self.injected), "values": dict(self.values), "seed": self.seed,
            "diagnosed": self.diagnosed, "also": self.also, "ties": list(self.ties), "ranks": dict(self.ranks),
            "explains": dict(self.explains), "untestable": list(self.untestable),
            "top_channel": self.top_channel, "top_region": self.top_region, "top_key": self.top_key,
            "localised": self.localised, "gap_closed": dict(self.gap_closed),
            "shrink_in_region": dict(self.shrink_in_region), "rms_before": dict(self.rms_before),
            "rms_after": dict(self.rms_after), "fitted": dict(self.fitted), "seconds": self.seconds,
            "error": self.error, "plan": self.plan, "code": self.code,
            "findings": [dict(f) for f in self.findings],
        })

    @property
    def key(self) -> tuple:
        """What makes a campaign (:func:`_case_key`)."""
        return _case_key(self.injected, self.plan, self.seed, self.values)


def _case_key(injected: Sequence[str], plan_tag: str, seed: int, values: Mapping[str, float]) -> tuple:
    """What makes a campaign: injected effects, plan tag, seed and drawn magnitudes (a
    resumed bench matches its campaigns by it)."""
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
        effects, seeds, base, pairs, min_fraction, plan.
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
            # the done-when: >= 90 % ranked first, no effect claimed in the null
            # case, every localisation right, >= 70 % of the held-out gap closed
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
        from ftbsysid._util import jsonable

        return jsonable({"schema": "ftbsysid.gap-bench/1", "settings": dict(self.settings),
                         "not_injected": dict(self.not_injected), "summary": self.summary(),
                         "confusion": self.confusion(), "cases": [c.to_dict() for c in self.cases]})

    def case_lines(self, c: BenchCase) -> list[str]:
        """The two lines of one campaign in :meth:`report`."""
        vals = ", ".join(f"{k}={v:.3g}" for k, v in c.values.items()) or "-"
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
        lines = [(f"gap bench: base = {self.settings.get('base')}, seeds = {ns}{span}, "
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


@dataclass(frozen=True)
class CaseTask:
    """One bench campaign to make and diagnose (picklable)."""

    injected: tuple[str, ...]
    values: Mapping[str, float]
    seed: int
    folder: str
    base: str
    plan: Mapping[str, Any]
    second_round: bool = True
    plan_tag: str = ""
    aero: Mapping[str, float] = field(default_factory=dict)  # AeroTruth fields changed (PLAN_REACH)

    @property
    def key(self) -> tuple:
        """The campaign this task makes (:func:`_case_key`)."""
        return _case_key(self.injected, self.plan_tag, self.seed, self.values)


def _localised(injected: Sequence[str], top: Any) -> bool:
    if not injected:
        return top is None
    if top is None:
        return False
    for e in injected:
        chans, regions = EXPECTED.get(e, (frozenset(), None))
        if top.channel in chans and (regions is None or top.key in regions):
            return True
    return False


def run_case(task: CaseTask) -> BenchCase:
    """Make the campaign of ``task`` and diagnose it blind (a pure function of ``task``)."""
    import ftbsysid
    from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
    from ftbsysid.gap.diagnose import GapDiagnosis

    folder = Path(task.folder)
    spec = CampaignSpec.from_dict({"plan": dict(task.plan), "aero": dict(task.aero), "effects": dict(task.values)})
    t0 = time.perf_counter()
    try:
        make_campaign(folder, seed=task.seed, spec=spec, overwrite=True, truth_series=False)
        camp = ftbsysid.load_campaign(folder)
        if task.base == "truth":
            tr = load_truth(folder)
            res = GapDiagnosis(second_round=task.second_round).fit(camp, base=tr.spec.model, tables=tr.tables())
        else:
            res = GapDiagnosis(second_round=task.second_round).fit(camp)
    except (ValueError, RuntimeError, FloatingPointError, np.linalg.LinAlgError) as e:
        return BenchCase(task.injected, dict(task.values), task.seed, "error", seconds=time.perf_counter() - t0,
                         error=f"{type(e).__name__}: {e}", plan=task.plan_tag)
    by_name = {c.name: c for c in res.candidates}
    sig = [f for f in res.findings if f.significant]
    top = sig[0] if sig else None
    if top is None and res.verdict.get("region"):
        # named on the winner's own evidence: localised where its held-out residual shrinks
        key = res.verdict["region"]["key"]
        ch = res.verdict["region"]["channel"]
        top = next((f for f in res.findings if f.key == key and f.channel == ch), None)
    ranks = {e: (by_name[e].rank if e in by_name else None) for e in task.injected}
    first = by_name.get(task.injected[0]) if task.injected else None
    return BenchCase(
        injected=task.injected, values=dict(task.values), seed=task.seed, diagnosed=str(res.verdict["effect"]),
        also=res.verdict.get("also"),
        ties=tuple(res.verdict.get("ties", ())), ranks=ranks,
        explains={e: bool(by_name[e].qualifies) for e in task.injected if e in by_name},
        untestable=tuple(e for e in task.injected if e in res.untestable),
        top_channel=top.channel if top else None, top_region=top.region if top else None,
        top_key=top.key if top else None, localised=_localised(task.injected, top),
        gap_closed={e: (by_name[e].gap_closed if e in by_name else None) for e in task.injected},
        shrink_in_region={e: (by_name[e].region_shrink if e in by_name else None) for e in task.injected},
        rms_before=dict(first.rms_before) if first else dict(res.shrink.get("rms_before", {})),
        rms_after=dict(first.rms_after) if first else dict(res.shrink.get("rms_after", {})),
        fitted={e: dict(by_name[e].parameters) for e in task.injected if e in by_name},
        seconds=time.perf_counter() - t0, plan=task.plan_tag, code=code_digest(),
        findings=tuple({"channel": f.channel, "key": f.key, "ratio": f.ratio, "share": f.share, "n": f.n}
                       for f in sig[:KEEP_FINDINGS]),
    )


def bench_tasks(effects: Sequence[str] | None = None, seeds: int = 3, *, base: str = "truth",
                pairs: bool | Sequence[tuple[str, str]] = False, null: bool = True, out: str | Path | None = None,
                min_fraction: float = 0.3, pair_seeds: int | None = None,
                second_round: bool = True, first_seed: int = 0) -> list[CaseTask]:
    """The campaigns of a bench (see :func:`run_bench` for the parameters)."""
    if base not in ("truth", "identify"):
        raise BenchError(f"--base must be truth or identify, got {base!r}")
    if int(seeds) < 1:
        raise BenchError(f"--seeds must be >= 1, got {seeds}")
    if int(first_seed) < 0:
        raise BenchError(f"--first-seed must be >= 0, got {first_seed}")
    names = _names(effects)
    bad = [n for n in names if n not in EFFECTS]
    if bad:
        raise BenchError(f"--effects: unknown effect(s) {', '.join(bad)}; known: {', '.join(EFFECTS)}")
    if pairs is True:
        pair_list = [p for p in DEFAULT_PAIRS if effects is None or (p[0] in names and p[1] in names)]
    elif pairs:
        pair_list = [tuple(p) for p in pairs]
    else:
        pair_list = []
    for p in pair_list:
        bad = [n for n in p if n not in EFFECTS]
        if bad or len(p) != 2 or p[0] == p[1]:
            raise BenchError(f"--pairs: {'+'.join(p)} is not two different known effects")
    root = prepare_out(out) if out is not None else Path(tempfile.mkdtemp(prefix="gapbench"))
    plan = bench_plan()
    tasks = []
    cases = ([((), "")] if null else []) + [((n,), _reach_tag((n,))) for n in names]
    if null:
        # the null case on each extended plan too
        cases += [((), tag) for tag in dict.fromkeys(_reach_tag((n,)) for n in names if n in PLAN_REACH)]
    # seed by seed (every case once before any twice): a bench cut short still covers all
    s0 = int(first_seed)
    for seed in range(s0, s0 + int(seeds)):
        for inj, tag in cases:
            tasks.append(_task(inj, seed, root, base, plan, min_fraction, second_round, tag))
    for p in pair_list:
        for seed in range(s0, s0 + int(pair_seeds if pair_seeds is not None else seeds)):
            tasks.append(_task(tuple(p), seed, root, base, plan, min_fraction, second_round, _reach_tag(p)))
    return tasks


def _reach_tag(inj: Sequence[str]) -> str:
    """The plan tag of a campaign with the effects ``inj`` (:data:`PLAN_REACH`; "" for none)."""
    return next((PLAN_REACH[e][0] for e in inj if e in PLAN_REACH), "")


def _names(effects: Sequence[str] | None) -> list[str]:
    """The injected effects: the registry less :data:`NOT_INJECTED` by default; the
    name ``none`` in the list stands for no single-effect campaign (the null case only)."""
    if effects is None:
        return [n for n in EFFECTS if n not in NOT_INJECTED]
    return [n for n in effects if n != "none"]


def _task(inj: tuple[str, ...], seed: int, root: Path, base: str, plan: Mapping[str, Any],
          min_fraction: float, second_round: bool = True, tag: str = "") -> CaseTask:
    label = "+".join(inj) if inj else "none"
    rng = np.random.default_rng([seed, zlib.crc32(label.encode())])
    values = draw_magnitudes(inj, rng, min_fraction)
    extra = next((x for t, x in PLAN_REACH.values() if t == tag), {}) if tag else {}
    plan = {**dict(plan), **extra.get("plan", {})}
    folder = f"{label}@{tag}_{seed}" if tag else f"{label}_{seed}"
    return CaseTask(inj, values, seed, str(root / folder), base, plan, second_round, tag, dict(extra.get("aero", {})))


def run_bench(effects: Sequence[str] | None = None, seeds: int = 3, *, base: str = "truth",
              pairs: bool | Sequence[tuple[str, str]] = False, null: bool = True, out: str | Path | None = None,
              map: Callable[..., Iterable[Any]] = map, min_fraction: float = 0.3, pair_seeds: int | None = None,
              keep: bool | None = None, chunk: int | None = None,
              progress: Callable[[BenchResult], None] | None = None, second_round: bool = True,
              resume: BenchResult | Sequence[BenchResult] | None = None, first_seed: int = 0) -> BenchResult:
    """Run the blind bench.

    Parameters
    ----------
    effects : sequence of str, optional
        Effects injected one at a time (default: the registry less :data:`NOT_INJECTED`;
        ``["none"]``: only the null case).
    seeds : int
        Campaigns per effect (seeds ``first_seed`` .. ``first_seed + seeds - 1``).
    base : {"truth", "identify"}
        The base model given to the diagnosis (see module doc).
    pairs : bool or sequence of (str, str)
        Two-effect campaigns: True for :data:`DEFAULT_PAIRS` (those within ``effects``
        when it is given), or the pairs themselves.
    null : bool
        Include the null campaigns (no effect).
    out : path, optional
        Folder for the campaigns (one sub-folder each, ``<case>_<seed>``); default a
        temporary folder, removed afterwards.
    map : callable
        ``map(fn, tasks)`` over the campaigns (``ftbsysid.parallel.Executor``).
    min_fraction : float
        Smallest drawn |magnitude| over the range's largest [-].
    pair_seeds : int, optional
        Seeds of the pair campaigns, from ``first_seed`` as well (default ``seeds``).
    keep : bool, optional
        Keep the campaign folders (default: when ``out`` is given).
    chunk : int, optional
        Campaigns handed to ``map`` at a time (default: all at once); with ``progress``,
        called with the partial result after each chunk (a long bench shows, and can
        save, what it has so far).
    second_round : bool
        The diagnosis's second round (``GapSettings.second_round``). It never changes the
        first verdict, the ranks' first place or the shrink figures, only adds
        ``also``: a bench of single effects may leave it off for half the time.
    first_seed : int
        The first seed. A campaign depends only on its case and seed, so a bench of
        ``seeds=2, first_seed=1`` makes the same campaigns as seeds 1 and 2 of a bench of
        ``seeds=3`` (a long bench can be split by seed over machines or days).
    resume : BenchResult or sequence of them, optional
        Earlier benches (e.g. their ``--json`` read back, cut short): their campaigns that
        this bench would make again (same effects, plan, seed and drawn magnitudes) and
        that were diagnosed are taken as they are, the rest are run. Each must have run
        with the same base, ``min_fraction`` and ``second_round``; each case keeps the
        digest of the code that diagnosed it (``BenchCase.code``).

    Raises
    ------
    BenchError
        Unknown effects, seeds < 1, unknown base, a ``resume`` of other settings.
    """
    tmp = out is None
    tasks = bench_tasks(effects, seeds, base=base, pairs=pairs, null=null, out=out, min_fraction=min_fraction,
                        pair_seeds=pair_seeds, second_round=second_round, first_seed=first_seed)
    names = _names(effects)
    settings = {"effects": names, "seeds": int(seeds), "first_seed": int(first_seed), "base": base,
                "min_fraction": min_fraction, "second_round": bool(second_round),
                "pairs": [list(t.injected) for t in tasks if len(t.injected) > 1], "plan": bench_plan(),
                "plan_reach": {n: {"tag": t, **extra} for n, (t, extra) in PLAN_REACH.items()},
                "code": code_digest()}
    skipped = {k: v for k, v in NOT_INJECTED.items() if k not in names}
    earlier = [resume] if isinstance(resume, BenchResult) else list(resume or ())
    prior = {k: c for r in earlier for k, c in _resumable(r, settings).items()}
    order = {t.key: i for i, t in enumerate(tasks)}
    cases: list[BenchCase] = [prior[t.key] for t in tasks if t.key in prior]
    todo = [t for t in tasks if t.key not in prior]
    step = int(chunk) if chunk else max(len(todo), 1)

    def result() -> BenchResult:
        return BenchResult(tuple(sorted(cases, key=lambda c: order[c.key])), settings, skipped)

    try:
        if cases and progress is not None:
            progress(result())
        for i in range(0, len(todo), step):
            part = list(map(run_case, todo[i:i + step]))
            if len(part) != len(todo[i:i + step]):
                raise RuntimeError(f"the map returned {len(part)} results for {len(todo[i:i + step])} campaigns")
            cases += part
            if progress is not None:
                progress(result())
    finally:
        if tmp and not keep and tasks:
            shutil.rmtree(Path(tasks[0].folder).parent, ignore_errors=True)
    return result()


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


def _resumable(resume: BenchResult, settings: Mapping[str, Any]) -> dict[tuple, BenchCase]:
    """The diagnosed campaigns of an earlier bench, by :attr:`BenchCase.key` (its settings
    must agree with ``settings`` where they change a campaign's diagnosis)."""
    for k in ("base", "min_fraction", "second_round"):
        if k in resume.settings and resume.settings[k] != settings[k]:
            raise BenchError(f"--resume: that bench ran with {k} = {resume.settings[k]!r}, this one with "
                             f"{settings[k]!r}; give the same settings or start a new bench")
    return {c.key: c for c in resume.cases if c.error is None and c.diagnosed != "error"}
