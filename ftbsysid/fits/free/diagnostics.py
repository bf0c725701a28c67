"""What the free fit warns about, and the inputs of its divergence check.

Each function returns warning sentences for one concern; the estimator collects them
in a fixed order so that the document reads the same from run to run.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ftbsysid.fits.free.covariance import Uncertainty
from ftbsysid.fits.free.data import FreeRunData
from ftbsysid.fits.free.problem import N_NUISANCE, OutputErrorProblem
from ftbsysid.fits.free.starts import Bounds
from ftbsysid.fits.result import correlation_warnings
from ftbsysid.model import ModelParams, StaticTables


def optimiser_warnings(sol: Any, names: Sequence[str], bounds: Bounds) -> list[str]:
    """Not converged; parameters at a bound (their sigma is not meaningful there)."""
    warns = []
    x, lo, hi, scale = sol.x, bounds.lo, bounds.hi, bounds.scale
    if not sol.status > 0:
        warns.append(f"the optimiser stopped without converging ({sol.message})")
    at_bound = [n for j, n in enumerate(names) if np.isfinite(lo[j]) and abs(x[j] - lo[j]) < 1e-6 * scale[j]
                or np.isfinite(hi[j]) and abs(x[j] - hi[j]) < 1e-6 * scale[j]]
    if at_bound:
        warns.append("parameter(s) at a bound: " + ", ".join(at_bound) + " (sigma not meaningful)")
    return warns


def bootstrap_warnings(boot_sd: np.ndarray, nfail: int, n_boot: int, cov_crb: np.ndarray, names: Sequence[str],
                       n_runs: int) -> list[str]:
    """Failed refits; bootstrap and Cramer-Rao sigmas more than a factor 2 apart."""
    warns = []
    if nfail:
        warns.append(f"{nfail} of {n_boot} bootstrap refits did not converge")
    crb_sd = np.sqrt(np.clip(np.diag(cov_crb), 0, None))
    dis = [n for j, n in enumerate(names)
           if boot_sd[j] > 0 and crb_sd[j] > 0 and not (0.5 < boot_sd[j] / crb_sd[j] < 2.0)]
    if dis:
        warns.append("bootstrap over runs and Cramer-Rao sigma disagree by more than a factor 2 for: "
                     + ", ".join(dis) + (f" (only {n_runs} runs: the bootstrap is coarse)" if n_runs < 8 else ""))
    return warns


def second_minimum_warnings(found: Sequence[Any], names: Sequence[str], sig: np.ndarray) -> list[str]:
    """Another minimum about as good (likelihood ratio below 2 sigma) but far away: the
    data cannot choose between them. ``found[0]`` is the fit."""
    sol, x = found[0], found[0].x
    for other in found[1:]:
        far = [n for j, n in enumerate(names) if sig[j] > 0 and abs(other.x[j] - x[j]) > 3 * sig[j]]
        if other.status > 0 and other.cost - sol.cost < 2.0 and far:
            return [f"a second minimum fits about as well (cost +{other.cost - sol.cost:.2f}) with "
                    "different " + ", ".join(far) + ": the data cannot choose between them"]
    return []


def uncertainty_warnings(names: Sequence[str], x: np.ndarray, unc: Uncertainty, corr: np.ndarray) -> list[str]:
    """Table-dominated sigmas, strong correlations, poorly determined parameters,
    coloured residuals."""
    warns = []
    sig, cov_tab, cov_crb = unc.sig, unc.cov_tab, unc.cov_crb
    tab_dom = [n for j, n in enumerate(names) if cov_tab[j, j] > 9.0 * max(cov_crb[j, j], 1e-300)]
    if tab_dom:
        warns.append("the uncertainty of the static tables dominates the sigma of " + ", ".join(tab_dom)
                     + " (more static holds along the free runs' path would shrink it)")
    warns += correlation_warnings(names, corr, 0.9)
    poor = [f"{n} (+-{100 * sig[j] / abs(x[j]):.0f} %)" for j, n in enumerate(names)
            if x[j] != 0 and sig[j] > 0.5 * abs(x[j])]
    if poor:
        warns.append("poorly determined by these data: " + ", ".join(poor))
    infl = unc.crb.inflation[: len(names)]
    if np.nanmax(infl) > 1.5:
        warns.append(f"residuals are coloured: sigma inflated up to {np.nanmax(infl):.1f}x over the white bound")
    return warns


def clock_warnings(data: Sequence[FreeRunData], shifts: np.ndarray, shift_sd: np.ndarray, n_s: int) -> list[str]:
    """Suspension channels off the acquisition clock by more than half a sample (and
    three sigma): the sync-line alignment is suspect."""
    big = [f"{d.run_id} ({1e3 * shifts[r]:+.2f} ms)" for r, d in enumerate(data)
           if n_s and abs(shifts[r]) > 0.5 * float(d.t[1] - d.t[0]) and abs(shifts[r]) > 3 * shift_sd[r]]
    if big:
        return ["the suspension channels (gamma, gamma_dd) lag or lead the acquisition clock by more "
                "than half a sample in " + ", ".join(big) + ": check the sync-line alignment"]
    return []


#: A fitted output whose residual rms exceeds this many times its noise floor says the
#: model misses the motion: on runs it describes the rms is 0.9-1.15 times the floor.
MISFIT_RATIO = 2.0


def misfit_warnings(data: Sequence[FreeRunData], resid: Sequence[np.ndarray], outputs: Sequence[str],
                    ratio: float = MISFIT_RATIO) -> list[str]:
    """Outputs whose residual is far above the noise (rms over all runs above ``ratio``
    times the floor), with the worst run: the model lacks something these runs show, and
    its estimates and sigmas then describe a compromise, not the rig.

    Parameters
    ----------
    data : sequence of FreeRunData
        The fitted runs (their ``sigma`` is each output's noise floor).
    resid : sequence of ndarray
        Per run, the (n, no) residual at the fit [the outputs' units].
    outputs : sequence of str
        The fitted outputs, in the residual's column order.
    ratio : float
        The threshold [-].
    """
    warns: list[str] = []
    n = sum(len(r) for r in resid)
    if not n:
        return warns
    for c, name in enumerate(outputs):
        ss = np.array([float(np.sum((r[:, c] / d.sigma[c]) ** 2)) for d, r in zip(data, resid)])
        per_run = np.sqrt(ss / np.maximum([len(r) for r in resid], 1))
        total = float(np.sqrt(ss.sum() / n))
        if total > ratio:
            k = int(np.argmax(per_run))
            warns.append(f"the model misses the free motion: the residual in {name} is {total:.1f} x its noise "
                         f"(worst {data[k].run_id}: {per_run[k]:.1f} x); it lacks something these runs show, so "
                         "the estimates and their sigma describe a compromise, not the rig "
                         "(`ftbsysid gap` looks for what is missing)")
    return warns


def run_divergence_check(fitted: ModelParams, fit_tables: StaticTables, static: Any, prob: OutputErrorProblem,
                         x: np.ndarray, unc: Uncertainty, names: Sequence[str],
                         converged: bool) -> dict[str, Any]:
    """The divergence check (:func:`ftbsysid.fits.divergence.divergence_check`) of a fit.

    The eigenvalue's sigma comes from the globals' covariance and the table: with
    propagated modes, their joint one-sigma directions (globals' shift, slopes' shift);
    with refined modes, the refined table's own equilibrium and the joint covariance of
    (theta, z), because each z moves the slopes there.

    Returns
    -------
    dict
        The check's JSON-safe document.
    """
    from ftbsysid.fits.divergence import divergence_check

    data = prob.data
    n_z = prob.n_z
    ic = x[len(names): len(names) + N_NUISANCE * len(data)].reshape(len(data), N_NUISANCE)
    deriv = getattr(static, "derivatives", None) or {}
    ssig = {k: v.get("sigma") for k, v in (deriv.get("regression") or {}).items()}
    eq = getattr(static, "equilibrium", None)
    eq = (eq["phi"], eq["gamma"]) if eq else None
    dirs = []
    if unc.k_prop and eq is not None:
        for i, k in enumerate(unc.k_prop):
            gr = prob.modes[k].gradient(eq[0], eq[1])
            dirs.append((unc.A_glob[:, i], [gr[0, 0], gr[0, 1], gr[1, 0], gr[1, 1]]))
    use_cov = unc.cov_crb if dirs else unc.cov
    if n_z:
        eq, dirs, use_cov = _refined_table_directions(fit_tables, prob, unc, len(names), eq, dirs, use_cov)
    div = divergence_check(
        fitted, fit_tables, cov=use_cov, names=names, static_sigma=ssig, runs=data,
        initial_conditions={d.run_id: ic[r] for r, d in enumerate(data)},
        equilibrium=eq, table_directions=dirs,
    )
    if not converged:
        div["summary"] = "(the fit did not converge) " + div["summary"]
    return div


def _refined_table_directions(fit_tables: StaticTables, prob: OutputErrorProblem, unc: Uncertainty, n_g: int,
                              eq: Any, dirs: list, use_cov: np.ndarray) -> tuple[Any, list, np.ndarray]:
    """Equilibrium of the refined table and the joint (theta, z) one-sigma directions."""
    from ftbsysid.model.linearise import find_equilibrium

    try:
        eq = find_equilibrium(fit_tables)
    except ValueError:
        eq = None
    if eq is not None:
        idx = np.concatenate([np.arange(n_g), np.arange(prob.i_z, prob.i_s)])
        Cj = unc.crb.cov[np.ix_(idx, idx)]
        w_, V_ = np.linalg.eigh(0.5 * (Cj + Cj.T))
        Lj = V_ * np.sqrt(np.clip(w_, 0.0, None))
        grads = np.array([prob.modes[k].gradient(eq[0], eq[1]).reshape(4) for k in range(prob.n_z)])
        dirs = [(Lj[:n_g, i], grads.T @ Lj[n_g:, i]) for i in range(Lj.shape[1])]
        use_cov = np.zeros_like(unc.cov_crb)
    return eq, dirs, use_cov
