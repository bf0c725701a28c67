"""The free-motion estimator: :class:`FreeFit` and its :class:`FreeFitResult`.

:meth:`FreeFit.fit` is a sequence of named steps: prepare the runs, choose the table
modes, set up the parameters and the problem, minimise over horizons and starts,
refine the informed table directions, then the uncertainty, the warnings, the
document and the divergence check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.fits.free import diagnostics as diag
from ftbsysid.fits.free.covariance import Uncertainty, bootstrap_sd, fit_uncertainty
from ftbsysid.fits.free.data import (
    OUTPUT_COLUMNS,
    FreeFitError,
    FreeRunData,
    base_params_from_run,
    blowing_lags,
    prepare_free_runs,
)
from ftbsysid.fits.free.problem import N_NUISANCE, OutputErrorProblem
from ftbsysid.fits.free.solve import MAX_NFEV, minimise
from ftbsysid.fits.free.starts import (
    Bounds,
    apply_user_params,
    default_parameters,
    equation_error_start,
    initial_vector,
    start_points,
)
from ftbsysid.fits.free.support import support_warnings
from ftbsysid.fits.free.tables import fallback_warnings, fitted_tables, refit_informed, select_modes
from ftbsysid.fits.result import Estimate, FitInfo, FitResult, Provenance, ResultView
from ftbsysid.model import ModelParams, StaticTables
from ftbsysid.model.params import PACKED_NAMES, UNITS
from ftbsysid.uncertainty.colored import correlation


@dataclass(frozen=True)
class FreeFitResult(ResultView):
    """What :meth:`FreeFit.fit` found.

    The common result surface (``parameters``, ``stderr``, ``correlation``, ...,
    ``to_dict()``, ``report()``) comes from :class:`~ftbsysid.fits.result.ResultView`.

    Attributes
    ----------
    result : FitResult
        The documented result (kind ``"free"``): parameters with stderr (Cramer-Rao,
        coloured-residual corrected, plus the propagated table uncertainty),
        ``stderr_white`` and ``stderr_bootstrap``, correlation, fit status, divergence.
    params : ModelParams
        All model parameters with the fitted ones in place.
    names : tuple of str
        The fitted global parameters, in the order of ``cov``.
    cov : ndarray
        Their covariance (total) [SI^2].
    cov_parts : dict
        ``"crb"`` (coloured), ``"white"``, ``"tables"`` (propagated) covariances [SI^2].
    initial_conditions : dict
        run_id -> (phi0, gamma0, phi_d0, gamma_d0) [rad, rad/s].
    z : ndarray
        Fitted table-mode coefficients [-] (empty unless ``refine_static``).
    tables : StaticTables
        The static tables the fit ended with (refined by z): simulate with these.
    """

    result: FitResult
    params: ModelParams
    names: tuple[str, ...]
    cov: np.ndarray
    cov_parts: Mapping[str, np.ndarray]
    initial_conditions: Mapping[str, tuple[float, float, float, float]]
    z: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tables: StaticTables | None = None


@dataclass
class _Fitting:
    """What the steps of one :meth:`FreeFit.fit` hand on to each other."""

    data: list[FreeRunData]
    tables: StaticTables
    theta: np.ndarray
    vary: list[int]
    names: tuple[str, ...]
    modes: tuple[Any, ...]
    prob: OutputErrorProblem
    x0: np.ndarray
    bounds: Bounds
    found: list[Any] = field(default_factory=list)
    iterations: int = 0
    lis_info: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def sol(self) -> Any:
        """The best minimum."""
        return self.found[0]


class FreeFit:
    """Output-error fit of the free-motion parameters.

    Settings go in ``FreeFit(...)``, data in :meth:`fit`, which returns the
    :class:`FreeFitResult` and keeps it as ``result_`` (scikit-learn's habit).

    Parameters
    ----------
    params : lmfit.Parameters or mapping, optional
        Overrides of starting values, bounds and which parameters vary (any model.md
        name; by default the eight of ``FREE_FIT_NAMES`` vary from generic starting
        values and the rig constants are fixed at the file's values).
    outputs : sequence of str
        Fitted outputs: ``phi`` and ``gamma`` (default), optionally also ``gamma_dd``,
        ``M_phi``, ``M_gamma``, each weighted by its noise measured before release.
    refine_static : bool
        Fit the static table jointly with the dynamic parameters (default): the
        no-blowing table's posterior from the static holds, decomposed into modes over
        the nodes the free runs visit (``StaticDatabase.region_modes``), enters with its
        N(0, 1) prior, so the free runs correct the table where they see it and the
        bound carries what they cannot tell apart. With ``False`` the table is held and
        its uncertainty only propagated to first order, which for divergent motion is
        far outside its linear range.
    n_refine : int, optional
        How many modes to refine (the leading ones). Default: with region modes the
        ``REFINE_PER_CHANNEL`` leading ones of each channel, the rest of them (down to
        ``1 - REGION_FRACTION`` of the region's variance) propagated; otherwise all.
    propagate_tables : bool
        Add the first-order effect of the table uncertainty (all modes not refined) to
        the parameter covariance.
    bootstrap : int
        Number of bootstrap resamples over runs (0: none).
    seed : int
        Seed of the bootstrap.
    executor : callable, optional
        ``map``-like callable ``f(fn, *iterables)`` the bootstrap refits run through, e.g.
        :class:`ftbsysid.parallel.Executor` (local processes or a Dask cluster); default
        the builtin ``map``. The resamples are drawn here, so the result does not
        depend on it.
    max_nfev : int
        Budget of residual evaluations of each solve (each start over each horizon;
        the refit on the informed table directions gets twice as much). A solve that
        spends it inside the bounds is continued with the same budget, up to
        :data:`ftbsysid.fits.free.solve.CONTINUATIONS` times.
    effects : Effects, optional
        Unmodelled effects to include in the model (gap diagnosis).
    start : {"equation_error", "generic"}
        Starting values: from an equation-error regression on the balance moments
        (default), or generic ones (zero damping, 30 ms lags); ``params`` overrides both.
    horizons : sequence of float
        Fractions of each run fitted in turn (the last is always the whole run).
    divergence : bool
        Run the divergence check (:mod:`ftbsysid.fits.divergence`) on the result.
    starts : int
        Number of starting points (the first from ``start``, the second generic, the
        rest random about the first); the lowest minimum wins, and a second minimum that
        fits about as well but lies far away is reported as a warning.
    clock_offsets : bool
        Fit a time offset per run between the suspension computer's channels (gamma,
        gamma_dd) and the acquisition clock (default). The roll-coupling derivatives
        C_pd and C_gd are precise enough that the sync line's residual misalignment
        moves them by a sigma or more, so the offset is estimated, with the alignment's
        own uncertainty as prior (:func:`clock_offset_sigma`), and its uncertainty
        enters theirs. The values are in ``extra["per_run"]``
        (``clock_offset_s``, ``clock_offset_stderr_s``).
    """

    def __init__(self, params: Any = None, *, outputs: Sequence[str] = ("phi", "gamma"),
                 refine_static: bool = True, n_refine: int | None = None, propagate_tables: bool = True,
                 bootstrap: int = 0, seed: int = 0, max_nfev: int = MAX_NFEV, effects: Any = None,
                 start: str = "equation_error", horizons: Sequence[float] = (0.5, 1.0),
                 divergence: bool = True, starts: int = 2, executor: Any = None, clock_offsets: bool = True) -> None:
        unknown = set(outputs) - set(OUTPUT_COLUMNS)
        if unknown:
            raise ValueError(f"unknown output(s) {sorted(unknown)}; choose from {sorted(OUTPUT_COLUMNS)}")
        self.params = params
        self.outputs = tuple(outputs)
        self.refine_static = refine_static
        self.n_refine = n_refine
        self.propagate_tables = propagate_tables
        self.bootstrap = bootstrap
        self.executor = executor
        self.seed = seed
        self.max_nfev = max_nfev
        self.effects = effects
        if start not in ("equation_error", "generic"):
            raise ValueError("start must be 'equation_error' or 'generic'")
        self.start = start
        self.divergence = divergence
        self.clock_offsets = bool(clock_offsets)
        self.starts = max(1, int(starts))
        self.horizons = tuple(horizons) if horizons and horizons[-1] >= 1.0 else (*tuple(horizons or ()), 1.0)


    def fit(self, runs: Any, static: Any, blowing: Any = None, base: ModelParams | None = None,
            provenance: Provenance | None = None) -> FreeFitResult:
        """Fit all free runs at once.

        Parameters
        ----------
        runs : Campaign or sequence of Run
            Free runs (a Campaign's ``free`` runs are taken).
        static : StaticDatabase or StaticTables
            Static tables; a database also brings the table-uncertainty modes.
        blowing : step-fit result, fit document or mapping, optional
            tau_l, tau_n [s] (they matter only for runs with blowing).
        base : ModelParams, optional
            Fixed parameters [SI]; default: the rig constants of the first run.
        provenance : Provenance, optional
            Default: collected from the fitted files.

        Returns
        -------
        FreeFitResult
            Also kept as ``self.result_``.

        Raises
        ------
        FreeFitError
            No free runs, or runs that cannot be fitted.
        """
        runs = list(runs.free) if hasattr(runs, "free") else list(runs)
        if not runs:
            raise FreeFitError("no free runs to fit")
        tables = static.tables if hasattr(static, "tables") else static
        data = prepare_free_runs(runs, self.outputs)
        modes, n_lead = select_modes(static, data, self.refine_static)
        base = base or base_params_from_run(runs[0], **blowing_lags(blowing))
        P = self._parameters(data, tables, base)
        fitting = self._set_up(data, tables, P, modes, n_lead)
        fitting.notes = fallback_warnings(static, data, n_lead, self.refine_static)
        self._minimise(fitting)
        if n_lead is not None and self.n_refine is None and len(modes) > fitting.prob.n_z:
            self._refine_informed(fitting)
        unc = fit_uncertainty(fitting.prob, fitting.sol.x, fitting.bounds.steps, len(fitting.modes),
                              self.propagate_tables)
        self.result_ = self._conclude(fitting, unc, static, provenance)
        return self.result_

    # -- the steps of fit, in order ---------------------------------------------------
    def _parameters(self, data: list[FreeRunData], tables: StaticTables, base: ModelParams) -> Any:
        """lmfit Parameters: defaults, the equation-error start, the caller's settings."""
        P = default_parameters(base)
        start = equation_error_start(data, tables, base) if self.start == "equation_error" else None
        if start:
            for n, v in start.items():
                if P[n].vary:
                    P[n].set(value=float(np.clip(v, P[n].min, P[n].max)))
        apply_user_params(P, self.params)
        return P

    def _problem(self, data: list[FreeRunData], tables: StaticTables, theta: np.ndarray, vary: list[int],
                 modes: Sequence[Any], n_z: int, mode_coef: Sequence[np.ndarray] | None = None,
                 levels: np.ndarray | None = None) -> OutputErrorProblem:
        """The output-error problem of this fit on ``modes`` (the first ``n_z`` fitted;
        ``mode_coef`` their packed node data on the cmu ``levels`` when known)."""
        return OutputErrorProblem(data, tables, theta, vary, self.outputs, modes, n_z, _effects_array(self.effects),
                                  self.clock_offsets, mode_coef=mode_coef, levels=levels)

    def _set_up(self, data: list[FreeRunData], tables: StaticTables, P: Any, modes: tuple[Any, ...],
                n_lead: int | None) -> _Fitting:
        """The varied parameters, the number of refined modes, the problem, the first
        start and the bounds."""
        theta = np.array([P[n].value for n in PACKED_NAMES], float)
        vary = [i for i, n in enumerate(PACKED_NAMES) if P[n].vary]
        names = tuple(PACKED_NAMES[i] for i in vary)
        n_def = len(modes) if n_lead is None else n_lead
        n_z = (n_def if self.n_refine is None else min(self.n_refine, len(modes))) if self.refine_static else 0
        prob = self._problem(data, tables, theta, vary, modes, n_z)
        x0, bounds = initial_vector(P, names, data, n_z, prob.n_s)
        return _Fitting(data=data, tables=tables, theta=theta, vary=vary, names=names, modes=modes, prob=prob,
                        x0=x0, bounds=bounds)

    def _minimise(self, fitting: _Fitting) -> None:
        """Every start over the horizons; the lowest minimum first in ``found``."""
        f = fitting
        starts = start_points(f.x0, f.names, f.bounds, self.starts, self.params or (), self.seed)
        fitting.found, fitting.iterations = minimise(
            lambda data: self._problem(data, f.tables, f.theta, f.vary, f.modes, f.prob.n_z, f.prob.mode_coef,
                                       f.prob.levels),
            f.prob, starts,
            self.horizons, f.bounds, self.max_nfev)

    def _refine_informed(self, fitting: _Fitting) -> None:
        """Refit with the table directions these runs inform refined, not the largest."""
        f = fitting
        ref = refit_informed(f.prob, f.sol, f.modes, f.bounds, 2 * self.max_nfev,
                             lambda modes, n_z, coef: self._problem(f.data, f.tables, f.theta, f.vary, modes, n_z,
                                                                    coef, f.prob.levels))
        if ref is None:
            return
        sol, fitting.prob, fitting.modes, _, fitting.bounds, fitting.lis_info = ref
        fitting.iterations += fitting.lis_info["refit_iterations"]
        fitting.found[0] = sol

    def _conclude(self, fitting: _Fitting, unc: Uncertainty, static: Any,
                  provenance: Provenance | None) -> FreeFitResult:
        """Bootstrap, warnings, the document, the divergence check, the result."""
        prob, sol, names, data = fitting.prob, fitting.sol, fitting.names, fitting.data
        x = sol.x
        converged = bool(sol.status > 0)
        corr = correlation(unc.cov)
        boot_sd, warns = self._bootstrap_and_warnings(fitting, unc, corr)
        theta_hat = fitting.theta.copy()
        theta_hat[fitting.vary] = x[: len(names)]
        fitted = ModelParams(**{n: float(v) for n, v in zip(PACKED_NAMES, theta_hat)})
        ic = x[len(names): len(names) + N_NUISANCE * len(data)].reshape(len(data), N_NUISANCE)
        z = x[prob.i_z: prob.i_s]
        shifts = prob.clock_shifts(x)
        shift_sd = np.sqrt(np.clip(np.diag(unc.crb.cov)[prob.i_s: prob.i_s + prob.n_s], 0.0, None))
        warns = diag.misfit_warnings(data, prob.per_run(unc.resid), self.outputs) + warns
        warns += diag.clock_warnings(data, shifts, shift_sd, prob.n_s)
        warns += support_warnings(static, data, names, unc.sig, unc.var_table)
        res = FitResult(
            kind="free", parameters=_estimates(names, x, unc, boot_sd, fitted), correlation_names=names,
            correlation=corr,
            fit=FitInfo(cost=float(sol.cost), rms=_rms(unc.resid, self.outputs), iterations=fitting.iterations,
                        converged=converged, status="ok" if converged else "not converged",
                        warnings=tuple(warns), n_data=int(unc.resid.size), n_runs=len(data),
                        chisqr=2.0 * float(sol.cost), nvarys=int(prob.n_x)),
            extra=self._extra(fitting, unc, ic, z, shifts, shift_sd),
            provenance=provenance or Provenance.collect([d.path for d in data], seed=self.seed),
        )
        fit_tables = fitted_tables(fitting.tables, prob, z)
        if self.divergence:
            res = replace(res, divergence=diag.run_divergence_check(fitted, fit_tables, static, prob, x, unc,
                                                                    names, converged))
        return FreeFitResult(
            result=res, params=fitted, names=names, cov=unc.cov,
            cov_parts={"crb": unc.cov_crb, "white": unc.cov_white, "tables": unc.cov_tab},
            initial_conditions={d.run_id: tuple(float(v) for v in ic[r]) for r, d in enumerate(data)},
            z=z, tables=fit_tables,
        )

    def _bootstrap_and_warnings(self, fitting: _Fitting, unc: Uncertainty,
                                corr: np.ndarray) -> tuple[np.ndarray | None, list[str]]:
        """The bootstrap sigmas (None without bootstrap) and the warnings about the
        optimiser, the bootstrap, other minima and the uncertainty, in that order."""
        prob, sol, names, data = fitting.prob, fitting.sol, fitting.names, fitting.data
        warns = diag.optimiser_warnings(sol, names, fitting.bounds)
        boot_sd = None
        if self.bootstrap and len(data) >= 2:
            boot_sd, nfail = bootstrap_sd(prob, sol.x, fitting.bounds, self.outputs, self.bootstrap, self.seed,
                                          self.executor)
            warns += diag.bootstrap_warnings(boot_sd, nfail, self.bootstrap, unc.cov_crb, names, len(data))
        warns += diag.second_minimum_warnings(fitting.found, names, unc.sig)
        warns += diag.uncertainty_warnings(names, sol.x, unc, corr)
        return boot_sd, warns + fitting.notes

    def _extra(self, fitting: _Fitting, unc: Uncertainty, ic: np.ndarray, z: np.ndarray, shifts: np.ndarray,
               shift_sd: np.ndarray) -> dict[str, Any]:
        """The document's fit-specific part: noise, sigma parts, per-run values, modes."""
        prob, names, data = fitting.prob, fitting.names, fitting.data
        n_s = prob.n_s
        noise = {f"{k}_noise": float(np.sqrt(np.mean(np.concatenate([d.sigma[i:i + 1] ** 2 for d in data]))))
                 for i, k in enumerate(self.outputs)}
        return {
            "outputs": list(self.outputs),
            "noise": noise,
            "lag_cutoff": list(unc.crb.max_lag),
            "sigma_parts": {n: {"crb": float(math.sqrt(max(unc.cov_crb[j, j], 0))),
                                "white": float(math.sqrt(max(unc.cov_white[j, j], 0))),
                                "tables": float(math.sqrt(max(unc.cov_tab[j, j], 0))),
                                "table_total": float(math.sqrt(unc.var_table[j])) if unc.var_table is not None
                                else None} for j, n in enumerate(names)},
            "per_run": [
                {"run_id": d.run_id, "file": d.path, "t_release": d.t0, "n_samples": int(d.t.size),
                 "phi0": float(ic[r, 0]), "gamma0": float(ic[r, 1]), "phi_d0": float(ic[r, 2]),
                 "gamma_d0": float(ic[r, 3]),
                 "clock_offset_s": float(shifts[r]) if n_s else None,
                 "clock_offset_stderr_s": float(shift_sd[r]) if n_s else None,
                 "rms": _rms(rr, self.outputs)}
                for r, (d, rr) in enumerate(zip(data, prob.per_run(unc.resid)))
            ],
            "table_modes": {"refined": int(prob.n_z), "propagated": len(unc.k_prop),
                            "z": z.tolist(), **fitting.lis_info},
        }


def _estimates(names: Sequence[str], x: np.ndarray, unc: Uncertainty, boot_sd: np.ndarray | None,
               fitted: ModelParams) -> dict[str, Estimate]:
    """The fitted globals with their sigmas, then the blowing lags and rig damping held."""
    params: dict[str, Estimate] = {}
    for j, n in enumerate(names):
        params[n] = Estimate(value=float(x[j]), stderr=float(unc.sig[j]), unit=UNITS.get(n, ""),
                             stderr_white=float(math.sqrt(max(unc.cov_white[j, j], 0.0))),
                             stderr_bootstrap=None if boot_sd is None else float(boot_sd[j]),
                             stderr_table=None if unc.var_table is None else float(math.sqrt(unc.var_table[j])))
    for n in ("tau_l", "tau_n", "C_F", "D_F"):
        if n not in params:
            params[n] = Estimate(value=float(getattr(fitted, n)), unit=UNITS.get(n, ""), fixed=True)
    return params


def _rms(resid: np.ndarray, outputs: Sequence[str]) -> dict[str, float]:
    """Residual rms per output [SI]."""
    return {k: float(np.sqrt(np.mean(resid[:, i] ** 2))) for i, k in enumerate(outputs)}


def _effects_array(effects: Any) -> np.ndarray:
    """The kernel array of the unmodelled effects (none: the plain model)."""
    from ftbsysid.model.effects import NO_EFFECTS_ARRAY

    return NO_EFFECTS_ARRAY if effects is None else effects.kernel_array()
