"""Output-error refit of the base model, with or without one unmodelled effect.

The residuals are :class:`ftbsysid.gap.problem.GapProblem`'s, the optimiser
:func:`ftbsysid.gap.lm.levenberg_marquardt`. A refit starts from the base fit (warm
start) and needs few iterations; its starting values and bounds of the effect fields are
:mod:`ftbsysid.gap.starts`'.

The clock offsets are the free fit's nuisance (``FreeFit(clock_offsets=True)``): the
suspension computer's channel (gamma) is aligned to the acquisition clock only to a
fraction of a sample, and a per-run time offset ``s_r`` of it, with the alignment's own
uncertainty as a Gaussian prior (``FreeRunData.clock_sigma``, a prior residual
``s_r / clock_sigma_r`` appended to the data residuals), keeps that misalignment out of
the base model's gap; without it a candidate with a free parameter (a residual gravity,
a lag) soaks up the excess and is "found" in data that have no effect.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.fits.free import NUISANCE_SCALE, PARAM_SCALE, default_parameters
from ftbsysid.fits.result import Estimate, FitInfo, FitResult, ResultView
from ftbsysid.gap import problem
from ftbsysid.gap.data import GapData
from ftbsysid.gap.lm import LMSolution, gram, levenberg_marquardt
from ftbsysid.gap.problem import GapProblem, effect_fields
from ftbsysid.gap.starts import EFFECT_BOUNDS, effect_start, unfitted_fields
from ftbsysid.model import ModelParams, StaticTables
from ftbsysid.model.effects import EFFECTS, Effects
from ftbsysid.model.params import FREE_FIT_NAMES, PACKED_NAMES, UNITS, pack_params

__all__ = ["RefitResult", "linearisation", "predictions_by_run", "refit", "residuals_by_run"]

#: Finite-difference steps of a free run's four initial conditions [rad, rad, rad/s, rad/s].
IC_STEPS = np.array([1e-5, 1e-5, 1e-4, 1e-4])

#: Units of the effects' magnitude fields (reports and fit documents).
EFFECT_UNITS = {"coulomb_roll": "N m", "coulomb_gamma": "N m", "tubing_k_roll": "N m/rad", "dI_A": "kg m^2",
                "dk_G": "N m", "tau_c": "s", "T_d": "s", "blowing_wn": "rad/s", "dC_pd_dcmu": "N m s",
                "dD_gd_dcmu": "N m s", "hysteresis_phi": "-", "hysteresis_gamma": "-", "bend_phi": "N m/rad^2",
                "bend_gamma": "N m/rad^2", "sensor_lag": "s", "accel_scale": "-"}


def _effect_scale(f: str, name: str) -> float:
    typ = dict(EFFECTS[name].typical)
    return max(abs(typ.get(f, 1.0)), 1e-6)


@dataclass(frozen=True)
class RefitResult(ResultView):
    """One refit.

    Attributes
    ----------
    effect : str or None
    theta : ndarray
        Packed model parameters (all of ``PACKED_NAMES``).
    values : dict
        Fitted effect fields [their units].
    ics : dict
        run_id -> (4,) initial conditions of the free runs.
    chi2 : float
        Sum of squared normalised residuals.
    n : int
        Number of residuals.
    n_params : int
        Fitted parameters (globals + effect + initial conditions).
    cov_effect : ndarray
        White-noise covariance of the effect fields (unscaled by colour).
    cov_model : ndarray
        White-noise covariance of the fitted globals and effect fields, in the order of
        ``model_names`` (the initial conditions marginalised).
    converged : bool
    nfev : int
    shifts : dict
        run_id -> fitted clock offset of the suspension channel (gamma) [s].
    floored : bool
        The effect's refit ended above the base and was replaced by the base (magnitudes
        0): the candidate is the base model.
    fixed : dict
        Fields of effects held in the model, not fitted (the second round of the
        diagnosis: the first round's winner) [their units].
    unfitted : tuple of str
        Fields of ``effect`` held at 0 because no run of the fit informs them
        (:func:`unfitted_fields`); their rows of ``cov_effect`` are NaN.
    start : str
        Which start of a candidate's full fit won
        (:data:`ftbsysid.gap.starts.START_LABELS`; "" where only one was tried).
    """

    effect: str | None
    theta: np.ndarray
    values: Mapping[str, float]
    ics: Mapping[str, np.ndarray]
    chi2: float
    n: int
    n_params: int
    cov_effect: np.ndarray
    converged: bool
    nfev: int
    shifts: Mapping[str, float] = field(default_factory=dict)
    floored: bool = False
    fixed: Mapping[str, float] = field(default_factory=dict)
    cov_model: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    model_names: tuple[str, ...] = ()
    unfitted: tuple[str, ...] = ()
    start: str = ""

    @property
    def fitted(self) -> tuple[str, ...]:
        """The effect's fields this fit estimated (its magnitude fields less ``unfitted``)."""
        return tuple(f for f in effect_fields(self.effect) if f not in self.unfitted)

    def anchor(self, inflate: float, colour: float = 1.0) -> dict[str, tuple[float, float]]:
        """A prior at this fit for refits of a part of its runs: name -> (value, inflate
        x its standard error, scaled by the residuals' colour) over the fitted globals and
        effect fields (see ``GapSettings.fold_anchor``)."""
        if not (inflate > 0) or not np.isfinite(inflate) or self.cov_model.shape[0] != len(self.model_names):
            return {}
        vals = {**{n: float(self.theta[PACKED_NAMES.index(n)]) for n in self.model_names if n in PACKED_NAMES},
                **{k: float(v) for k, v in self.values.items()}}
        sd = np.sqrt(np.clip(np.diag(self.cov_model), 0.0, None) * max(colour, 1.0))
        return {n: (vals[n], inflate * float(s)) for n, s in zip(self.model_names, sd)
                if n in vals and np.isfinite(s) and s > 0}

    @property
    def result(self) -> FitResult:
        """This refit as a fit document: the fitted globals and effect fields with their
        white-noise standard errors (the initial conditions and clock offsets are
        nuisances, left out), ``chisqr`` the cost minimised, ``nvarys`` every fitted
        parameter."""
        sd = np.sqrt(np.clip(np.diag(self.cov_model), 0.0, None)) if self.cov_model.size else np.zeros(0)
        err = dict(zip(self.model_names, (float(s) for s in sd))) if sd.size == len(self.model_names) else {}
        params: dict[str, Estimate] = {}
        for n in self.model_names:
            if n in PACKED_NAMES:
                params[n] = Estimate(value=float(self.theta[PACKED_NAMES.index(n)]), stderr=err.get(n),
                                     unit=UNITS.get(n, ""))
        for f in effect_fields(self.effect):
            fixed = f in self.unfitted or f not in err
            params[f] = Estimate(value=float(self.values.get(f, 0.0)), stderr=None if fixed else err[f],
                                 unit=EFFECT_UNITS.get(f, ""), fixed=fixed)
        for f, v in self.fixed.items():
            params.setdefault(f, Estimate(value=float(v), unit=EFFECT_UNITS.get(f, ""), fixed=True,
                                          note="held: another effect's field"))
        info = FitInfo(cost=float(self.chi2) / 2, iterations=int(self.nfev), converged=bool(self.converged),
                       status="ok" if self.converged else "not converged", n_data=int(self.n),
                       chisqr=float(self.chi2), nvarys=int(self.n_params))
        return FitResult(kind="gap_refit", parameters=params, fit=info,
                         extra={"effect": self.effect, "floored": bool(self.floored), "start": self.start})

    def effects(self) -> Effects:
        vals = {**dict(self.fixed), **dict(self.values)}
        return Effects(**vals) if vals else Effects()


def _vary_for(data: GapData) -> tuple[str, ...]:
    names: list[str] = []
    if data.free:
        names += list(FREE_FIT_NAMES)
    if data.step:
        names += ["tau_l", "tau_n"]
    return tuple(names)


def refit(data: GapData, tables: StaticTables, base: ModelParams | np.ndarray, effect: str | None = None,
          ics: Mapping[str, Any] | None = None, start: Mapping[str, float] | None = None,
          max_nfev: int = 20, vary: Sequence[str] | None = None, fix_globals: bool = False,
          horizons: Sequence[float] = (1.0,), shifts: Mapping[str, float] | None = None,
          clock_offsets: bool = True, fixed: Mapping[str, float] | None = None,
          anchor: Mapping[str, tuple[float, float]] | None = None) -> RefitResult:
    """Refit the base model (``effect=None``) or the base model plus ``effect`` to ``data``.

    Parameters
    ----------
    data : GapData
        Runs to fit.
    tables : StaticTables
        Static tables (held).
    base : ModelParams or packed vector
        Starting (warm) parameters; everything not varied is held there.
    effect : str, optional
        Name of the effect (a key of ``EFFECTS``) whose magnitude fields are fitted.
    ics : mapping, optional
        run_id -> starting initial conditions of free runs (default: from the data).
    start : mapping, optional
        Starting values of the effect fields (default :func:`effect_start`).
    max_nfev : int
        Iteration limit.
    vary : sequence of str, optional
        Global parameters fitted (default: the free-fit eight with free runs, tau_l
        and tau_n with step runs).
    fix_globals : bool
        Hold the globals and the effect (only the initial conditions are fitted): the
        held-out evaluation of a model fitted elsewhere.
    shifts : mapping, optional
        run_id -> starting clock offset of the suspension channel [s] (default 0).
    clock_offsets : bool
        Fit the per-run clock offset of the suspension channel (gamma) with its prior
        (see the module doc; default True).
    horizons : sequence of float
        Fractions of each free run fitted in turn (as in the free fit: divergent motion
        makes the output-error cost multimodal, the first part of a run keeps the start
        in the right basin); the last is always the whole run.
    fixed : mapping, optional
        Fields of other effects held in the model at these values [their units].
    anchor : mapping, optional
        name -> (mu, sigma): a Gaussian prior on fitted globals and effect fields [their
        units]. The cross-validation's fold refits are anchored at the full fit (see
        ``GapSettings.fold_anchor``). Its rows are not in the returned ``chi2``.
    """
    horizons = tuple(h for h in horizons if h < 1.0) + (1.0,)
    kw = dict(max_nfev=max_nfev, vary=vary, fix_globals=fix_globals, clock_offsets=clock_offsets, fixed=fixed,
              anchor=anchor)
    if len(horizons) > 1 and data.free:
        x_ics, x_s, vals, th = dict(ics or {}), dict(shifts or {}), dict(start or {}), base
        for h in horizons[:-1]:
            r = refit(data.head(h), tables, th, effect, ics=x_ics, start=vals or None, shifts=x_s, **kw)
            th, x_ics, vals, x_s = r.theta, dict(r.ics), dict(r.values), dict(r.shifts)
        return refit(data, tables, th, effect, ics=x_ics, start=vals or None, shifts=x_s, **kw)
    theta = pack_params(base) if isinstance(base, ModelParams) else np.asarray(base, float)
    vary = () if fix_globals else tuple(vary if vary is not None else _vary_for(data))
    all_fields = effect_fields(effect)
    unfitted = () if fix_globals else unfitted_fields(effect, data, tables)
    efields = tuple(f for f in all_fields if f not in unfitted)
    evals = dict(effect_start(effect) if effect else {})
    evals.update(start or {})
    evals.update({f: 0.0 for f in unfitted})
    # effect fields not fitted: all of them with the globals fixed, else the unfitted ones
    preset = {**dict(fixed or {}), **(evals if fix_globals else {f: 0.0 for f in unfitted})}
    prob = GapProblem(data, tables, theta, None if fix_globals else effect, vary,
                      effect_values=preset or None, clock_offsets=clock_offsets,
                      anchor=None if fix_globals else anchor, efields=() if fix_globals else efields)
    x0, lo, hi, scale, steps = _start_and_bounds(prob, data, theta, effect, vary, () if fix_globals else efields,
                                                 evals, ics, shifts)
    if prob.n_x == 0:
        r = prob.residual(x0)
        return RefitResult(effect, theta, {f: evals[f] for f in all_fields}, {}, float(r @ r), int(prob.n_data), 0,
                           np.zeros((0, 0)), True, 0, fixed=dict(fixed or {}), unfitted=unfitted)
    sol = levenberg_marquardt(prob.residual,
                              lambda v, r: prob.jac(v, np.where(v + steps > hi, -np.abs(steps), np.abs(steps)),
                                                    r if problem.FAST_JAC else None),
                              x0, lo, hi, scale, max_nfev)
    return _refit_result(prob, sol, data, effect, vary, efields, all_fields, unfitted, evals, fixed, fix_globals)


def _start_and_bounds(prob: GapProblem, data: GapData, theta: np.ndarray, effect: str | None, vary: Sequence[str],
                      efields: Sequence[str], evals: Mapping[str, float], ics: Mapping[str, Any] | None,
                      shifts: Mapping[str, float] | None) -> tuple[np.ndarray, ...]:
    """Start, bounds, scale and finite-difference steps of the parameter vector
    ``[globals, effect fields, initial conditions, clock offsets]``."""
    P = default_parameters(ModelParams(**{n: float(v) for n, v in zip(PACKED_NAMES, theta)}))
    lo = [P[n].min for n in vary]
    hi = [P[n].max for n in vary]
    x0 = [float(theta[PACKED_NAMES.index(n)]) for n in vary]
    scale = [max(abs(v), PARAM_SCALE.get(n, 1e-3)) for n, v in zip(vary, x0)]
    steps = [1e-4 * s for s in scale]
    for f in efields:
        b = EFFECT_BOUNDS.get(f, (-np.inf, np.inf))
        lo.append(b[0])
        hi.append(b[1])
        x0.append(float(np.clip(evals[f], b[0], b[1])))
        sc = _effect_scale(f, effect)
        scale.append(sc)
        steps.append(1e-3 * sc if f not in ("tau_c", "T_d") else 2e-4)
    for d in data.free:
        v = np.asarray((ics or {}).get(d.run_id, d.x0), float)
        x0 += list(v)
        lo += [-np.inf] * 4
        hi += [np.inf] * 4
        scale += list(NUISANCE_SCALE)
        steps += list(IC_STEPS)
    for r in range(prob.n_s):
        sp = float(prob.prob.s_prior[r])
        # within 20 prior sigma (the prior holds it far closer): a bound keeps a bad
        # first step from moving the output by more than the linear shift can describe
        x0.append(float(np.clip((shifts or {}).get(data.free[r].run_id, 0.0), -20 * sp, 20 * sp)))
        lo.append(-20 * sp)
        hi.append(20 * sp)
        scale.append(sp)
        steps.append(0.1 * sp)  # unused: the shift's Jacobian column is analytic
    lo_a, hi_a, scale_a, steps_a = (np.asarray(a, float) for a in (lo, hi, scale, steps))
    x0_a = np.clip(np.asarray(x0, float), lo_a + 1e-9 * scale_a, hi_a - 1e-9 * scale_a)
    # one-sided steps must stay inside the bounds
    steps_a = np.where(x0_a + steps_a > hi_a, -steps_a, steps_a)
    return x0_a, lo_a, hi_a, scale_a, steps_a


def _refit_result(prob: GapProblem, sol: LMSolution, data: GapData, effect: str | None, vary: Sequence[str],
                  efields: Sequence[str], all_fields: Sequence[str], unfitted: tuple[str, ...],
                  evals: Mapping[str, float], fixed: Mapping[str, float] | None, fix_globals: bool) -> RefitResult:
    """The :class:`RefitResult` of the optimiser's solution ``sol``: the covariance of the
    globals and effect fields from its Jacobian (the nuisances marginalised), the effect's
    over all its fields (NaN where a field was held at 0)."""
    x = sol.x
    th, eff, ic = prob.split(x)
    sh = prob.shifts(x)
    r = sol.fun[: sol.fun.size - prob.i_a.size]  # the anchor's rows are not data
    nm = prob.n_g + prob.n_e
    cov_m = np.zeros((nm, nm))
    if nm and not fix_globals:
        try:
            cov_m = np.linalg.pinv(gram(sol.jac)[0])[:nm, :nm]
        except np.linalg.LinAlgError:
            cov_m = np.full((nm, nm), np.nan)
    cov_e = cov_m[prob.n_g:, prob.n_g:]
    if unfitted:
        ix = [all_fields.index(f) for f in efields]
        cov_e = np.full((len(all_fields), len(all_fields)), np.nan)
        cov_e[np.ix_(ix, ix)] = cov_m[prob.n_g:, prob.n_g:]
    values = ({f: float(getattr(eff, f)) for f in all_fields} if not fix_globals
              else {f: float(evals[f]) for f in all_fields})
    return RefitResult(
        effect=effect, theta=th, values=values,
        ics={d.run_id: ic[i].copy() for i, d in enumerate(data.free)},
        chi2=float(r @ r), n=int(prob.n_data), n_params=int(prob.n_x), cov_effect=cov_e,
        converged=bool(sol.status > 0), nfev=int(sol.nfev),
        shifts={d.run_id: float(sh[i]) for i, d in enumerate(data.free) if i < sh.size},
        fixed=dict(fixed or {}), cov_model=cov_m, model_names=tuple(vary) + tuple(efields), unfitted=unfitted,
    )


def linearisation(data: GapData, tables: StaticTables, fit: RefitResult,
                  fixed: Mapping[str, float] | None = None) -> tuple[GapProblem, np.ndarray, np.ndarray]:
    """The base problem at ``fit`` (the effects ``fixed`` held, the globals a refit
    varies, every free run's initial conditions and clock offset), its parameter vector
    there and the Jacobian's finite-difference steps: where the screen
    (:mod:`ftbsysid.gap.screen`) linearises a round."""
    vary = _vary_for(data)
    prob = GapProblem(data, tables, fit.theta, None, vary, effect_values=dict(fixed or {}) or None)
    x0, _lo, _hi, _scale, steps = _start_and_bounds(prob, data, fit.theta, None, vary, (), {}, fit.ics, fit.shifts)
    return prob, x0, steps


def residuals_by_run(data: GapData, tables: StaticTables, fit: RefitResult) -> dict[str, np.ndarray]:
    """Normalised residuals (y - model) / sigma of every run under ``fit``: run_id ->
    (N, c) (free: the 4 ``FREE_CHANNELS`` over the whole free segment; step: M_phi, M_gamma over the
    compared window)."""
    prob = GapProblem(data, tables, fit.theta, None, ())
    eff = fit.effects()
    out: dict[str, np.ndarray] = {}
    if data.free:
        ic = np.vstack([fit.ics.get(d.run_id, d.x0) for d in data.free])
        sh = np.array([float(fit.shifts.get(d.run_id, 0.0)) for d in data.free]) if prob.n_s else None
        R = prob.free_residual(fit.theta, eff, ic, sh)
        for r, d in enumerate(data.free):
            out[d.run_id] = R[prob.prob.offsets[r]: prob.prob.offsets[r + 1]]
    if data.step:
        for s, p in zip(data.step, prob.step_predictions(fit.theta, eff)):
            out[s.run_id] = (s.y[s.win] - p[s.win]) / s.sigma
    return out


def predictions_by_run(data: GapData, tables: StaticTables, fit: RefitResult) -> dict[str, np.ndarray]:
    """Model outputs (unnormalised) on every run, same shapes as :func:`residuals_by_run`."""
    res = residuals_by_run(data, tables, fit)
    out = {}
    for d in data.free:
        out[d.run_id] = d.y - res[d.run_id] * d.sigma
    for s in data.step:
        out[s.run_id] = s.y[s.win] - res[s.run_id] * s.sigma
    return out

