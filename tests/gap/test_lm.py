"""The refits' Levenberg-Marquardt: a budget spent while the path still falls fast is
extended (up to 3 times), a path that has slowed down stops at the budget."""

from __future__ import annotations

import numpy as np

from ftbsysid.gap import refit as rf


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
    monkeypatch.setattr(rf, "_EXTEND", 1)
    short = rf._lm(fun, jac, x0, lo, hi, sc, 4)
    monkeypatch.setattr(rf, "_EXTEND", 3)
    longer = rf._lm(fun, jac, x0, lo, hi, sc, 4)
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
    a = rf._lm(fun, jac, x0, lo, hi, sc, 4)
    monkeypatch.setattr(rf, "_EXTEND", 1)
    b = rf._lm(fun, jac, x0, lo, hi, sc, 4)
    assert a.status == b.status == 0 and a.nfev == b.nfev and np.allclose(a.x, b.x)
