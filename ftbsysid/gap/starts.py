"""Where a candidate's refit starts: the effect fields' bounds and starting values, and
the coarse scan that picks the basin of a large effect.

A field that no run informs (a bend beyond the static tables' range that no run
reaches) is held at 0 instead of fitted (:func:`unfitted_fields`).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ftbsysid.gap.data import GapData
from ftbsysid.gap.problem import GapProblem
from ftbsysid.model import StaticTables
from ftbsysid.model.effects import EFFECTS

__all__ = ["EFFECT_BOUNDS", "MIN_BEYOND", "START_LABELS", "beyond_tables", "effect_start", "effect_starts",
           "projection_starts", "scan_grid", "scan_start", "unfitted_fields"]

#: Bounds of the fitted effect fields: wider than the realistic ranges of the registry
#: (a diagnosis must be able to find a larger effect than expected), physical signs kept.
EFFECT_BOUNDS: dict[str, tuple[float, float]] = {
    "coulomb_roll": (0.0, 0.05), "coulomb_gamma": (0.0, 0.2), "tubing_k_roll": (0.0, 1.0),
    "dI_A": (-0.02, 0.02), "dk_G": (-0.5, 0.5), "tau_c": (0.0, 0.03), "T_d": (0.0, 0.08),
    "blowing_wn": (5.0, 2000.0), "dC_pd_dcmu": (-0.5, 0.5), "dD_gd_dcmu": (-2.0, 2.0),
    "hysteresis_phi": (-0.9, 5.0), "hysteresis_gamma": (-0.9, 5.0), "bend_phi": (-10.0, 10.0),
    "bend_gamma": (-20.0, 20.0), "sensor_lag": (0.0, 0.03), "accel_scale": (-0.5, 0.5),
}

#: Names of a full refit's starts, in the order they are tried (recorded with the fit
#: that won: ``RefitResult.start``): the screen's Gauss-Newton step and its mirror
#: (:func:`projection_starts`), the small and the typical magnitude
#: (:func:`effect_starts`), the scan's pick (:func:`scan_start`); ``warm`` for a refit
#: from its warm values alone (the folds'); ``base`` when no start beat the base (the
#: fit is floored).
START_LABELS = ("gauss_newton", "gauss_newton_mirror", "small", "typical", "scan", "warm", "base")

#: Fraction of the free runs' samples that must lie beyond a table's edge (by more than
#: 1 deg) for a bend there to be fitted (:func:`unfitted_fields`).
MIN_BEYOND = 0.02


def beyond_tables(data: GapData, tables: StaticTables) -> tuple[float, float]:
    """Fractions of the free runs' samples beyond the static tables' phi and gamma range
    (by more than 1 deg), where only an extrapolation of the tables says what the static
    moments are."""
    free = data.free
    if not free:
        return 0.0, 0.0
    phis = np.concatenate([d.eq.get("phi", d.y[:, 0]) for d in free])
    gams = np.concatenate([d.eq.get("gamma", d.y[:, 1]) for d in free])
    m = np.radians(1.0)
    out_phi = (phis < tables.phi[0] - m) | (phis > tables.phi[-1] + m)
    out_gam = (gams < tables.gamma[0] - m) | (gams > tables.gamma[-1] + m)
    return float(np.mean(out_phi)), float(np.mean(out_gam))


def unfitted_fields(effect: str | None, data: GapData, tables: StaticTables) -> tuple[str, ...]:
    """Magnitude fields of ``effect`` that no run of ``data`` informs: held at 0 in its
    refit (a fitted field with no data would keep its start, or wander, and act on a
    withheld run that does go there). Today: the bend beyond the tables' phi or gamma
    range, where fewer than :data:`MIN_BEYOND` of the samples lie beyond it."""
    if effect != "static_extrapolation":
        return ()
    f_phi, f_gam = beyond_tables(data, tables)
    return tuple(f for f, frac in (("bend_phi", f_phi), ("bend_gamma", f_gam)) if frac < MIN_BEYOND)


def effect_starts(name: str) -> tuple[dict[str, float], ...]:
    """Starting points of a full candidate fit: near zero and at the typical value."""
    typ = dict(EFFECTS[name].typical)
    if name == "blowing_second_order":
        return ({"blowing_wn": 2.0 * typ["blowing_wn"]}, {"blowing_wn": 0.5 * typ["blowing_wn"]})
    return ({k: 0.1 * v for k, v in typ.items()}, {k: float(v) for k, v in typ.items()})


def projection_starts(name: str, estimate: Mapping[str, float]) -> tuple[tuple[str, dict[str, float]], ...]:
    """Starts of a full candidate fit from the screen's Gauss-Newton step
    (:attr:`ftbsysid.gap.screen.Screen.estimate`): the projection of the reference's
    residual on the effect's sensitivity, the reference's globals, initial conditions
    and clock offsets free beside it.

    A base refitted without the effect absorbs the part of the effect's signature its
    own parameters can mimic; what is left, the residual, is orthogonal to them. The
    Gauss-Newton step with the effect's column free beside the base's columns projects
    the residual on the part of the effect's column that the base cannot mimic, so its
    estimate is the effect's magnitude to first order (noise and the curvature of the
    effect's response aside), where the small and the typical starts may lie in the
    basin of 0 for an effect a few noise units large.

    Each field is clipped to its fitted bounds (:data:`EFFECT_BOUNDS`); where the
    effect's fields may take either sign, the mirror (every signed field negated) is a
    second start: the linear step can point the wrong way where the base compensated
    by more than the effect. A start with every magnitude at 0 (a one-sided field whose
    step points out of its range), or with a field that is not finite, is left out.

    Returns
    -------
    tuple of (label, start)
        ``("gauss_newton", ...)`` and, if the sign is free, ``("gauss_newton_mirror", ...)``.
    """
    spec = EFFECTS[name]
    vals = {f: float(v) for f, v in estimate.items() if f in spec.magnitude_fields}
    if not vals or not all(np.isfinite(v) for v in vals.values()):
        return ()

    def clipped(v: Mapping[str, float]) -> dict[str, float]:
        return {f: float(np.clip(x, *EFFECT_BOUNDS.get(f, (-np.inf, np.inf)))) for f, x in v.items()}

    def off(v: Mapping[str, float]) -> bool:
        # a second-order blowing response is off at its upper bound of wn, the others at 0
        return all(x == 0.0 or (f == "blowing_wn" and x >= EFFECT_BOUNDS[f][1]) for f, x in v.items())

    out = []
    first = clipped(vals)
    if not off(first):
        out.append(("gauss_newton", first))
    signed = [f for f in vals if EFFECT_BOUNDS.get(f, (-np.inf, np.inf))[0] < 0.0]
    if signed:
        mirror = clipped({f: (-x if f in signed else x) for f, x in vals.items()})
        if not off(mirror) and mirror != first:
            out.append(("gauss_newton_mirror", mirror))
    return tuple(out)


def effect_start(name: str) -> dict[str, float]:
    """Starting values of an effect's fields: a small fraction of the typical value
    (off the boundary, where a one-sided derivative would be needed), the typical
    value for a second-order blowing response (whose "off" is wn -> infinity)."""
    typ = dict(EFFECTS[name].typical)
    if name == "blowing_second_order":
        return {"blowing_wn": 2.0 * typ["blowing_wn"]}
    return {k: 0.1 * v for k, v in typ.items()}


def scan_grid(name: str, n: int = 9) -> list[dict[str, float]]:
    """Magnitudes of effect ``name`` at which :func:`scan_start` evaluates the cost.

    Per magnitude field, ``n`` values over twice the registry's realistic range (the
    data may hold a larger effect than expected), clipped to the fitted bounds; 0 (the
    base) included. For a second-order blowing response the grid is uniform in its time
    scale ``1/wn`` (its "off" is wn -> infinity). Two-field effects get the product of
    two ``n - 2``-point grids.
    """
    spec = EFFECTS[name]
    axes: list[tuple[str, np.ndarray]] = []
    k = n if len(spec.ranges) == 1 else max(n - 2, 3)
    for f, lo, hi in spec.ranges:
        b_lo, b_hi = EFFECT_BOUNDS.get(f, (-np.inf, np.inf))
        if f == "blowing_wn":
            ts = np.linspace(0.0, 2.0 / lo, k + 1)[1:]
            vals = np.clip(1.0 / ts, b_lo, b_hi)
        else:
            a = 2.0 * lo if lo < 0 else lo
            vals = np.clip(np.union1d(np.linspace(a, 2.0 * hi, k), [0.0]), b_lo, b_hi)
        axes.append((f, np.unique(vals)))
    grids = np.meshgrid(*[v for _f, v in axes], indexing="ij")
    return [{f: float(g.flat[i]) for (f, _v), g in zip(axes, grids)} for i in range(grids[0].size)]


def scan_start(data: GapData, tables: StaticTables, theta: np.ndarray, name: str,
               ics: Mapping[str, Any] | None = None, shifts: Mapping[str, float] | None = None,
               horizon: float = 0.4, n: int = 9, fixed: Mapping[str, float] | None = None
               ) -> tuple[dict[str, float], float]:
    """The grid point of :func:`scan_grid` with the lowest cost, the model held at ``theta``.

    A local refit from a small start can end in a wrong basin when the effect is large
    (a Coulomb torque of 4 typical values, a long hysteresis): the cost in the effect's
    magnitude is not convex once the motion changes. A coarse scan over the realistic
    range, on the first ``horizon`` of each free run (where the initial conditions,
    held at ``ics``, still describe the motion) and on the step runs, picks the basin;
    the refit then starts there. Each point costs one simulation of the runs. ``fixed``:
    fields of other effects held in the model (the second round).

    Returns
    -------
    start : dict
        Effect field -> value at the lowest cost.
    chi2 : float
        That cost [noise units squared].
    """
    head = data.head(horizon) if horizon < 1.0 else data
    best, best_c = None, np.inf
    x = []
    for d in head.free:
        x += list(np.asarray((ics or {}).get(d.run_id, d.x0), float))
    grid = scan_grid(name, n)
    prob = GapProblem(head, tables, theta, None, (), effect_values={**dict(fixed or {}), **grid[0]})
    xs = np.asarray(x + [float((shifts or {}).get(d.run_id, 0.0)) for d in head.free][: prob.n_s], float)
    for pt in grid:
        prob.evalues0 = {**dict(fixed or {}), **pt}
        r = prob.residual(xs)
        c = float(r @ r)
        if np.isfinite(c) and c < best_c:
            best, best_c = pt, c
    return dict(best or effect_start(name)), float(best_c)
