"""Attitude-plane geometry of the static database: table axes, slice evaluation, hulls."""

from __future__ import annotations

import math

import numpy as np

from ftbsysid.fits.static.common import DEG, GRID_MARGIN, GRID_STEP
from ftbsysid.model.tables import StaticTables


def default_axis(lo: float, hi: float) -> np.ndarray:
    """Table axis [rad] every ``GRID_STEP`` over ``[lo, hi]`` [rad] plus ``GRID_MARGIN``.

    The ends are rounded to whole degrees first so that the scatter of the holds'
    measured attitude does not move the grid.
    """
    lo, hi = round(lo / DEG) * DEG, round(hi / DEG) * DEG
    a = math.floor((lo - GRID_MARGIN) / GRID_STEP + 1e-9)
    b = math.ceil((hi + GRID_MARGIN) / GRID_STEP - 1e-9)
    return np.arange(a, b + 1) * GRID_STEP


def eval_stack(phi_ax: np.ndarray, gamma_ax: np.ndarray, S: np.ndarray,
               phi: float, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Values (K,) and attitude gradients (K, 2) of K (phi, gamma) slices under the
    tables' interpolation.

    Parameters
    ----------
    phi_ax, gamma_ax : ndarray
        Table axes [rad].
    S : ndarray
        (n_phi, n_gamma, K) slices; they ride on a dummy cmu axis 0..K-1 so that one
        :class:`StaticTables` evaluates them all.
    phi, gamma : float
        Attitude [rad].
    """
    K = S.shape[2]
    if K == 0:
        return np.zeros(0), np.zeros((0, 2))
    c = np.arange(K, dtype=float)
    t = StaticTables(phi_ax, gamma_ax, c, S, np.zeros_like(S))
    v, _ = t.evaluate(phi, gamma, c)
    g = t.gradient(phi, gamma, c)[:, 0, :]
    return np.asarray(v, float), np.asarray(g, float)


def _segment_distance(Q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    L2 = float(ab @ ab)
    t = np.clip(((Q - a) @ ab) / L2, 0.0, 1.0) if L2 > 0 else np.zeros(Q.shape[0])
    return np.hypot(*(Q - (a + t[:, None] * ab)).T)


def hull_distance(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Distance of the points Q (m, 2) outside the convex hull of P (n, 2); 0 inside.

    Same unit as the points; a collinear P has a segment as its hull.
    """
    Q = np.atleast_2d(np.asarray(Q, float))
    P = np.unique(np.asarray(P, float), axis=0)
    if P.shape[0] == 0:
        return np.full(Q.shape[0], np.inf)
    if P.shape[0] == 1:
        return np.hypot(*(Q - P[0]).T)
    try:
        from scipy.spatial import ConvexHull

        h = ConvexHull(P)
        V = P[h.vertices]
        inside = np.all(Q @ h.equations[:, :2].T + h.equations[:, 2] <= 1e-9, axis=1)
        d = np.min([_segment_distance(Q, V[i], V[(i + 1) % len(V)]) for i in range(len(V))],
                   axis=0)
        return np.where(inside, 0.0, d)
    except Exception:  # collinear: the hull is a segment
        c = P.mean(0)
        u = np.linalg.svd(P - c)[2][0]
        s = (P - c) @ u
        return _segment_distance(Q, c + s.min() * u, c + s.max() * u)


def hull_vertices(P: np.ndarray) -> list[list[float]]:
    """Vertices of the convex hull of the points P (n, 2), or the distinct points when
    they have no two-dimensional hull."""
    P = np.unique(P, axis=0)
    if P.shape[0] < 3:
        return P.tolist()
    try:
        from scipy.spatial import ConvexHull

        return P[ConvexHull(P).vertices].tolist()
    except Exception:
        return P.tolist()
