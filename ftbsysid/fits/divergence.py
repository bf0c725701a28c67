"""Does the fitted model predict the free divergence the tunnel showed?

Two checks (paper Section V, Fig. 11, and Section VI):

1. Linear: linearise the fitted model at its static equilibrium (model.md's A) and take
   its eigenvalues; the unstable one gets a sigma from the parameter covariance of the
   free fit and the sigmas of the static derivatives (first-order propagation with
   numerical derivatives of the eigenvalue).
2. Nonlinear: simulate every free run from its fitted release state until a stop (or
   twice the measured duration) and compare the predicted time to the stop and the
   growth rate with the measured ones.

The verdict ``predicted`` is true when the linearised fitted model is unstable and its
nonlinear simulations of the runs reach a stop; ``significant`` says whether the
eigenvalue is positive by more than two of its sigmas, ``consistent_with_measurement``
whether the predicted times to the stop match the measured ones (within 20 %).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.model import ModelParams, StaticTables, simulate
from ftbsysid.model.linearise import find_equilibrium, linear_matrices, static_derivatives
from ftbsysid.model.params import LinearBlowing

#: A run's predicted time to the stop agrees with the measured one within this fraction.
TIME_TOLERANCE = 0.2


def _max_real(A: np.ndarray) -> complex:
    ev = np.linalg.eigvals(A)
    return complex(ev[np.argmax(ev.real)])


def growth_rate(t: np.ndarray, x: np.ndarray, x_E: float = 0.0) -> float | None:
    """Growth rate [1/s] of a divergence: slope of log|x - x_E| over the part of the
    record where the excursion has grown from 2x to 0.8x of its final value (the
    exponential phase, before the stop's nonlinearity)."""
    e = np.abs(np.asarray(x, float) - x_E)
    if e.size < 20 or e[-1] <= 0:
        return None
    top = e.max()
    lo_v, hi_v = max(2.0 * e[: max(5, e.size // 20)].mean(), 0.05 * top), 0.8 * top
    m = (e >= lo_v) & (e <= hi_v)
    if m.sum() < 10 or hi_v <= lo_v:
        return None
    k = np.polyfit(t[m], np.log(e[m]), 1)[0]
    return float(k)


def divergence_check(
    params: ModelParams,
    tables: StaticTables,
    *,
    cov: np.ndarray | None = None,
    names: Sequence[str] = (),
    static_sigma: Mapping[str, float] | None = None,
    runs: Sequence[Any] = (),
    initial_conditions: Mapping[str, Sequence[float]] | None = None,
    equilibrium: tuple[float, float] | None = None,
    table_directions: Sequence[tuple[Sequence[float], Sequence[float]]] = (),
) -> dict[str, Any]:
    """Linear and nonlinear divergence check of a fitted model.

    Parameters
    ----------
    params : ModelParams
        Fitted model.
    tables : StaticTables
        Static tables (their slopes at the equilibrium are C_phi ... D_gamma).
    cov, names : ndarray, sequence of str
        Covariance of the fitted parameters ``names``.
    static_sigma : mapping, optional
        Sigma of C_phi, C_gamma, D_phi, D_gamma [N m/rad] (from the static database).
    runs : sequence of FreeRunData
        The fitted free runs (:func:`ftbsysid.fits.free.prepare_free_runs`).
    initial_conditions : mapping, optional
        run_id -> (phi0, gamma0, phi_d0, gamma_d0) fitted at release.
    equilibrium : (float, float), optional
        (phi_E, gamma_E) [rad]; default: found on the table.
    table_directions : sequence of (dtheta, dderiv)
        One-sigma directions of the table uncertainty: for each table mode, the shift
        of the fitted parameters ``names`` it causes through the fit and the shift of
        (C_phi, C_gamma, D_phi, D_gamma) it makes at the equilibrium. The two move the
        eigenvalue in opposite senses (the free runs pin the growth rate), so they are
        propagated together; when given, ``static_sigma`` is not used.

    Returns
    -------
    dict
        JSON-safe: ``predicted``, ``eigenvalue`` {re, im, sigma}, ``eigenvalues``,
        ``equilibrium``, ``per_run`` (predicted and measured time to stop and growth rate),
        ``summary``.
    """
    equilibrium, lin, reason = _linearisation(tables, equilibrium)
    phi_E, gamma_E = equilibrium
    if lin is None:
        return {
            "predicted": None, "significant": None, "consistent_with_measurement": None,
            "eigenvalue": None, "eigenvalues": [], "equilibrium": {"phi": phi_E, "gamma": gamma_E},
            "static_derivatives": None, "per_run": [],
            "summary": f"cannot tell: {reason}",
            "warnings": [],
        }
    A, _ = linear_matrices(params, lin)
    ev = np.linalg.eigvals(A)
    ev = ev[np.argsort(-ev.real)]
    lam0 = complex(ev[0])
    sig = _eigenvalue_sigma(params, lin, cov, names, static_sigma, table_directions)
    per_run = [_run_prediction(params, tables, d, (initial_conditions or {}).get(d.run_id, d.x0), gamma_E)
               for d in runs]
    return _verdict(lam0, sig, ev, (phi_E, gamma_E), lin, per_run, runs)


def _linearisation(tables: StaticTables, equilibrium: tuple[float, float] | None
                   ) -> tuple[tuple[float, float], LinearBlowing | None, str]:
    """(equilibrium, the static slopes there, "") or (equilibrium, None, why not)."""
    if equilibrium is None:
        try:
            equilibrium = find_equilibrium(tables)
        except ValueError as e:
            return (float("nan"), float("nan")), None, f"no static equilibrium on the table ({e})"
    phi_E, gamma_E = equilibrium
    C_phi, C_gamma, D_phi, D_gamma = static_derivatives(tables, phi_E, gamma_E, 0.0)
    if not all(math.isfinite(v) for v in (C_phi, C_gamma, D_phi, D_gamma)):
        return equilibrium, None, ("the static tables do not give all four slopes at the equilibrium "
                                   "(a sweep in phi and one in gamma are needed)")
    return equilibrium, LinearBlowing(C_phi=C_phi, C_gamma=C_gamma, D_phi=D_phi, D_gamma=D_gamma), ""


def _lam(p: ModelParams, lb: LinearBlowing) -> complex:
    return _max_real(linear_matrices(p, lb)[0])


def _eigenvalue_sigma(params: ModelParams, lin: LinearBlowing, cov: np.ndarray | None, names: Sequence[str],
                      static_sigma: Mapping[str, float] | None,
                      table_directions: Sequence[tuple[Sequence[float], Sequence[float]]]) -> float | None:
    """First-order sigma of the largest real part [1/s], by central differences of the
    eigenvalue in the fitted parameters and in the static slopes; None when zero."""
    var = 0.0
    g = np.zeros(0)
    if cov is not None and len(names):
        g = np.zeros(len(names))
        for j, n in enumerate(names):
            v = getattr(params, n)
            h = 1e-4 * max(abs(v), 1e-5)
            g[j] = (_lam(params.replace(**{n: v + h}), lin).real
                    - _lam(params.replace(**{n: v - h}), lin).real) / (2 * h)
        var += float(g @ np.asarray(cov) @ g)
    lin_names = ("C_phi", "C_gamma", "D_phi", "D_gamma")
    g_d = np.zeros(4)
    for i, n in enumerate(lin_names):
        v = getattr(lin, n)
        h = 1e-4 * max(abs(v), 1e-3)
        up = LinearBlowing(**{**lin.to_dict(), n: v + h})
        dn = LinearBlowing(**{**lin.to_dict(), n: v - h})
        g_d[i] = (_lam(params, up).real - _lam(params, dn).real) / (2 * h)
    if table_directions:
        for dth, dd in table_directions:
            var += float((g @ np.asarray(dth, float) if len(g) else 0.0) + g_d @ np.asarray(dd, float)) ** 2
    else:
        for i, n in enumerate(lin_names):
            s_n = (static_sigma or {}).get(n)
            if s_n is not None:
                var += (g_d[i] * s_n) ** 2
    return math.sqrt(var) if var > 0 else None


def _run_prediction(params: ModelParams, tables: StaticTables, d: Any, ic: Sequence[float],
                    gamma_E: float) -> dict[str, Any]:
    """Simulate one run from its release state: predicted and measured time to the stop
    and growth rate, and whether they agree."""
    from ftbsysid.model import initial_state

    dt = float(d.t[1] - d.t[0])
    horizon = 2.0 * float(d.t[-1]) + 2.0 if d.t_stop is None else max(2.0 * d.t_stop, d.t_stop + 2.0)
    t = np.arange(int(horizon / dt) + 1) * dt
    x0 = initial_state(params, tables, ic[0], ic[1], ic[2], ic[3], d.cmu0)
    tr = simulate(params, tables, t, float(d.cmu[-1]), x0)
    t_pred = float(t[tr.stop_index]) if tr.stop_index >= 0 else None
    n_meas = d.t.size
    g_meas = growth_rate(d.t, d.y[:, 1], gamma_E) if d.y.shape[1] > 1 else None
    stop_pred = tr.stop_index if tr.stop_index >= 0 else n_meas
    g_pred = growth_rate(t[: min(stop_pred, n_meas)], tr.gamma[: min(stop_pred, n_meas)], gamma_E)
    ok = (t_pred is None and d.t_stop is None) or (
        t_pred is not None and d.t_stop is not None and abs(t_pred - d.t_stop) <= TIME_TOLERANCE * d.t_stop
    )
    return {
        "run_id": d.run_id, "t_stop_measured": d.t_stop, "t_stop_predicted": t_pred,
        "growth_rate_measured": g_meas, "growth_rate_predicted": g_pred, "agrees": bool(ok),
    }


def _verdict(lam0: complex, sig: float | None, ev: np.ndarray, equilibrium: tuple[float, float],
             lin: LinearBlowing, per_run: list[dict[str, Any]], runs: Sequence[Any]) -> dict[str, Any]:
    """The check's document: predicted, significant, consistent, summary, warnings."""
    warnings: list[str] = []
    agree = [r["agrees"] for r in per_run]
    significant = bool(lam0.real > 0 and sig is not None and lam0.real > 2 * sig)
    n_stop_meas = sum(1 for d in runs if d.t_stop is not None)
    n_stop_pred = sum(1 for r in per_run if r["t_stop_predicted"] is not None)
    frac = (sum(agree) / len(agree)) if agree else None
    # the fitted model predicts the divergence when it is linearly unstable and its
    # nonlinear simulations of the runs run away to a stop (most of them)
    predicted = bool(lam0.real > 0 and (not runs or n_stop_pred >= 0.5 * len(runs)))
    consistent = frac is not None and frac >= 0.8
    if not significant and predicted:
        warnings.append("the unstable eigenvalue is not two sigma from zero with the propagated parameter "
                        "uncertainty" + (f" (+{lam0.real:.3g} +- {sig:.2g} 1/s)" if sig else ""))
    if predicted:
        summary = (f"yes: unstable eigenvalue {lam0.real:+.3g}" + (f" +- {sig:.2g}" if sig else "") + " 1/s; "
                   f"{sum(agree)} of {len(agree)} runs reach the stop within {TIME_TOLERANCE:.0%} of the measured time")
    else:
        summary = (f"no: largest real part {lam0.real:+.3g}" + (f" +- {sig:.2g}" if sig else "") + " 1/s; "
                   f"{n_stop_meas} of {len(runs)} measured runs reached a stop")
    return {
        "predicted": predicted,
        "significant": significant,
        "consistent_with_measurement": bool(consistent) if frac is not None else None,
        "eigenvalue": {"re": lam0.real, "im": lam0.imag, "sigma": sig},
        "eigenvalues": [{"re": float(e.real), "im": float(e.imag)} for e in ev],
        "equilibrium": {"phi": equilibrium[0], "gamma": equilibrium[1]},
        "static_derivatives": lin.to_dict(),
        "per_run": per_run,
        "summary": summary,
        "warnings": warnings,
    }
