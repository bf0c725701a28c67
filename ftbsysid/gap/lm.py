"""The Levenberg-Marquardt optimiser of the gap refits.

The refits have a few tens of parameters and tens of thousands of residuals: the normal
equations are tiny, so an iteration costs one Jacobian and nothing else (scipy's
bounded trust-region method spends more time in the SVD of the tall Jacobian than in
the simulator). Marquardt's damping is scaled by the diagonal of the Gram matrix, so the
step does not depend on the units of the parameters; it is clipped to the bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ftbsysid.util import blas_limited

__all__ = ["EXTEND", "EXTEND_REL", "LMSolution", "gram", "levenberg_marquardt"]

#: A fit still lowering its cost by more than ``EXTEND_REL`` per step when its iteration
#: budget is spent goes on, up to ``EXTEND`` times the budget: a large effect moves a
#: divergent motion far from the base's, and the path from a small start is long; a
#: converged fit costs nothing more.
EXTEND = 3
EXTEND_REL = 1e-2


@dataclass
class LMSolution:
    """Where :func:`levenberg_marquardt` stopped.

    Attributes
    ----------
    x : ndarray
        The parameters [their units].
    fun : ndarray
        The residual at ``x``.
    jac : ndarray
        The Jacobian at ``x``.
    status : int
        0: the iteration budget was spent; 1: converged (the cost's decrease fell below
        the tolerances); 2: no downhill step left (at a minimum to the model's
        resolution).
    nfev : int
        Residual evaluations.
    """

    x: np.ndarray
    fun: np.ndarray
    jac: np.ndarray
    status: int
    nfev: int


def gram(J: np.ndarray, r: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """``J^T J`` and ``J^T r`` of a tall Jacobian, on BLAS limited to
    :func:`ftbsysid.util.blas_threads` threads.

    A multi-threaded BLAS on a busy machine spins its threads against the other
    processes; on one thread the matrix product is still several times faster than
    numpy's own loops (einsum)."""
    with blas_limited():
        H = J.T @ J
        g = J.T @ r if r is not None else None
    return H, g


def _damped_step(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, cost: float, H: np.ndarray,
                 g: np.ndarray, lo: np.ndarray, hi: np.ndarray, scale: np.ndarray,
                 mu: float) -> tuple[np.ndarray | None, np.ndarray | None, float, float, int]:
    """One Marquardt step: up to 8 trials, the damping raised fourfold after each that
    does not lower the cost. Returns (x, r, cost, mu, trials); x is None when no trial
    went downhill."""
    d = np.diag(H).copy()
    d[d <= 0] = 1.0
    for trial in range(8):
        try:
            dz = np.linalg.solve(H + mu * np.diag(d), -g)
        except np.linalg.LinAlgError:
            dz = -np.linalg.lstsq(H + mu * np.diag(d), g, rcond=None)[0]
        xn = np.clip(x + dz * scale, lo, hi)
        rn = fun(xn)
        cn = float(rn @ rn)
        if np.isfinite(cn) and cn < cost:
            return xn, rn, cn, max(mu / 3.0, 1e-9), trial + 1
        mu *= 4.0
    return None, None, cost, mu, 8


def levenberg_marquardt(fun: Callable[[np.ndarray], np.ndarray], jac: Callable[[np.ndarray, np.ndarray], np.ndarray],
                        x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, scale: np.ndarray, max_iter: int, *,
                        rtol: float = 1e-7, min_gain: float = 0.05) -> LMSolution:
    """Minimise ``sum fun(x)^2`` within the bounds ``lo <= x <= hi``.

    Parameters
    ----------
    fun : callable
        ``fun(x)`` -> residual vector.
    jac : callable
        ``jac(x, r)`` -> Jacobian of ``fun`` at ``x``, given the residual ``r = fun(x)``
        it is evaluated at (so that it need not be computed again).
    x0, lo, hi : ndarray
        Start and bounds [the parameters' units].
    scale : ndarray
        Typical size of each parameter [its unit]: the step is solved for ``x / scale``.
    max_iter : int
        Iteration budget (extended while the path still falls fast, see :data:`EXTEND`).
    rtol : float
        Converged when a step lowers the cost by less than this fraction of it [-].
    min_gain : float
        ... or by less than this much [cost units]. The refits' residuals are in noise
        units, so their cost is a chi-square, and the default 0.05 moves no score of the
        diagnosis (its thresholds are tens of units); 0 for a general problem.

    Returns
    -------
    LMSolution
    """
    x = np.clip(np.asarray(x0, float), lo, hi)
    r = fun(x)
    cost = float(r @ r)
    mu = 1e-3
    nfev = 1
    status = 0
    J = jac(x, r)
    rel = np.inf
    for it in range(EXTEND * max_iter):
        if it >= max_iter and rel < EXTEND_REL:
            break  # the budget is spent and the path has slowed down: stop short
        H, g = gram(J * scale, r)
        xn, rn, cn, mu, trials = _damped_step(fun, x, cost, H, g, lo, hi, scale, mu)
        nfev += trials
        if xn is None:
            status = 2
            break
        rel = (cost - cn) / max(cost, 1e-300)
        gain = cost - cn
        x, r, cost = xn, rn, cn
        if rel < rtol or gain < min_gain:
            status = 1
            break
        J = jac(x, r)
    return LMSolution(x=x, fun=r, jac=J, status=status, nfev=nfev)
