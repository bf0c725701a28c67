"""Blowing gains at the equilibrium (paper Eq. 14): relay amplitude, slope, describing function.

Per channel the level GPs at the equilibrium attitude give ``M(c)`` at every level with
``|c| >= C_mu0`` (full covariance); a GLS regression ``M = a + D s + m u + dm |u|``
(``s = sign c``, ``u = c - s C_mu0``) gives the relay amplitude D (half the jump between
+C_mu0 and -C_mu0) and the slope m (mean of the two sides), and
``N(A) = 4 D / (pi A) + m``: C_B (roll), D_B (gamma moment). The numerical describing
function of the table's F is given for comparison.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from ftbsysid.fits.static.common import CHANNELS, DEG, cmu_tol
from ftbsysid.fits.static.surfaces import Level
from ftbsysid.model.linearise import describing_function
from ftbsysid.model.tables import StaticTables


def _blank(C_mu0: float, A: float) -> dict[str, Any]:
    nan = float("nan")
    blank = {"D": nan, "D_sigma": nan, "m": nan, "m_sigma": nan, "N": nan, "N_sigma": nan,
             "N_table": nan, "N_table_sigma": nan, "levels": [], "model": "", "chi2_red": nan}
    out: dict[str, Any] = {c: dict(blank) for c in CHANNELS}
    out.update(C_B=nan, C_B_sigma=nan, D_B=nan, D_B_sigma=nan, C_mu0=C_mu0, amplitude=A)
    return out


def _df_weights(lv_c: np.ndarray, k0: int, C_mu0: float, A: float) -> np.ndarray:
    """Numerical describing-function weights on the level values M_c(x_E): the tables
    are linear in cmu between levels, so the describing function is linear in them."""
    n_c = lv_c.size
    wdf = np.zeros(n_c)
    for j in range(n_c):
        e = np.zeros(n_c)
        e[j] = 1.0
        wdf[j] = describing_function(lambda cc: np.interp(cc, lv_c, e) - e[k0], C_mu0, A, n=64)
    return wdf


def _level_values(c: str, xE: np.ndarray, levels: list[Level], zero: Level,
                  pos: Mapping[int, slice], X_blown: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``M_c(x_E)`` at every level [N m] and their covariance [N^2 m^2]: the increment
    GPs' own variance plus the no-blowing error mapped through their kriging weights
    onto the joint no-blowing error at ``[x_E, X_blown]``."""
    k0 = zero.k
    n_c = len(levels)
    zd = list(zero.dims)
    g0 = zero.gps[c]
    Pj = np.vstack([xE, X_blown]) if X_blown.size else xE
    S0 = g0.joint_cov(Pj[:, zd], Pj[:, zd])
    Lm = np.zeros((n_c, Pj.shape[0]))
    Lm[:, 0] = 1.0
    vals = np.zeros(n_c)
    ve = np.zeros(n_c)
    vals[k0] = float(g0.mean(xE[:, zd])[0])
    for lv in levels:
        if lv.k == k0:
            continue
        gp = lv.gps[c]
        d = list(lv.dims)
        mu, var = gp.predict(xE[:, d])
        vals[lv.k] = vals[k0] + float(mu[0])
        ve[lv.k] = float(var[0])
        sl = pos[lv.k]
        Lm[lv.k, 1 + sl.start:1 + sl.stop] = -gp.weights(xE[:, d])[0]
    return vals, Lm @ S0 @ Lm.T + np.diag(ve)


