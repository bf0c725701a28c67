"""The tables on their nodes: GP posterior means, variances and perturbation modes.

The error of ``M(c)`` at the nodes is ``e0(node) - W_c e0(X_c) + e_c(node)``: ``e0`` the
no-blowing posterior error (common to all levels, propagated through the kriging weights
``W_c`` of the level's increment GP at its holds ``X_c``, which makes ``M(c)`` at its own
holds nearly independent of ``M0``), ``e_c`` the increment GP's own error (independent
per level). Modes: leading eigenvectors of the ``e0`` covariance on the nodes (each
touches every level) and of each ``e_c`` (each touches its level only), so that
``tables + sum_k z_k mode_k`` with ``z ~ N(0, I)`` draws from the posterior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ftbsysid.fits.gp import modes_from_cov
from ftbsysid.fits.static.common import CHANNELS, MAX_MODES_LEVEL, MAX_MODES_ZERO, MODE_FRACTION
from ftbsysid.fits.static.surfaces import Level
from ftbsysid.model.tables import StaticTables


@dataclass(frozen=True)
class TableMode:
    """One perturbation mode of the tables (a posterior eigen-direction, scaled).

    Attributes
    ----------
    channel : str
        ``"M_phi"`` or ``"M_gamma"``: the table it perturbs (the other is unchanged).
    level : float
        C_mu of the GP it comes from: 0 (no-blowing surface; it moves every level) or a
        blowing level (moves that level's slice only).
    delta : ndarray
        (n_phi, n_gamma, n_cmu) change of that table for z = 1 [N m].
    variance : float
        Its eigenvalue [N^2 m^2].
    """

    channel: str
    level: float
    delta: np.ndarray
    variance: float

    @property
    def M_phi(self) -> np.ndarray:
        """Change of the M_phi table for z = 1 [N m]."""
        return self.delta if self.channel == "M_phi" else np.zeros_like(self.delta)

    @property
    def M_gamma(self) -> np.ndarray:
        """Change of the M_gamma table for z = 1 [N m]."""
        return self.delta if self.channel == "M_gamma" else np.zeros_like(self.delta)


@dataclass(frozen=True, eq=False)
class NodePosterior:
    """What :func:`node_posterior` gives.

    Attributes
    ----------
    tables : StaticTables
        Posterior-mean tables over (phi, gamma, cmu = levels).
    modes : list of TableMode
        No-blowing modes (per channel) first, then the levels' own.
    node_std : dict
        Channel -> posterior std at the nodes [N m].
    pos : dict
        Blowing level index -> slice of its holds in ``X_blown``.
    X_blown : ndarray
        (m, 2) attitudes [rad] of the holds of all blowing levels, level by level.
    """

    tables: StaticTables
    modes: list[TableMode]
    node_std: dict[str, np.ndarray]
    pos: dict[int, slice]
    X_blown: np.ndarray


def _blown_holds(others: list[Level], X: np.ndarray) -> tuple[np.ndarray, dict[int, slice]]:
    """Attitudes of the blowing levels' holds, stacked, and each level's slice of them."""
    idx = np.concatenate([lv.idx for lv in others]) if others else np.zeros(0, int)
    pos = {}
    o = 0
    for lv in others:
        pos[lv.k] = slice(o, o + len(lv.idx))
        o += len(lv.idx)
    return X[idx], pos


def _active_nodes(pax: np.ndarray, gax: np.ndarray,
                  Xn: np.ndarray) -> dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]]:
    """Per set of spanned variables: the distinct node coordinates a GP over those
    variables sees, and the map from the full nodes to them."""
    ip, ig = np.meshgrid(np.arange(pax.size), np.arange(gax.size), indexing="ij")
    return {
        (0, 1): (Xn, np.arange(Xn.shape[0])),
        (0,): (pax[:, None], ip.ravel()),
        (1,): (gax[:, None], ig.ravel()),
        (): (np.zeros((1, 0)), np.zeros(Xn.shape[0], int)),
    }


def _channel_posterior(c: str, zero: Level, others: list[Level], Xn: np.ndarray,
                       X_blown: np.ndarray, pos: dict[int, slice], active: dict,
                       M: np.ndarray, V: np.ndarray) -> tuple[list[TableMode], list[TableMode]]:
    """Fill one channel's node means ``M`` and variances ``V`` [N m, N^2 m^2] (n_p, n_g,
    n_c) for every level; return its no-blowing modes and its levels' own modes."""
    n_p, n_g, n_c = M.shape
    N = Xn.shape[0]
    k0 = zero.k
    zd = list(zero.dims)
    g0 = zero.gps[c]
    mu0_n = g0.mean(Xn[:, zd])
    mu, S_nn = g0.predict(Xn[:, zd], full_cov=True)
    S_xn = g0.joint_cov(X_blown[:, zd], Xn[:, zd]) if X_blown.size else np.zeros((0, N))
    S_xx = g0.joint_cov(X_blown[:, zd], X_blown[:, zd]) if X_blown.size else np.zeros((0, 0))
    M[:, :, k0] = mu.reshape(n_p, n_g)
    V[:, :, k0] = np.diag(S_nn).reshape(n_p, n_g)
    U0, lam0 = modes_from_cov(S_nn, MODE_FRACTION, MAX_MODES_ZERO)
    # the no-blowing modes at the holds of the other levels: E[e0(X) | e0(nodes)]
    modeX = (S_xn @ (U0 / np.maximum(lam0, 1e-300)) if X_blown.size
             else np.zeros((0, U0.shape[1])))
    deltas0 = np.zeros((U0.shape[1], n_p, n_g, n_c))
    deltas0[:, :, :, k0] = U0.T.reshape(-1, n_p, n_g)
    level_modes: list[TableMode] = []
    for lv in others:
        gp = lv.gps[c]
        Xa, imap = active[lv.dims]
        mu_a, S_a = gp.predict(Xa, full_cov=True)
        Wc = gp.weights(Xa)[imap]                               # (N, n_c)
        sl = pos[lv.k]
        M[:, :, lv.k] = (mu0_n + mu_a[imap]).reshape(n_p, n_g)
        Sx = S_xn[sl]                                           # (n_c, N)
        var0 = (np.diag(S_nn) - 2.0 * np.einsum("ij,ji->i", Wc, Sx)
                + np.einsum("ij,ij->i", Wc @ S_xx[sl, sl], Wc))
        V[:, :, lv.k] = (np.maximum(var0, 0.0) + np.diag(S_a)[imap]).reshape(n_p, n_g)
        deltas0[:, :, :, lv.k] = (U0.T - (Wc @ modeX[sl]).T).reshape(-1, n_p, n_g)
        Uc, lamc = modes_from_cov(S_a, MODE_FRACTION, MAX_MODES_LEVEL)
        for j in range(Uc.shape[1]):
            dl = np.zeros((n_p, n_g, n_c))
            dl[:, :, lv.k] = Uc[imap, j].reshape(n_p, n_g)
            level_modes.append(TableMode(c, lv.cmu, dl, float(lamc[j])))
    zero_modes = [TableMode(c, 0.0, deltas0[j], float(lam0[j])) for j in range(U0.shape[1])]
    return zero_modes, level_modes


