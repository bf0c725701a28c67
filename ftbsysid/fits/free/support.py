"""Where the free runs leave the static holds' support, and which holds would settle it.

A free run's table is measured only near the holds of its blowing level; farther away
it is the static database's inference, and the fit's sigma there is mostly the table's.
The warning names that region (its share of the samples, its attitudes, how far it lies
from the nearest hold) and the holds on a 5 deg raster that would cover it.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ftbsysid.fits.free.data import FreeRunData

DEG = np.pi / 180.0
#: A sample farther than this from every hold of its blowing level is unsupported [deg]:
#: a little more than half the diagonal of a 5 deg grid, so that such a grid supports all.
SUPPORT_DEG = 4.0
#: The warning is given when some run spends at least this share of its samples beyond
#: ``SUPPORT_DEG`` [-]: a shorter excursion moves the fit little.
SUPPORT_FRACTION = 0.1
#: Raster of the suggested holds [deg], and at most how many are named.
RASTER_DEG = 5.0
N_SUGGESTED = 6


def hold_distance(static: Any, phi: np.ndarray, gamma: np.ndarray, cmu: np.ndarray) -> np.ndarray:
    """Distance [deg] of each sample (phi, gamma [rad], cmu [-]) from the nearest hold of
    the blowing level nearest its C_mu (inf without holds at that level)."""
    h = static.holds
    lv = h["level"].to_numpy(int)
    X = np.column_stack([h["phi"].to_numpy(float), h["gamma"].to_numpy(float)]) / DEG
    vals = np.array([v["cmu"] for v in static.levels], float)
    k = np.argmin(np.abs(cmu[:, None] - vals[None, :]), axis=1)
    out = np.full(phi.shape, np.inf)
    Q = np.column_stack([phi, gamma]) / DEG
    for kk in np.unique(k):
        m = k == kk
        P = X[lv == kk]
        if P.size:
            d2 = ((Q[m, None, :] - P[None, :, :]) ** 2).sum(-1)
            out[m] = np.sqrt(d2.min(1))
    return out


def support_warnings(static: Any, data: Sequence[FreeRunData], names: Sequence[str],
                     sig: np.ndarray, var_table: np.ndarray | None) -> list[str]:
    """The warning on free runs that leave the holds' support (module docstring).

    Parameters
    ----------
    static : StaticDatabase or StaticTables
        Without holds (bare tables) there is nothing to say.
    data : sequence of FreeRunData
    names : sequence of str
        The fitted globals.
    sig : ndarray
        Their sigma [SI].
    var_table : ndarray or None
        The table's share of their variance [SI^2].

    Returns
    -------
    list of str
    """
    if not hasattr(static, "holds") or not len(static.holds):
        return []
    per_run = []
    for d in data:
        phi = np.asarray(d.eq.get("phi", d.y[:, 0]), float)
        gamma = np.asarray(d.eq.get("gamma", d.y[:, 1]), float)
        cmu = np.broadcast_to(np.asarray(d.cmu, float), phi.shape)
        per_run.append((phi, gamma, cmu, hold_distance(static, phi, gamma, cmu)))
    if not any(np.mean(dist > SUPPORT_DEG) >= SUPPORT_FRACTION for *_, dist in per_run):
        return []
    phi, gamma, cmu, dist = (np.concatenate(a) for a in zip(*per_run))
    far = dist > SUPPORT_DEG
    p, g = np.abs(phi[far]) / DEG, np.abs(gamma[far]) / DEG
    levels = sorted({round(float(c), 4) for c in cmu[far]})
    msg = (f"free runs spend {100 * np.mean(far):.0f} % of their samples more than {SUPPORT_DEG:g} deg from "
           f"the nearest hold of their blowing level (C_mu = {', '.join(f'{c:g}' for c in levels)}): "
           f"|phi| {p.min():.0f}-{p.max():.0f} deg, |gamma| {g.min():.0f}-{g.max():.0f} deg, up to "
           f"{np.max(dist[far]):.0f} deg from the nearest hold; there the table is inferred, not measured")
    if var_table is not None:
        share = [f"{n} {100 * v / s**2:.0f} %" for n, v, s in zip(names, var_table, sig) if s > 0 and v > 0.5 * s**2]
        if share:
            msg += "; the table's share of the variance: " + ", ".join(share)
    return [msg + "; holds that would settle it: " + suggested_holds(phi[far], gamma[far], cmu[far])]


def suggested_holds(phi: np.ndarray, gamma: np.ndarray, cmu: np.ndarray) -> str:
    """The raster points [deg] nearest the most unsupported samples, most visited first."""
    key = np.column_stack([np.round(phi / DEG / RASTER_DEG) * RASTER_DEG,
                           np.round(gamma / DEG / RASTER_DEG) * RASTER_DEG, np.round(cmu, 4)])
    pts, n = np.unique(key, axis=0, return_counts=True)
    order = np.argsort(-n)[:N_SUGGESTED]
    return ", ".join(f"(phi, gamma) = ({pts[i, 0]:+.0f}, {pts[i, 1]:+.0f}) deg at C_mu {pts[i, 2]:g}"
                     for i in order)
