"""The static database object: tables, their perturbation modes, coverage, the document."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from ftbsysid.fits.gp import modes_from_cov
from ftbsysid.fits.result import Estimate, FitInfo, FitResult, Provenance, ResultView, jsonable
from ftbsysid.fits.static.common import CHANNELS, COVER_TOL_DEG, DEG, cmu_tol
from ftbsysid.fits.static.crossval import HoldOutCheck
from ftbsysid.fits.static.geometry import hull_distance, hull_vertices
from ftbsysid.fits.static.modes import TableMode
from ftbsysid.fits.static.region import LevelSurface, node_span, region_level_modes
from ftbsysid.model.tables import StaticTables



class NoLevelSurfaces(ValueError):
    """A blowing level the free runs use has no level surfaces in the database (a file
    written before they were saved), so its region modes cannot be drawn."""

@dataclass(frozen=True, eq=False)
class StaticDatabase(ResultView):
    """Static tables with their uncertainty and the quantities derived from them.

    Its document (:class:`~ftbsysid.fits.result.FitResult`, kind ``"static"``) is
    ``result``; :meth:`to_result` builds one with provenance, the coverage of given runs
    or the tables themselves.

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
    gp0 : dict
        Channel -> the no-blowing GP (over ``gp0_dims``).
    holdout : dict
        Grouping -> held-out check of the surfaces.
    surfaces : dict
        Blown level index -> its increment GPs (:class:`LevelSurface`), for the region
        modes of blown runs.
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
    holdout: Mapping[str, HoldOutCheck] = field(default_factory=dict)
    surfaces: Mapping[int, LevelSurface] = field(default_factory=dict)

    # -- perturbation ------------------------------------------------------------------
    def region_modes(self, phi: Any, gamma: Any, cmu: Any = None, *, margin: int = 2, frac: float = 0.999,
                     max_modes: int = 30) -> tuple[TableMode, ...]:
        """Modes of the table restricted to the region a set of runs visits.

        The global modes are truncated over the whole grid; a free fit only sees the
        nodes around the attitudes its runs pass through (plus ``margin`` nodes each
        side, which the interpolation's slopes reach). The posterior covariance over
        those nodes is decomposed afresh, keeping modes up to ``frac`` of its
        (correlation) trace, at most ``max_modes`` per channel. Without blowing the
        modes change the cmu = 0 slice only; with the samples' ``cmu`` they change, in
        one joint posterior, the no-blowing slice over all samples' region and each
        blown level's slice over the region of its own samples.

        Parameters
        ----------
        phi, gamma : array_like
            Attitudes visited [rad].
        cmu : array_like, optional
            C_mu of each sample [-] (default: no blowing).

        Raises
        ------
        ValueError
            A sample's C_mu is no blowing level of the database, or the database has no
            surfaces for it (one read from a file of an older version).
        """
        if not self.gp0:
            return tuple(m for m in self.modes if m.level == 0.0)
        tb = self.tables
        phi = np.asarray(phi, float)
        gamma = np.asarray(gamma, float)
        k0 = int(np.flatnonzero(tb.cmu == 0.0)[0])
        boxes = {k0: (node_span(tb.phi, phi, margin), node_span(tb.gamma, gamma, margin))}
        cmu = np.zeros_like(phi) if cmu is None else np.broadcast_to(np.asarray(cmu, float), phi.shape)
        for cu in np.unique(cmu):
            k = int(np.argmin(np.abs(tb.cmu - cu)))
            if k == k0 and abs(cu) <= cmu_tol(0.0):
                continue
            if abs(tb.cmu[k] - cu) > cmu_tol(tb.cmu[k]) or k not in self.surfaces:
                raise NoLevelSurfaces(f"C_mu {cu:.4g}: no blowing level of the database with its surfaces")
            m = cmu == cu
            boxes[k] = (node_span(tb.phi, phi[m], margin), node_span(tb.gamma, gamma[m], margin))
        return region_level_modes(tb, self.gp0, self.gp0_dims, k0, self.surfaces, boxes, frac, max_modes)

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
        if abs(vals[k] - c) <= cmu_tol(vals[k]):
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
                of[m] = np.max([hull_distance(self._hull_points[k], Q[m]) for k in ks], axis=0)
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

    @cached_property
    def result(self) -> FitResult:
        """The document (kind ``"static"``): :meth:`to_result` without options."""
        return self.to_result()

    def to_result(self, provenance: Provenance | None = None, runs: Iterable[Any] | None = None,
                  include_tables: bool = False) -> FitResult:
        """The ``FitResult`` (kind ``"static"``) with options.

        Parameters
        ----------
        provenance : Provenance, optional
            Where the holds came from (default: empty).
        runs : iterable of Run, optional
            Free or closed-loop runs whose coverage by the holds is added
            (``extra.coverage.runs``, see :meth:`coverage_report`).
        include_tables : bool
            Add the tables themselves (``extra.tables``).
        """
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
        if self.holdout:
            extra["holdout"] = {by: chk.to_dict() for by, chk in self.holdout.items()}
        if runs is not None:
            extra["coverage"]["runs"] = self.coverage_report(runs)
        if include_tables:
            extra["tables"] = self.tables.to_dict()
        # no single weighted residual is minimised (REML per GP, local regressions), so
        # chisqr and nvarys stay None
        fit = FitInfo(cost=None, rms=self.rms(), converged=bool(np.isfinite(eq["phi"])),
                      status="ok" if np.isfinite(eq["phi"]) else "no equilibrium",
                      warnings=tuple(self.warnings), n_data=int(len(self.holds)),
                      n_runs=int(self.holds["run_id"].nunique()))
        return FitResult(kind="static", parameters=P,
                         correlation_names=("phi_E", "gamma_E") if corr is not None else (),
                         correlation=corr, fit=fit, extra=jsonable(extra),
                         provenance=provenance or Provenance())

    def _hull_vertices(self, k: int) -> list[list[float]]:
        return hull_vertices(self._hull_points[k])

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
        for chk in self.holdout.values():
            L += [f"  {line}" for line in chk.report_lines()]
        for w in self.warnings:
            L.append(f"  warning: {w}")
        return "\n".join(L)

    # -- persistence -------------------------------------------------------------------
    def save_hdf5(self, path: str | os.PathLike[str]) -> Path:
        """Write the database to HDF5 atomically (temporary file + rename); read it back
        with :func:`~ftbsysid.fits.static.io.load_static_database`."""
        from ftbsysid.fits.static.io import save_static_database

        return save_static_database(self, path)
