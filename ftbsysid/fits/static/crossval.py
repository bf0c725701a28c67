"""Held-out check of the static surfaces: predict each hold (or each run's holds) from the rest.

The GP posterior sigma says how wrong the tables may be between and beyond the holds only
if the surfaces' hyperparameters and mean structure suit the truth. This check measures
it instead: every hold of a level is left out in turn (``by="hold"``), every row of an
off-axis grid or every sweep (``by="row"``), every column of the grid (``by="column"``), or every run's holds of that level together
(``by="run"``), so that the prediction must cross the gap they leave; the level's GP is conditioned on the rest
with its hyperparameters fixed, and the left-out hold means are predicted.

For a blown level the prediction is ``M0(x) + F_c(x)`` and its variance includes the
no-blowing surface's posterior variance at x, since the increments are measured against
that surface. ``z = (M_hold - prediction) / sqrt(var + SE^2 + nugget)`` should then have
rms near 1; a larger rms says the posterior sigma is too small away from the holds. The
tables' own uncertainty (the modes a free fit propagates) is the latent variance alone,
without the nugget: ``z_latent = (M_hold - prediction) / sqrt(var + SE^2)`` says whether
that covers the held-out errors, or whether the nugget carries a model error the tables
do not.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from ftbsysid.fits.gp import GP, fit_gp
from ftbsysid.fits.static.common import CHANNELS

#: Groupings of holds the check leaves out together.
GROUPINGS = ("hold", "row", "column", "run")


@dataclass(frozen=True)
class HoldOutCheck:
    """Held-out predictions of the hold means, per channel.

    Attributes
    ----------
    by : str
        ``"hold"`` or ``"run"`` (what was left out together).
    rows : pandas.DataFrame
        One row per predicted hold: ``run_id``, ``hold``, ``phi``, ``gamma`` [rad],
        ``cmu``, ``level``, and per channel ``<c>_error`` (measured minus predicted) [N m],
        ``<c>_sigma`` (predictive sigma) [N m], ``<c>_z`` (their ratio), ``<c>_z_latent``
        (the error over the latent sigma with the hold's SE, without the nugget).
    summary : dict
        Channel -> ``n``, ``rms_error`` [N m], ``rms_sigma`` [N m], ``rms_z``, ``rms_z_latent``,
        ``frac_z_above_2``, ``max_abs_z`` and where (``worst_run``, ``worst_phi_deg``,
        ``worst_gamma_deg``, ``worst_cmu``).
    """

    by: str
    rows: pd.DataFrame = field(repr=False)
    summary: Mapping[str, Mapping[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return {"by": self.by, "summary": {c: dict(v) for c, v in self.summary.items()}}

    def report_lines(self) -> list[str]:
        """One line per channel for the text report."""
        out = []
        for c, s in self.summary.items():
            if not s.get("n"):
                continue
            out.append(f"held-out holds (by {self.by}) {c}: rms error {s['rms_error']:.3g} N m against "
                       f"sigma {s['rms_sigma']:.3g}, rms z {s['rms_z']:.2f} (tables alone {s['rms_z_latent']:.2f}), "
                       f"{100 * s['frac_z_above_2']:.0f} % beyond 2 sigma, worst |z| {s['max_abs_z']:.1f} "
                       f"({s['worst_run']}, phi {s['worst_phi_deg']:.0f}, gamma {s['worst_gamma_deg']:.0f} deg, "
                       f"C_mu {s['worst_cmu']:.3g})")
        return out


def _groups(df: pd.DataFrame, idx: np.ndarray, by: str) -> list[np.ndarray]:
    """Positions (into ``idx``) of the holds left out together.

    A ``row`` is a run's holds at one phi set point when the run spans both phi and gamma
    (a row of an off-axis grid), and the whole run otherwise (a sweep); a ``column`` the
    same at one gamma set point.
    """
    if by == "hold":
        return [np.array([i]) for i in range(idx.size)]
    runs = df["run_id"].to_numpy()[idx]
    keys = list(runs)
    if by in ("row", "column"):
        phi = np.round(np.degrees(df["phi"].to_numpy(float)[idx]))
        gam = np.round(np.degrees(df["gamma"].to_numpy(float)[idx]))
        line = phi if by == "row" else gam
        for r in set(runs):
            m = runs == r
            if np.unique(phi[m]).size > 1 and np.unique(gam[m]).size > 1:
                keys = [(k, x) if k == r else k for k, x in zip(keys, line)]
    return [np.array([i for i, k in enumerate(keys) if k == key]) for key in dict.fromkeys(keys)]


def _held_out(gp: GP, G: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Mean and latent variance at the rows ``G`` of ``gp`` from the GP on the other rows."""
    keep = np.setdiff1d(np.arange(gp.y.size), G)
    if keep.size < gp.d + 2:  # the universal-kriging mean needs more rows than its basis
        return None
    sub = fit_gp(gp.X[keep], gp.y[keep], gp.noise[keep], fixed=gp.hyper)
    return sub.predict(gp.X[G])


def holdout_check(df: pd.DataFrame, levels: Sequence[Any], zero: Any, by: str = "hold") -> HoldOutCheck:
    """Leave holds out in turn and predict them from the rest (module docstring).

    Parameters
    ----------
    df : pandas.DataFrame
        The hold table of the build (``run_id``, ``hold``, ``phi``, ``gamma``, ``cmu``,
        channel means and ``<c>_se``).
    levels : sequence of Level
        The fitted levels (``idx``, ``dims``, ``gps``), the no-blowing one included.
    zero : Level
        The no-blowing level.
    by : {"hold", "run"}

    Returns
    -------
    HoldOutCheck
    """
    if by not in GROUPINGS:
        raise ValueError(f"by: expected one of {GROUPINGS}, got {by!r}")
    n = len(df)
    err = {c: np.full(n, np.nan) for c in CHANNELS}
    sig = {c: np.full(n, np.nan) for c in CHANNELS}
    lat = {c: np.full(n, np.nan) for c in CHANNELS}
    X = np.column_stack([df["phi"].to_numpy(float), df["gamma"].to_numpy(float)])
    for lv in levels:
        for G in _groups(df, lv.idx, by):
            rows = lv.idx[G]
            for c in CHANNELS:
                pred = _held_out(lv.gps[c], G)
                if pred is None:
                    continue
                mu, var = pred
                if lv is not zero:  # the increment is measured against M0: add its variance
                    _, v0 = zero.gps[c].predict(X[rows][:, list(zero.dims)])
                    var = var + v0
                gp = lv.gps[c]
                err[c][rows] = gp.y[G] - mu
                sig[c][rows] = np.sqrt(var + gp.noise[G] + gp.hyper.nugget)
                lat[c][rows] = np.sqrt(var + gp.noise[G])
    return _assemble(df, by, err, sig, lat)


def _assemble(df: pd.DataFrame, by: str, err: Mapping[str, np.ndarray], sig: Mapping[str, np.ndarray],
              lat: Mapping[str, np.ndarray]) -> HoldOutCheck:
    cols = {k: df[k].to_numpy() for k in ("run_id", "hold", "phi", "gamma", "cmu", "level") if k in df}
    summary: dict[str, dict[str, Any]] = {}
    for c in CHANNELS:
        z = err[c] / sig[c]
        cols[f"{c}_error"], cols[f"{c}_sigma"], cols[f"{c}_z"] = err[c], sig[c], z
        cols[f"{c}_z_latent"] = zl = err[c] / lat[c]
        ok = np.isfinite(z)
        if not ok.any():
            summary[c] = {"n": 0}
            continue
        w = int(np.nanargmax(np.abs(np.where(ok, z, np.nan))))
        summary[c] = {
            "n": int(ok.sum()),
            "rms_error": float(np.sqrt(np.mean(err[c][ok] ** 2))),
            "rms_sigma": float(np.sqrt(np.mean(sig[c][ok] ** 2))),
            "rms_z": float(np.sqrt(np.mean(z[ok] ** 2))),
            "rms_z_latent": float(np.sqrt(np.mean(zl[ok] ** 2))),
            "frac_z_above_2": float(np.mean(np.abs(z[ok]) > 2.0)),
            "max_abs_z": float(abs(z[w])),
            "worst_run": str(df["run_id"].iloc[w]),
            "worst_phi_deg": float(np.degrees(df["phi"].iloc[w])),
            "worst_gamma_deg": float(np.degrees(df["gamma"].iloc[w])),
            "worst_cmu": float(df["cmu"].iloc[w]),
        }
    return HoldOutCheck(by=by, rows=pd.DataFrame(cols), summary=summary)
