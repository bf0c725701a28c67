"""The static table's uncertainty in the free fit: which modes are refined, which propagated.

The static table is uncertain (the GP posterior of the static database). By default
its modes over the region the free runs visit (nearly complete there) are rotated onto
the directions these runs inform (:func:`informed_rotation`); those are fitted jointly
with a N(0, 1) prior each, so their uncertainty is part of the bound, and the others,
which move the outputs little, are propagated to first order, as all modes are with
``refine_static=False``.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from ftbsysid.fits.free.data import FreeRunData
from ftbsysid.fits.free.problem import OutputErrorProblem, mode_arrays
from ftbsysid.fits.free.solve import solve
from ftbsysid.fits.free.starts import Bounds
from ftbsysid.fits.static.database import NoLevelSurfaces
from ftbsysid.util import blas_limited
from ftbsysid.model import StaticTables

#: Share of the region's (correlation) variance the region modes must carry, and at
#: most how many: the free fit is so sensitive to the table that even the last
#: thousandth of its variance, dropped, makes the sigmas of C_pd and tau_phi too small.
REGION_FRACTION = 1.0 - 1e-6
REGION_MAX_MODES = 150
#: Leading region modes refined per channel; the others are propagated to first order,
#: which is accurate for them because each moves the outputs little.
REFINE_PER_CHANNEL = 30
#: A table direction is refined when a change of one prior sigma along it moves the
#: whitened outputs by more than this (its data information exceeds ``LIS_THRESHOLD**2``
#: times the prior's); at most ``LIS_MAX_REFINED`` directions.
LIS_THRESHOLD = 0.3
LIS_MAX_REFINED = 80
#: Relative cost change at which the refit in the rotated coordinates stops: far below
#: a tenth of a unit of chi-square, so Levenberg-Marquardt need not crawl on past it.
LIS_FTOL = 1e-9


def select_modes(static: Any, data: Sequence[FreeRunData], refine_static: bool) -> tuple[tuple[Any, ...], int | None]:
    """The table modes of a fit and how many of them lead.

    With a database that has region modes: modes over the nodes these runs visit, at
    every blowing level they use (jointly with the no-blowing slice), the
    ``REFINE_PER_CHANNEL`` leading ones of each channel first; otherwise the database's
    modes that act on these runs (:func:`relevant_modes`).

    Parameters
    ----------
    static : StaticDatabase or StaticTables
    data : sequence of FreeRunData
    refine_static : bool
        Whether the table is refined by the fit.

    Returns
    -------
    modes : tuple
    n_lead : int or None
        Number of leading region modes; None without region modes.
    """
    no_blowing = all(np.all(np.abs(d.cmu) < 1e-6) for d in data)
    blown_ok = no_blowing or bool(getattr(static, "surfaces", None))
    if refine_static and blown_ok and hasattr(static, "region_modes"):
        phi = np.concatenate([d.eq.get("phi", d.y[:, 0]) for d in data])
        gamma = np.concatenate([d.eq.get("gamma", d.y[:, 1]) for d in data])
        cmu = None if no_blowing else np.concatenate([np.broadcast_to(d.cmu, d.t.shape) for d in data])
        try:
            modes = static.region_modes(phi, gamma, cmu, frac=REGION_FRACTION, max_modes=REGION_MAX_MODES)
        except NoLevelSurfaces:
            modes = ()
        if modes:
            return lead_and_tail(modes, REFINE_PER_CHANNEL)
    return relevant_modes(getattr(static, "modes", ()) or (), data), None


def fallback_warnings(static: Any, data: Sequence[FreeRunData], n_lead: int | None,
                      refine_static: bool) -> list[str]:
    """A warning when blown free runs got the database's global modes instead of region
    modes: their sigma then leaves out most of the blown table's uncertainty."""
    blown = any(np.any(np.abs(d.cmu) >= 1e-6) for d in data)
    if not (refine_static and blown and n_lead is None and hasattr(static, "region_modes")):
        return []
    return ["the static database has no level surfaces for the free runs' blowing: their table "
            "uncertainty is the database's global modes only, and the sigmas may be too small "
            "(rebuild the database with `ftbsysid static`)"]


def informed_rotation(prob: OutputErrorProblem, x: np.ndarray,
                      modes: Sequence[Any]) -> tuple[tuple[Any, ...], int, np.ndarray, dict[str, Any]] | None:
    """Rotate the table modes onto the directions the free runs inform.

    The modes' coefficients have the prior N(0, I), which any orthogonal rotation keeps.
    With J the whitened output sensitivity to every mode at ``x`` and J = U S V^T, the
    directions V[:, j] with large S_j are those the data pin down (the likelihood-
    informed subspace of Cui et al., 2014): they are refined; the others move the
    outputs so little that their first-order propagation is accurate, where dropping
    modes of small prior variance would not be.

    Parameters
    ----------
    prob : OutputErrorProblem
        The problem at the fit (its first ``n_z`` modes fitted).
    x : ndarray
        The fitted unknowns.
    modes : sequence
        All table modes.

    Returns
    -------
    tuple or None
        ``(rotated modes, n refined, x in the rotated coordinates, info, Vt)`` with Vt
        the rotation (rotated mode k = sum_j Vt[k, j] mode j); None when the
        sensitivities are not finite.
    """
    K = len(modes)
    Sz = prob.mode_sensitivities(x, range(K))
    J = (Sz * prob.w[:, :, None]).reshape(-1, K)
    if not np.all(np.isfinite(J)):
        return None
    sv, Vt = right_singular(J)
    r = int(min(np.sum(sv > LIS_THRESHOLD), LIS_MAX_REFINED))
    arrays = [mode_arrays(m) for m in modes]
    Mp = np.stack([a for a, _ in arrays])
    Mg = np.stack([b for _, b in arrays])
    with blas_limited():
        Rp = (Vt @ Mp.reshape(K, -1)).reshape((K, *Mp.shape[1:]))
        Rg = (Vt @ Mg.reshape(K, -1)).reshape((K, *Mg.shape[1:]))
    rotated = tuple(zip(Rp, Rg))
    z_old = np.zeros(K)
    z_old[: prob.n_z] = x[prob.i_z: prob.i_z + prob.n_z]
    zeta = Vt @ z_old
    x_rot = np.concatenate([x[: prob.i_z], zeta[:r], x[prob.i_s:]])
    info = {"informed_directions": r, "singular_values": [float(v) for v in sv[: max(r, 10)]],
            "largest_propagated": float(sv[r]) if r < sv.size else 0.0}
    return rotated, r, x_rot, info, Vt


