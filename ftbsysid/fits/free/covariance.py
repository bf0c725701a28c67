"""The free fit's uncertainty: coloured Cramer-Rao bound, propagated table modes, bootstrap.

Sigma = Cramer-Rao bound with Morelli and Klein's coloured-residual correction
(:mod:`ftbsysid.uncertainty.colored`) over all unknowns, with the priors of the refined
table modes and clock offsets; the table modes not refined are propagated to first
order, d theta / d z = -(S^T W S)^-1 S^T W dy/dz, because they move the outputs little.
A bootstrap over runs is a second opinion on the data part.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from typing import Any, Callable, Sequence

import numpy as np

from ftbsysid.fits.free.problem import N_NUISANCE, NUISANCE_SCALE, NUISANCE_STEPS, OutputErrorProblem
from ftbsysid.fits.free.starts import Bounds
from ftbsysid.uncertainty.colored import CramerRao, cramer_rao


@dataclass(frozen=True)
class Uncertainty:
    """Covariances of a free fit's global parameters.

    Attributes
    ----------
    crb : CramerRao
        The bound over all unknowns x (globals, nuisances, z, clock offsets).
    cov_crb, cov_white, cov_tab : ndarray
        The globals' coloured bound, white bound and propagated table part [SI^2].
    cov : ndarray
        Their total, ``cov_crb + cov_tab`` [SI^2].
    var_table : ndarray
        Variance of each global the table adds [SI^2]: the propagated part plus what the
        refined modes add to the bound (``cov_crb`` less the bound with them held).
    sig : ndarray
        Sigma of each global parameter [SI].
    k_prop : list of int
        The table modes propagated.
    A_glob : ndarray
        (n_g, len(k_prop)) shift of the globals per prior sigma of each propagated mode.
    resid : ndarray
        (N_total, no) unweighted residual at the fit [SI].
    """

    crb: CramerRao
    cov_crb: np.ndarray
    cov_white: np.ndarray
    cov_tab: np.ndarray
    cov: np.ndarray
    sig: np.ndarray
    k_prop: list[int]
    A_glob: np.ndarray
    resid: np.ndarray
    var_table: np.ndarray | None = None


def refined_table_variance(crb: CramerRao, sens_w: Sequence[np.ndarray], res_w: Sequence[np.ndarray],
                           prior: np.ndarray, prob: OutputErrorProblem) -> np.ndarray:
    """Variance of each global the refined table modes add: the coloured bound over all
    unknowns less the one with the modes held at their fit [SI^2]."""
    g = np.arange(prob.n_g)
    if not prob.n_z:
        return np.zeros(prob.n_g)
    keep = np.r_[0:prob.i_z, prob.i_z + prob.n_z:prob.n_x]
    held = cramer_rao([s[:, :, keep] for s in sens_w], res_w, np.ones(prob.no),
                      prior_information=prior[np.ix_(keep, keep)] if prob.n_s else None)
    return np.clip(np.diag(crb.cov)[g] - np.diag(held.cov)[g], 0.0, None)


def fit_uncertainty(prob: OutputErrorProblem, x: np.ndarray, steps: np.ndarray, n_modes: int,
                    propagate_tables: bool) -> Uncertainty:
    """Coloured Cramer-Rao over all x, then the globals' block plus the propagated modes.

    Parameters
    ----------
    prob : OutputErrorProblem
    x : ndarray
        The fitted unknowns.
    steps : ndarray
        Finite-difference steps of x.
    n_modes : int
        Number of table modes (the first ``prob.n_z`` refined).
    propagate_tables : bool
        Propagate the modes not refined.

    Returns
    -------
    Uncertainty
    """
    S = prob.sensitivities(x, steps, central=True)
    model_y = prob.outputs(x)
    resid = (prob.y - model_y)
    w = prob.w
    sens_w = [s * wr[:, :, None] for s, wr in zip(prob.per_run(S), prob.per_run(w))]
    res_w = [r * wr for r, wr in zip(prob.per_run(resid), prob.per_run(w))]
    prior = prob.prior_information()
    crb = cramer_rao(sens_w, res_w, np.ones(prob.no), prior_information=prior if prob.n_z or prob.n_s else None)
    g = np.arange(prob.n_g)
    cov_crb = crb.cov[np.ix_(g, g)]
    cov_white = crb.cov_white[np.ix_(g, g)]
    cov_tab = np.zeros_like(cov_crb)
    A_glob = np.zeros((prob.n_g, 0))
    k_prop = list(range(prob.n_z, n_modes)) if propagate_tables else []
    if k_prop:
        Sz = prob.mode_sensitivities(x, k_prop)
        Sw = (S * w[:, :, None]).reshape(-1, prob.n_x)
        Szw = (Sz * w[:, :, None]).reshape(-1, len(k_prop))
        M = Sw.T @ Sw + prior
        A = np.linalg.lstsq(M, Sw.T @ Szw, rcond=None)[0]  # d x / d z
        cov_tab = (A @ A.T)[np.ix_(g, g)]
        A_glob = A[g, :]
    cov = cov_crb + cov_tab
    sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    var_table = refined_table_variance(crb, sens_w, res_w, prior, prob) + np.diag(cov_tab)
    return Uncertainty(crb=crb, cov_crb=cov_crb, cov_white=cov_white, cov_tab=cov_tab, cov=cov, sig=sig,
                       k_prop=k_prop, A_glob=A_glob, resid=resid, var_table=var_table)


def bootstrap_sd(prob: OutputErrorProblem, x: np.ndarray, bounds: Bounds, outputs: Sequence[str], n_boot: int,
                 seed: int, executor: Callable[..., Any] | None = None) -> tuple[np.ndarray, int]:
    """Refit on runs drawn with replacement; the std of the global parameters.

    The resamples are drawn here, in order, and the refits (independent, each
    deterministic) go through ``executor`` (default: the builtin ``map``), so serial
    and parallel runs give the same draws.

    Parameters
    ----------
    prob : OutputErrorProblem
        The problem of the fit.
    x : ndarray
        The fitted unknowns (the refits' start).
    bounds : Bounds
        Bounds of the fit.
    outputs : sequence of str
        The fitted channels.
    n_boot : int
        Number of resamples.
    seed : int
        Seed of the draws.
    executor : callable, optional
        ``map``-like callable ``f(fn, iterable, iterable)``.

    Returns
    -------
    sd : ndarray
        Bootstrap std per global parameter [SI] (NaN with fewer than two refits).
    n_failed : int
        Refits that raised or did not converge.
    """
    rng = np.random.default_rng(seed)
    n = prob.n_runs
    n_g = prob.n_g
    lo, hi, scale, steps = bounds.lo, bounds.hi, bounds.scale, bounds.steps
    # the refits need the fitted channels only: leave the balance channels behind
    # (less to send to worker processes)
    light = [replace(d, eq={}) for d in prob.data]
    tasks = []
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        ic = x[n_g: n_g + N_NUISANCE * n].reshape(n, N_NUISANCE)[idx].ravel()
        # z as fitted; each run keeps its own clock offset
        xb = np.concatenate([x[:n_g], ic, x[prob.i_z: prob.i_s], prob.clock_shifts(x)[idx]])
        nuis_lo = [-np.inf] * (N_NUISANCE * n)
        lo_b = list(lo[:n_g]) + nuis_lo + list(lo[n_g + N_NUISANCE * n:])
        hi_b = list(hi[:n_g]) + [np.inf] * (N_NUISANCE * n) + list(hi[n_g + N_NUISANCE * n:])
        sc = np.concatenate([scale[:n_g], np.tile(NUISANCE_SCALE, n), scale[n_g + N_NUISANCE * n:]])
        st = np.concatenate([steps[:n_g], np.tile(NUISANCE_STEPS, n), steps[n_g + N_NUISANCE * n:]])
        tasks.append((idx, xb, lo_b, hi_b, sc, st))
    # what every refit shares is one object, so a parallel map sends it to each
    # worker once (true tables can be 100 MB) instead of with every task
    shared = (light, prob.tables, prob.theta0, prob.vary, tuple(outputs), prob.modes, prob.n_z, prob.eff,
              n_g, bool(prob.n_s))
    results = list((executor or map)(bootstrap_refit, itertools.repeat(shared, len(tasks)), tasks))
    draws = [r for r, ok in results if r is not None]
    nfail = sum(not ok for _, ok in results)
    D = np.array(draws)
    return (D.std(axis=0, ddof=1) if len(D) > 1 else np.full(n_g, np.nan)), nfail


def bootstrap_refit(shared: tuple, task: tuple) -> tuple[np.ndarray | None, bool]:
    """One bootstrap refit (module level, so worker processes can run it).

    Parameters
    ----------
    shared : tuple
        What all refits share: runs, tables, packed parameters, varied indices,
        outputs, modes, n_z, effects, n_g, clock offsets.
    task : tuple
        Drawn run indices, start, bounds, scales and steps of this refit.

    Returns
    -------
    tuple
        The global parameters (None if the refit raised) and whether it converged.
    """
    from scipy.optimize import least_squares

    runs, tables, theta0, vary, outputs, modes, n_z, eff, n_g, clock = shared
    idx, xb, lo_b, hi_b, sc, st = task
    bp = OutputErrorProblem([runs[i] for i in idx], tables, theta0, vary, outputs, modes, n_z, eff, clock)
    try:
        s = least_squares(bp.residual, xb, jac=lambda v: bp.jac(v, st), bounds=(lo_b, hi_b), x_scale=sc,
                          method="trf", max_nfev=30, ftol=1e-8, xtol=1e-8)
    except (ValueError, np.linalg.LinAlgError):
        return None, False
    return s.x[:n_g], bool(s.status > 0)
