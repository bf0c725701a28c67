"""The free fit's Levenberg-Marquardt (:mod:`ftbsysid.fits.lm`): MINPACK's trust-region
logic on a factor of the Jacobian from its Gram matrix or LAPACK's QR.

References: the NIST StRD certified values of Misra1a and BoxBOD
(``y = b1 (1 - exp(-b2 x))``, from both certified starts); scipy's MINPACK ``lmder`` on
the same problems (the same tests, so the same minimum to the tolerance); Rosenbrock's
valley, whose minimum (1, 1) is known in closed form."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from ftbsysid.fits.lm import GRAM_RCOND, levenberg_marquardt_qr, step_factor
from ftbsysid.util import BLAS_THREADS_VARIABLE, blas_limited
from nist_data import read_nist


def _problem(name: str):
    x, y, starts, cert, sd = read_nist(name)

    def fun(b: np.ndarray) -> np.ndarray:
        return y - b[0] * (1.0 - np.exp(-b[1] * x))

    def jac(b: np.ndarray) -> np.ndarray:
        e = np.exp(-b[1] * x)
        return np.column_stack([-(1.0 - e), -b[0] * x * e])

    return fun, jac, starts, cert, sd, x.size


@pytest.mark.parametrize("name, start", [("Misra1a", 0), ("Misra1a", 1), ("BoxBOD", 1)])
def test_certified_estimates_and_standard_deviations(name, start):
    """Estimates to 1e-6 and Gauss-Newton standard errors (sigma^2 = RSS / (n - p)) to
    1e-3 of the certified values."""
    fun, jac, starts, cert, sd, n = _problem(name)
    with np.errstate(over="ignore", invalid="ignore"):
        sol = levenberg_marquardt_qr(fun, jac, starts[start], np.abs(starts[start]), 1000,
                                     ftol=1e-15, xtol=1e-15, gtol=1e-15)
    assert sol.success, sol.message
    np.testing.assert_allclose(sol.x, cert, rtol=1e-6)
    J = jac(sol.x)
    se = np.sqrt(np.diag(np.linalg.inv(J.T @ J)) * float(sol.fun @ sol.fun) / (n - 2))
    np.testing.assert_allclose(se, sd, rtol=1e-3)
    assert sol.cost == pytest.approx(0.5 * float(sol.fun @ sol.fun))


@pytest.mark.parametrize("name, start", [("Misra1a", 0), ("Misra1a", 1), ("BoxBOD", 0), ("BoxBOD", 1)])
def test_same_minimum_as_minpack_in_as_many_iterations(name, start):
    """Where MINPACK's lmder goes (BoxBOD's start 1 included, whichever point it stops
    at), this goes too, in about as many Jacobians (a quarter more at most, plus two)."""
    fun, jac, starts, *_ = _problem(name)
    x0 = starts[start]
    with np.errstate(over="ignore", invalid="ignore"):
        ref = least_squares(fun, x0, jac=jac, method="lm", x_scale=np.abs(x0), ftol=1e-12, xtol=1e-12,
                            gtol=1e-12)
        sol = levenberg_marquardt_qr(fun, jac, x0, np.abs(x0), 1000)
    assert sol.cost <= ref.cost * (1 + 1e-9) + 1e-12
    np.testing.assert_allclose(sol.x, ref.x, rtol=1e-5)
    assert sol.njev <= 1.25 * ref.njev + 2


def test_curved_valley():
    """Rosenbrock as least squares, r = (10 (x1 - x0^2), 1 - x0), from (-1.2, 1): the
    path bends through the valley to (1, 1); a damping rule without MINPACK's radius
    control crawls there."""
    fun = lambda v: np.array([10.0 * (v[1] - v[0] ** 2), 1.0 - v[0]])  # noqa: E731
    jac = lambda v: np.array([[-20.0 * v[0], 10.0], [-1.0, 0.0]])  # noqa: E731
    sol = levenberg_marquardt_qr(fun, jac, np.array([-1.2, 1.0]), np.ones(2), 200)
    assert sol.success
    np.testing.assert_allclose(sol.x, [1.0, 1.0], atol=1e-8)
    assert sol.njev <= 25


def test_budget_and_gauss_newton_tolerance():
    """The residual budget stops the path (status 0); ``gn_tol`` stops it once the
    Gauss-Newton step would gain less than the tolerance (status 2), before MINPACK's
    relative tests would."""
    fun, jac, starts, cert, *_ = _problem("Misra1a")
    x0 = starts[0]
    with np.errstate(over="ignore", invalid="ignore"):
        short = levenberg_marquardt_qr(fun, jac, x0, np.abs(x0), 3)
        full = levenberg_marquardt_qr(fun, jac, x0, np.abs(x0), 1000, ftol=1e-15, xtol=1e-15, gtol=1e-15)
        loose = levenberg_marquardt_qr(fun, jac, x0, np.abs(x0), 1000, ftol=1e-15, xtol=1e-15, gtol=1e-15,
                                       gn_tol=1e-2)
    assert short.status == 0 and short.nfev <= 3 and short.cost > 2 * full.cost
    assert loose.status == 2 and loose.njev < full.njev
    assert loose.cost - full.cost < 1e-2


def test_blas_limited_restores_the_limit(monkeypatch):
    """One BLAS thread inside (the default), the setting before it restored after; the
    variable set to 0 leaves the libraries' own setting inside too."""
    import scipy.linalg  # noqa: F401  (scipy's own OpenBLAS is loaded: it must be limited too)
    from threadpoolctl import threadpool_info

    monkeypatch.delenv(BLAS_THREADS_VARIABLE, raising=False)
    before = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    with blas_limited():
        inside = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    after = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    assert len(inside) == len(before) and all(n == 1 for n in inside)  # numpy's and scipy's BLAS
    assert after == before
    monkeypatch.setenv(BLAS_THREADS_VARIABLE, "0")
    with blas_limited():
        untouched = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    assert untouched == before


