"""The optimiser of the free fit: Levenberg-Marquardt, continued over horizons and starts.

Divergent motion makes the output-error cost multimodal: each start first fits the
first part of every run (where the model cannot yet run away), then the whole of it;
of several starts the lowest minimum wins and the others are kept for the warnings.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ftbsysid.fits.free.data import FreeRunData
from ftbsysid.fits.free.problem import OutputErrorProblem
from ftbsysid.fits.free.starts import Bounds
from ftbsysid.fits.lm import levenberg_marquardt_qr

#: Converged when the Gauss-Newton step would lower the cost (half the chi-square of the
#: noise-weighted residual) by less than this: the minimum is then within about 0.015
#: standard errors, far below what any figure of the fit resolves.
GN_TOL = 1e-4
#: Default budget of residual evaluations of one solve (``FreeFit(max_nfev=...)``).
MAX_NFEV = 100
#: A solve that spends its budget inside the bounds is continued from where it stopped,
#: with the same budget, up to this many times: most fits converge within 40 Jacobians,
#: but some divergent campaigns' valleys take 200-300, and a fit stopped short of its
#: minimum can sit sigmas off it. One that has left the bounds is not continued: the
#: bounded method takes over from the clipped point, and the unbounded iteration out
#: there can crawl through a diverging model for the whole budget.
CONTINUATIONS = 3


def solve(prob: OutputErrorProblem, x0: np.ndarray, bounds: Bounds, max_nfev: int, ftol: float = 1e-12) -> Any:
    """Minimise ``prob.residual`` from ``x0``.

    Levenberg-Marquardt (:func:`ftbsysid.fits.lm.levenberg_marquardt_qr`, MINPACK's
    regularised step on a LAPACK QR factor) follows the narrow valleys of these fits far
    better than the trust-region reflective method; the bounds (positive lags, positive
    effective inertias) are rarely active, and when LM ends outside them the bounded
    trust-region method takes over from the clipped point. An LM that spends its budget
    inside the bounds is continued (:data:`CONTINUATIONS`).

    Parameters
    ----------
    prob : OutputErrorProblem
    x0 : ndarray
        Start.
    bounds : Bounds
        Bounds, scales and difference steps of x.
    max_nfev : int
        Budget of residual evaluations.
    ftol : float
        Relative cost change at which to stop.

    Returns
    -------
    scipy.optimize.OptimizeResult
    """
    from scipy.optimize import least_squares

    steps, scale = bounds.steps, bounds.scale
    lo = np.asarray(bounds.lo, float)
    hi = np.asarray(bounds.hi, float)

    def jac(v: np.ndarray) -> np.ndarray:
        return prob.jac(v, steps)

    def inside(x: np.ndarray) -> bool:
        return bool(np.all(x > lo) and np.all(x < hi))

    sol = levenberg_marquardt_qr(prob.residual, jac, x0, scale, max_nfev, ftol=ftol, gn_tol=GN_TOL)
    for _ in range(CONTINUATIONS):
        if sol.status != 0 or not inside(sol.x):
            break
        more = levenberg_marquardt_qr(prob.residual, jac, sol.x, scale, max_nfev, ftol=ftol, gn_tol=GN_TOL)
        more.nfev += sol.nfev
        more.njev += sol.njev
        sol = more
    if inside(sol.x):
        return sol
    xc = np.clip(sol.x, lo + 1e-9 * scale, hi - 1e-9 * scale)
    return least_squares(prob.residual, xc, jac=jac, bounds=(lo, hi), x_scale=scale,
                         method="trf", max_nfev=max_nfev, ftol=ftol, xtol=1e-12, gtol=1e-12)


def minimise(make_problem: Callable[[list[FreeRunData]], OutputErrorProblem], prob: OutputErrorProblem,
             starts: Iterable[np.ndarray], horizons: Sequence[float], bounds: Bounds,
             max_nfev: int) -> tuple[list[Any], int]:
    """Fit from every start over the horizons in turn.

    Parameters
    ----------
    make_problem : callable
        Builds the problem on other data (the runs' heads).
    prob : OutputErrorProblem
        The problem on the whole runs (horizon 1).
    starts : iterable of ndarray
        Starting points.
    horizons : sequence of float
        Fractions of each run fitted in turn; the last is 1.
    bounds : Bounds
    max_nfev : int
        Iteration limit of each solve.

    Returns
    -------
    found : list of OptimizeResult
        One per start, lowest cost first.
    iterations : int
        Jacobian evaluations over all solves.
    """
    nfev = 0
    heads = {frac: prob if frac >= 1.0 else make_problem([d.head(frac) for d in prob.data]) for frac in horizons}
    found = []
    for xs in starts:
        for frac in horizons:
            sol = solve(heads[frac], xs, bounds, max_nfev)
            xs = sol.x
            nfev += int(sol.njev or 0)
        found.append(sol)
    found.sort(key=lambda r: r.cost)
    return found, nfev
