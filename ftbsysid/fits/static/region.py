"""Table modes over the nodes a set of runs visits, at every blowing level they use.

The error of the table at level c and node n is ``e0(n) - W_c(n) e0(X_c) + e_c(n)``
(:mod:`ftbsysid.fits.static.modes`): the no-blowing posterior error, propagated through
the increment GP's kriging weights at its holds ``X_c``, plus the increment's own error.
Over the nodes of each level's region these errors are jointly Gaussian; their
covariance is decomposed afresh, so that one set of modes moves the no-blowing slice
and the blown slices together, as the posterior correlates them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.fits.gp import GP, modes_from_cov
from ftbsysid.fits.static.common import CHANNELS
from ftbsysid.fits.static.modes import TableMode


@dataclass(frozen=True, eq=False)
class LevelSurface:
    """A blowing level's increment GPs, as the region modes need them.

    Attributes
    ----------
    k : int
        Index of the level on the tables' cmu axis.
    cmu : float
        The level's C_mu [-].
    dims : tuple of int
        Attitude variables the increment depends on (0 phi, 1 gamma).
    X : ndarray
        (n, 2) attitudes of the level's holds [rad].
    gps : dict
        Channel -> increment GP over ``X[:, dims]``.
    """

    k: int
    cmu: float
    dims: tuple[int, ...]
    X: np.ndarray
    gps: Mapping[str, GP]


def node_span(ax: np.ndarray, x: np.ndarray, margin: int) -> np.ndarray:
    """Indices of the nodes of axis ``ax`` around the values ``x``, ``margin`` more each side."""
    i0 = max(int(np.searchsorted(ax, x.min())) - 1 - margin, 0)
    i1 = min(int(np.searchsorted(ax, x.max())) + margin, ax.size - 1)
    return np.arange(i0, i1 + 1)


def _blocks(tables: Any, boxes: Mapping[int, tuple[np.ndarray, np.ndarray]]) -> list[tuple[int, np.ndarray]]:
    """Per level: its index and the flat node indices of its box (row-major phi, gamma)."""
    n_g = tables.gamma.size
    out = []
    for k, (ip, ig) in boxes.items():
        out.append((k, (ip[:, None] * n_g + ig[None, :]).ravel()))
    return out


def region_level_modes(tables: Any, gp0: Mapping[str, GP], dims0: Sequence[int], k0: int,
                       surfaces: Mapping[int, LevelSurface],
                       boxes: Mapping[int, tuple[np.ndarray, np.ndarray]], frac: float,
                       max_modes: int) -> tuple[TableMode, ...]:
    """Joint posterior modes of the table over each level's box of nodes.

    Parameters
    ----------
    tables : StaticTables
        The database's tables (their axes and shape).
    gp0 : dict
        Channel -> no-blowing GP over ``X[:, dims0]``.
    k0 : int
        Index of the no-blowing level.
    surfaces : dict
        Level index -> :class:`LevelSurface` of each blown level in ``boxes``.
    boxes : dict
        Level index -> (phi node indices, gamma node indices) of its region.
    frac, max_modes
        Share of the (correlation) trace kept and most modes per channel.

    Returns
    -------
    tuple of TableMode
        Each channel's modes, largest first (``level`` 0: a mode may move every slice
        in ``boxes``).
    """
    PP, GG = np.meshgrid(tables.phi, tables.gamma, indexing="ij")
    nodes = np.column_stack([PP.ravel(), GG.ravel()])
    blocks = _blocks(tables, boxes)
    blown = [k for k, _ in blocks if k != k0]
    X_hold = [surfaces[k].X for k in blown]
    n_rows = sum(idx.size for _, idx in blocks)
    P = np.vstack([nodes[idx] for _, idx in blocks] + X_hold)
    shape = tables.M_phi.shape
    out: list[TableMode] = []
    for c in CHANNELS:
        g0 = gp0[c]
        S0 = g0.joint_cov(P[:, list(dims0)], P[:, list(dims0)])
        L = np.zeros((n_rows, P.shape[0]))
        L[np.arange(n_rows), np.arange(n_rows)] = 1.0
        own = np.zeros((n_rows, n_rows))
        r = 0
        h = n_rows
        for k, idx in blocks:
            rows = slice(r, r + idx.size)
            if k != k0:
                s = surfaces[k]
                gp = s.gps[c]
                Xn = nodes[idx][:, list(s.dims)]
                L[rows, h: h + s.X.shape[0]] = -gp.weights(Xn)
                own[rows, rows] = gp.predict(Xn, full_cov=True)[1]
                h += s.X.shape[0]
            r += idx.size
        cov = L @ S0 @ L.T + own
        U, lam = modes_from_cov(cov, frac, max_modes)
        n_g = shape[1]
        for j in range(U.shape[1]):
            d = np.zeros(shape)
            r = 0
            for k, idx in blocks:
                d[idx // n_g, idx % n_g, k] = U[r: r + idx.size, j]
                r += idx.size
            out.append(TableMode(c, 0.0, d, float(lam[j])))
    return tuple(out)
