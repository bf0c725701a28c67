"""The holds of the static runs: means with standard errors, and their blowing levels."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np
import pandas as pd

from ftbsysid.fits.static.common import CHANNELS, DIM_SPAN, StaticFitError, cmu_tol


def _tare_se(runs: Sequence[Any]) -> pd.DataFrame | None:
    """Standard errors of the weight tare, per wind_off hold: (phi, gamma, M_phi_se,
    M_gamma_se), or None without wind_off holds.

    The tare subtracted from every static hold is interpolated between the wind_off
    holds' mean loads, so the noise of those means is in every static hold mean too,
    on top of the hold's own noise. A wind_off run's ``hold_means`` measure exactly that
    noise (its moments are the residual after its own tare, its SEs the noise of the
    means).
    """
    frames = []
    for r in runs:
        if r.kind == "wind_off" and r.meta.holds:
            hm = r.hold_means()
            frames.append(hm[["phi", "gamma", "M_phi_se", "M_gamma_se"]])
    if not frames:
        return None
    df = pd.concat(frames, ignore_index=True)
    ok = np.all(np.isfinite(df.to_numpy(float)), axis=1)
    return df.loc[ok].reset_index(drop=True) if ok.any() else None


def _add_tare_se(df: pd.DataFrame, tare: pd.DataFrame | None) -> None:
    """Add the tare's SE (nearest wind_off hold in (phi, gamma)) to the static holds'
    M_phi_se, M_gamma_se in quadrature. Linear interpolation between wind_off holds has
    a variance at most that of the nearest one, so this errs on the safe side."""
    if tare is None or df.empty:
        return
    P = df[["phi", "gamma"]].to_numpy(float)
    Q = tare[["phi", "gamma"]].to_numpy(float)
    near = np.argmin(((P[:, None, :] - Q[None, :, :]) ** 2).sum(-1), axis=1)
    for c in CHANNELS:
        extra = tare[f"{c}_se"].to_numpy(float)[near]
        df[f"{c}_se"] = np.sqrt(df[f"{c}_se"].to_numpy(float) ** 2 + extra ** 2)


def _fill_missing_se(df: pd.DataFrame, warn: list[str]) -> None:
    """Give holds without a usable standard error the median one (a fit weight must exist)."""
    for c in ("M_phi", "M_gamma", "C_l", "C_n"):
        se = df[f"{c}_se"].to_numpy(float)
        ok = np.isfinite(se) & (se > 0)
        if not ok.all():
            fill = float(np.median(se[ok])) if ok.any() else 1e-6
            if c in CHANNELS:
                warn.append(f"{int((~ok).sum())} hold(s) without a standard error of {c}: "
                            f"the median {fill:.3g} used")
            se = np.where(ok, se, fill)
            df[f"{c}_se"] = se


def collect_holds(runs: Iterable[Any]) -> tuple[pd.DataFrame, list[str]]:
    """The hold means of the static runs, one row per hold, and the warnings.

    Parameters
    ----------
    runs : iterable of Run
        Static runs give the holds; wind_off runs give the tare's standard error, which
        is added to every hold's SE.

    Returns
    -------
    (pandas.DataFrame, list of str)
        ``run_id`` and ``Run.hold_means`` columns (moments [N m], coefficients [-],
        attitude [rad], C_mu [-] and their SEs), plus ``cmu_set`` (``cmu_right_set -
        cmu_left_set``); holds without finite moments or attitude are dropped.

    Raises
    ------
    StaticFitError
        No static run with holds.
    """
    warn: list[str] = []
    frames = []
    runs = list(runs)
    for r in runs:
        if r.kind != "static":
            continue
        hm = r.hold_means()
        if hm.empty:
            continue
        hm.insert(0, "run_id", r.run_id)
        frames.append(hm)
    if not frames:
        raise StaticFitError("no static run with holds: cannot build a static database")
    df = pd.concat(frames, ignore_index=True)
    need = ["M_phi", "M_gamma", "phi", "gamma"]
    bad = ~np.all(np.isfinite(df[need].to_numpy(float)), axis=1)
    if bad.any():
        warn.append(f"{int(bad.sum())} hold(s) without finite moments or attitude dropped")
        df = df.loc[~bad].reset_index(drop=True)
    _fill_missing_se(df, warn)
    _add_tare_se(df, _tare_se(runs))
    cr = df["cmu_right_set"].to_numpy(float)
    cl = df["cmu_left_set"].to_numpy(float)
    df["cmu_set"] = cr - cl
    return df, warn


def cluster_levels(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Level index per hold and the level values (increasing, containing exactly 0).

    Holds are clustered by their set points (``cmu_set``, the measured C_mu where no set
    point is recorded); a level's value is the mean measured C_mu of its holds, exactly 0
    for the no-blowing level.

    Raises
    ------
    StaticFitError
        No hold without blowing.
    """
    warn: list[str] = []
    key = df["cmu_set"].to_numpy(float)
    meas = df["cmu"].to_numpy(float)
    key = np.where(np.isfinite(key), key, meas)
    order = np.argsort(key, kind="stable")
    lab = np.empty(len(key), int)
    cur, prev = 0, None
    for i in order:
        if prev is not None and key[i] - prev > cmu_tol(prev):
            cur += 1
        lab[i] = cur
        prev = key[i]
    values = []
    for k in range(cur + 1):
        m = lab == k
        setk = float(np.median(key[m]))
        if abs(setk) < 1e-9:
            values.append(0.0)
            continue
        mm = meas[m]
        v = float(np.mean(mm[np.isfinite(mm)])) if np.isfinite(mm).any() else setk
        if abs(v - setk) > cmu_tol(setk):
            warn.append(f"blowing level set at {setk:.4g}: measured C_mu {v:.4g} differs by more "
                        "than the clustering tolerance")
        values.append(v)
    vals = np.array(values)
    if not np.any(vals == 0.0):
        raise StaticFitError("no hold without blowing (cmu = 0): the no-blowing tables "
                             "cannot be built")
    if not np.all(np.diff(vals) > 0):  # measured means crossed: fall back to set points
        vals = np.array([float(np.median(key[lab == k])) if vals[k] != 0 else 0.0
                         for k in range(cur + 1)])
        warn.append("measured blowing levels not increasing: set points used as levels")
    return lab, vals, warn


