"""The blind bench of the gap diagnosis: inject effects, diagnose, score.

For every effect of the registry (and a null case with none) and every seed, a small
campaign (4 free runs, half of them blowing, 6 step runs) is generated whose truth
holds the effect at a magnitude drawn at random within the registry's realistic range
(``EffectSpec.ranges``; at least ``min_fraction`` of the range's largest magnitude, so
that it is there to find); an effect that acts only where a run goes gets a plan that
goes there (:data:`PLAN_REACH`), and the null case is run on that plan too. The
diagnosis gets the base model, which lacks the effect, and every candidate of the
registry; it is not told what was injected. Campaigns with two effects at once check
that both are ranked.

``base="identify"`` (the default) runs the toolkit's identification on the campaign
first (static tables from the campaign's own sweeps), as a user's diagnosis does;
``base="truth"`` gives the diagnosis the generator's own parameters and tables without
the effect (it isolates the diagnosis from the identification's errors; the diagnosis
refits the dynamic parameters anyway).

The campaigns are drawn from a :class:`~ftbsysid.datasets.CampaignSpec` of a family of
static truths (``family``: ``"stress"`` draws its shapes from each campaign's seed) and a
plan (the bench plan, or a named preset, ``plan_preset``); the effect-specific plan
changes (:data:`PLAN_REACH`) apply on top. With ``visibility=(lo, hi)`` each
single-effect campaign draws a visibility log-uniform in ``[lo, hi]`` and sizes its
effect so that its signature on that campaign is that many times the noise
(:func:`ftbsysid.datasets.visibility.magnitude_for_visibility`), instead of drawing the
magnitude from the registry's range; the pair campaigns draw their magnitudes as before.

Every campaign is an independent task (:func:`run_case`), run by an executor (an
:class:`ftbsysid.parallel.Executor`); randomness only through
``numpy.random.default_rng``: campaign ``seed`` draws the sensors, the magnitudes (or the
visibilities) are drawn from ``default_rng([seed, crc32(case)])``.

Scores (:class:`BenchResult`):

* confusion matrix, injected x diagnosed (``none``, ``unexplained`` or an effect);
* ranked first: single-effect campaigns whose verdict is the injected effect (a tie
  that includes it counts as a hit only in ``ranked_first_or_tied``);
* null: the null campaigns whose verdict is ``none``;
* localisation: the leading significant finding lies on a channel, and in a region, where
  the injected effect acts (:data:`EXPECTED`);
* shrink: the share of the held-out excess variance above noise that the injected
  effect's candidate removes in the leading finding's channel (``gap_closed``), and in
  the leading finding's region;
* pairs: the rank of each injected effect among the candidates.

Effects the bench does not inject (:data:`NOT_INJECTED`), with the reason, are listed in
the result.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ftbsysid.gap.bench_result import BenchCase, BenchError, BenchResult, case_key, code_digest, read_bench
from ftbsysid.model.effects import EFFECTS

__all__ = ["DEFAULT_PAIRS", "EXPECTED", "KEEP_FINDINGS", "MARKER", "NOT_INJECTED", "PLAN_REACH", "BenchCase",
           "BenchError", "BenchResult", "CaseTask", "bench_plan", "bench_tasks", "code_digest", "draw_magnitudes",
           "draw_visibility", "parse_visibility", "prepare_out", "read_bench", "run_bench", "run_case"]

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


def draw_visibility(lo: float, hi: float, rng: np.random.Generator) -> float:
    """A visibility log-uniform in ``[lo, hi]`` [-] (``lo`` itself when ``lo == hi``)."""
    if lo == hi:
        return float(lo)
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def parse_visibility(text: str) -> tuple[float, float]:
    """``"LO:HI"`` (or ``"V"``, meaning ``V:V``) as ``(lo, hi)``, 0 < lo <= hi [-].

    Raises
    ------
    BenchError
        Not one or two positive finite numbers in increasing order.
    """
    parts = text.split(":")
    try:
        lo, hi = (float(parts[0]), float(parts[-1])) if len(parts) <= 2 else (math.nan, math.nan)
    except ValueError:
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
        raise BenchError(f"--visibility: expected LO:HI with 0 < LO <= HI (or one number), got {text!r}")
    return lo, hi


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
    aero: Mapping[str, Any] = field(default_factory=dict)  # family and AeroTruth fields changed (PLAN_REACH)
    visibility: float | None = None  # size the one injected effect to it (values then found in run_case)

    @property
    def key(self) -> tuple:
        """The campaign this task makes (:func:`case_key`)."""
        return case_key(self.injected, self.plan_tag, self.seed, self.values, self.visibility)

    def spec(self, values: Mapping[str, float] | None = None) -> Any:
        """The campaign's :class:`~ftbsysid.datasets.CampaignSpec` with the effects ``values``
        (default: the task's own)."""
        from ftbsysid.datasets import CampaignSpec

        effects = dict(self.values if values is None else values)
        return CampaignSpec.from_dict({"plan": dict(self.plan), "aero": dict(self.aero), "effects": effects})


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


def sized_values(task: CaseTask) -> tuple[dict[str, float], str | None]:
    """The injected magnitudes of ``task`` and the channel of their visibility: the drawn
    ``values``, or with ``task.visibility`` the one effect's magnitude whose signature on
    the campaign is that visibility (and the channel where it is largest).

    Raises
    ------
    ftbsysid.datasets.visibility.VisibilityUnreachable
        No magnitude up to 100 times the typical one is that visible.
    """
    if task.visibility is None or len(task.injected) != 1:
        return dict(task.values), None
    from ftbsysid.datasets.visibility import magnitude_for_visibility

    (name,) = task.injected
    eff, vis = magnitude_for_visibility(task.spec(), task.seed, name, task.visibility)
    return {f: float(getattr(eff, f)) for f in EFFECTS[name].magnitude_fields}, vis.channel


def _diagnosed(task: CaseTask, values: Mapping[str, float]) -> Any:
    """Make the campaign of ``task`` with the effects ``values`` and diagnose it blind."""
    import ftbsysid
    from ftbsysid.datasets import load_truth, make_campaign
    from ftbsysid.gap.diagnose import GapDiagnosis

    folder = Path(task.folder)
    make_campaign(folder, seed=task.seed, spec=task.spec(values), overwrite=True, truth_series=False)
    camp = ftbsysid.load_campaign(folder)
    if task.base == "truth":
        tr = load_truth(folder)
        return GapDiagnosis(second_round=task.second_round).fit(camp, base=tr.spec.model, tables=tr.tables())
    return GapDiagnosis(second_round=task.second_round).fit(camp)


def run_case(task: CaseTask) -> BenchCase:
    """Make the campaign of ``task`` and diagnose it blind (a pure function of ``task``)."""
    t0 = time.perf_counter()
    values, channel = dict(task.values), None
    try:
        values, channel = sized_values(task)
        res = _diagnosed(task, values)
    except (ValueError, RuntimeError, FloatingPointError, np.linalg.LinAlgError) as e:
        return BenchCase(task.injected, values, task.seed, "error", seconds=time.perf_counter() - t0,
                         error=f"{type(e).__name__}: {e}", plan=task.plan_tag, visibility=task.visibility,
                         visibility_channel=channel)
    return _case(task, res, values, channel, time.perf_counter() - t0)


def _case(task: CaseTask, res: Any, values: Mapping[str, float], channel: str | None, seconds: float) -> BenchCase:
    """The bench's record of the diagnosis ``res`` of ``task``'s campaign."""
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
        injected=task.injected, values=dict(values), seed=task.seed, diagnosed=str(res.verdict["effect"]),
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
        seconds=seconds, plan=task.plan_tag, code=code_digest(),
        findings=tuple({"channel": f.channel, "key": f.key, "ratio": f.ratio, "share": f.share, "n": f.n}
                       for f in sig[:KEEP_FINDINGS]),
        visibility=task.visibility, visibility_channel=channel,
    )