def right_singular(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Singular values (largest first) and right singular vectors (rows) of a tall J.

    From the eigen-decomposition of the small Gram matrix J^T J, an order of magnitude
    cheaper than the SVD of J itself; squaring the condition number costs accuracy only
    in the directions of tiny singular values, which are propagated, not refined, and
    still form an orthonormal basis with the others.
    """
    with blas_limited():
        w, V = np.linalg.eigh(J.T @ J)
    order = np.argsort(w)[::-1]
    return np.sqrt(np.clip(w[order], 0.0, None)), V[:, order].T


def refit_informed(prob: OutputErrorProblem, sol: Any, modes: Sequence[Any], bounds: Bounds, max_nfev: int,
                   make_problem: Callable[[Sequence[Any], int], OutputErrorProblem]) -> tuple[Any, ...] | None:
    """Refine the table directions the runs inform instead of the largest ones.

    Rotates the modes (:func:`informed_rotation`) and refits from the fit ``sol`` in
    the rotated coordinates, each direction scaled by its rough posterior sigma (1 / its
    singular value), because the informed ones are pinned far below their prior.

    Parameters
    ----------
    prob : OutputErrorProblem
        The problem of the fit ``sol``.
    sol : OptimizeResult
    modes : sequence
        All table modes.
    bounds : Bounds
        Bounds of the fit ``sol``.
    max_nfev : int
        Iteration limit of the refit.
    make_problem : callable
        ``make_problem(modes, n_z, mode_coef)``: the problem on other modes (with
        their packed node data, the rotation of ``prob``'s: packing is linear in the
        node values).

    Returns
    -------
    tuple or None
        ``(sol, prob, modes, n_z, bounds, info)`` of the refit; None when the rotation
        is not possible.
    """
    rot = informed_rotation(prob, sol.x, modes)
    if rot is None:
        return None
    modes, n_z, x_rot, info, Vt = rot
    z_scale = 1.0 / np.maximum(1.0, np.asarray(info["singular_values"][:n_z], float))
    C = np.stack(prob.mode_coef)
    with blas_limited():
        coef = (Vt @ C.reshape(C.shape[0], -1)).reshape(C.shape)
    prob = make_problem(modes, n_z, list(coef))
    bounds = bounds.with_modes(prob.i_z, z_scale, prob.n_s)
    sol = solve(prob, x_rot, bounds, max_nfev, ftol=LIS_FTOL)
    info["refit_iterations"] = int(sol.njev or 0)
    return sol, prob, modes, n_z, bounds, info


def lead_and_tail(modes: Sequence[Any], per_channel: int) -> tuple[tuple[Any, ...], int]:
    """Reorder region modes: the ``per_channel`` leading ones of each channel first.

    Parameters
    ----------
    modes : sequence
        Region modes, each channel's largest first (with a ``channel`` attribute).
    per_channel : int

    Returns
    -------
    modes : tuple
        Reordered.
    n_lead : int
        How many lead.
    """
    lead: list[Any] = []
    tail: list[Any] = []
    count: dict[str, int] = {}
    for m in modes:
        c = getattr(m, "channel", "")
        count[c] = count.get(c, 0) + 1
        (lead if count[c] <= per_channel else tail).append(m)
    return tuple(lead + tail), len(lead)


def relevant_modes(modes: Sequence[Any], data: Sequence[FreeRunData]) -> tuple[Any, ...]:
    """The table modes that act on these runs: those of the no-blowing surface (they move
    every level) and those of the blowing levels the runs use, largest first."""
    used = {round(float(c), 6) for d in data for c in np.unique(d.cmu)}
    out = []
    for m in modes:
        level = getattr(m, "level", 0.0)
        if level == 0.0 or any(abs(level - u) < 1e-4 for u in used):
            out.append(m)
    return tuple(sorted(out, key=lambda m: -float(getattr(m, "variance", 0.0))))


def fitted_tables(tables: StaticTables, prob: OutputErrorProblem, z: np.ndarray) -> StaticTables:
    """The table the fit ended with: ``tables`` moved by the refined modes' z [N m]."""
    n_z = prob.n_z
    if not n_z:
        return tables
    dphi = sum(z[k] * prob.modes[k].M_phi for k in range(n_z))
    dgam = sum(z[k] * prob.modes[k].M_gamma for k in range(n_z))
    return StaticTables(tables.phi, tables.gamma, tables.cmu, tables.M_phi + dphi, tables.M_gamma + dgam)