def _qr_pieces(J, r):
    """The step's pieces from the QR of J and the SVD of its factor (the reference)."""
    Q, R = np.linalg.qr(J)
    U, sv, Vt = np.linalg.svd(R)
    return sv, Vt, U.T @ (Q.T @ r)


@pytest.mark.parametrize("spread", [1e-4, 1.0])
def test_the_gram_factor_gives_the_qr_step(spread):
    """Columns of scales 1e-4..1e4 (or equal), well conditioned once equilibrated: the
    singular values, the Gauss-Newton step and |Q^T r| of the Gram path agree with the
    QR's to 1e-7 relative; the factor's R^T R is J^T J."""
    rng = np.random.default_rng(3)
    J = rng.normal(size=(4000, 25)) * np.logspace(np.log10(spread), -np.log10(spread), 25)
    r = rng.normal(size=4000)
    sv, Vt, c, R, qtr = step_factor(J, r, J.T @ r)
    sv0, Vt0, c0 = _qr_pieces(J, r)
    np.testing.assert_allclose(sv, sv0, rtol=1e-7)
    np.testing.assert_allclose(Vt.T @ (c / sv), Vt0.T @ (c0 / sv0), rtol=1e-7)
    assert abs(np.linalg.norm(qtr) / np.linalg.norm(c0) - 1.0) < 1e-7
    np.testing.assert_allclose(R.T @ R, J.T @ J, rtol=1e-9, atol=1e-9 * np.abs(J.T @ J).max())


def test_an_ill_conditioned_jacobian_takes_the_qr():
    """Two columns that differ by 1e-7 (equilibrated condition number ~1e7, far beyond
    what the Gram matrix resolves): the QR path, whose smallest singular value is that of
    J itself to 1e-6, where the Gram matrix's would be lost in its round-off."""
    rng = np.random.default_rng(4)
    a = rng.normal(size=3000)
    J = np.column_stack([a, a + 1e-7 * rng.normal(size=3000), rng.normal(size=3000)])
    r = rng.normal(size=3000)
    w = np.linalg.eigvalsh((J / np.linalg.norm(J, axis=0)).T @ (J / np.linalg.norm(J, axis=0)))
    assert w[0] < GRAM_RCOND * w[-1]
    sv, _, _, R, _ = step_factor(J, r, J.T @ r)
    assert np.allclose(R, np.triu(R))  # the QR's triangular factor
    np.testing.assert_allclose(sv, np.linalg.svd(J, compute_uv=False), rtol=1e-6)
