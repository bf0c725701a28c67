"""Building the static database from the static runs, as a sequence of named steps."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import pandas as pd

from ftbsysid.fits.static.common import CHANNELS, WINDOW
from ftbsysid.fits.static.crossval import GROUPINGS, holdout_check
from ftbsysid.fits.static.database import StaticDatabase
from ftbsysid.fits.static.equilibrium import derivatives, equilibrium
from ftbsysid.fits.static.gains import blowing_gains
from ftbsysid.fits.static.geometry import default_axis
from ftbsysid.fits.static.holds import HoldArrays, cluster_levels, collect_holds
from ftbsysid.fits.static.modes import node_posterior
from ftbsysid.fits.static.region import LevelSurface
from ftbsysid.fits.static.surfaces import Level, fit_increments, fit_zero_surface, make_levels


def _zero_dims_warnings(zero: Level, warn: list[str]) -> None:
    if 1 not in zero.dims:
        warn.append("the no-blowing holds do not span gamma: the tables do not depend on "
                    "gamma and there is no equilibrium in gamma")
    if 0 not in zero.dims:
        warn.append("the no-blowing holds do not span phi: the tables do not depend on phi")


def _hold_residuals(df: pd.DataFrame, levels: list[Level], h: HoldArrays) -> None:
    """Add ``resid_<channel>``: each hold's GP residual over its SE."""
    for c in CHANNELS:
        r = np.empty(len(df))
        for lv in levels:
            gp = lv.gps[c]
            pred = gp.mean(h.X[lv.idx][:, list(lv.dims)])
            r[lv.idx] = (gp.y - pred) / h.se[c][lv.idx]
        df[f"resid_{c}"] = r


def _level_info(df: pd.DataFrame, levels: list[Level],
                k0: int) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Per level: the summary of :attr:`StaticDatabase.levels`; and the hyperparameters
    by level C_mu (str) and channel."""
    hyper_out: dict[str, Any] = {}
    linfo = []
    for lv in levels:
        hyper_out[f"{lv.cmu:.6g}"] = {c: lv.gps[c].hyper.to_dict() for c in CHANNELS}
        cs = df["cmu_set"].to_numpy(float)[lv.idx]
        linfo.append({
            "cmu": lv.cmu, "cmu_set": float(np.median(cs)) if np.isfinite(cs).any() else None,
            "n_holds": int(len(lv.idx)), "runs": sorted(set(df["run_id"].iloc[lv.idx])),
            "dims": tuple(lv.dims), "hyper": hyper_out[f"{lv.cmu:.6g}"],
            "hyper_source": "own" if lv.k == k0 else lv.source,
            "rms": {c: float(np.sqrt(np.mean(df[f"resid_{c}"].to_numpy()[lv.idx] ** 2)))
                    for c in CHANNELS},
        })
    return linfo, hyper_out


def _mark_coverage(db: StaticDatabase) -> StaticDatabase:
    """Record whether the holds cover the equilibrium, warning when it is extrapolated."""
    eq = db.equilibrium
    if np.isfinite(eq["phi"]):
        cov_ok = bool(db.covers(eq["phi"], eq["gamma"], 0.0))
        db.equilibrium["covered"] = cov_ok  # type: ignore[index]
        if not cov_ok:
            object.__setattr__(db, "warnings", db.warnings + (
                "the equilibrium lies outside the no-blowing holds (extrapolated)",))
    return db


def build_static_database(
    campaign: Any,
    *,
    grid_phi: Sequence[float] | None = None,
    grid_gamma: Sequence[float] | None = None,
    C_mu0: float = 0.01,
    amplitude: float = 0.01,
    window: float = WINDOW,
) -> StaticDatabase:
    """Build the static database from a :class:`~ftbsysid.ingest.run.Campaign` or runs.

    Parameters
    ----------
    campaign : Campaign or iterable of Run
        Only ``static`` runs are used (wind_off runs have already served as the tare).
    grid_phi, grid_gamma : sequence of float, optional
        Table axes [rad]; default every 2.5 deg over the holds' range extended by 10 deg
        each side.
    C_mu0 : float
        Blowing bias of the scheme of paper Eq. 13 [-].
    amplitude : float
        Input amplitude A of the describing function [-].
    window : float
        Half-width of the local-regression window about the equilibrium [rad].

    Returns
    -------
    StaticDatabase

    Raises
    ------
    StaticFitError
        No usable holds, or no hold without blowing.
    """
    runs = list(campaign.runs) if hasattr(campaign, "runs") else list(campaign)
    df, warn = collect_holds(runs)
    lab, lvals, w2 = cluster_levels(df)
    warn += w2
    df["level"] = lab
    k0 = int(np.flatnonzero(lvals == 0.0)[0])
    h = HoldArrays.of(df)
    phi_h, gam_h = h.X[:, 0], h.X[:, 1]
    pax = np.asarray(grid_phi, float) if grid_phi is not None else default_axis(phi_h.min(), phi_h.max())
    gax = np.asarray(grid_gamma, float) if grid_gamma is not None else default_axis(gam_h.min(), gam_h.max())

    levels = make_levels(lab, lvals, h.X)
    zero = levels[k0]
    _zero_dims_warnings(zero, warn)
    fit_zero_surface(zero, h)
    fit_increments(levels, zero, h)
    post = node_posterior(levels, zero, lvals, h.X, pax, gax)
    _hold_residuals(df, levels, h)
    linfo, hyper_out = _level_info(df, levels, k0)
    holdout = {by: holdout_check(df, levels, zero, by) for by in GROUPINGS}

    eq = equilibrium(post.tables, post.modes, zero, h, warn)
    deriv = derivatives(eq, zero, h, window, warn)
    blow = blowing_gains(eq, post.tables, levels, zero, post.pos, post.X_blown, C_mu0, amplitude,
                         warn)
    db = StaticDatabase(tables=post.tables, modes=tuple(post.modes), node_std=post.node_std,
                        holds=df, levels=tuple(linfo), equilibrium=eq, derivatives=deriv,
                        blowing=blow, hyperparameters=hyper_out, warnings=tuple(warn),
                        C_mu0=C_mu0, amplitude=amplitude,
                        gp0={c: zero.gps[c] for c in CHANNELS}, gp0_dims=tuple(zero.dims),
                        holdout=holdout,
                        surfaces={lv.k: LevelSurface(lv.k, lv.cmu, tuple(lv.dims), h.X[lv.idx], dict(lv.gps))
                                  for lv in levels if lv.k != k0})
    return _mark_coverage(db)
