"""The base model of a diagnosis: what the caller gave, a better basin a candidate's
path found, and the winner's augmented model as a fit document."""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np

from ftbsysid.fits.result import Estimate, FitInfo, FitResult
from ftbsysid.gap.candidates import CandidateScore, Task, run_tasks
from ftbsysid.gap.data import GapData
from ftbsysid.gap.refit import EFFECT_UNITS, RefitResult, residuals_by_run
from ftbsysid.model import ModelParams, StaticTables
from ftbsysid.model.params import PACKED_NAMES, UNITS

__all__ = ["augmented_doc", "better_base", "resolve_base"]

#: The dynamic parameters a gap document reports for its base and augmented models.
DYNAMIC_NAMES = ("C_pd", "C_gd", "C_pdd", "D_pd", "D_gd", "D_gdd", "tau_phi", "tau_gamma", "tau_l", "tau_n")


def resolve_base(campaign: Any, base: Any, tables: Any,
                 say: Callable[[str], None]) -> tuple[ModelParams, StaticTables, dict[str, Any], dict[str, float], Any]:
    """(ModelParams, StaticTables, initial conditions, clock offsets, static database or
    None) of the base model.

    ``base`` is a ModelParams, a FreeFitResult, an Identification, a fit document or
    None (identified here); ``tables`` default to the fit's, else the static database
    built from the campaign. The database (given as ``tables``, the identification's, or
    built here) brings the table's uncertainty modes; None when only tables are known."""
    from ftbsysid.fits.free import FreeFitResult, base_params_from_run

    ics: dict[str, Any] = {}
    shifts: dict[str, float] = {}
    runs = list(getattr(campaign, "free", ())) or list(getattr(campaign, "step", ()))
    rig = base_params_from_run(runs[0]) if runs else ModelParams()
    if base is None:
        from ftbsysid.fits.pipeline import identify

        say("identifying the base model")
        ident = identify(campaign)
        base = ident
    db = tables if hasattr(tables, "region_modes") else None
    if hasattr(base, "free") and hasattr(base, "static"):  # Identification
        ident = base
        db = ident.static if db is None and tables is None else db
        if ident.free is not None:
            base = ident.free
        else:
            tables = tables if tables is not None else ident.static
            base = rig.replace(**{k: ident.step.value(k) for k in ("tau_l", "tau_n")}) if ident.step else rig
    if isinstance(base, FreeFitResult):
        params = base.params
        tables = tables if tables is not None else (base.tables if base.tables is not None else None)
        ics = {k: np.asarray(v, float) for k, v in base.initial_conditions.items()}
        for r in (getattr(base.result, "extra", None) or {}).get("per_run", []):
            if isinstance(r, Mapping) and r.get("clock_offset_s") is not None and "run_id" in r:
                shifts[str(r["run_id"])] = float(r["clock_offset_s"])
    elif isinstance(base, ModelParams):
        params = base
    elif isinstance(base, Mapping):
        src = base.get("parameters", base)
        vals = {}
        for k, v in src.items():
            if k in PACKED_NAMES:
                vals[k] = float(v["value"] if isinstance(v, Mapping) else v)
        params = rig.replace(**vals)
    else:
        raise TypeError(f"cannot use {type(base).__name__} as the base model")
    if tables is None:
        from ftbsysid.fits.static import build_static_database

        say("static database")
        tables = build_static_database(campaign)
        db = tables
    tables = tables.tables if hasattr(tables, "tables") and not isinstance(tables, StaticTables) else tables
    return params, tables, ics, shifts, db


def better_base(data: GapData, tables: StaticTables, base: Any, base_res: Mapping[str, np.ndarray],
                full: Mapping[str, Any], margin: float, max_nfev: int, executor: Any = None) -> RefitResult | None:
    """A better fit of the base model than ``base``, from the candidates' full fits.

    Each candidate's fit starts three ways (warm, through the horizons, from a scan) and
    can reach a basin of the globals and initial conditions that the base's own fit
    missed; with its effect set to zero it is then a base model better than ``base``,
    and the candidate's whole chi-square "gain" (and its LR p) is the basin's, not the
    effect's. So
    every candidate's fit is evaluated with its effect removed, and the best one, when
    it beats ``base`` by more than ``margin`` [chi-square units], is refitted as the
    base (warm). None when no candidate's path is better.
    """

    def chi2(r: Mapping[str, np.ndarray]) -> float:
        return float(sum(np.sum(v ** 2) for v in r.values()))

    c_base = chi2(base_res)
    best, c_best = None, c_base - margin
    for f in full.values():
        if f.floored:
            continue
        nil = RefitResult(None, f.theta, {}, f.ics, f.chi2, f.n, f.n_params, np.zeros((0, 0)), True, 0, f.shifts,
                          fixed=dict(f.fixed))
        c = chi2(residuals_by_run(data, tables, nil))
        if np.isfinite(c) and c < c_best:
            best, c_best = nil, c
    if best is None:
        return None
    task = Task(None, -1, data.run_ids, (), best.theta, {}, best.ics, max_nfev, warm_shifts=best.shifts,
                fixed=dict(base.fixed))
    new = run_tasks([task], data, tables, executor)[0].fit
    return new if new.chi2 < base.chi2 - margin else None


def augmented_doc(fit: Any, score: CandidateScore, colour: float, also: CandidateScore | None = None) -> dict[str, Any]:
    """The winner's model as a fit document (schema ftbsysid.fit/1); ``fit`` and
    ``score`` of the second round's effect with ``also`` the first round's winner (held
    in that fit)."""
    params = {n: Estimate(value=float(fit.theta[PACKED_NAMES.index(n)]), unit=UNITS.get(n, ""))
              for n in DYNAMIC_NAMES}
    for sc in ([also] if also is not None else []) + [score]:
        for n, e in sc.parameters.items():
            params[n] = Estimate(value=e["value"], stderr=e["stderr"], unit=EFFECT_UNITS.get(n, ""),
                                 fixed=bool(e.get("fixed", False)),
                                 note=f"effect {sc.name}" + (" (first round, held in the second)" if sc is also else "")
                                 + (" (held at 0: no run reaches where it acts)" if e.get("fixed") else ""))
    names = ([also.name] if also is not None else []) + [score.name]
    res = FitResult(kind="gap_augmented", parameters=params,
                    fit=FitInfo(cost=float(fit.chi2) / 2, iterations=int(fit.nfev), converged=bool(fit.converged),
                                status="ok" if fit.converged else "not converged", n_data=int(fit.n),
                                chisqr=float(fit.chi2), nvarys=int(fit.n_params)),
                    extra={"effect": "+".join(names), "effects": fit.effects().to_dict(), "noise_colour": colour})
    return res.to_dict()