@dataclass(frozen=True)
class _Draw:
    """How a bench's campaigns are drawn: the spec's family and plan, the magnitudes."""

    plan: Mapping[str, Any]
    family: str | None
    min_fraction: float
    visibility: tuple[float, float] | None
    second_round: bool


def bench_tasks(effects: Sequence[str] | None = None, seeds: int = 3, *, base: str = "identify",
                pairs: bool | Sequence[tuple[str, str]] = False, null: bool = True, out: str | Path | None = None,
                min_fraction: float = 0.3, pair_seeds: int | None = None,
                second_round: bool = True, first_seed: int = 0, family: str | None = None,
                plan_preset: str | None = None, visibility: tuple[float, float] | None = None) -> list[CaseTask]:
    """The campaigns of a bench (see :func:`run_bench` for the parameters)."""
    draw = _Draw(_base_plan(plan_preset), _family(family), min_fraction, _visibility(visibility), second_round)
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
    tasks = []
    cases = ([((), "")] if null else []) + [((n,), _reach_tag((n,))) for n in names]
    if null:
        # the null case on each extended plan too
        cases += [((), tag) for tag in dict.fromkeys(_reach_tag((n,)) for n in names if n in PLAN_REACH)]
    # seed by seed (every case once before any twice): a bench cut short still covers all
    s0 = int(first_seed)
    for seed in range(s0, s0 + int(seeds)):
        for inj, tag in cases:
            tasks.append(_task(inj, seed, root, base, draw, tag))
    for p in pair_list:
        for seed in range(s0, s0 + int(pair_seeds if pair_seeds is not None else seeds)):
            tasks.append(_task(tuple(p), seed, root, base, draw, _reach_tag(p)))
    return tasks


