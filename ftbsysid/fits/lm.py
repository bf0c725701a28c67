"""Levenberg-Marquardt on the QR factor of the Jacobian, for tall least-squares problems.

The free fit has a few hundred unknowns (the table modes among them) and tens of
thousands of residuals. MINPACK's ``lmder`` (scipy's ``method="lm"``) factors that tall
Jacobian with its own unblocked Householder loop at every iteration, which costs more
than the simulations. Here the Jacobian is factored once per iteration, from its Gram
matrix when that is well conditioned and by LAPACK's blocked QR otherwise
(:func:`step_factor`), and the small factor by an SVD, so that every trial step costs a
few n-vectors. The trust-region logic is MINPACK's (Moré, "The Levenberg-Marquardt
algorithm: implementation and theory", 1978): the step whose length is the trust
radius, the radius shrunk after a poor step and widened after a good one, the same
convergence tests. That radius control, not a damping rule of thumb, is what follows
the curved valleys of the divergent free runs. (``ftbsysid.gap.lm`` is the gap refits'
own bounded Marquardt iteration on the normal equations, for their few tens of
unknowns.)
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.linalg import qr_multiply
from scipy.optimize import OptimizeResult

from ftbsysid.util import blas_limited

__all__ = ["GRAM_RCOND", "levenberg_marquardt_qr", "step_factor"]

#: MINPACK's initial trust radius, in units of the scaled start's length.
FACTOR = 100.0


#: The Gram matrix J^T J stands in for the QR factor of J when, its columns scaled to
#: unit length, its eigenvalues span less than this ratio (the scaled J's condition
#: number below about 3e5): the squared condition number then leaves the smallest
#: singular values at least 5 significant digits, plenty for a trust-region step.
GRAM_RCOND = 1e-11


def step_factor(Js: np.ndarray, r: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, ...]:
    """The trust-region step's pieces of the scaled Jacobian ``Js`` at residual ``r`` (``g
    = Js^T r``): ``(sv, Vt, c, R, qtr)`` with ``R = U diag(sv) Vt`` a triangular or
    square factor (``R^T R = Js^T Js``), ``c = U^T Q^T r`` and ``qtr`` of the same norm
    as ``Q^T r``.

    From the eigen-decomposition of the n x n Gram matrix, its columns equilibrated
    (column scaling leaves the relative accuracy of each column's part of R), when that
    is well conditioned (:data:`GRAM_RCOND`), an order of magnitude cheaper than the QR
    of the tall ``Js``; then ``R = diag(sqrt(w)) V^T D``, D the column norms, and
    ``c = diag(1/sv) Vt g``. Otherwise LAPACK's QR of ``Js`` and the SVD of its factor,
    which keep the accuracy of ``Js`` itself.
    """
    A = Js.T @ Js
    d = np.sqrt(np.diag(A))
    if np.all(d > 0.0):
        w, V = np.linalg.eigh(A / np.outer(d, d))
        if w[0] > GRAM_RCOND * w[-1]:
            R = (np.sqrt(w)[:, None] * V.T) * d[None, :]
            _, sv, Vt = np.linalg.svd(R)
            c = (Vt @ g) / sv
            return sv, Vt, c, R, c
    qtr, R = qr_multiply(Js, r, mode="right")
    U, sv, Vt = np.linalg.svd(R)
    return sv, Vt, U.T @ qtr, R, qtr


def _step_for_radius(sv: np.ndarray, c: np.ndarray, Vt: np.ndarray, delta: float,
                     par: float) -> tuple[np.ndarray, float]:
    """The Levenberg-Marquardt step of length ``delta`` (or the shorter Gauss-Newton step).

    With ``R = U diag(sv) Vt`` the factor of the scaled Jacobian and ``c = U^T Q^T r``,
    the step for the damping ``par`` is ``-Vt^T (sv c / (sv^2 + par))``; its length falls
    with ``par``, so the ``par`` giving the length ``delta`` is found by bisection on
    log(par) to 1 % (MINPACK's ``lmpar`` solves the same equation to 10 %).
    Returns ``(step, par)``.
    """
    def step(p: float) -> np.ndarray:
        return -(Vt.T @ (sv * c / (sv * sv + p)))

    pos = sv > sv[0] * 1e-14 if sv.size and sv[0] > 0 else np.zeros(sv.size, bool)
    gn = -(Vt[pos].T @ (c[pos] / sv[pos]))
    if np.linalg.norm(gn) <= 1.1 * delta:
        return gn, 0.0
    hi = par if par > 0 else float(sv[0] ** 2)
    while np.linalg.norm(step(hi)) > delta and hi < 1e300:  # a radius shrunk to 0 ends too
        hi *= 10.0
    lo = hi * 1e-16
    for _ in range(80):
        mid = np.sqrt(lo * hi)
        n = np.linalg.norm(step(mid))
        if abs(n - delta) <= 0.01 * delta:
            return step(mid), mid
        lo, hi = (mid, hi) if n > delta else (lo, mid)
    return step(hi), hi


def _inner(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, r: np.ndarray, cost: float, nfev: int,
           max_nfev: int, sv: np.ndarray, c: np.ndarray, Vt: np.ndarray, R: np.ndarray, scale: np.ndarray,
           par: float, delta: float, ftol: float, xtol: float, gn_tol: float,
           first: bool) -> tuple[int, np.ndarray, np.ndarray, float, int, float, float]:
    """MINPACK's inner loop (``lmder``): trial steps within the trust radius ``delta``,
    the radius shrunk after a poor step and widened after a good one, until a step is
    taken or a test converges. Returns (status, x, r, cost, nfev, par, delta)."""
    fnorm = np.sqrt(2.0 * cost)
    while nfev < max_nfev:
        du, par = _step_for_radius(sv, c, Vt, delta, par)
        pnorm = float(np.linalg.norm(du))
        if first:
            delta = min(delta, pnorm)
            first = False
        xn = x + du * scale
        rn = fun(xn)
        nfev += 1
        fnorm1 = float(np.linalg.norm(rn)) if np.all(np.isfinite(rn)) else np.inf
        actred = 1.0 - (fnorm1 / fnorm) ** 2 if 0.1 * fnorm1 < fnorm else -1.0
        t1 = float(np.linalg.norm(R @ du)) / fnorm
        t2 = np.sqrt(par) * pnorm / fnorm
        prered = t1 * t1 + 2.0 * t2 * t2
        dirder = -(t1 * t1 + t2 * t2)
        ratio = actred / prered if prered != 0 else 0.0
        if ratio <= 0.25:
            temp = 0.5 if actred >= 0 else 0.5 * dirder / (dirder + 0.5 * actred)
            if 0.1 * fnorm1 >= fnorm or temp < 0.1:
                temp = 0.1
            delta = temp * min(delta, pnorm / 0.1)
            par = par / temp
        elif par == 0 or ratio >= 0.75:
            delta = pnorm / 0.5
            par = 0.5 * par
        taken = ratio >= 1e-4
        if taken:
            gain = cost - 0.5 * fnorm1 ** 2
            x, r, cost = xn, rn, 0.5 * fnorm1 ** 2
        u_norm = float(np.linalg.norm(x / scale))
        f_ok = abs(actred) <= ftol and prered <= ftol and 0.5 * ratio <= 1.0
        x_ok = delta <= xtol * u_norm
        status = 4 if f_ok and x_ok else 2 if f_ok else 3 if x_ok else 0
        if taken and not status and gain < gn_tol:
            status = 2
        if status or taken:
            return status, x, r, cost, nfev, par, delta
    return 0, x, r, cost, nfev, par, delta


def levenberg_marquardt_qr(fun: Callable[[np.ndarray], np.ndarray], jac: Callable[[np.ndarray], np.ndarray],
                           x0: np.ndarray, scale: np.ndarray, max_nfev: int, *, ftol: float = 1e-12,
                           xtol: float = 1e-12, gtol: float = 1e-12, gn_tol: float = 0.0) -> OptimizeResult:
    """Minimise ``0.5 * sum fun(x)^2`` (unbounded).

    Parameters
    ----------
    fun : callable
        ``fun(x)`` -> residual vector (m,).
    jac : callable
        ``jac(x)`` -> Jacobian (m, n) of ``fun``.
    x0 : ndarray
        Start [the unknowns' units].
    scale : ndarray
        Typical size of each unknown [its unit]; steps are taken in ``x / scale``.
    max_nfev : int
        Budget of residual evaluations.
    ftol, xtol, gtol : float
        MINPACK's tolerances: relative cost change (actual and predicted), relative
        step, and the largest cosine between the residual and a Jacobian column.
    gn_tol : float
        Converged (status 2) when the full Gauss-Newton step would lower the cost by
        less than this, or an accepted step lowered it by less [cost units]. For
        residuals in noise units the cost is half a chi-square, so the minimum the
        Jacobian can see is then within about ``sqrt(2 gn_tol)`` standard errors (in
        the joint metric of the unknowns), however flat the valley; 0 leaves only
        MINPACK's tests.

    Returns
    -------
    scipy.optimize.OptimizeResult
        ``x``, ``cost``, ``fun``, ``jac``, ``nfev``, ``njev``, ``status`` (0: budget
        spent; 1: gtol; 2: ftol; 3: xtol; 4: ftol and xtol), ``message``, ``success``,
        as ``scipy.optimize.least_squares`` reports them.
    """
    scale = np.asarray(scale, float)
    x = np.asarray(x0, float).copy()
    r = fun(x)
    cost = 0.5 * float(r @ r)
    nfev, njev, status, par, delta = 1, 0, 0, 0.0, 0.0
    J = None
    with blas_limited():
        while nfev < max_nfev and not status:
            J = jac(x)
            njev += 1
            Js = J * scale
            g = Js.T @ r
            sv, Vt, c, R, qtr = step_factor(Js, r, g)
            norms = np.linalg.norm(Js, axis=0)
            if np.max(np.abs(g) / np.where(norms > 0, norms, np.inf)) <= gtol * np.sqrt(2.0 * cost) \
                    or 0.5 * float(qtr @ qtr) < gn_tol:
                status = 1 if 0.5 * float(qtr @ qtr) >= gn_tol else 2
                break
            u_norm = float(np.linalg.norm(x / scale))
            if njev == 1:
                delta = FACTOR * u_norm if u_norm > 0 else FACTOR
            status, x, r, cost, nfev, par, delta = _inner(fun, x, r, cost, nfev, max_nfev, sv, c, Vt, R, scale,
                                                          par, delta, ftol, xtol, gn_tol, njev == 1)
    messages = {0: "the residual budget is spent", 1: "gtol termination", 2: "ftol termination",
                3: "xtol termination", 4: "ftol and xtol termination"}
    return OptimizeResult(x=x, cost=cost, fun=r, jac=J, nfev=nfev, njev=njev, status=status,
                          message=messages[status], success=status > 0)
