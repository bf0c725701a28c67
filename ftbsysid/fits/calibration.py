"""Are the sigmas honest? Calibration studies of the free-motion fit on synthetic campaigns.

A calibration study makes the same campaign design many times with fresh random draws
(noise, instrument constants, clocks, release attitudes: everything the seed of
:func:`ftbsysid.datasets.make_campaign` drives), fits each one exactly as a user would,
and compares every estimate with the truth in units of its own sigma,
``z = (estimate - truth) / stderr``. Honest sigmas give ``P(|z| <= 1) ~ 0.683`` and
``P(|z| <= 2) ~ 0.954``; sigmas too small give fewer, sigmas too large give more.

>>> from ftbsysid.datasets import CampaignSpec
>>> from ftbsysid.parallel import Executor
>>> spec = CampaignSpec().updated({"model": {"C_pd": -8e-4}})          # doctest: +SKIP
>>> with Executor(workers=2) as ex:                                     # doctest: +SKIP
...     study = calibrate_free_fit(spec, seeds=range(100, 150), executor=ex)
>>> print(study.report())                                              # doctest: +SKIP

Each realisation is independent (a module-level task, so it runs on worker processes or
a Dask cluster through :class:`ftbsysid.parallel.Executor`); the result does not depend
on how it was run.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

#: Ideal fractions of |z| <= 1 and |z| <= 2 for Gaussian errors with honest sigmas.
IDEAL_COVERAGE = {1: 0.6827, 2: 0.9545}


@dataclass(frozen=True)
class Realisation:
    """One fitted synthetic campaign.

    Attributes
    ----------
    seed : int
        Seed of :func:`~ftbsysid.datasets.make_campaign`.
    ok : bool
        False when the campaign could not be made or fitted (``error`` says why).
    converged : bool
        The fit's own convergence flag.
    value, stderr, truth : dict
        Per fitted parameter [SI].
    error : str
        Why the realisation failed ("" when ok).
    lags : dict
        The blowing lags the fit was given, ``tau_l`` and ``tau_n`` [s].
    """

    seed: int
    ok: bool
    converged: bool = False
    value: Mapping[str, float] = field(default_factory=dict)
    stderr: Mapping[str, float] = field(default_factory=dict)
    truth: Mapping[str, float] = field(default_factory=dict)
    error: str = ""
    lags: Mapping[str, float] = field(default_factory=dict)

    def z(self, name: str) -> float:
        """(estimate - truth) / stderr of one parameter (NaN without a sigma)."""
        s = self.stderr.get(name, math.nan)
        return (self.value[name] - self.truth[name]) / s if s and math.isfinite(s) else math.nan


@dataclass(frozen=True)
class CalibrationResult:
    """Coverage of the truth by the reported sigmas over many realisations.

    Attributes
    ----------
    names : tuple of str
        Parameters studied.
    realisations : tuple of Realisation
        All of them, failed ones included.
    tables : str
        ``"true"``, ``"estimated"`` or ``"identified"``: what the fits were given as
        static tables and blowing lags (see :func:`calibrate_free_fit`).
    """

    names: tuple[str, ...]
    realisations: tuple[Realisation, ...]
    tables: str = "true"

    @property
    def good(self) -> tuple[Realisation, ...]:
        """Realisations that were fitted and converged."""
        return tuple(r for r in self.realisations if r.ok and r.converged)

    def z(self) -> np.ndarray:
        """(n_good, n_names) z-scores."""
        return np.array([[r.z(n) for n in self.names] for r in self.good], float).reshape(-1, len(self.names))

    def coverage(self, k: float) -> dict[str, float]:
        """Fraction of realisations with |z| <= k, per parameter."""
        z = self.z()
        return {n: float(np.mean(np.abs(z[:, j]) <= k)) if len(z) else math.nan for j, n in enumerate(self.names)}

    def z_mean(self) -> dict[str, float]:
        z = self.z()
        return {n: float(np.mean(z[:, j])) if len(z) else math.nan for j, n in enumerate(self.names)}

    def z_std(self) -> dict[str, float]:
        z = self.z()
        return {n: float(np.std(z[:, j], ddof=1)) if len(z) > 1 else math.nan for j, n in enumerate(self.names)}

    def z_abs_median(self) -> dict[str, float]:
        """Median |z| per parameter (0.674 for honest Gaussian sigmas)."""
        z = self.z()
        return {n: float(np.median(np.abs(z[:, j]))) if len(z) else math.nan for j, n in enumerate(self.names)}

    def worst(self) -> dict[str, tuple[float, int]]:
        """Largest |z| per parameter and the seed of its realisation ((NaN, -1) without one)."""
        z, seeds = self.z(), [r.seed for r in self.good]
        out: dict[str, tuple[float, int]] = {}
        for j, n in enumerate(self.names):
            a = np.abs(z[:, j])
            ok = np.isfinite(a)
            k = int(np.flatnonzero(ok)[np.argmax(a[ok])]) if ok.any() else -1
            out[n] = (float(a[k]), seeds[k]) if k >= 0 else (math.nan, -1)
        return out

    def relative_sigma(self) -> dict[str, float]:
        """Median of stderr / |truth| per parameter [-] (how well the design informs it)."""
        out = {}
        for n in self.names:
            v = [r.stderr.get(n, math.nan) / abs(r.truth[n]) for r in self.good if r.truth.get(n)]
            v = [x for x in v if math.isfinite(x)]
            out[n] = float(np.median(v)) if v else math.nan
        return out

    def failures(self) -> list[str]:
        """One line per realisation that failed or did not converge."""
        return [f"seed {r.seed}: {r.error or 'not converged'}" for r in self.realisations
                if not (r.ok and r.converged)]

    def rows(self) -> list[dict[str, Any]]:
        """The table behind ``report`` and ``to_dict``: one row per parameter."""
        c1, c2, m, s = self.coverage(1), self.coverage(2), self.z_mean(), self.z_std()
        med, worst, rel = self.z_abs_median(), self.worst(), self.relative_sigma()
        return [{"name": n, "within_1_sigma": c1[n], "within_2_sigma": c2[n], "z_mean": m[n], "z_std": s[n],
                 "z_abs_median": med[n], "z_abs_worst": worst[n][0], "worst_seed": worst[n][1],
                 "relative_sigma": rel[n]}
                for n in self.names]

    def to_dict(self) -> dict[str, Any]:
        from ftbsysid.util import jsonable

        return jsonable({
            "tables": self.tables,
            "n_realisations": len(self.realisations),
            "n_good": len(self.good),
            "ideal": {"within_1_sigma": IDEAL_COVERAGE[1], "within_2_sigma": IDEAL_COVERAGE[2]},
            "parameters": self.rows(),
            "failures": self.failures(),
            "seeds": [r.seed for r in self.realisations],
        })

    def report(self) -> str:
        lines = [f"calibration of the free fit ({self.tables} static tables): {len(self.good)} of "
                 f"{len(self.realisations)} realisations fitted and converged",
                 f"  {'parameter':<10}{'|z|<=1':>8}{'|z|<=2':>8}{'mean z':>8}{'std z':>7}"
                 f"{'med |z|':>9}{'worst |z| (seed)':>18}{'sigma/|truth|':>15}"
                 f"   (ideal {IDEAL_COVERAGE[1]:.2f}, {IDEAL_COVERAGE[2]:.2f}, 0, 1, 0.67)"]
        for r in self.rows():
            lines.append(f"  {r['name']:<10}{r['within_1_sigma']:>8.2f}{r['within_2_sigma']:>8.2f}"
                         f"{r['z_mean']:>+8.2f}{r['z_std']:>7.2f}{r['z_abs_median']:>9.2f}"
                         f"{r['z_abs_worst']:>10.2f} ({r['worst_seed']:>5}){r['relative_sigma']:>15.3f}")
        lines += [f"  failed: {f}" for f in self.failures()]
        return "\n".join(lines)


#: What a study gives each fit as static tables and blowing lags (see ``calibrate_free_fit``).
TABLE_SOURCES = ("true", "estimated", "identified")


@dataclass(frozen=True)
class _Task:
    seed: int
    spec: Any
    tables: str
    fit_kwargs: Mapping[str, Any]
    names: tuple[str, ...]


def _fit_inputs(tables: str, camp: Any, truth: Any) -> tuple[Any, Any]:
    """The static tables and the blowing lags one fit is given (``calibrate_free_fit``)."""
    m = truth.spec.model
    if tables == "true":
        return truth.tables(), {"tau_l": m.tau_l, "tau_n": m.tau_n}
    from ftbsysid.fits.static import build_static_database

    static = build_static_database(camp)
    if tables == "estimated":
        return static, {"tau_l": m.tau_l, "tau_n": m.tau_n}
    from ftbsysid.fits.step import StepFit

    return static, StepFit().fit(camp.step)


def _one(task: _Task) -> Realisation:
    """Make, read and fit one campaign (module level: runs in worker processes)."""
    from ftbsysid.datasets import load_truth, make_campaign
    from ftbsysid.fits.free import FreeFit, blowing_lags
    from ftbsysid.ingest import load_campaign

    tmp = Path(tempfile.mkdtemp(prefix=f"ftbsysid_calib_{task.seed}_"))
    try:
        out = tmp / "campaign"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            make_campaign(out, seed=task.seed, spec=task.spec, truth_series=False)
            truth = load_truth(out)
            camp = load_campaign(out)
            static, blowing = _fit_inputs(task.tables, camp, truth)
            kw = {"divergence": False, **dict(task.fit_kwargs)}
            res = FreeFit(**kw).fit(camp, static, blowing=blowing)
        m = truth.spec.model
        p = res.result.parameters
        names = [n for n in task.names if n in p and not p[n].fixed]
        return Realisation(
            seed=task.seed, ok=True, converged=bool(res.result.fit.converged),
            value={n: float(p[n].value) for n in names},
            stderr={n: float(p[n].stderr) if p[n].stderr is not None else math.nan for n in names},
            truth={n: float(getattr(m, n)) for n in names},
            lags={k: float(v) for k, v in blowing_lags(blowing).items()},
        )
    except Exception as exc:  # noqa: BLE001 - a failed realisation is counted and reported
        return Realisation(seed=task.seed, ok=False, error=f"{type(exc).__name__}: {exc}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def calibrate_free_fit(spec: Any, seeds: Iterable[int], *, tables: str = "true",
                       fit_kwargs: Mapping[str, Any] | None = None,
                       names: Sequence[str] | None = None,
                       executor: Callable[..., Iterable[Realisation]] | None = None) -> CalibrationResult:
    """Fit many realisations of one campaign design and count how often sigma covers the truth.

    Parameters
    ----------
    spec : CampaignSpec
        The design and the truth (change the truth away from the paper's values).
    seeds : iterable of int
        One realisation per seed.
    tables : {"true", "estimated", "identified"}
        Give each fit the campaign's true static tables (tests the output-error fit and
        its Cramer-Rao bound alone), or the database built from its static runs (tests
        the table uncertainty too; the design needs static runs); both with the true
        blowing lags. ``"identified"`` is the chain a user has: the database from the
        static runs and the lags from the campaign's own step runs
        (:class:`~ftbsysid.fits.step.StepFit`, passed as ``blowing=``), so the lags'
        error is in the estimates too (the design needs static and step runs).
    fit_kwargs : mapping, optional
        Settings of :class:`~ftbsysid.fits.free.FreeFit` (default ones otherwise; the
        divergence check is off unless asked for).
    names : sequence of str, optional
        Parameters to study (default: ``FREE_FIT_NAMES``).
    executor : callable, optional
        ``map``-like callable, e.g. :class:`ftbsysid.parallel.Executor`; default the
        builtin ``map``.

    Returns
    -------
    CalibrationResult
    """
    from ftbsysid.model.params import FREE_FIT_NAMES

    if tables not in TABLE_SOURCES:
        raise ValueError(f"tables must be one of {TABLE_SOURCES}, not {tables!r}")
    names = tuple(names or FREE_FIT_NAMES)
    tasks = [_Task(int(s), spec, tables, dict(fit_kwargs or {}), names) for s in seeds]
    results = list((executor or map)(_one, tasks))
    return CalibrationResult(names=names, realisations=tuple(results), tables=tables)