def _base_plan(plan_preset: str | None) -> dict[str, Any]:
    """The plan of the bench's campaigns before :data:`PLAN_REACH`: :func:`bench_plan`, or
    the named preset (filled in by the spec, under any fields given beside it)."""
    if plan_preset is None:
        return bench_plan()
    from ftbsysid.datasets.presets import PLAN_PRESETS

    if plan_preset not in PLAN_PRESETS:
        raise BenchError(f"--plan-preset: unknown preset {plan_preset!r} (expected one of {', '.join(PLAN_PRESETS)})")
    return {"preset": plan_preset}


def _family(family: str | None) -> str | None:
    """A known family of static truths, or None (the spec's default)."""
    from ftbsysid.datasets.spec import AERO_FAMILIES

    if family is not None and family not in AERO_FAMILIES:
        raise BenchError(f"--family: unknown family {family!r} (expected one of {', '.join(AERO_FAMILIES)})")
    return family


def _visibility(visibility: tuple[float, float] | None) -> tuple[float, float] | None:
    """``(lo, hi)`` checked (0 < lo <= hi, finite), or None."""
    if visibility is None:
        return None
    lo, hi = (float(v) for v in visibility)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
        raise BenchError(f"--visibility: expected 0 < LO <= HI, got {lo:g}:{hi:g}")
    return lo, hi


def _reach_tag(inj: Sequence[str]) -> str:
    """The plan tag of a campaign with the effects ``inj`` (:data:`PLAN_REACH`; "" for none)."""
    return next((PLAN_REACH[e][0] for e in inj if e in PLAN_REACH), "")


def _names(effects: Sequence[str] | None) -> list[str]:
    """The injected effects: the registry less :data:`NOT_INJECTED` by default; the
    name ``none`` in the list stands for no single-effect campaign (the null case only)."""
    if effects is None:
        return [n for n in EFFECTS if n not in NOT_INJECTED]
    return [n for n in effects if n != "none"]


