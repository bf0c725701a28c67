"""The no-blowing equilibrium and the static derivatives at it.

The equilibrium is ``find_equilibrium`` on the tables, its covariance from the GP
posterior (implicit-function theorem). The reported derivatives come from a weighted
local regression of the no-blowing hold means in a window about it, with the
curvature terms the holds resolve, so that the slope is the one at the equilibrium and
not the window's mean; the GP gradient with its posterior sigma is the cross-check.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ftbsysid.fits.static.common import CHANNELS, DEG, DIM_SPAN
from ftbsysid.fits.static.geometry import eval_stack
from ftbsysid.fits.static.holds import HoldArrays
from ftbsysid.fits.static.modes import TableMode
from ftbsysid.fits.static.surfaces import Level
from ftbsysid.model.linearise import NoEquilibriumError, find_equilibrium
from ftbsysid.model.tables import StaticTables

#: derivative names per channel, (d/dphi, d/dgamma)
DERIVATIVES: dict[str, tuple[str, str]] = {"M_phi": ("C_phi", "C_gamma"),
                                           "M_gamma": ("D_phi", "D_gamma")}


def _solve(tables: StaticTables, zero: Level, h: HoldArrays) -> tuple[float, float] | None:
    """Equilibrium of the no-blowing tables, started from the origin, then from the
    no-blowing holds ordered by their normalised moments; None if none is found."""
    zi = zero.idx
    score = sum((h.y[c][zi] / max(float(np.std(h.y[c][zi])), 1e-12)) ** 2 for c in CHANNELS)
    guesses = [(0.0, 0.0)] + [tuple(h.X[i]) for i in zi[np.argsort(score)][:8]]
    for g in guesses:
        try:
            return find_equilibrium(tables, 0.0, guess=g)
        except NoEquilibriumError:
            continue
    return None


def equilibrium(tables: StaticTables, modes: list[TableMode], zero: Level, h: HoldArrays,
                warn: list[str]) -> dict[str, Any]:
    """The no-blowing equilibrium ``phi``, ``gamma`` [rad] with ``sigma_phi``,
    ``sigma_gamma``, ``cov`` (from the GP variance at it) and ``sigma_*_modes`` (from
    the perturbation modes); NaN when there is none (a warning says so)."""
    nan = float("nan")
    out: dict[str, Any] = {"phi": nan, "gamma": nan, "sigma_phi": nan, "sigma_gamma": nan,
                           "cov": [[nan, nan], [nan, nan]], "covered": False}
    sol = _solve(tables, zero, h)
    if sol is None:
        warn.append("no static equilibrium without blowing found in the tables")
        return out
    pE, gE = sol
    k0 = zero.k
    J = tables.gradient(pE, gE, 0.0)
    S = np.stack([m.delta[:, :, k0] for m in modes], axis=2) if modes else np.zeros(
        tables.M_phi.shape[:2] + (0,))
    vals, _ = eval_stack(tables.phi, tables.gamma, S, pE, gE)
    dM = np.zeros((2, len(modes)))
    for j, m in enumerate(modes):
        dM[CHANNELS.index(m.channel), j] = vals[j]
    try:
        Ji = np.linalg.inv(J)
        G = -Ji @ dM
        cov_modes = G @ G.T
        # exact: the GP posterior variance of the no-blowing moments at the equilibrium
        var = [float(zero.gps[c].predict(np.array([[pE, gE]])[:, list(zero.dims)])[1][0])
               for c in CHANNELS]
        cov = Ji @ np.diag(var) @ Ji.T
    except np.linalg.LinAlgError:
        warn.append("singular Jacobian at the equilibrium: no sigma")
        cov = cov_modes = np.full((2, 2), nan)
    out.update(phi=pE, gamma=gE, sigma_phi=float(np.sqrt(cov[0, 0])),
               sigma_gamma=float(np.sqrt(cov[1, 1])), cov=cov.tolist(),
               sigma_phi_modes=float(np.sqrt(cov_modes[0, 0])),
               sigma_gamma_modes=float(np.sqrt(cov_modes[1, 1])))
    return out


def _design(dp: np.ndarray, dg: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Regression design over the window ``m``: constant, the slopes the holds span
    (``have``: 0 phi, 1 gamma) and the curvature terms they resolve.

    Without the curvature terms the slope is the window's mean slope, not the slope
    at the equilibrium, and its sigma ignores that bias.
    """
    cols = [np.ones(m.sum())]
    have = []
    if np.ptp(dp[m]) > DIM_SPAN if m.any() else False:
        cols.append(dp[m])
        have.append(0)
    if np.ptp(dg[m]) > DIM_SPAN if m.any() else False:
        cols.append(dg[m])
        have.append(1)
    extra = []
    if 0 in have:
        extra.append(dp[m] ** 2)
    if 1 in have:
        extra.append(dg[m] ** 2)
    if 0 in have and 1 in have:
        extra.append(dp[m] * dg[m])
    for e in extra:
        trial = np.column_stack(cols + [e])
        if (m.sum() - trial.shape[1] >= 2
                and np.linalg.matrix_rank(trial / np.abs(trial).max(0)) == trial.shape[1]):
            cols.append(e)
    return np.column_stack(cols), have


