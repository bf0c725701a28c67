"""A small Gaussian-process regression (universal kriging) in numpy/scipy.

Model: ``y_i = h(x_i)^T beta + f(x_i) + e_i`` with ``h = [1, x_1, ..., x_d]`` (explicit linear
mean, beta with a flat prior, i.e. marginalised), ``f ~ GP(0, s2 k(x, x'))`` with an
anisotropic Matern-5/2 kernel of length scales ``l_j``, and independent noise
``e_i ~ N(0, noise_i + nugget)``: the given per-point variance (the hold's standard error
squared) plus a fitted nugget. Hyperparameters ``(log l_j, log s2, log nugget)`` maximise
the restricted (REML) marginal likelihood, which is the marginal likelihood of universal
kriging with beta integrated out (Rasmussen & Williams, 2006, Sec. 2.7).

The posterior (mean, covariance, and the linear weights ``W`` with ``mean = W y``) is
evaluated at any points; the covariance includes the uncertainty of beta. Inputs are
scaled internally (by the data span per dimension) and outputs by the data scale.

``d = 0`` (no input dimension) is allowed: a weighted mean with nugget.

Kernel ``"cross"`` (two inputs, data on two crossing lines, e.g. a phi sweep at gamma = 0
and a gamma sweep at phi = 0): ``s2 (k_1 + k_2) + s2_cross t(x) t(x') k_12`` with ``k_j``
one-dimensional Matern kernels (an additive surface, which the two lines pin) and an
interaction that vanishes on both lines, ``t(x) = prod_j tanh((x_j - axes_j) / width_j)``,
so the lines do not inform it and its uncertainty grows away from them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.linalg.lapack import dtrtrs
from scipy.optimize import minimize

_SQRT5 = math.sqrt(5.0)
_JITTER = 1e-10


def matern52(X1: np.ndarray, X2: np.ndarray, ls: np.ndarray, s2: float) -> np.ndarray:
    """Anisotropic Matern-5/2 covariance ``s2 (1 + sqrt5 r + 5 r^2 / 3) exp(-sqrt5 r)``."""
    if X1.shape[1] == 0:
        return np.zeros((X1.shape[0], X2.shape[0]))
    a = X1 / ls
    b = X2 / ls
    d2 = np.maximum((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T, 0.0)
    r = np.sqrt(d2)
    return s2 * (1.0 + _SQRT5 * r + (5.0 / 3.0) * d2) * np.exp(-_SQRT5 * r)


@dataclass(frozen=True)
class Hyper:
    """Hyperparameters in the *physical* units of x and y.

    Attributes
    ----------
    ls : tuple of float
        Length scale per input dimension [x units].
    s2 : float
        Signal variance of the GP part [y units^2].
    nugget : float
        Extra noise variance added to every point [y units^2].
    """

    ls: tuple[float, ...]
    s2: float
    nugget: float
    kind: str = "matern"
    s2_cross: float = 0.0
    axes: tuple[float, ...] = ()
    width: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, object]:
        d: dict[str, object] = {"length_scales": [float(v) for v in self.ls], "signal_var": float(self.s2),
                                "nugget": float(self.nugget)}
        if self.kind != "matern":
            d.update(kind=self.kind, cross_var=float(self.s2_cross), axes=[float(v) for v in self.axes],
                     cross_width=[float(v) for v in self.width])
        return d

    def scaled(self, center: np.ndarray, span: np.ndarray, ys: float) -> "Hyper":
        """The same hyperparameters for inputs ``(x - center) / span`` and outputs / ``ys``."""
        return Hyper(tuple(np.asarray(self.ls) / span) if self.ls else (), self.s2 / ys**2, self.nugget / ys**2, self.kind,
                     self.s2_cross / ys**2, tuple((np.asarray(self.axes) - center) / span) if self.axes else (),
                     tuple(np.asarray(self.width) / span) if self.width else ())


def cross_factor(X: np.ndarray, axes: Sequence[float], width: Sequence[float]) -> np.ndarray:
    """``prod_j tanh((x_j - axes_j) / width_j)``: zero on each line x_j = axes_j [-]."""
    return np.prod(np.tanh((X - np.asarray(axes, float)) / np.asarray(width, float)), axis=1)


def kernel(X1: np.ndarray, X2: np.ndarray, hyper: Hyper) -> np.ndarray:
    """The prior covariance of ``hyper``'s kind between the rows of X1 and X2."""
    ls = np.asarray(hyper.ls, float)
    if hyper.kind != "cross":
        return matern52(X1, X2, ls, hyper.s2)
    K = sum(matern52(X1[:, j:j + 1], X2[:, j:j + 1], ls[j:j + 1], hyper.s2) for j in range(X1.shape[1]))
    t1 = cross_factor(X1, hyper.axes, hyper.width)
    t2 = cross_factor(X2, hyper.axes, hyper.width)
    return K + hyper.s2_cross * np.outer(t1, t2) * matern52(X1, X2, ls, 1.0)


