"""Cramer-Rao bounds for output-error fits, with the coloured-residual correction.

For weighted least squares with sensitivities S_i (d y_i / d theta, one row per output
and sample i) and weight W (the inverse of the assumed noise covariance), the
conventional bound is ``M^-1`` with ``M = sum_i S_i^T W S_i``: it holds only if the
residuals are white with covariance ``W^-1``. Residuals of output-error fits never are
(model error, coloured sensor noise). Morelli and Klein's correction (the one SIDPAC's
``m_colores`` computes) keeps the estimator and replaces the white assumption by the
residuals' own autocorrelation R(k):

    Cov = M^-1 [ sum_i sum_j S_i^T W R(i - j) W S_j ] M^-1

R(k) is estimated per run in one of two ways (``method``):

``"ar"`` (default)
    A vector autoregression of order p (chosen by AIC, at most ``AR_MAX_ORDER``) is
    fitted to the residuals by the multivariate Yule-Walker equations, and R(k) is that
    process's autocovariance: the sample values for k <= p, continued beyond by the AR
    recursion until it has decayed, and summed without a taper. This is the prewhitened
    estimator of Andrews and Monahan (1992). It is positive semi-definite by
    construction, and it keeps the long tail of strongly coloured residuals that a
    taper cuts: with AR(1) residuals of coefficient 0.8 the Bartlett estimate at its
    lag cut-off loses about a fifth of the long-run variance.
``"bartlett"``
    The biased sample autocorrelation, summed over lags up to a cut-off
    (:func:`choose_max_lag`) with Bartlett weights (1 - |k|/(L+1)), which keep the
    sandwich positive semi-definite.

The double sum is a Toeplitz product, done by FFT convolution (O(N log N) per run and
channel pair instead of O(N L)). Runs are independent: their contributions add.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.signal import fftconvolve

#: Highest order of the residuals' autoregression (method "ar").
AR_MAX_ORDER = 12
#: The AR autocovariance is continued until it falls below this fraction of R(0).
AR_TAIL = 1e-4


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


def ar_autocovariance(r: np.ndarray, max_order: int = AR_MAX_ORDER, tail: float = AR_TAIL,
                      cap: int | None = None) -> tuple[np.ndarray, int]:
    """Autocovariance of a vector AR model fitted to residuals (Yule-Walker, order by AIC).

    Parameters
    ----------
    r : ndarray
        (N, no) residuals.
    max_order : int
        Highest AR order tried.
    tail : float
        Continue the autocovariance beyond the order until every entry stays below
        ``tail`` times the largest variance for ``order + 1`` consecutive lags.
    cap : int, optional
        Longest lag returned (default N - 1).

    Returns
    -------
    R : ndarray
        (L + 1, no, no): ``R[k, a, b] = E[r[i + k, a] r[i, b]]`` of the fitted process.
    order : int
        The chosen order.
    """
    r = np.asarray(r, float)
    if r.ndim == 1:
        r = r[:, None]
    n, no = r.shape
    cap = n - 1 if cap is None else int(min(cap, n - 1))
    P = int(max(0, min(max_order, (n - 1) // 10, cap)))
    G = autocorrelation(r, P)                      # sample, biased: block Toeplitz is PSD
    scale = float(max(np.max(np.diag(G[0])), 1e-300))

    def blk(k: int) -> np.ndarray:
        return G[k] if k >= 0 else G[-k].T

    best = (np.inf, 0, np.zeros((no, 0)))
    for p in range(P + 1):
        if p == 0:
            A = np.zeros((no, 0))
            S = G[0]
        else:
            T = np.block([[blk(k - j) for k in range(p)] for j in range(p)])
            Rr = np.hstack([G[k] for k in range(1, p + 1)])
            try:
                A = np.linalg.solve(T.T, Rr.T).T       # A T = Rr
            except np.linalg.LinAlgError:
                break
            S = G[0] - sum(A[:, j * no:(j + 1) * no] @ G[j + 1].T for j in range(p))
        sign, logdet = np.linalg.slogdet(0.5 * (S + S.T) / scale)
        if sign <= 0:
            break
        aic = n * logdet + 2.0 * p * no * no
        if aic < best[0]:
            best = (aic, p, A)
    _, p, A = best
    out = [G[k] for k in range(p + 1)]
    quiet = 0
    k = p
    while k < cap and quiet <= p:
        k += 1
        Rk = sum((A[:, j * no:(j + 1) * no] @ (out[k - 1 - j] if k - 1 - j >= 0 else out[j + 1 - k].T)
                  for j in range(p)), np.zeros((no, no)))
        out.append(Rk)
        quiet = quiet + 1 if np.max(np.abs(Rk)) < tail * scale else 0
    return np.stack(out), p


def toeplitz_sandwich(G: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``sum_i sum_j G_i^T R(i - j) G_j`` with R(-k) = R(k)^T, by FFT convolution.

    Parameters
    ----------
    G : ndarray
        (N, no, p) weighted sensitivities of one run.
    R : ndarray
        (L + 1, no, no) residual autocovariance at lags 0 .. L.

    Returns
    -------
    ndarray
        (p, p) the sandwich's middle term.
    """
    n, no, p = G.shape
    L = R.shape[0] - 1
    B = np.zeros((p, p))
    for a in range(no):
        for b in range(no):
            # h[m] = E[r_{i,a} r_{i-m,b}] for m = -L..L
            h = np.concatenate([R[:0:-1, b, a], R[:, a, b]])
            if not np.any(h):
                continue
            Y = fftconvolve(h[:, None], G[:, b, :], mode="full", axes=0)[L:L + n]
            B += G[:, a, :].T @ Y
    return B


def cramer_rao(
    sens: Sequence[np.ndarray],
    resid: Sequence[np.ndarray],
    weight: np.ndarray,
    max_lag: int | None = None,
    prior_information: np.ndarray | None = None,
    method: str = "ar",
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
    method : {"ar", "bartlett"}
        How the residuals' autocovariance is estimated (module docstring). With
        ``"ar"``, ``max_lag`` caps the continued autocovariance.

    Returns
    -------
    CramerRao
    """
    if method not in ("ar", "bartlett"):
        raise ValueError("method must be 'ar' or 'bartlett'")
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
        if method == "ar":
            R, _ = ar_autocovariance(r, cap=max_lag)
        else:
            L = choose_max_lag(r) if max_lag is None else int(min(max_lag, S.shape[0] - 1))
            R = autocorrelation(r, L) * (1.0 - np.arange(L + 1) / (L + 1.0))[:, None, None]
        lags.append(R.shape[0] - 1)
        B += toeplitz_sandwich(G, R)
    Minv = information_inverse(M)
    cov = Minv @ B @ Minv
    return CramerRao(cov=0.5 * (cov + cov.T), cov_white=Minv, max_lag=tuple(lags))


def information_inverse(M: np.ndarray) -> np.ndarray:
    """Inverse of an information matrix, symmetrised; pseudo-inverse when it is singular."""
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
