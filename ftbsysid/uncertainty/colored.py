"""Cramer-Rao bounds for output-error fits, with the coloured-residual correction.

For weighted least squares with sensitivities S_i (d y_i / d theta, one row per output
and sample i) and weight W (the inverse of the assumed noise covariance), the
conventional bound is ``M^-1`` with ``M = sum_i S_i^T W S_i``: it holds only if the
residuals are white with covariance ``W^-1``. Residuals of output-error fits never are
(model error, coloured sensor noise). Morelli and Klein's correction (the one SIDPAC's
``m_colores`` computes) keeps the estimator and replaces the white assumption by the
residuals' own autocorrelation R(k):

    Cov = M^-1 [ sum_i sum_j S_i^T W R(i - j) W S_j ] M^-1

Here R(k) is the biased sample autocorrelation of each run's residuals (the biased
estimate keeps the sandwich positive semi-definite), summed over lags up to a cut-off
with Bartlett weights (1 - |k|/(L+1)): the long-lag estimates are mostly noise, and the
taper keeps their noise out without biasing the short-lag structure that matters. Runs
are independent: their contributions add.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class CramerRao:
    """Parameter covariances of an output-error fit.

    Attributes
    ----------
    cov : ndarray
        Coloured-residual corrected covariance (Morelli-Klein) [SI^2].
    cov_white : ndarray
        Conventional Cramer-Rao bound (white residuals) [SI^2].
    max_lag : tuple of int
        Lag cut-off used for each run [samples].
    """

    cov: np.ndarray
    cov_white: np.ndarray
    max_lag: tuple[int, ...]

    @property
    def stderr(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    @property
    def stderr_white(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov_white), 0.0, None))

    @property
    def inflation(self) -> np.ndarray:
        """Ratio of corrected to white sigma per parameter."""
        w = self.stderr_white
        return np.where(w > 0, self.stderr / np.where(w > 0, w, 1.0), np.nan)


def autocorrelation(r: np.ndarray, max_lag: int) -> np.ndarray:
    """Biased sample auto/cross-correlation of residuals.

    Parameters
    ----------
    r : ndarray
        (N, no) residuals.
    max_lag : int

    Returns
    -------
    ndarray
        (max_lag + 1, no, no): ``R[k, a, b] = sum_i r[i + k, a] r[i, b] / N``.
    """
    r = np.asarray(r, float)
    if r.ndim == 1:
        r = r[:, None]
    n, no = r.shape
    L = int(min(max_lag, n - 1))
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    f = np.fft.rfft(r, nfft, axis=0)
    out = np.empty((L + 1, no, no))
    for a in range(no):
        for b in range(no):
            cc = np.fft.irfft(f[:, a] * np.conj(f[:, b]), nfft)[: L + 1]
            out[:, a, b] = cc / n
    return out


def choose_max_lag(r: np.ndarray, cap: int | None = None, run_length: int = 5) -> int:
    """Lag beyond which the residuals look white.

    The first lag after which every channel's normalised autocorrelation stays inside
    the 95 % white-noise band (+-1.96/sqrt(N)) for ``run_length`` consecutive lags, times
    two to cover the tail (Bartlett's taper halves the weight there); at most ``cap``
    (default N/5).
    """
    r = np.asarray(r, float)
    if r.ndim == 1:
        r = r[:, None]
    n = r.shape[0]
    cap = max(1, n // 5) if cap is None else max(1, min(cap, n - 1))
    R = autocorrelation(r, cap)
    var = np.array([R[0, a, a] for a in range(r.shape[1])])
    rho = np.stack([R[:, a, a] / var[a] if var[a] > 0 else np.zeros(cap + 1) for a in range(r.shape[1])], axis=1)
    inside = np.all(np.abs(rho) <= 1.96 / np.sqrt(n), axis=1)
    count = 0
    for k in range(1, cap + 1):
        count = count + 1 if inside[k] else 0
        if count >= run_length:
            return int(min(cap, 2 * (k - run_length + 1)))
    return int(cap)


def cramer_rao(
    sens: Sequence[np.ndarray],
    resid: Sequence[np.ndarray],
    weight: np.ndarray,
    max_lag: int | None = None,
    prior_information: np.ndarray | None = None,
) -> CramerRao:
    """Conventional and coloured-residual Cramer-Rao bounds over several runs.

    Parameters
    ----------
    sens : sequence of ndarray
        Per run, (N_r, no, p) output sensitivities d y / d theta (unweighted).
    resid : sequence of ndarray
        Per run, (N_r, no) residuals z - y (unweighted).
    weight : ndarray
        (no,) or (no, no) weight W of the fit (inverse noise covariance) [1/unit^2].
    max_lag : int, optional
        Lag cut-off; default chosen per run by :func:`choose_max_lag`.
    prior_information : ndarray, optional
        (p, p) information added by priors (penalty terms of the fit), which do not
        have coloured residuals.

    Returns
    -------
    CramerRao
    """
    W = np.diag(weight) if np.ndim(weight) == 1 else np.asarray(weight, float)
    p = sens[0].shape[2]
    M = np.zeros((p, p)) if prior_information is None else np.array(prior_information, float)
    B = np.zeros((p, p)) if prior_information is None else np.array(prior_information, float)
    lags = []
    for S, r in zip(sens, resid):
        S = np.asarray(S, float)
        r = np.asarray(r, float).reshape(S.shape[0], S.shape[1])
        G = np.einsum("ab,nbp->nap", W, S)  # W S_i
        M += np.einsum("nap,naq->pq", S, G)
        L = choose_max_lag(r) if max_lag is None else int(min(max_lag, S.shape[0] - 1))
        lags.append(L)
        R = autocorrelation(r, L)
        n = S.shape[0]
        # B = sum_k w_k sum_i G_{i+k}^T R(k) G_i  (+ its transpose for k > 0)
        Bk = np.einsum("nap,ab,nbq->pq", G, R[0], G)
        for k in range(1, L + 1):
            w = 1.0 - k / (L + 1.0)
            C = np.einsum("nap,ab,nbq->pq", G[k:], R[k], G[: n - k])
            Bk += w * (C + C.T)
        B += Bk
    Minv = _inv(M)
    cov = Minv @ B @ Minv
    return CramerRao(cov=0.5 * (cov + cov.T), cov_white=Minv, max_lag=tuple(lags))


def _inv(M: np.ndarray) -> np.ndarray:
    """Inverse of an information matrix; pseudo-inverse when it is singular."""
    try:
        inv = np.linalg.inv(M)
        if np.all(np.isfinite(inv)):
            return 0.5 * (inv + inv.T)
    except np.linalg.LinAlgError:
        pass
    return np.linalg.pinv(M, hermitian=True)


def correlation(cov: np.ndarray) -> np.ndarray:
    """Correlation matrix of a covariance."""
    s = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    d = np.where(s > 0, s, 1.0)
    c = cov / np.outer(d, d)
    np.fill_diagonal(c, 1.0)
    return np.clip(c, -1.0, 1.0)