def spanned_dims(phi: np.ndarray, gamma: np.ndarray, n: int) -> tuple[int, ...]:
    """Attitude variables (0 phi, 1 gamma) that ``n`` holds at ``phi``, ``gamma`` [rad] span.

    A variable counts beyond ``DIM_SPAN``; the GP's linear mean needs more holds than
    coefficients, so variables are dropped (gamma first) until it has them.
    """
    d = []
    if np.ptp(phi) > DIM_SPAN:
        d.append(0)
    if np.ptp(gamma) > DIM_SPAN:
        d.append(1)
    while len(d) + 1 > n and d:
        d.pop()
    return tuple(d)


@dataclass(frozen=True, eq=False)
class HoldArrays:
    """The columns of the hold table the GP fits read.

    Attributes
    ----------
    X : ndarray
        (n, 2) attitude (phi, gamma) of each hold [rad].
    y : dict
        Channel -> (n,) hold mean of the moment [N m].
    se : dict
        Channel -> (n,) its standard error [N m].
    """

    X: np.ndarray
    y: dict[str, np.ndarray]
    se: dict[str, np.ndarray]

    @classmethod
    def of(cls, df: pd.DataFrame) -> "HoldArrays":
        """The arrays of a table from :func:`collect_holds`."""
        X = np.column_stack([df["phi"].to_numpy(float), df["gamma"].to_numpy(float)])
        return cls(X=X, y={c: df[c].to_numpy(float) for c in CHANNELS},
                   se={c: df[f"{c}_se"].to_numpy(float) for c in CHANNELS})
