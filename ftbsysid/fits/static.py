"""Static aerodynamic database: tables with uncertainty, equilibrium, derivatives, blowing gains.

From the static runs of a campaign (the wind_off runs are already used by ingestion as the
weight tare), :func:`build_static_database` makes

* per hold: mean and standard error of M_phi, M_gamma, C_l, C_n (``Run.hold_means``)
  with the measured attitude and blowing;
* **blowing levels**: the held C_mu values clustered (by the set points
  ``cmu_right - cmu_left``; the level value is the mean measured C_mu of its holds,
  exactly 0 for the no-blowing level);
* **tables** (:class:`~ftbsysid.model.tables.StaticTables`): per channel, the
  no-blowing level ``M0(phi, gamma)`` is a Gaussian-process regression (universal
  kriging: explicit linear mean in the attitude variables the level spans, anisotropic
  Matern-5/2 kernel, noise per hold = SE^2 + a fitted nugget, hyperparameters by REML;
  see :mod:`ftbsysid.fits._gp`) of all no-blowing holds (sweeps and off-axis points
  alike). Each blowing level c is modelled as ``M(c) = M0 + F_c`` where the increment
  ``F_c(phi, gamma)`` is a second GP fitted to ``M_hold - M0_mean(hold)`` over the
  attitude variables that level's holds span. **Where a level's holds do not span an
  attitude variable (e.g. a phi sweep at gamma = 0 only), F_c does not depend on it**:
  the gamma dependence of ``M(c)`` is then that of the no-blowing level. Levels with
  fewer than ``N_OWN_HYPER`` holds borrow their length scales and the nugget from the
  nearest level (in C_mu) with its own fit, and scale its signal variance with the
  level's rms increment (recorded as ``hyper_source``);
* **uncertainty**: the GP posterior covariance on the table nodes (noise of the hold
  means, interpolation between sparse holds, extrapolation beyond them) as perturbation
  modes ``tables + sum_k z_k mode_k``, ``z ~ N(0, I)``. The error of ``M(c)`` at the
  nodes is ``e0(node) - W_c e0(X_c) + e_c(node)``: e0 the no-blowing posterior error
  (common to all levels, propagated through the kriging weights W_c of the level's
  increment GP at its holds X_c, which makes M(c) at its own holds nearly independent
  of M0), e_c the increment GP's own error (independent per level). Modes: leading
  eigenvectors of the e0 covariance on the nodes (99 % of the trace, at most
  ``MAX_MODES_ZERO`` per channel; each mode touches every level) and of each e_c
  (at most ``MAX_MODES_LEVEL`` per channel; each touches its level only);
* the no-blowing **equilibrium** (``find_equilibrium`` on the table) with its covariance
  from the modes (implicit-function theorem);
* **static derivatives** at the equilibrium from a weighted local regression of the
  no-blowing hold means in a window (the reported values; linear terms, plus the
  curvature terms the holds resolve, so that the slope is the one at the equilibrium
  and not the window's mean), and the GP gradient with
  its posterior sigma as a cross-check;
* **blowing gains** (paper Eq. 14): per channel, the level GPs at the equilibrium
  attitude give ``M(c)`` at every level with |c| >= C_mu0 (full covariance); a GLS
  regression ``M = a + D s + m u + dm |u|`` (``s = sign c``, ``u = c - s C_mu0``) gives
  the relay amplitude D (half the jump between +C_mu0 and -C_mu0) and the slope m
  (mean of the two sides), and ``N(A) = 4 D / (pi A) + m``: C_B (roll), D_B (gamma
  moment). The numerical describing function of the table's F is given for comparison;
* **coverage**: convex hull of each level's holds in (phi, gamma).

Angles are radians in the API (degrees only in reports and coverage distances).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from ftbsysid._util import atomic_path
from ftbsysid.fits._gp import GP, Hyper, fit_gp, modes_from_cov
from ftbsysid.fits.result import Estimate, FitInfo, FitResult, Provenance, jsonable
from ftbsysid.model.linearise import NoEquilibriumError, describing_function, find_equilibrium
from ftbsysid.model.tables import StaticTables

DEG = math.pi / 180.0
CHANNELS: tuple[str, str] = ("M_phi", "M_gamma")
GRID_STEP = 2.5 * DEG          # default table spacing
GRID_MARGIN = 10.0 * DEG       # default extension beyond the holds
DIM_SPAN = 2.0 * DEG           # a level "spans" an attitude variable beyond this range
N_OWN_HYPER = 8                # holds needed for a level's own hyperparameter fit
MAX_MODES_ZERO = 20
MAX_MODES_LEVEL = 4
MODE_FRACTION = 0.99
WINDOW = 12.0 * DEG            # local-regression window about the equilibrium
COVER_TOL_DEG = 1.0
LS_MIN = 1.5 * DEG
LS_MAX_SPAN = 1.0              # longest length scale, as a fraction of the holds' span


class StaticFitError(ValueError):
    """The static runs cannot give a database (no holds, no no-blowing level, ...)."""


# --------------------------------------------------------------------------- helpers


def _cmu_tol(c: float) -> float:
    return max(2.5e-4, 0.05 * abs(c))


def _default_axis(lo: float, hi: float) -> np.ndarray:
    lo, hi = round(lo / DEG) * DEG, round(hi / DEG) * DEG   # lock scatter of the holds
    a = math.floor((lo - GRID_MARGIN) / GRID_STEP + 1e-9)
    b = math.ceil((hi + GRID_MARGIN) / GRID_STEP - 1e-9)
    return np.arange(a, b + 1) * GRID_STEP


def _eval_stack(phi_ax: np.ndarray, gamma_ax: np.ndarray, S: np.ndarray,
                phi: float, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Values (K,) and attitude gradients (K, 2) of K (phi, gamma) slices S (n_p, n_g, K)
    under the tables' interpolation (the slices ride on a dummy cmu axis 0..K-1)."""
    K = S.shape[2]
    if K == 0:
        return np.zeros(0), np.zeros((0, 2))
    c = np.arange(K, dtype=float)
    t = StaticTables(phi_ax, gamma_ax, c, S, np.zeros_like(S))
    v, _ = t.evaluate(phi, gamma, c)
    g = t.gradient(phi, gamma, c)[:, 0, :]
    return np.asarray(v, float), np.asarray(g, float)