def node_posterior(levels: list[Level], zero: Level, values: np.ndarray, X: np.ndarray,
                   pax: np.ndarray, gax: np.ndarray) -> NodePosterior:
    """Tables, node std and modes on the grid ``pax`` x ``gax`` [rad] x level ``values``.

    Parameters
    ----------
    levels : list of Level
        All levels with their fitted GPs; ``zero`` is the no-blowing one.
    values : ndarray
        The levels' C_mu [-] (the tables' cmu axis).
    X : ndarray
        (n, 2) attitudes of all holds [rad].
    """
    n_p, n_g, n_c = pax.size, gax.size, values.size
    PP, GG = np.meshgrid(pax, gax, indexing="ij")
    Xn = np.column_stack([PP.ravel(), GG.ravel()])         # full nodes (N, 2)
    others = [lv for lv in levels if lv.k != zero.k]
    X_blown, pos = _blown_holds(others, X)
    active = _active_nodes(pax, gax, Xn)
    M = {c: np.empty((n_p, n_g, n_c)) for c in CHANNELS}
    V = {c: np.zeros((n_p, n_g, n_c)) for c in CHANNELS}
    modes: list[TableMode] = []
    level_modes: list[TableMode] = []
    for c in CHANNELS:
        zm, lm = _channel_posterior(c, zero, others, Xn, X_blown, pos, active, M[c], V[c])
        modes += zm
        level_modes += lm
    modes += level_modes
    tables = StaticTables(pax, gax, values, M["M_phi"], M["M_gamma"])
    return NodePosterior(tables=tables, modes=modes, node_std={c: np.sqrt(V[c]) for c in CHANNELS},
                         pos=pos, X_blown=X_blown)