def _task(inj: tuple[str, ...], seed: int, root: Path, base: str, draw: _Draw, tag: str = "") -> CaseTask:
    label = "+".join(inj) if inj else "none"
    rng = np.random.default_rng([seed, zlib.crc32(label.encode())])
    vis = None
    if draw.visibility is not None and len(inj) == 1:
        vis, values = draw_visibility(*draw.visibility, rng), {}
    else:
        values = draw_magnitudes(inj, rng, draw.min_fraction)
    extra = next((x for t, x in PLAN_REACH.values() if t == tag), {}) if tag else {}
    plan = {**dict(draw.plan), **extra.get("plan", {})}
    aero = {**({"family": draw.family} if draw.family is not None else {}), **extra.get("aero", {})}
    folder = f"{label}@{tag}_{seed}" if tag else f"{label}_{seed}"
    return CaseTask(inj, values, seed, str(root / folder), base, plan, draw.second_round, tag, aero, vis)


def run_bench(effects: Sequence[str] | None = None, seeds: int = 3, *, base: str = "identify",
              pairs: bool | Sequence[tuple[str, str]] = False, null: bool = True, out: str | Path | None = None,
              executor: Any = None, min_fraction: float = 0.3, pair_seeds: int | None = None,
              keep: bool | None = None, chunk: int | None = None,
              progress: Callable[[BenchResult], None] | None = None, second_round: bool = True,
              resume: BenchResult | Sequence[BenchResult] | None = None, first_seed: int = 0,
              family: str | None = None, plan_preset: str | None = None,
              visibility: tuple[float, float] | None = None) -> BenchResult:
    """Run the blind bench.

    Parameters
    ----------
    effects : sequence of str, optional
        Effects injected one at a time (default: the registry less :data:`NOT_INJECTED`;
        ``["none"]``: only the null case).
    seeds : int
        Campaigns per effect (seeds ``first_seed`` .. ``first_seed + seeds - 1``).
    base : {"identify", "truth"}
        The base model given to the diagnosis (see module doc).
    pairs : bool or sequence of (str, str)
        Two-effect campaigns: True for :data:`DEFAULT_PAIRS` (those within ``effects``
        when it is given), or the pairs themselves.
    null : bool
        Include the null campaigns (no effect).
    out : path, optional
        Folder for the campaigns (one sub-folder each, ``<case>_<seed>``); default a
        temporary folder, removed afterwards.
    executor : Executor, optional
        Runs the campaigns (an :class:`ftbsysid.parallel.Executor`, or any object with an
        ordered ``map(fn, items)``; default: serially).
    min_fraction : float
        Smallest drawn |magnitude| over the range's largest [-].
    pair_seeds : int, optional
        Seeds of the pair campaigns, from ``first_seed`` as well (default ``seeds``).
    keep : bool, optional
        Keep the campaign folders (default: when ``out`` is given).
    chunk : int, optional
        Campaigns handed to the executor at a time (default: all); ``progress`` is called
        with the partial result after each chunk (so a long bench can save it).
    second_round : bool
        The diagnosis's second round (``GapSettings.second_round``): it only adds ``also``.
    first_seed : int
        The first seed: a campaign depends only on its case and seed, so a long bench can
        be split by seed.
    family, plan_preset, visibility : str, str, (float, float), optional
        The campaigns' ``aero.family``, plan preset (instead of :func:`bench_plan`) and
        the range ``(lo, hi)`` [-] of the visibility their effect is sized to (module doc).
    resume : BenchResult or sequence of them, optional
        Earlier benches (e.g. their ``--json`` read back): their diagnosed campaigns that
        this bench would make again (:attr:`BenchCase.key`) are taken as they are, the
        rest are run (each with the same settings; each case keeps its code digest).

    Raises
    ------
    BenchError
        Unknown effects, base, family or preset; seeds < 1; a bad visibility; a ``resume`` of other settings.
    """
    tasks = bench_tasks(effects, seeds, base=base, pairs=pairs, null=null, out=out, min_fraction=min_fraction,
                        pair_seeds=pair_seeds, second_round=second_round, first_seed=first_seed, family=family,
                        plan_preset=plan_preset, visibility=visibility)
    settings = {**_bench_settings(tasks, _names(effects), seeds, first_seed, base, min_fraction, second_round),
                **_spec_settings(family, plan_preset, visibility)}
    skipped = {k: v for k, v in NOT_INJECTED.items() if k not in settings["effects"]}
    cases, todo = _resumed(tasks, resume, settings)
    order = {t.key: i for i, t in enumerate(tasks)}

    def result() -> BenchResult:
        return BenchResult(tuple(sorted(cases, key=lambda c: order[c.key])), settings, skipped)

    try:
        if cases and progress is not None:
            progress(result())
        for part in _in_chunks(todo, chunk, executor):
            cases += part
            if progress is not None:
                progress(result())
    finally:
        if out is None and not keep and tasks:
            shutil.rmtree(Path(tasks[0].folder).parent, ignore_errors=True)
    return result()


