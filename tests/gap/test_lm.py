"""The refits' Levenberg-Marquardt (:mod:`ftbsysid.gap.lm`) against certified values of
the NIST StRD nonlinear regression sets Misra1a and BoxBOD (``y = b1 (1 - exp(-b2 x))``),
and its iteration budget: extended while the path still falls fast, kept when it has
slowed down."""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.gap import lm
from nist_data import read_nist

def _fit(name: str, start: int) -> tuple[lm.LMSolution, np.ndarray, np.ndarray, np.ndarray]:
    x, y, starts, cert, sd = read_nist(name)

    def fun(b: np.ndarray) -> np.ndarray:
        return y - b[0] * (1.0 - np.exp(-b[1] * x))

    def jac(b: np.ndarray, _r: np.ndarray) -> np.ndarray:
        e = np.exp(-b[1] * x)
        return np.column_stack([-(1.0 - e), -b[0] * x * e])

    x0 = starts[start]
    inf = np.full(2, np.inf)
    with np.errstate(over="ignore", invalid="ignore"):
        sol = lm.levenberg_marquardt(fun, jac, x0, -inf, inf, np.abs(x0), 200, rtol=1e-15, min_gain=0.0)
    # standard errors from the Gauss-Newton covariance, sigma^2 = RSS / (n - p)
    H, _ = lm.gram(sol.jac)
    rss = float(sol.fun @ sol.fun)
    se = np.sqrt(np.diag(np.linalg.inv(H)) * rss / (x.size - 2))
    return sol, se, cert, sd


@pytest.mark.parametrize("name, start", [("Misra1a", 0), ("Misra1a", 1), ("BoxBOD", 1)])
def test_certified_estimates_and_standard_deviations(name, start):
    sol, se, cert, sd = _fit(name, start)
    assert sol.status in (1, 2), sol
    np.testing.assert_allclose(sol.x, cert, rtol=1e-6)
    np.testing.assert_allclose(se, sd, rtol=1e-3)


def test_boxbod_the_best_of_both_starts_is_the_certified_fit():
    """From BoxBOD's start 1 (b1 = b2 = 1) the first steps take b2 onto the plateau where
    exp(-b2 x) vanishes for every x, where no downhill step is left (MINPACK's lmder stops
    there too); the refits never rely on one start, and the better of the two is the
    certified fit."""
    fits = [_fit("BoxBOD", s) for s in (0, 1)]
    sol, se, cert, sd = min(fits, key=lambda f: float(f[0].fun @ f[0].fun))
    np.testing.assert_allclose(sol.x, cert, rtol=1e-6)
    np.testing.assert_allclose(se, sd, rtol=1e-3)


def _rosenbrock():
    """r = (10 (x1 - x0^2), 1 - x0): minimum 0 at (1, 1); from (-1.2, 1) the path runs
    along the curved valley, a few per cent of the cost per step for tens of steps."""
    fun = lambda x: np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])  # noqa: E731
    jac = lambda x, r: np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])  # noqa: E731
    return fun, jac


def test_a_budget_spent_on_a_steep_path_is_extended(monkeypatch):
    fun, jac = _rosenbrock()
    lo, hi, sc = np.full(2, -10.0), np.full(2, 10.0), np.ones(2)
    x0 = np.array([-1.2, 1.0])
    monkeypatch.setattr(lm, "EXTEND", 1)
    short = lm.levenberg_marquardt(fun, jac, x0, lo, hi, sc, 4)
    monkeypatch.setattr(lm, "EXTEND", 3)
    longer = lm.levenberg_marquardt(fun, jac, x0, lo, hi, sc, 4)
    c_short, c_long = float(short.fun @ short.fun), float(longer.fun @ longer.fun)
    assert short.status == 0  # stopped by the budget, still far from (1, 1)
    assert c_long < 0.5 * c_short
    # at most 3 x 4 iterations, each at most 8 trial steps, plus the first evaluation
    assert longer.nfev <= 1 + 3 * 4 * 8


def test_a_slow_path_stops_at_the_budget(monkeypatch):
    """The same valley under a cost that does not move (a residual of 1000 that no
    parameter changes, as a misfit the model cannot close): each step lowers the cost
    by some 1e-6 of it, below the 1 % worth an extension, so the budget holds: the same
    steps with and without the extension."""
    fun0, jac0 = _rosenbrock()
    fun = lambda x: np.concatenate([[1000.0], fun0(x)])  # noqa: E731
    jac = lambda x, r: np.vstack([np.zeros((1, 2)), jac0(x, r)])  # noqa: E731
    lo, hi, sc = np.full(2, -10.0), np.full(2, 10.0), np.ones(2)
    x0 = np.array([-1.2, 1.0])
    a = lm.levenberg_marquardt(fun, jac, x0, lo, hi, sc, 4)
    monkeypatch.setattr(lm, "EXTEND", 1)
    b = lm.levenberg_marquardt(fun, jac, x0, lo, hi, sc, 4)
    assert a.status == b.status == 0 and a.nfev == b.nfev and np.allclose(a.x, b.x)