def prior_variance(X: np.ndarray, hyper: Hyper) -> np.ndarray:
    """Diagonal of :func:`kernel` at the rows of X."""
    if X.shape[1] == 0:
        return np.zeros(X.shape[0])
    if hyper.kind != "cross":
        return np.full(X.shape[0], hyper.s2)
    return X.shape[1] * hyper.s2 + hyper.s2_cross * cross_factor(X, hyper.axes, hyper.width) ** 2


@dataclass(frozen=True, eq=False)
class GP:
    """A conditioned universal-kriging GP (build with :func:`fit_gp`)."""

    X: np.ndarray          # (n, d) physical inputs
    y: np.ndarray          # (n,)
    noise: np.ndarray      # (n,) given variances (without the nugget)
    hyper: Hyper
    center: np.ndarray     # (d,) centre of the inputs (for the basis)
    span: np.ndarray       # (d,) scale of the inputs (for the basis)
    neg_log_lik: float = float("nan")
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def d(self) -> int:
        return self.X.shape[1]

    # -- pieces --------------------------------------------------------------------
    def basis(self, X: np.ndarray) -> np.ndarray:
        Z = (np.asarray(X, float) - self.center) / self.span
        return np.hstack([np.ones((Z.shape[0], 1)), Z])

    def kern(self, X1: np.ndarray, X2: np.ndarray) -> np.ndarray:
        return kernel(np.asarray(X1, float), np.asarray(X2, float), self.hyper)

    def _fact(self) -> dict:
        c = self._cache
        if "L" not in c:
            n = self.X.shape[0]
            K = self.kern(self.X, self.X) + np.diag(self.noise + self.hyper.nugget)
            K[np.diag_indices(n)] += _JITTER * max(float(np.mean(np.diag(K))), 1e-300)
            L = np.linalg.cholesky(K)
            H = self.basis(self.X)
            KiH = cho_solve((L, True), H)
            A = H.T @ KiH
            Ac = cho_factor(A, lower=True)
            Kiy = cho_solve((L, True), self.y)
            beta = cho_solve(Ac, H.T @ Kiy)
            alpha = cho_solve((L, True), self.y - H @ beta)
            c.update(L=L, H=H, KiH=KiH, Ac=Ac, beta=beta, alpha=alpha)
        return c

    @property
    def beta(self) -> np.ndarray:
        return self._fact()["beta"]

    # -- posterior ------------------------------------------------------------------
    def _cross(self, Xs: np.ndarray) -> tuple[np.ndarray, ...]:
        f = self._fact()
        Xs = _as2d(Xs, self.d)
        Ks = self.kern(self.X, Xs)                      # (n, m)
        Hs = self.basis(Xs)                             # (m, p)
        V = cho_solve((f["L"], True), Ks)               # K^-1 Ks (n, m)
        R = Hs - V.T @ f["H"]                           # (m, p)
        return Xs, Ks, Hs, V, R

    def mean(self, Xs: np.ndarray) -> np.ndarray:
        f = self._fact()
        Xs = _as2d(Xs, self.d)
        return self.basis(Xs) @ f["beta"] + self.kern(Xs, self.X) @ f["alpha"]

    def predict(self, Xs: np.ndarray, full_cov: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance (or covariance) of ``h^T beta + f`` at ``Xs``."""
        f = self._fact()
        Xs, Ks, Hs, V, R = self._cross(Xs)
        mu = Hs @ f["beta"] + Ks.T @ f["alpha"]
        RA = cho_solve(f["Ac"], R.T).T                 # R A^-1 (m, p)
        if full_cov:
            cov = self.kern(Xs, Xs) - Ks.T @ V + RA @ R.T
            cov = 0.5 * (cov + cov.T)
            return mu, cov
        var = prior_variance(Xs, self.hyper) - np.einsum("nm,nm->m", Ks, V) + np.einsum("mp,mp->m", RA, R)
        return mu, np.maximum(var, 0.0)

    def joint_cov(self, X1: np.ndarray, X2: np.ndarray) -> np.ndarray:
        """Posterior cross-covariance between the latent values at X1 and at X2."""
        f = self._fact()
        X1, K1, H1, V1, R1 = self._cross(X1)
        X2, K2, H2, V2, R2 = self._cross(X2)
        RA1 = cho_solve(f["Ac"], R1.T).T
        return self.kern(X1, X2) - K1.T @ V2 + RA1 @ R2.T

    def weights(self, Xs: np.ndarray) -> np.ndarray:
        """Linear weights W (m, n) of the posterior mean: ``mean(Xs) = W @ y``."""
        f = self._fact()
        Xs, Ks, Hs, V, R = self._cross(Xs)
        # mean = Hs beta + Ks^T K^-1 (y - H beta), beta = A^-1 H^T K^-1 y
        #      = [V^T + R A^-1 H^T K^-1] y
        RA = cho_solve(f["Ac"], R.T).T
        return V.T + RA @ f["KiH"].T

    def residuals(self) -> np.ndarray:
        """(y - mean(X)) / sqrt(noise + nugget): normalised residuals at the data."""
        return (self.y - self.mean(self.X)) / np.sqrt(self.noise + self.hyper.nugget)


def _as2d(Xs: np.ndarray, d: int) -> np.ndarray:
    a = np.asarray(Xs, float)
    if a.ndim == 2 and a.shape[1] == d:
        return a
    if d == 0:
        raise ValueError("inputs of a 0-dimensional GP must have shape (m, 0)")
    return a.reshape(-1, d)


def _reml(theta: np.ndarray, Z: np.ndarray, y: np.ndarray, noise: np.ndarray,
          H: np.ndarray, d: int, shape: Hyper | None = None) -> float:
    """Negative restricted log marginal likelihood (scaled units; ``shape`` gives the
    kernel kind and its fixed parts)."""
    ls = np.exp(theta[:d])
    s2 = math.exp(theta[d]) if d > 0 else 0.0
    nug = math.exp(theta[-1])
    n, p = H.shape
    if shape is not None and shape.kind != "matern":
        Kf = kernel(Z, Z, Hyper(tuple(ls), s2, nug, shape.kind, shape.s2_cross, shape.axes, shape.width))
    else:
        Kf = matern52(Z, Z, ls, s2)
    K = Kf + np.diag(noise + nug)
    K[np.diag_indices(n)] += _JITTER * max(float(np.mean(np.diag(K))), 1e-300)
    try:
        L = np.linalg.cholesky(K)
    except np.linalg.LinAlgError:
        return 1e25
    LiH = dtrtrs(L, H, lower=1)[0]
    Liy = dtrtrs(L, y, lower=1)[0]
    A = LiH.T @ LiH
    try:
        La = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        return 1e25
    b = dtrtrs(La, LiH.T @ Liy, lower=1)[0]
    quad = float(Liy @ Liy - b @ b)
    logdet = 2.0 * np.log(np.diag(L)).sum() + 2.0 * np.log(np.diag(La)).sum()
    val = 0.5 * quad + 0.5 * logdet + 0.5 * (n - p) * math.log(2 * math.pi)
    return val if math.isfinite(val) else 1e25


def _scales(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    center = X.mean(0) if X.shape[0] else np.zeros(X.shape[1])
    span = np.ptp(X, axis=0) if X.shape[0] else np.ones(X.shape[1])
    span = np.where(span > 0, span, 1.0)
    ym = float(np.mean(y))
    ys = float(np.std(y))
    if not ys > 0:
        ys = max(float(np.sqrt(np.mean(y * y))), 1e-12)
    return center, span, ym, ys


def fit_gp(X: np.ndarray, y: np.ndarray, noise: np.ndarray, *,
           ls_bounds: Sequence[tuple[float, float]] | None = None,
           fixed: Hyper | None = None, shape: Hyper | None = None) -> GP:
    """Fit the hyperparameters by REML (several starts, L-BFGS-B) and condition.

    Parameters
    ----------
    X : ndarray
        (n, d) inputs [x units].
    y : ndarray
        (n,) outputs [y units].
    noise : ndarray
        (n,) given noise variances [y units^2] (the nugget is added to them).
    ls_bounds : sequence of (float, float), optional
        Per dimension (lo, hi) of the length scales [x units]; default
        (span / 50, 20 span).
    fixed : Hyper, optional
        Use these hyperparameters instead of fitting.
    shape : Hyper, optional
        The kernel kind and its parts that are not fitted (``s2_cross``, ``axes``,
        ``width``, physical units); its length scales, ``s2`` and nugget are ignored.

    Returns
    -------
    GP
    """
    X = np.asarray(X, float).reshape(len(y), -1)
    y = np.asarray(y, float)
    noise = np.asarray(noise, float)
    d = X.shape[1]
    center, span, ym, ys = _scales(X, y)
    if fixed is not None:
        return GP(X, y, noise, fixed, center, span)
    Z = (X - center) / span
    yz = (y - ym) / ys
    nz = noise / ys**2
    H = np.hstack([np.ones((len(y), 1)), Z])
    if ls_bounds is None:
        lb = [(1 / 50.0, 20.0)] * d
    else:
        lb = [(lo / s, hi / s) for (lo, hi), s in zip(ls_bounds, span)]
    bounds = [(math.log(lo), math.log(hi)) for lo, hi in lb]
    if d > 0:
        bounds.append((math.log(1e-6), math.log(1e2)))
    nmin = max(1e-10, 1e-4 * float(np.median(nz))) if nz.size else 1e-10
    bounds.append((math.log(nmin), math.log(1.0)))
    starts = []
    for l0, s0 in ((0.08, 0.1), (0.25, 0.1), (0.8, 1.0)):
        th = [min(max(math.log(l0), b[0]), b[1]) for b in bounds[:d]]
        if d > 0:
            th.append(math.log(s0))
        th.append(max(math.log(max(1e-3 * float(np.median(nz) if nz.size else 1e-6), nmin)),
                      bounds[-1][0]))
        starts.append(np.array(th))
        if d == 0:  # without length scales the starts coincide
            break
    sshape = shape.scaled(center, span, ys) if shape is not None else None
    best = None
    for th0 in starts:
        try:
            r = minimize(_reml, th0, args=(Z, yz, nz, H, d, sshape), method="L-BFGS-B", bounds=bounds,
                         options={"maxiter": 200})
        except (ValueError, np.linalg.LinAlgError):
            continue
        if best is None or r.fun < best.fun:
            best = r
    th = best.x if best is not None else starts[0]
    hyper = Hyper(ls=tuple(float(v) for v in np.exp(th[:d]) * span),
                  s2=float(math.exp(th[d]) * ys**2) if d > 0 else 0.0,
                  nugget=float(math.exp(th[-1]) * ys**2))
    if shape is not None and shape.kind != "matern":
        hyper = replace(hyper, kind=shape.kind, s2_cross=shape.s2_cross, axes=shape.axes, width=shape.width)
    nll = float(best.fun) if best is not None else float("nan")
    return GP(X, y, noise, hyper, center, span, neg_log_lik=nll)


def modes_from_cov(cov: np.ndarray, frac: float = 0.99, max_modes: int = 15,
                   rel_floor: float = 1e-12, normalise: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Eigen-modes of a covariance: ``V`` (N, k) with ``V V^T ~ cov``, and their variances.

    With ``normalise`` the modes are those of the correlation matrix, scaled back by the
    standard deviations: every point then keeps about the same share of its variance
    (the plain eigenvectors of a posterior covariance favour the large variances of the
    extrapolated edges and drop the small ones between the data). Keeps the leading
    modes up to ``frac`` of the trace (of the correlation matrix), at most ``max_modes``.
    The returned variances are the squared norms of the columns of V.
    """
    cov = 0.5 * (cov + cov.T)
    n = cov.shape[0]
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    if normalise:
        ok = sd > 0
        s = np.where(ok, sd, 1.0)
        C = cov / np.outer(s, s)
        C[~ok, :] = 0.0
        C[:, ~ok] = 0.0
    else:
        s = np.ones(n)
        C = cov
    tot = float(np.trace(C))
    if tot <= 0:
        return np.zeros((n, 0)), np.zeros(0)
    kmax = min(n, max(2 * max_modes, 10))
    if n > 200 and 3 * kmax < n:  # Lanczos pays only for a few of many modes
        from scipy.sparse.linalg import eigsh

        lam, U = eigsh(C, k=kmax, which="LA")
    else:
        lam, U = np.linalg.eigh(C)
    o = np.argsort(lam)[::-1]
    lam = np.maximum(lam[o], 0.0)
    U = U[:, o]
    c = np.cumsum(lam) / tot
    k = int(np.searchsorted(c, frac) + 1)
    k = max(1, min(k, max_modes, int(np.sum(lam > rel_floor * lam[0]))))
    V = (U[:, :k] * np.sqrt(lam[:k])) * s[:, None]
    return V, (V**2).sum(0)