def _regression(A: np.ndarray, have: list[int], m: np.ndarray, zero: Level, h: HoldArrays,
                out: dict[str, Any]) -> None:
    """Weighted least squares per channel (weights 1 / (SE^2 + nugget), covariance
    inflated by the reduced chi-square when above 1) into ``out["regression"]``."""
    zi = zero.idx
    reg = out["regression"]
    for c, (n_p, n_g) in DERIVATIVES.items():
        w = 1.0 / (h.se[c][zi][m] ** 2 + zero.gps[c].hyper.nugget)
        Aw = A * np.sqrt(w)[:, None]
        yw = h.y[c][zi][m] * np.sqrt(w)
        b, *_ = np.linalg.lstsq(Aw, yw, rcond=None)
        cov = np.linalg.inv(Aw.T @ Aw)
        dof = len(yw) - A.shape[1]
        chi2 = float(np.sum((yw - Aw @ b) ** 2) / dof)
        cov *= max(1.0, chi2)
        out["chi2_red"][c] = chi2
        for j, d in enumerate(have, start=1):
            nm = (n_p, n_g)[d]
            reg[nm] = {"value": float(b[j]), "sigma": float(np.sqrt(cov[j, j]))}


def _gp_gradient(pE: float, gE: float, zero: Level, gpd: dict[str, Any]) -> None:
    """GP gradient at the equilibrium: a central difference of the posterior (exact as
    a linear functional, so its posterior sigma is exact too)."""
    h = 0.05 * DEG
    for c, nm in DERIVATIVES.items():
        gp = zero.gps[c]
        for d in zero.dims:
            P = np.array([[pE, gE], [pE, gE]])
            P[0, d] += h
            P[1, d] -= h
            mu, cov = gp.predict(P[:, list(zero.dims)], full_cov=True)
            a = np.array([1.0, -1.0]) / (2 * h)
            gpd[nm[d]] = {"value": float(a @ mu), "sigma": float(np.sqrt(max(a @ cov @ a, 0.0)))}


def derivatives(eq: Mapping[str, Any], zero: Level, h: HoldArrays, window: float,
                warn: list[str]) -> dict[str, Any]:
    """Static derivatives C_phi, C_gamma, D_phi, D_gamma [N m/rad] at the equilibrium.

    Returns ``regression`` and ``gp`` (``{name: {"value", "sigma"}}``), ``window_deg``,
    ``n_holds`` (no-blowing holds within ``window`` [rad]) and ``chi2_red`` per channel.
    """
    nan = float("nan")
    names = [n for v in DERIVATIVES.values() for n in v]
    out: dict[str, Any] = {"regression": {n: {"value": nan, "sigma": nan} for n in names},
                           "gp": {n: {"value": nan, "sigma": nan} for n in names},
                           "window_deg": window / DEG, "n_holds": 0, "chi2_red": {}}
    pE, gE = eq["phi"], eq["gamma"]
    if not np.isfinite(pE):
        return out
    zi = zero.idx
    dp = h.X[zi, 0] - pE
    dg = h.X[zi, 1] - gE
    m = (np.abs(dp) < window) & (np.abs(dg) < window)
    out["n_holds"] = int(m.sum())
    A, have = _design(dp, dg, m)
    if m.sum() <= A.shape[1]:
        warn.append(f"only {int(m.sum())} no-blowing holds within +-{window / DEG:.0f} deg of the "
                    "equilibrium: no regression derivatives")
    else:
        _regression(A, have, m, zero, h, out)
        if 1 not in have:
            warn.append("the holds near the equilibrium do not span gamma: no regression "
                        "C_gamma, D_gamma")
    _gp_gradient(pE, gE, zero, out["gp"])
    return out