def _bench_settings(tasks: Sequence[CaseTask], names: Sequence[str], seeds: int, first_seed: int, base: str,
                    min_fraction: float, second_round: bool) -> dict[str, Any]:
    """The bench's ``settings`` (its document's; a resumed bench must agree with them)."""
    return {"effects": list(names), "seeds": int(seeds), "first_seed": int(first_seed), "base": base,
            "min_fraction": min_fraction, "second_round": bool(second_round),
            "pairs": [list(t.injected) for t in tasks if len(t.injected) > 1], "plan": bench_plan(),
            "plan_reach": {n: {"tag": t, **extra} for n, (t, extra) in PLAN_REACH.items()},
            "code": code_digest()}


def _spec_settings(family: str | None, plan_preset: str | None,
                   visibility: tuple[float, float] | None) -> dict[str, Any]:
    """The ``settings`` of the bench's spec and visibility (a preset replaces ``plan``)."""
    vis = list(_visibility(visibility)) if visibility is not None else None
    out: dict[str, Any] = {"family": family, "plan_preset": plan_preset, "visibility": vis}
    return {**out, "plan": {"preset": plan_preset}} if plan_preset is not None else out


def _resumed(tasks: Sequence[CaseTask], resume: BenchResult | Sequence[BenchResult] | None,
             settings: Mapping[str, Any]) -> tuple[list[BenchCase], list[CaseTask]]:
    """The campaigns of ``tasks`` taken from the benches ``resume``, and those to run."""
    earlier = [resume] if isinstance(resume, BenchResult) else list(resume or ())
    prior = {k: c for r in earlier for k, c in _resumable(r, settings).items()}
    return [prior[t.key] for t in tasks if t.key in prior], [t for t in tasks if t.key not in prior]


def _in_chunks(todo: Sequence[CaseTask], chunk: int | None, executor: Any):
    """The diagnosed campaigns of ``todo``, ``chunk`` at a time (default: all at once)."""
    step = int(chunk) if chunk else max(len(todo), 1)
    for i in range(0, len(todo), step):
        block = list(todo[i:i + step])
        part = list(executor.map(run_case, block) if executor is not None else map(run_case, block))
        if len(part) != len(block):
            raise RuntimeError(f"the executor returned {len(part)} results for {len(block)} campaigns")
        yield part


def _resumable(resume: BenchResult, settings: Mapping[str, Any]) -> dict[tuple, BenchCase]:
    """The diagnosed campaigns of an earlier bench, by :attr:`BenchCase.key` (its settings
    must agree with ``settings`` where they change a campaign's diagnosis)."""
    # an older bench without family, plan_preset or visibility ran with none of them
    old = {"family": None, "plan_preset": None, "visibility": None, **resume.settings}
    for k in ("base", "min_fraction", "second_round", "family", "plan_preset", "visibility"):
        if k in old and old[k] != settings[k]:
            raise BenchError(f"--resume: that bench ran with {k} = {old[k]!r}, this one with "
                             f"{settings[k]!r}; give the same settings or start a new bench")
    return {c.key: c for c in resume.cases if c.error is None and c.diagnosed != "error"}
