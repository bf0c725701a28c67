"""The GP surfaces: the no-blowing moments M0(phi, gamma) and each blowing level's increment.

Each blowing level c is ``M(c) = M0 + F_c``; ``F_c`` is fitted to ``M_hold - M0_mean`` over
the attitude variables that level's holds span, so where they do not span one (a phi
sweep at gamma = 0 only) ``F_c`` does not depend on it and ``M(c)`` takes that variable's
dependence from ``M0``. Levels with fewer than ``N_OWN_HYPER`` holds borrow length scales
and nugget from the nearest level with its own fit (too few holds cannot fix them) and
scale its signal variance with their rms increment.

A level whose holds lie on two crossing lines (a phi sweep and a gamma sweep) fits the
``"cross"`` kernel of :mod:`ftbsysid.fits.gp`: the increment is additive in phi and gamma
where the sweeps pin it, and may differ from that off both lines by ``CROSS_REL`` of its
rms (an interaction no sweep sees, so its uncertainty grows away from them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ftbsysid.fits.gp import GP, Hyper, fit_gp
from ftbsysid.fits.static.common import (
    CHANNELS,
    CROSS_REL,
    CROSS_WIDTH,
    DEG,
    DIM_SPAN,
    LS_MAX_SPAN,
    LS_MIN,
    N_OWN_HYPER,
)
from ftbsysid.fits.static.holds import HoldArrays, spanned_dims


@dataclass
class Level:
    """One blowing level and its GP per channel (the no-blowing surface for cmu = 0).

    Attributes
    ----------
    k : int
        Index into the level values.
    cmu : float
        The level's C_mu [-].
    idx : ndarray
        Rows of the hold table at this level.
    dims : tuple of int
        Attitude variables its holds span (0 phi, 1 gamma).
    gps : dict
        Channel -> :class:`~ftbsysid.fits.gp.GP` (of M0 or of the increment F_c).
    source : str
        ``"own"`` or where the hyperparameters were borrowed from.
    """

    k: int
    cmu: float
    idx: np.ndarray
    dims: tuple[int, ...]
    gps: dict[str, GP] = field(default_factory=dict)
    source: str = "own"


def make_levels(lab: np.ndarray, values: np.ndarray, X: np.ndarray) -> list[Level]:
    """One :class:`Level` per level value, from the level index ``lab`` of each hold."""
    levels = []
    for k in range(values.size):
        idx = np.flatnonzero(lab == k)
        levels.append(Level(k, float(values[k]), idx,
                            spanned_dims(X[idx, 0], X[idx, 1], len(idx))))
    return levels


def ls_bounds(X: np.ndarray, dims: tuple[int, ...], idx: np.ndarray) -> list[tuple[float, float]]:
    """Length-scale bounds [rad] per spanned variable: from ``LS_MIN`` to the holds' span."""
    out = []
    for d in dims:
        span = float(np.ptp(X[idx, d]))
        out.append((LS_MIN, max(LS_MAX_SPAN * span, 4 * LS_MIN)))
    return out


def borrow_hyper(lv: Level, donor: Level | None, zero: Level, c: str, y: np.ndarray,
                 donor_y: np.ndarray | None) -> Hyper:
    """Hyperparameters of channel ``c`` for a level with too few holds of its own.

    Length scales from the donor where it spans the variable (else from the no-blowing
    level, else 10 deg), its nugget, and its signal variance scaled by the ratio of the
    levels' mean-square increments ``y`` and ``donor_y`` [N^2 m^2].
    """
    ls = []
    for d in lv.dims:
        src = donor if (donor is not None and d in donor.dims) else zero
        gp = src.gps[c]
        ls.append(gp.hyper.ls[src.dims.index(d)] if d in src.dims else 10.0 * DEG)
    g = (donor or zero).gps[c]
    ref = donor_y if donor is not None else zero.gps[c].y - zero.gps[c].y.mean()
    rms_d = float(np.sqrt(np.mean(ref**2))) if ref is not None and ref.size else 1.0
    rms_c = float(np.sqrt(np.mean(y**2))) if y.size else rms_d
    s2 = g.hyper.s2 * (rms_c / rms_d) ** 2 if rms_d > 0 else g.hyper.s2
    return Hyper(tuple(ls), float(s2) if lv.dims else 0.0, g.hyper.nugget)