def _relay_design(c: str, lv_c: np.ndarray, C_mu0: float, r: dict[str, Any],
                  warn: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """Levels used (at or beyond +-C_mu0) and the relay-plus-slope design over them, as
    rich as the levels on each side allow; None without levels on both sides."""
    use = np.flatnonzero(np.abs(lv_c) >= C_mu0 - cmu_tol(C_mu0) * 0.5)
    s = np.sign(lv_c[use])
    u = lv_c[use] - s * C_mu0
    npos, nneg = int(np.sum(s > 0)), int(np.sum(s < 0))
    r["levels"] = lv_c[use].tolist()
    if npos >= 2 and nneg >= 2 and len(use) >= 4:
        X = np.column_stack([np.ones_like(u), s, u, np.abs(u)])
        r["model"] = "a + D s + m u + dm |u|"
    elif npos >= 1 and nneg >= 1 and len(use) >= 3:
        X = np.column_stack([np.ones_like(u), s, u])
        r["model"] = "a + D s + m u (one slope)"
    elif npos >= 1 and nneg >= 1:
        X = np.column_stack([np.ones_like(u), s])
        r["model"] = "a + D s (no slope: too few levels)"
        warn.append(f"{c}: too few blowing levels beyond C_mu0 for the slope m")
    else:
        warn.append(f"{c}: no blowing levels at or beyond +-C_mu0 on both sides: no "
                    "describing-function gain")
        return None
    return use, X


def _gls(c: str, X: np.ndarray, y: np.ndarray, Si: np.ndarray, r: dict[str, Any],
         warn: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """GLS of ``y`` on ``X`` with covariance ``Si``: estimator matrix, coefficients and
    their covariance (scaled by a reduced chi-square above 1 when there are >= 2 dof)."""
    nan = float("nan")
    try:
        Ci = np.linalg.inv(Si)
        cov = np.linalg.inv(X.T @ Ci @ X)
    except np.linalg.LinAlgError:
        warn.append(f"{c}: singular blowing regression")
        return None
    Best = cov @ X.T @ Ci        # the GLS estimator (before any chi2 scaling of cov)
    b = Best @ y
    dof = len(y) - X.shape[1]
    res = y - X @ b
    chi2 = float(res @ Ci @ res / dof) if dof > 0 else nan
    if dof >= 2 and chi2 > 1:
        cov = cov * chi2
    r["chi2_red"] = chi2
    return Best, b, cov


def _attitude_sigma(c: str, eq: Mapping[str, Any], xE: np.ndarray, levels: list[Level],
                    zero: Level, use: np.ndarray, Best: np.ndarray, gvec: np.ndarray,
                    N: float) -> float | None:
    """Sigma of N [N m] from the equilibrium's own uncertainty: the attitude sensitivity
    of N (same regression weights) against the equilibrium covariance."""
    cE = np.asarray(eq["cov"], float)
    if not np.all(np.isfinite(cE)):
        return None
    k0 = zero.k
    zd = list(zero.dims)
    g0 = zero.gps[c]
    hE = 0.1 * DEG
    gN = np.zeros(2)
    for dd in range(2):
        xs = xE.copy()
        xs[0, dd] += hE
        vv = np.array([float(g0.mean(xs[:, zd])[0])] * len(levels))
        for lv in levels:
            if lv.k != k0:
                vv[lv.k] += float(lv.gps[c].mean(xs[:, list(lv.dims)])[0])
        gN[dd] = (gvec @ (Best @ vv[use]) - N) / hE
    return float(np.sqrt(max(gN @ cE @ gN, 0.0)))


def blowing_gains(eq: Mapping[str, Any], tables: StaticTables, levels: list[Level], zero: Level,
                  pos: Mapping[int, slice], X_blown: np.ndarray, C_mu0: float, A: float,
                  warn: list[str]) -> dict[str, Any]:
    """Describing-function gains of the blowing at the equilibrium, per channel.

    Parameters
    ----------
    eq : mapping
        :func:`~ftbsysid.fits.static.equilibrium.equilibrium`'s result.
    pos, X_blown
        The blowing levels' holds, as in :class:`~ftbsysid.fits.static.modes.NodePosterior`.
    C_mu0 : float
        Blowing bias [-].
    A : float
        Input amplitude of the describing function [-].

    Returns
    -------
    dict
        Per channel: ``D``, ``D_sigma``, ``m``, ``m_sigma``, ``N``, ``N_sigma`` [N m],
        ``N_table``, ``N_table_sigma``, ``levels``, ``model``, ``chi2_red``; plus
        ``C_B``, ``C_B_sigma``, ``D_B``, ``D_B_sigma`` [N m], ``C_mu0``, ``amplitude``.
    """
    out = _blank(C_mu0, A)
    pE, gE = eq["phi"], eq["gamma"]
    if not np.isfinite(pE):
        return out
    xE = np.array([[pE, gE]])
    lv_c = np.array([lv.cmu for lv in levels])
    wdf = _df_weights(lv_c, zero.k, C_mu0, A)
    for c, name in (("M_phi", "C_B"), ("M_gamma", "D_B")):
        vals, Sig = _level_values(c, xE, levels, zero, pos, X_blown)
        r = out[c]
        f_tab = lambda cc: tables.F(pE, gE, cc)[CHANNELS.index(c)]  # noqa: E731
        r["N_table"] = describing_function(f_tab, C_mu0, A)
        r["N_table_sigma"] = float(np.sqrt(max(wdf @ Sig @ wdf, 0.0)))
        design = _relay_design(c, lv_c, C_mu0, r, warn)
        if design is None:
            continue
        use, X = design
        fit = _gls(c, X, vals[use], Sig[np.ix_(use, use)], r, warn)
        if fit is None:
            continue
        Best, b, cov = fit
        r["D"], r["D_sigma"] = float(b[1]), float(np.sqrt(cov[1, 1]))
        if X.shape[1] >= 3:
            r["m"], r["m_sigma"] = float(b[2]), float(np.sqrt(cov[2, 2]))
            gvec = np.zeros(X.shape[1])
            gvec[1], gvec[2] = 4.0 / (math.pi * A), 1.0
            r["N"] = float(gvec @ b)
            r["N_sigma"] = float(np.sqrt(gvec @ cov @ gvec))
            s_att = _attitude_sigma(c, eq, xE, levels, zero, use, Best, gvec, r["N"])
            if s_att is not None:
                r["N_sigma_attitude"] = s_att
                r["N_sigma"] = float(np.hypot(r["N_sigma"], r["N_sigma_attitude"]))
        out[name], out[f"{name}_sigma"] = r["N"], r["N_sigma"]
    return out