def _hull_distance(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Distance of the points Q (m, 2) outside the convex hull of P (n, 2); 0 inside."""
    Q = np.atleast_2d(np.asarray(Q, float))
    P = np.unique(np.asarray(P, float), axis=0)
    if P.shape[0] == 0:
        return np.full(Q.shape[0], np.inf)
    if P.shape[0] == 1:
        return np.hypot(*(Q - P[0]).T)

    def seg_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        ab = b - a
        L2 = float(ab @ ab)
        t = np.clip(((Q - a) @ ab) / L2, 0.0, 1.0) if L2 > 0 else np.zeros(Q.shape[0])
        return np.hypot(*(Q - (a + t[:, None] * ab)).T)

    try:
        from scipy.spatial import ConvexHull

        h = ConvexHull(P)
        V = P[h.vertices]
        inside = np.all(Q @ h.equations[:, :2].T + h.equations[:, 2] <= 1e-9, axis=1)
        d = np.min([seg_dist(V[i], V[(i + 1) % len(V)]) for i in range(len(V))], axis=0)
        return np.where(inside, 0.0, d)
    except Exception:  # collinear: the hull is a segment
        c = P.mean(0)
        u = np.linalg.svd(P - c)[2][0]
        s = (P - c) @ u
        return seg_dist(c + s.min() * u, c + s.max() * u)


def _tare_se(runs: Sequence[Any]) -> pd.DataFrame | None:
    """Standard errors of the weight tare, per wind_off hold: (phi, gamma, M_phi_se,
    M_gamma_se), or None without wind_off holds.

    The tare subtracted from every static hold is interpolated between the wind_off
    holds' mean loads, so the noise of those means is in every static hold mean too,
    on top of the hold's own noise. A wind_off run's ``hold_means`` measure exactly that
    noise (its moments are the residual after its own tare, its SEs the noise of the
    means). Without it the hold SEs were too small by a factor 1.4 (M_phi) and 1.7
    (M_gamma) against the truth of synthetic campaigns; with the wind_off runs made
    noise-free, 1.04 and 1.05.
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


def _collect_holds(runs: Iterable[Any]) -> tuple[pd.DataFrame, list[str]]:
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
    _add_tare_se(df, _tare_se(runs))
    cr = df["cmu_right_set"].to_numpy(float)
    cl = df["cmu_left_set"].to_numpy(float)
    df["cmu_set"] = cr - cl
    return df, warn


def _cluster_levels(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Level index per hold and the level values (increasing, containing exactly 0)."""
    warn: list[str] = []
    key = df["cmu_set"].to_numpy(float)
    meas = df["cmu"].to_numpy(float)
    key = np.where(np.isfinite(key), key, meas)
    order = np.argsort(key, kind="stable")
    lab = np.empty(len(key), int)
    cur, prev = 0, None
    for i in order:
        if prev is not None and key[i] - prev > _cmu_tol(prev):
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
        if abs(v - setk) > _cmu_tol(setk):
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


def _dims(phi: np.ndarray, gamma: np.ndarray, n: int) -> tuple[int, ...]:
    d = []
    if np.ptp(phi) > DIM_SPAN:
        d.append(0)
    if np.ptp(gamma) > DIM_SPAN:
        d.append(1)
    while len(d) + 1 > n and d:   # a linear mean needs more holds than coefficients
        d.pop()
    return tuple(d)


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
        return self.delta if self.channel == "M_phi" else np.zeros_like(self.delta)

    @property
    def M_gamma(self) -> np.ndarray:
        return self.delta if self.channel == "M_gamma" else np.zeros_like(self.delta)


# --------------------------------------------------------------------------- the result


@dataclass(frozen=True, eq=False)
class StaticDatabase:
    """Static tables with their uncertainty and the quantities derived from them.

    Attributes
    ----------
    tables : StaticTables
        Posterior-mean tables over (phi, gamma, cmu = levels).
    modes : tuple of TableMode
        Perturbation modes, no-blowing ones first: ``tables + sum_k z_k mode_k`` with
        ``z ~ N(0, I)`` reproduces the posterior covariance at the nodes.
    node_std : dict
        ``{"M_phi": array, "M_gamma": array}``, posterior std at the nodes [N m], shape of
        the tables.
    holds : pandas.DataFrame
        One row per hold used: ``run_id``, ``hold``, set points, ``cmu_set``, measured
        means and SEs (``M_phi``, ``M_phi_se``, ... ``phi``, ``gamma``, ``cmu``),
        ``level`` (index into ``levels``), ``resid_M_phi``, ``resid_M_gamma`` (GP
        residual / SE).
    levels : tuple of dict
        Per blowing level: ``cmu``, ``cmu_set``, ``n_holds``, ``runs``, ``dims``,
        ``hyper`` (per channel), ``hyper_source``, ``rms`` (normalised residual rms).
    equilibrium : dict
        ``phi``, ``gamma`` [rad], ``sigma_phi``, ``sigma_gamma``, ``cov`` (2 x 2), ``covered``.
    derivatives : dict
        ``regression`` and ``gp``: ``{name: {"value", "sigma"}}`` for C_phi, C_gamma,
        D_phi, D_gamma [N m/rad]; ``window_deg``, ``n_holds``, ``chi2_red``.
    blowing : dict
        Per channel (``M_phi``, ``M_gamma``): ``D``, ``D_sigma``, ``m``, ``m_sigma``,
        ``N``, ``N_sigma`` (regression), ``N_table``, ``N_table_sigma`` (numerical
        describing function of the table), ``levels`` used, ``model``, ``chi2_red``;
        plus ``C_B``, ``C_B_sigma``, ``D_B``, ``D_B_sigma``, ``C_mu0``, ``amplitude``.
    hyperparameters : dict
        ``{level cmu (str): {channel: Hyper dict}}``.
    warnings : tuple of str
    """

    tables: StaticTables
    modes: tuple[TableMode, ...]
    node_std: Mapping[str, np.ndarray]
    holds: pd.DataFrame
    levels: tuple[dict, ...]
    equilibrium: Mapping[str, Any]
    derivatives: Mapping[str, Any]
    blowing: Mapping[str, Any]
    hyperparameters: Mapping[str, Any]
    warnings: tuple[str, ...] = ()
    C_mu0: float = 0.01
    amplitude: float = 0.01
    gp0: Mapping[str, Any] = field(default_factory=dict)
    gp0_dims: tuple[int, ...] = (0, 1)

    # -- perturbation ------------------------------------------------------------------
    def region_modes(self, phi: Any, gamma: Any, *, margin: int = 2, frac: float = 0.999,
                     max_modes: int = 30) -> tuple[TableMode, ...]:
        """Modes of the no-blowing table restricted to the region a set of runs visits.

        The global modes are truncated over the whole grid; a free fit only sees the
        nodes around the attitudes its runs pass through (plus ``margin`` nodes each
        side, which the interpolation's slopes reach). The no-blowing GP's posterior
        covariance over those nodes is decomposed afresh, keeping modes up to ``frac``
        of its (correlation) trace, at most ``max_modes`` per channel. The modes change
        the cmu = 0 slice only: use them for runs without blowing.

        Parameters
        ----------
        phi, gamma : array_like
            Attitudes visited [rad].
        """
        if not self.gp0:
            return tuple(m for m in self.modes if m.level == 0.0)
        tb = self.tables
        phi = np.asarray(phi, float)
        gamma = np.asarray(gamma, float)

        def span(ax: np.ndarray, x: np.ndarray) -> np.ndarray:
            i0 = max(int(np.searchsorted(ax, x.min())) - 1 - margin, 0)
            i1 = min(int(np.searchsorted(ax, x.max())) + margin, ax.size - 1)
            return np.arange(i0, i1 + 1)

        ip, ig = span(tb.phi, phi), span(tb.gamma, gamma)
        PP, GG = np.meshgrid(tb.phi[ip], tb.gamma[ig], indexing="ij")
        X = np.column_stack([PP.ravel(), GG.ravel()])[:, list(self.gp0_dims)]
        k0 = int(np.flatnonzero(tb.cmu == 0.0)[0])
        out = []
        for c in CHANNELS:
            _, S = self.gp0[c].predict(X, full_cov=True)
            U, lam = modes_from_cov(S, frac, max_modes)
            for j in range(U.shape[1]):
                d = np.zeros(tb.M_phi.shape)
                d[np.ix_(ip, ig, [k0])] = U[:, j].reshape(ip.size, ig.size, 1)
                out.append(TableMode(c, 0.0, d, float(lam[j])))
        return tuple(out)

    @cached_property
    def _stacks(self) -> tuple[np.ndarray, np.ndarray]:
        shape = self.tables.M_phi.shape
        ch = np.array([CHANNELS.index(m.channel) for m in self.modes], int)
        S = np.stack([m.delta for m in self.modes]) if self.modes else np.zeros((0,) + shape)
        return ch, S

    @property
    def n_modes(self) -> int:
        return len(self.modes)

    def perturbed(self, z: Sequence[float]) -> StaticTables:
        """``tables + sum_k z_k mode_k`` (z of length ``n_modes``)."""
        z = np.asarray(z, float).reshape(-1)
        if z.size != self.n_modes:
            raise ValueError(f"z has {z.size} entries, expected {self.n_modes} (one per mode)")
        ch, S = self._stacks
        t = self.tables
        d = [np.tensordot(z[ch == q], S[ch == q], axes=1) if np.any(ch == q)
             else 0.0 for q in (0, 1)]
        return StaticTables(t.phi, t.gamma, t.cmu, t.M_phi + d[0], t.M_gamma + d[1])

    def sample_tables(self, n: int, rng: Any = None) -> list[StaticTables]:
        """n draws of the tables from the posterior (z ~ N(0, I))."""
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        return [self.perturbed(rng.standard_normal(self.n_modes)) for _ in range(n)]

    def mode_variance(self) -> dict[str, np.ndarray]:
        """Node variance the modes reproduce, per channel (compare ``node_std**2``)."""
        ch, S = self._stacks
        return {c: (S[ch == q] ** 2).sum(0) for q, c in enumerate(CHANNELS)}

    # -- coverage --------------------------------------------------------------------
    @cached_property
    def _hull_points(self) -> list[np.ndarray]:
        h = self.holds
        lv = h["level"].to_numpy(int)
        P = np.column_stack([h["phi"].to_numpy(float), h["gamma"].to_numpy(float)]) / DEG
        return [P[lv == k] for k in range(len(self.levels))]

    def _level_of(self, c: float) -> list[int]:
        vals = np.array([lv["cmu"] for lv in self.levels])
        k = int(np.argmin(np.abs(vals - c)))
        if abs(vals[k] - c) <= _cmu_tol(vals[k]):
            return [k]
        if c < vals[0] or c > vals[-1]:
            return []
        j = int(np.searchsorted(vals, c))
        return [j - 1, j]

    def distance_outside(self, phi: Any, gamma: Any, cmu: Any = 0.0) -> np.ndarray:
        """Distance [deg] of (phi, gamma) [rad] outside the hull of the holds of the
        blowing level of ``cmu`` (both bracketing levels between levels; inf beyond)."""
        p, g, c = np.broadcast_arrays(np.asarray(phi, float), np.asarray(gamma, float),
                                      np.asarray(cmu, float))
        out = np.full(p.shape, np.inf)
        Q = np.column_stack([p.reshape(-1), g.reshape(-1)]) / DEG
        cf = c.reshape(-1)
        of = out.reshape(-1)
        for cu in np.unique(cf):
            m = cf == cu
            ks = self._level_of(float(cu))
            if ks:
                of[m] = np.max([_hull_distance(self._hull_points[k], Q[m]) for k in ks], axis=0)
        return of.reshape(p.shape)

    def covers(self, phi: Any, gamma: Any, cmu: Any = 0.0, tol_deg: float = COVER_TOL_DEG) -> np.ndarray:
        """True where (phi, gamma) [rad] lies within ``tol_deg`` of the convex hull of the
        holds of that blowing level."""
        return self.distance_outside(phi, gamma, cmu) <= tol_deg

    def coverage_report(self, runs: Iterable[Any], tol_deg: float = COVER_TOL_DEG) -> list[dict]:
        """Per free (or closed-loop) run: how much of its free segment leaves the holds.

        Each sample's C_mu is snapped to the nearest blowing level. Returns dicts with
        ``run_id``, ``kind``, ``n_samples``, ``fraction_outside`` (beyond ``tol_deg``),
        ``max_excursion_deg`` (largest distance beyond the hull), ``phi_range_deg``,
        ``gamma_range_deg``.
        """
        vals = np.array([lv["cmu"] for lv in self.levels])
        out = []
        for r in runs:
            if r.kind not in ("free", "closed_loop"):
                continue
            try:
                s = r.free_segment()
            except KeyError:
                continue
            p = s["phi"].to_numpy(float)
            g = s["gamma"].to_numpy(float)
            c = s["cmu"].to_numpy(float)
            c = vals[np.argmin(np.abs(c[:, None] - vals[None, :]), axis=1)] if c.size else c
            d = self.distance_outside(p, g, c) if p.size else np.zeros(0)
            out.append({
                "run_id": r.run_id, "kind": r.kind, "n_samples": int(p.size),
                "fraction_outside": float(np.mean(d > tol_deg)) if p.size else 0.0,
                "max_excursion_deg": float(np.max(d)) if p.size else 0.0,
                "phi_range_deg": [float(np.min(p) / DEG), float(np.max(p) / DEG)] if p.size else None,
                "gamma_range_deg": [float(np.min(g) / DEG), float(np.max(g) / DEG)] if p.size else None,
            })
        return out

    # -- output ----------------------------------------------------------------------
    def rms(self) -> dict[str, float]:
        """rms of the GP residuals at the holds, normalised by the holds' SE, per channel."""
        return {c: float(np.sqrt(np.mean(self.holds[f"resid_{c}"].to_numpy(float) ** 2)))
                for c in CHANNELS}

    def to_result(self, provenance: Provenance | None = None, runs: Iterable[Any] | None = None,
                  include_tables: bool = False) -> FitResult:
        """The ``FitResult`` (kind ``"static"``); ``runs`` adds the coverage report."""
        reg = self.derivatives["regression"]
        bl = self.blowing
        eq = self.equilibrium
        P: dict[str, Estimate] = {}
        for n in ("C_phi", "C_gamma", "D_phi", "D_gamma"):
            P[n] = Estimate(reg[n]["value"], reg[n]["sigma"], "N m/rad",
                            note=f"local weighted regression, window +-{self.derivatives['window_deg']:.0f} deg")
        P["C_B"] = Estimate(bl["C_B"], bl["C_B_sigma"], "N m", note=f"Eq. 14 at A = {self.amplitude:g}")
        P["D_B"] = Estimate(bl["D_B"], bl["D_B_sigma"], "N m", note=f"Eq. 14 at A = {self.amplitude:g}")
        P["C_mu0"] = Estimate(self.C_mu0, None, "1", fixed=True)
        P["phi_E"] = Estimate(eq["phi"], eq["sigma_phi"], "rad")
        P["gamma_E"] = Estimate(eq["gamma"], eq["sigma_gamma"], "rad")
        corr = None
        cov = np.asarray(eq.get("cov", np.full((2, 2), np.nan)), float)
        if np.all(np.isfinite(cov)) and np.all(np.diag(cov) > 0):
            s = np.sqrt(np.diag(cov))
            corr = cov / np.outer(s, s)
        holds = self.holds.copy()
        extra: dict[str, Any] = {
            "holds": {c: holds[c].tolist() for c in holds.columns},
            "levels": list(self.levels),
            "equilibrium": dict(eq),
            "derivatives": dict(self.derivatives),
            "blowing": dict(bl),
            "hyperparameters": dict(self.hyperparameters),
            "n_modes": self.n_modes,
            "coverage": {"hulls_deg": {f"{lv['cmu']:.6g}": self._hull_vertices(k)
                                       for k, lv in enumerate(self.levels)},
                         "tolerance_deg": COVER_TOL_DEG},
            "node_std_max": {c: float(np.max(v)) for c, v in self.node_std.items()},
        }
        if runs is not None:
            extra["coverage"]["runs"] = self.coverage_report(runs)
        if include_tables:
            extra["tables"] = self.tables.to_dict()
        fit = FitInfo(cost=None, rms=self.rms(), converged=bool(np.isfinite(eq["phi"])),
                      status="ok" if np.isfinite(eq["phi"]) else "no equilibrium",
                      warnings=tuple(self.warnings), n_data=int(len(self.holds)),
                      n_runs=int(self.holds["run_id"].nunique()))
        return FitResult(kind="static", parameters=P,
                         correlation_names=("phi_E", "gamma_E") if corr is not None else (),
                         correlation=corr, fit=fit, extra=jsonable(extra),
                         provenance=provenance or Provenance())

    def _hull_vertices(self, k: int) -> list[list[float]]:
        P = np.unique(self._hull_points[k], axis=0)
        if P.shape[0] < 3:
            return P.tolist()
        try:
            from scipy.spatial import ConvexHull

            return P[ConvexHull(P).vertices].tolist()
        except Exception:
            return P.tolist()

    def report(self) -> str:
        """Plain-text summary."""
        t = self.tables
        L = [f"static database: {len(self.holds)} holds from {self.holds['run_id'].nunique()} "
             f"run(s), {len(self.levels)} blowing level(s), {self.n_modes} modes",
             f"  tables: phi {np.degrees(t.phi[0]):.1f}..{np.degrees(t.phi[-1]):.1f} deg "
             f"({t.phi.size}), gamma {np.degrees(t.gamma[0]):.1f}..{np.degrees(t.gamma[-1]):.1f} deg "
             f"({t.gamma.size}), cmu {t.cmu[0]:.4g}..{t.cmu[-1]:.4g} ({t.cmu.size})"]
        for lv in self.levels:
            dims = "".join("pg"[d] for d in lv["dims"]) or "-"
            L.append(f"  level cmu={lv['cmu']:+.4f}: {lv['n_holds']:3d} holds, dims {dims:2s}, "
                     f"hyper {lv['hyper_source']}, rms/SE " +
                     ", ".join(f"{c} {v:.2f}" for c, v in lv["rms"].items()))
        eq = self.equilibrium
        L.append(f"  equilibrium: phi_E = {np.degrees(eq['phi']):.3f} +- {np.degrees(eq['sigma_phi']):.3f} deg, "
                 f"gamma_E = {np.degrees(eq['gamma']):.3f} +- {np.degrees(eq['sigma_gamma']):.3f} deg")
        d = self.derivatives
        L.append(f"  derivatives [N m/rad] (regression, +-{d['window_deg']:.0f} deg, "
                 f"{d['n_holds']} holds | GP gradient):")
        for n in ("C_phi", "C_gamma", "D_phi", "D_gamma"):
            r, g = d["regression"][n], d["gp"][n]
            L.append(f"    {n:8s} {r['value']:+.4f} +- {r['sigma']:.4f}   | {g['value']:+.4f} +- {g['sigma']:.4f}")
        b = self.blowing
        for c, name in (("M_phi", "C_B"), ("M_gamma", "D_B")):
            x = b[c]
            L.append(f"  {name} = {x['N']:.4g} +- {x['N_sigma']:.3g} N m (D = {x['D']:.4g} +- "
                     f"{x['D_sigma']:.2g}, m = {x['m']:.4g} +- {x['m_sigma']:.2g}); table DF "
                     f"{x['N_table']:.4g} +- {x['N_table_sigma']:.3g}")
        for w in self.warnings:
            L.append(f"  warning: {w}")
        return "\n".join(L)

    # -- persistence -------------------------------------------------------------------
    def save_hdf5(self, path: str | os.PathLike[str]) -> Path:
        """Write the database to HDF5 atomically (temporary file + rename)."""
        import h5py

        p = Path(path)
        with atomic_path(p) as tmp, h5py.File(tmp, "w") as f:
            f.attrs["format"] = "ftbsysid.static/1"
            t = f.create_group("tables")
            for k in ("phi", "gamma", "cmu", "M_phi", "M_gamma"):
                t.create_dataset(k, data=getattr(self.tables, k))
            ch, S = self._stacks
            m = f.create_group("modes")
            m.create_dataset("delta", data=S, compression="gzip")
            m.create_dataset("channel", data=ch)
            m.create_dataset("level", data=np.array([x.level for x in self.modes], float))
            m.create_dataset("variance", data=np.array([x.variance for x in self.modes], float))
            g = f.create_group("gp0")
            g.attrs["dims"] = np.array(self.gp0_dims, int)
            for c, gp in self.gp0.items():
                gc = g.create_group(c)
                for k in ("X", "y", "noise", "center", "span"):
                    gc.create_dataset(k, data=np.asarray(getattr(gp, k), float))
                gc.attrs["ls"] = np.asarray(gp.hyper.ls, float)
                gc.attrs["s2"] = float(gp.hyper.s2)
                gc.attrs["nugget"] = float(gp.hyper.nugget)
            s = f.create_group("node_std")
            for c in CHANNELS:
                s.create_dataset(c, data=self.node_std[c])
            h = f.create_group("holds")
            for c in self.holds.columns:
                v = self.holds[c].to_numpy()
                if v.dtype == object:
                    h.create_dataset(c, data=np.array([str(x) for x in v], dtype="S"))
                else:
                    h.create_dataset(c, data=v)
            h.attrs["columns"] = json.dumps(list(self.holds.columns))
            f.attrs["summary"] = json.dumps(jsonable({
                "levels": list(self.levels), "equilibrium": dict(self.equilibrium),
                "derivatives": dict(self.derivatives), "blowing": dict(self.blowing),
                "hyperparameters": dict(self.hyperparameters),
                "warnings": list(self.warnings), "C_mu0": self.C_mu0,
                "amplitude": self.amplitude}), allow_nan=False)
        return p


def _nan_none(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _nan_none(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_nan_none(x) for x in v]
    return float("nan") if v is None else v


def load_static_database(path: str | os.PathLike[str]) -> StaticDatabase:
    """Read a database written by :meth:`StaticDatabase.save_hdf5`."""
    import h5py

    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != "ftbsysid.static/1":
            raise StaticFitError(f"{path}: not an ftbsysid static database")
        t = f["tables"]
        tables = StaticTables(*(t[k][()] for k in ("phi", "gamma", "cmu", "M_phi", "M_gamma")))
        S = f["modes/delta"][()]
        ch = f["modes/channel"][()]
        lev = f["modes/level"][()]
        var = f["modes/variance"][()]
        modes = tuple(TableMode(CHANNELS[int(c)], float(l), S[k], float(v))
                      for k, (c, l, v) in enumerate(zip(ch, lev, var)))
        node_std = {c: f["node_std"][c][()] for c in CHANNELS}
        gp0: dict[str, GP] = {}
        dims: tuple[int, ...] = (0, 1)
        if "gp0" in f:
            dims = tuple(int(v) for v in f["gp0"].attrs["dims"])
            for c in f["gp0"]:
                gc = f["gp0"][c]
                hyp = Hyper(tuple(float(v) for v in gc.attrs["ls"]), float(gc.attrs["s2"]),
                            float(gc.attrs["nugget"]))
                X = gc["X"][()]
                gp0[c] = GP(X.reshape(X.shape[0], len(dims)), gc["y"][()], gc["noise"][()], hyp,
                            gc["center"][()], gc["span"][()])
        cols = json.loads(f["holds"].attrs["columns"])
        data = {}
        for c in cols:
            v = f["holds"][c][()]
            data[c] = [x.decode() for x in v] if v.dtype.kind == "S" else v
        holds = pd.DataFrame(data, columns=cols)
        summ = json.loads(f.attrs["summary"])
    levels = tuple(summ["levels"])
    for lv in levels:
        lv["dims"] = tuple(lv["dims"])
    eq = _nan_none(summ["equilibrium"])
    return StaticDatabase(tables=tables, modes=modes, node_std=node_std, holds=holds,
                          levels=levels, equilibrium=eq,
                          derivatives=_nan_none(summ["derivatives"]),
                          blowing=_nan_none(summ["blowing"]),
                          hyperparameters=summ["hyperparameters"],
                          warnings=tuple(summ["warnings"]), C_mu0=float(summ["C_mu0"]),
                          amplitude=float(summ["amplitude"]), gp0=gp0, gp0_dims=dims)


# --------------------------------------------------------------------------- the build


@dataclass
class _Level:
    k: int
    cmu: float
    idx: np.ndarray                  # rows of the holds table
    dims: tuple[int, ...]
    gps: dict[str, GP] = field(default_factory=dict)
    source: str = "own"


def _borrow(lv: _Level, donor: _Level | None, zero: _Level, c: str, y: np.ndarray,
            donor_y: np.ndarray | None) -> Hyper:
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
    df, warn = _collect_holds(runs)
    lab, lvals, w2 = _cluster_levels(df)
    warn += w2
    df["level"] = lab
    k0 = int(np.flatnonzero(lvals == 0.0)[0])
    phi_h = df["phi"].to_numpy(float)
    gam_h = df["gamma"].to_numpy(float)
    Xh = np.column_stack([phi_h, gam_h])
    se = {c: df[f"{c}_se"].to_numpy(float) for c in CHANNELS}
    yh = {c: df[c].to_numpy(float) for c in CHANNELS}

    pax = np.asarray(grid_phi, float) if grid_phi is not None else _default_axis(phi_h.min(), phi_h.max())
    gax = np.asarray(grid_gamma, float) if grid_gamma is not None else _default_axis(gam_h.min(), gam_h.max())
    n_p, n_g, n_c = pax.size, gax.size, lvals.size
    PP, GG = np.meshgrid(pax, gax, indexing="ij")
    Xn = np.column_stack([PP.ravel(), GG.ravel()])         # full nodes (N, 2)
    N = Xn.shape[0]

    levels: list[_Level] = []
    for k in range(n_c):
        idx = np.flatnonzero(lab == k)
        levels.append(_Level(k, float(lvals[k]), idx, _dims(phi_h[idx], gam_h[idx], len(idx))))
    zero = levels[k0]
    if 1 not in zero.dims:
        warn.append("the no-blowing holds do not span gamma: the tables do not depend on "
                    "gamma and there is no equilibrium in gamma")
    if 0 not in zero.dims:
        warn.append("the no-blowing holds do not span phi: the tables do not depend on phi")

    def ls_bounds(dims: tuple[int, ...], idx: np.ndarray) -> list[tuple[float, float]]:
        out = []
        for d in dims:
            span = float(np.ptp(Xh[idx, d]))
            out.append((LS_MIN, max(LS_MAX_SPAN * span, 4 * LS_MIN)))
        return out

    # ---- the no-blowing surface -----------------------------------------------------
    for c in CHANNELS:
        zi = zero.idx
        zero.gps[c] = fit_gp(Xh[zi][:, list(zero.dims)], yh[c][zi], se[c][zi] ** 2,
                             ls_bounds=ls_bounds(zero.dims, zi))
    mu0_h = {c: zero.gps[c].mean(Xh[:, list(zero.dims)]) for c in CHANNELS}
    mu0_n = {c: zero.gps[c].mean(Xn[:, list(zero.dims)]) for c in CHANNELS}

    # ---- increments of the blowing levels ---------------------------------------------
    incr = {c: {} for c in CHANNELS}
    own = [lv for lv in levels if lv.k != k0 and len(lv.idx) >= N_OWN_HYPER]
    for lv in levels:
        if lv.k == k0:
            continue
        for c in CHANNELS:
            y = yh[c][lv.idx] - mu0_h[c][lv.idx]
            incr[c][lv.k] = y
    for lv in own:
        for c in CHANNELS:
            lv.gps[c] = fit_gp(Xh[lv.idx][:, list(lv.dims)], incr[c][lv.k], se[c][lv.idx] ** 2,
                               ls_bounds=ls_bounds(lv.dims, lv.idx))
    for lv in levels:
        if lv.k == k0 or lv in own:
            continue
        cands = sorted(own, key=lambda o: (np.sign(o.cmu) != np.sign(lv.cmu), abs(o.cmu - lv.cmu)))
        donor = cands[0] if cands else None
        lv.source = f"borrowed from cmu={donor.cmu:.4g}" if donor else "borrowed from cmu=0"
        for c in CHANNELS:
            y = incr[c][lv.k]
            hyp = _borrow(lv, donor, zero, c, y, incr[c][donor.k] if donor else None)
            lv.gps[c] = fit_gp(Xh[lv.idx][:, list(lv.dims)], y, se[c][lv.idx] ** 2, fixed=hyp)

    # ---- node values, covariances, modes --------------------------------------------
    others = [lv for lv in levels if lv.k != k0]
    xall_idx = np.concatenate([lv.idx for lv in others]) if others else np.zeros(0, int)
    pos = {}  # level k -> slice into xall
    o = 0
    for lv in others:
        pos[lv.k] = slice(o, o + len(lv.idx))
        o += len(lv.idx)
    Xall = Xh[xall_idx]
    M = {c: np.empty((n_p, n_g, n_c)) for c in CHANNELS}
    V = {c: np.zeros((n_p, n_g, n_c)) for c in CHANNELS}
    modes: list[TableMode] = []
    level_modes: list[TableMode] = []
    zd = list(zero.dims)
    ip, ig = np.meshgrid(np.arange(n_p), np.arange(n_g), indexing="ij")
    active = {  # active-node coordinates per set of spanned dims, and the map from full nodes
        (0, 1): (Xn, np.arange(N)),
        (0,): (pax[:, None], ip.ravel()),
        (1,): (gax[:, None], ig.ravel()),
        (): (np.zeros((1, 0)), np.zeros(N, int)),
    }
    for c in CHANNELS:
        g0 = zero.gps[c]
        mu, S_nn = g0.predict(Xn[:, zd], full_cov=True)
        S_xn = g0.joint_cov(Xall[:, zd], Xn[:, zd]) if Xall.size else np.zeros((0, N))
        S_xx = g0.joint_cov(Xall[:, zd], Xall[:, zd]) if Xall.size else np.zeros((0, 0))
        M[c][:, :, k0] = mu.reshape(n_p, n_g)
        V[c][:, :, k0] = np.diag(S_nn).reshape(n_p, n_g)
        U0, lam0 = modes_from_cov(S_nn, MODE_FRACTION, MAX_MODES_ZERO)
        # the no-blowing modes at the holds of the other levels: E[e0(X) | e0(nodes)]
        modeX = S_xn @ (U0 / np.maximum(lam0, 1e-300)) if Xall.size else np.zeros((0, U0.shape[1]))
        deltas0 = np.zeros((U0.shape[1], n_p, n_g, n_c))
        deltas0[:, :, :, k0] = U0.T.reshape(-1, n_p, n_g)
        for lv in others:
            gp = lv.gps[c]
            Xa, imap = active[lv.dims]
            mu_a, S_a = gp.predict(Xa, full_cov=True)
            W_a = gp.weights(Xa)
            Wc = W_a[imap]                                     # (N, n_c)
            sl = pos[lv.k]
            M[c][:, :, lv.k] = (mu0_n[c] + mu_a[imap]).reshape(n_p, n_g)
            Sx = S_xn[sl]                                      # (n_c, N)
            var0 = (np.diag(S_nn) - 2.0 * np.einsum("ij,ji->i", Wc, Sx)
                    + np.einsum("ij,ij->i", Wc @ S_xx[sl, sl], Wc))
            V[c][:, :, lv.k] = (np.maximum(var0, 0.0) + np.diag(S_a)[imap]).reshape(n_p, n_g)
            deltas0[:, :, :, lv.k] = (U0.T - (Wc @ modeX[sl]).T).reshape(-1, n_p, n_g)
            Uc, lamc = modes_from_cov(S_a, MODE_FRACTION, MAX_MODES_LEVEL)
            for j in range(Uc.shape[1]):
                dl = np.zeros((n_p, n_g, n_c))
                dl[:, :, lv.k] = Uc[imap, j].reshape(n_p, n_g)
                level_modes.append(TableMode(c, lv.cmu, dl, float(lamc[j])))
        for j in range(U0.shape[1]):
            modes.append(TableMode(c, 0.0, deltas0[j], float(lam0[j])))
    modes += level_modes
    tables = StaticTables(pax, gax, lvals, M["M_phi"], M["M_gamma"])
    node_std = {c: np.sqrt(V[c]) for c in CHANNELS}

    # ---- residuals and per-level info ---------------------------------------------------
    for c in CHANNELS:
        r = np.empty(len(df))
        for lv in levels:
            gp = lv.gps[c]
            pred = gp.mean(Xh[lv.idx][:, list(lv.dims)])
            r[lv.idx] = (gp.y - pred) / se[c][lv.idx]
        df[f"resid_{c}"] = r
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

    # ---- equilibrium --------------------------------------------------------------------
    eq = _equilibrium(tables, modes, zero, Xh, yh, se, k0, warn)
    # ---- derivatives --------------------------------------------------------------------
    deriv = _derivatives(eq, zero, df, Xh, yh, se, window, warn)
    # ---- blowing ------------------------------------------------------------------------
    blow = _blowing(eq, tables, levels, k0, zero, pos, Xall, C_mu0, amplitude, warn)

    db = StaticDatabase(tables=tables, modes=tuple(modes), node_std=node_std, holds=df,
                        levels=tuple(linfo), equilibrium=eq, derivatives=deriv, blowing=blow,
                        hyperparameters=hyper_out, warnings=tuple(warn), C_mu0=C_mu0,
                        amplitude=amplitude, gp0={c: zero.gps[c] for c in CHANNELS},
                        gp0_dims=tuple(zero.dims))
    if np.isfinite(eq["phi"]):
        cov_ok = bool(db.covers(eq["phi"], eq["gamma"], 0.0))
        db.equilibrium["covered"] = cov_ok  # type: ignore[index]
        if not cov_ok:
            object.__setattr__(db, "warnings", db.warnings + (
                "the equilibrium lies outside the no-blowing holds (extrapolated)",))
    return db


def _equilibrium(tables: StaticTables, modes: list[TableMode], zero: _Level, Xh: np.ndarray,
                 yh: dict, se: dict, k0: int, warn: list[str]) -> dict[str, Any]:
    nan = float("nan")
    out: dict[str, Any] = {"phi": nan, "gamma": nan, "sigma_phi": nan, "sigma_gamma": nan,
                           "cov": [[nan, nan], [nan, nan]], "covered": False}
    # guesses: the origin, then no-blowing holds ordered by their normalised moments
    zi = zero.idx
    score = sum((yh[c][zi] / max(float(np.std(yh[c][zi])), 1e-12)) ** 2 for c in CHANNELS)
    guesses = [(0.0, 0.0)] + [tuple(Xh[i]) for i in zi[np.argsort(score)][:8]]
    sol = None
    for g in guesses:
        try:
            sol = find_equilibrium(tables, 0.0, guess=g)
            break
        except NoEquilibriumError:
            continue
    if sol is None:
        warn.append("no static equilibrium without blowing found in the tables")
        return out
    pE, gE = sol
    J = tables.gradient(pE, gE, 0.0)
    S = np.stack([m.delta[:, :, k0] for m in modes], axis=2) if modes else np.zeros(
        tables.M_phi.shape[:2] + (0,))
    vals, _ = _eval_stack(tables.phi, tables.gamma, S, pE, gE)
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


def _derivatives(eq: Mapping[str, Any], zero: _Level, df: pd.DataFrame, Xh: np.ndarray,
                 yh: dict, se: dict, window: float, warn: list[str]) -> dict[str, Any]:
    nan = float("nan")
    names = {"M_phi": ("C_phi", "C_gamma"), "M_gamma": ("D_phi", "D_gamma")}
    reg = {n: {"value": nan, "sigma": nan} for v in names.values() for n in v}
    gpd = {n: {"value": nan, "sigma": nan} for v in names.values() for n in v}
    out: dict[str, Any] = {"regression": reg, "gp": gpd, "window_deg": window / DEG,
                           "n_holds": 0, "chi2_red": {}}
    pE, gE = eq["phi"], eq["gamma"]
    if not np.isfinite(pE):
        return out
    zi = zero.idx
    dp = Xh[zi, 0] - pE
    dg = Xh[zi, 1] - gE
    m = (np.abs(dp) < window) & (np.abs(dg) < window)
    out["n_holds"] = int(m.sum())
    cols = [np.ones(m.sum())]
    have = []
    if np.ptp(dp[m]) > DIM_SPAN if m.any() else False:
        cols.append(dp[m])
        have.append(0)
    if np.ptp(dg[m]) > DIM_SPAN if m.any() else False:
        cols.append(dg[m])
        have.append(1)
    # curvature terms where the holds resolve them: without them the slope is the
    # window's mean slope, not the slope at the equilibrium (its sigma then ignores the
    # bias: std z 1.3 to 2.0 over 6 synthetic campaigns; with them 0.7 to 1.0 over 10)
    extra = []
    if 0 in have:
        extra.append(dp[m] ** 2)
    if 1 in have:
        extra.append(dg[m] ** 2)
    if 0 in have and 1 in have:
        extra.append(dp[m] * dg[m])
    for e in extra:
        trial = np.column_stack(cols + [e])
        if m.sum() - trial.shape[1] >= 2 and np.linalg.matrix_rank(trial / np.abs(trial).max(0)) == trial.shape[1]:
            cols.append(e)
    A = np.column_stack(cols)
    if m.sum() <= A.shape[1]:
        warn.append(f"only {int(m.sum())} no-blowing holds within +-{window / DEG:.0f} deg of the "
                    "equilibrium: no regression derivatives")
    else:
        for c, (n_p, n_g) in names.items():
            w = 1.0 / (se[c][zi][m] ** 2 + zero.gps[c].hyper.nugget)
            Aw = A * np.sqrt(w)[:, None]
            yw = yh[c][zi][m] * np.sqrt(w)
            b, *_ = np.linalg.lstsq(Aw, yw, rcond=None)
            cov = np.linalg.inv(Aw.T @ Aw)
            dof = len(yw) - A.shape[1]
            chi2 = float(np.sum((yw - Aw @ b) ** 2) / dof)
            cov *= max(1.0, chi2)
            out["chi2_red"][c] = chi2
            for j, d in enumerate(have, start=1):
                nm = (n_p, n_g)[d]
                reg[nm] = {"value": float(b[j]), "sigma": float(np.sqrt(cov[j, j]))}
        if 1 not in have:
            warn.append("the holds near the equilibrium do not span gamma: no regression "
                        "C_gamma, D_gamma")
    # GP gradient (central difference of the posterior, exact as a linear functional)
    h = 0.05 * DEG
    for c, nm in names.items():
        gp = zero.gps[c]
        for d in zero.dims:
            P = np.array([[pE, gE], [pE, gE]])
            P[0, d] += h
            P[1, d] -= h
            mu, cov = gp.predict(P[:, list(zero.dims)], full_cov=True)
            a = np.array([1.0, -1.0]) / (2 * h)
            gpd[nm[d]] = {"value": float(a @ mu), "sigma": float(np.sqrt(max(a @ cov @ a, 0.0)))}
    return out


def _blowing(eq: Mapping[str, Any], tables: StaticTables, levels: list[_Level], k0: int,
             zero: _Level, pos: dict, Xall: np.ndarray, C_mu0: float, A: float,
             warn: list[str]) -> dict[str, Any]:
    nan = float("nan")
    blank = {"D": nan, "D_sigma": nan, "m": nan, "m_sigma": nan, "N": nan, "N_sigma": nan,
             "N_table": nan, "N_table_sigma": nan, "levels": [], "model": "", "chi2_red": nan}
    out: dict[str, Any] = {c: dict(blank) for c in CHANNELS}
    out.update(C_B=nan, C_B_sigma=nan, D_B=nan, D_B_sigma=nan, C_mu0=C_mu0, amplitude=A)
    pE, gE = eq["phi"], eq["gamma"]
    if not np.isfinite(pE):
        return out
    xE = np.array([[pE, gE]])
    lv_c = np.array([lv.cmu for lv in levels])
    n_c = len(levels)
    zd = list(zero.dims)
    # numerical describing-function weights on the level values M_c(x_E) (table: linear in cmu)
    wdf = np.zeros(n_c)
    for j in range(n_c):
        e = np.zeros(n_c)
        e[j] = 1.0
        wdf[j] = describing_function(lambda cc: np.interp(cc, lv_c, e) - e[k0], C_mu0, A, n=64)
    for c, name in (("M_phi", "C_B"), ("M_gamma", "D_B")):
        g0 = zero.gps[c]
        # error map of M_c(x_E) onto the joint no-blowing error at [x_E, Xall]
        Pj = np.vstack([xE, Xall]) if Xall.size else xE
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
        Sig = Lm @ S0 @ Lm.T + np.diag(ve)
        r = out[c]
        # numerical DF of the table's F at the equilibrium
        f_tab = lambda cc: tables.F(pE, gE, cc)[CHANNELS.index(c)]  # noqa: E731
        r["N_table"] = describing_function(f_tab, C_mu0, A)
        r["N_table_sigma"] = float(np.sqrt(max(wdf @ Sig @ wdf, 0.0)))
        # relay + slope regression over the levels beyond C_mu0
        use = np.flatnonzero(np.abs(lv_c) >= C_mu0 - _cmu_tol(C_mu0) * 0.5)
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
            continue
        Si = Sig[np.ix_(use, use)]
        try:
            Ci = np.linalg.inv(Si)
            cov = np.linalg.inv(X.T @ Ci @ X)
        except np.linalg.LinAlgError:
            warn.append(f"{c}: singular blowing regression")
            continue
        Best = cov @ X.T @ Ci        # the GLS estimator (before any chi2 scaling of cov)
        b = Best @ vals[use]
        dof = len(use) - X.shape[1]
        res = vals[use] - X @ b
        chi2 = float(res @ Ci @ res / dof) if dof > 0 else nan
        if dof >= 2 and chi2 > 1:
            cov = cov * chi2
        r["chi2_red"] = chi2
        r["D"], r["D_sigma"] = float(b[1]), float(np.sqrt(cov[1, 1]))
        if X.shape[1] >= 3:
            r["m"], r["m_sigma"] = float(b[2]), float(np.sqrt(cov[2, 2]))
            gvec = np.zeros(X.shape[1])
            gvec[1], gvec[2] = 4.0 / (math.pi * A), 1.0
            r["N"] = float(gvec @ b)
            r["N_sigma"] = float(np.sqrt(gvec @ cov @ gvec))
            # the equilibrium is uncertain too: attitude sensitivity of N (same weights)
            cE = np.asarray(eq["cov"], float)
            if np.all(np.isfinite(cE)):
                hE = 0.1 * DEG
                gN = np.zeros(2)
                for dd in range(2):
                    xs = xE.copy()
                    xs[0, dd] += hE
                    vv = np.array([float(g0.mean(xs[:, zd])[0])] * n_c)
                    for lv in levels:
                        if lv.k != k0:
                            vv[lv.k] += float(lv.gps[c].mean(xs[:, list(lv.dims)])[0])
                    gN[dd] = (gvec @ (Best @ vv[use]) - r["N"]) / hE
                r["N_sigma_attitude"] = float(np.sqrt(max(gN @ cE @ gN, 0.0)))
                r["N_sigma"] = float(np.hypot(r["N_sigma"], r["N_sigma_attitude"]))
        out[name], out[f"{name}_sigma"] = r["N"], r["N_sigma"]
    return out