def cross_shape(X: np.ndarray, y: np.ndarray) -> Hyper | None:
    """The ``"cross"`` kernel's fixed parts for holds ``X`` [rad] on two crossing lines.

    Returns None unless both variables vary and nine in ten holds lie on the line of the
    most frequent phi or of the most frequent gamma. The interaction's variance is
    ``CROSS_REL**2`` times the mean square of the increments ``y`` [N^2 m^2].
    """
    if X.ndim != 2 or X.shape[1] != 2 or len(y) < 4:
        return None
    tol = 0.5 * DIM_SPAN
    axes = []
    for j in (0, 1):
        v, n = np.unique(np.round(X[:, j] / tol), return_counts=True)
        axes.append(float(np.median(X[np.round(X[:, j] / tol) == v[np.argmax(n)], j])))
    on = (np.abs(X[:, 0] - axes[0]) < tol) | (np.abs(X[:, 1] - axes[1]) < tol)
    spans = np.ptp(X, axis=0)
    if np.mean(on) < 0.9 or np.any(spans < DIM_SPAN):
        return None
    return Hyper((), 0.0, 0.0, "cross", float(CROSS_REL**2 * np.mean(y**2)), tuple(axes),
                 (CROSS_WIDTH, CROSS_WIDTH))


def fit_zero_surface(zero: Level, h: HoldArrays) -> None:
    """Fit the no-blowing GP of each channel to the no-blowing holds (into ``zero.gps``)."""
    zi = zero.idx
    for c in CHANNELS:
        zero.gps[c] = fit_gp(h.X[zi][:, list(zero.dims)], h.y[c][zi], h.se[c][zi] ** 2,
                             ls_bounds=ls_bounds(h.X, zero.dims, zi))


def fit_increments(levels: list[Level], zero: Level, h: HoldArrays) -> None:
    """Fit every blowing level's increment GP ``F_c`` (into ``lv.gps``).

    Levels with at least ``N_OWN_HYPER`` holds fit their hyperparameters; the others
    borrow them (:func:`borrow_hyper`) from the own-fit level nearest in C_mu on the
    same side, or from the no-blowing level.
    """
    mu0_h = {c: zero.gps[c].mean(h.X[:, list(zero.dims)]) for c in CHANNELS}
    incr: dict[str, dict[int, np.ndarray]] = {c: {} for c in CHANNELS}
    blown = [lv for lv in levels if lv.k != zero.k]
    own = [lv for lv in blown if len(lv.idx) >= N_OWN_HYPER]
    for lv in blown:
        for c in CHANNELS:
            incr[c][lv.k] = h.y[c][lv.idx] - mu0_h[c][lv.idx]
    for lv in own:
        for c in CHANNELS:
            Xl = h.X[lv.idx][:, list(lv.dims)]
            lv.gps[c] = fit_gp(Xl, incr[c][lv.k], h.se[c][lv.idx] ** 2,
                               ls_bounds=ls_bounds(h.X, lv.dims, lv.idx), shape=cross_shape(Xl, incr[c][lv.k]))
    own_k = {lv.k for lv in own}
    for lv in blown:
        if lv.k in own_k:
            continue
        cands = sorted(own, key=lambda o: (np.sign(o.cmu) != np.sign(lv.cmu), abs(o.cmu - lv.cmu)))
        donor = cands[0] if cands else None
        lv.source = f"borrowed from cmu={donor.cmu:.4g}" if donor else "borrowed from cmu=0"
        for c in CHANNELS:
            y = incr[c][lv.k]
            hyp = borrow_hyper(lv, donor, zero, c, y, incr[c][donor.k] if donor else None)
            lv.gps[c] = fit_gp(h.X[lv.idx][:, list(lv.dims)], y, h.se[c][lv.idx] ** 2, fixed=hyp)
