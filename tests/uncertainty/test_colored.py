"""Coloured-residual Cramer-Rao bounds (Morelli-Klein sandwich) against exact covariances.

For least squares ``y = X b + e`` with weight W = I, the estimate's exact covariance is
``(X^T X)^-1 X^T Sigma X (X^T X)^-1`` where Sigma is the noise's covariance matrix. For a
stationary AR(1) noise ``e[i] = a e[i-1] + w[i]`` with var(e) = s^2, Sigma_ij =
s^2 a^|i-j| (Box and Jenkins), so the exact sigma is known and the sandwich, which only
sees the residuals, can be compared with it.
"""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.uncertainty.colored import (
    toeplitz_sandwich,
    ar_autocovariance,
    autocorrelation,
    choose_max_lag,
    cramer_rao,
)


def _ar1(rng: np.random.Generator, n: int, a: float, s: float = 1.0) -> np.ndarray:
    w = rng.normal(0.0, s * np.sqrt(1 - a * a), n)
    x = np.empty(n)
    x[0] = rng.normal(0.0, s)
    for i in range(1, n):  # tests only
        x[i] = a * x[i - 1] + w[i]
    return x


def test_fft_sandwich_equals_the_double_sum():
    """sum_i sum_j G_i^T R(i-j) G_j, written out, against the FFT product."""
    rng = np.random.default_rng(3)
    n, no, p, L = 300, 2, 4, 25
    G = rng.standard_normal((n, no, p))
    R = rng.standard_normal((L + 1, no, no)) * np.exp(-np.arange(L + 1) / 5.0)[:, None, None]
    B = np.zeros((p, p))
    for i in range(n):
        for j in range(max(0, i - L), min(n, i + L + 1)):
            Rk = R[i - j] if i >= j else R[j - i].T
            B += G[i].T @ Rk @ G[j]
    np.testing.assert_allclose(toeplitz_sandwich(G, R), B, rtol=1e-10, atol=1e-10)


def test_ar_autocovariance_of_an_ar1_keeps_its_long_run_variance():
    """AR(1) a = 0.8, s = 1: R(k) = a^k and the long-run variance sum_k R(k) = (1+a)/(1-a) = 9."""
    rng = np.random.default_rng(11)
    lr, lr_bart = [], []
    for _ in range(40):
        x = _ar1(rng, 1000, 0.8)
        R, order = ar_autocovariance(x)
        assert order >= 1
        lr.append((R[0, 0, 0] + 2 * R[1:, 0, 0].sum()) / R[0, 0, 0])
        L = choose_max_lag(x)
        Rb = autocorrelation(x, L)[:, 0, 0] * (1 - np.arange(L + 1) / (L + 1))
        lr_bart.append((Rb[0] + 2 * Rb[1:].sum()) / Rb[0])
    # the AR estimate is right on average (its sampling sd over 40 records is about 0.3)
    assert abs(np.mean(lr) - 9.0) < 0.9, np.mean(lr)
    # the tapered estimate loses a good part of it: a test that the method matters
    assert np.mean(lr_bart) < 0.9 * np.mean(lr), (np.mean(lr_bart), np.mean(lr))


def test_vector_ar_keeps_the_cross_covariance():
    """Two channels sharing one AR(1) source: R_ab(k) = c a^k with c = 0.6 (the mixing)."""
    rng = np.random.default_rng(5)
    n = 20000
    u = _ar1(rng, n, 0.7)
    r = np.column_stack([u, 0.6 * u + 0.8 * rng.standard_normal(n)])
    R, _ = ar_autocovariance(r)
    k = np.arange(6)
    np.testing.assert_allclose(R[k, 1, 0], 0.6 * 0.7 ** k, atol=0.03)
    np.testing.assert_allclose(R[k, 0, 0], 0.7 ** k, atol=0.03)


@pytest.mark.parametrize("a", [0.0, 0.8, 0.95])
def test_sandwich_sigma_matches_the_exact_sigma_of_a_regression(a):
    """Mean corrected sigma over 60 records within 12 % of the exact one (module docstring)."""
    rng = np.random.default_rng(int(100 * a) + 1)
    n = 1500
    t = np.linspace(0.0, 1.5, n)
    X = np.column_stack([np.ones(n), t, np.exp(-t / 0.2)])
    lag = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    Sigma = a ** lag
    XtXi = np.linalg.inv(X.T @ X)
    exact = np.sqrt(np.diag(XtXi @ X.T @ Sigma @ X @ XtXi))
    got, white = [], []
    for _ in range(60):
        y = X @ np.array([1.0, -0.5, 2.0]) + _ar1(rng, n, a)
        b = XtXi @ X.T @ y
        r = y - X @ b
        cr = cramer_rao([X[:, None, :]], [r[:, None]], np.ones(1))
        got.append(cr.stderr)
        white.append(cr.stderr_white * np.std(r))
    ratio = np.mean(got, axis=0) / exact
    assert np.all(np.abs(ratio - 1.0) < 0.12), ratio
    if a > 0:
        # the white bound (even scaled by the residual variance) is far too small
        assert np.all(np.mean(white, axis=0) / exact < 0.5)
