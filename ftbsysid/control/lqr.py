"""LQR design on the linearised model (paper Eqs. 17 to 22) and its stability margins.

The paper weights phi_d, gamma_d, phi, gamma and dC_mu (Section VI); the lags lambda and
zeta carry no weight. The gain comes from the continuous algebraic Riccati equation
(``scipy.linalg.solve_continuous_are``), ``u = -K x``.

Margins are those of the loop broken at the input, ``L(s) = K (sI - A)^-1 B`` with full
state feedback: the gain margin as the interval of scalar factors k for which ``A - k B K``
stays stable, the phase margin at the crossover |L(jw)| = 1, and the delay margin
``PM / w_c``. An LQR loop has in theory a gain margin of [1/2, inf) and a phase margin of
at least 60 deg; with the estimator and the sampling of the real loop they shrink (see
:mod:`ftbsysid.control.closed_loop`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from scipy.linalg import solve_continuous_are

from ftbsysid._util import jsonable
from ftbsysid.model.linearise import LIN_STATE_NAMES

#: The paper's gain (Eq. 22, model.md), state order LIN_STATE_NAMES, u = -K x.
PAPER_K = np.array([0.00102, 0.03198, 0.00271, 0.25156, -0.29918, 0.11332, -0.29918, 0.11332])

WEIGHT_NAMES: tuple[str, ...] = ("phi_d", "gamma_d", "phi", "gamma", "dC_mu")


class BadWeights(ValueError):
    """LQR weights that are unknown, negative or not numbers."""


@dataclass(frozen=True)
class LQRWeights:
    """Diagonal LQR weights (Bryson-style: 1 / acceptable value squared).

    Attributes
    ----------
    phi_d, gamma_d : float
        On the rates [1/(rad/s)^2].
    phi, gamma : float
        On the attitude deviations [1/rad^2].
    dC_mu : float
        On the blowing increment [-], > 0.

    The defaults are this toolkit's choice, not the paper's (it does not print its
    weights): rates of about 1 rad/s, phi of 20 deg and gamma of 5 deg against a
    dC_mu of 0.02. On the paper's model this gives gains of the paper's size (the gamma
    gain 0.26 against its 0.25) and a closed loop of the paper's speed (slowest pair at
    about -2.2 +- 8.1j 1/s), with a peak C_mu of about 0.05 from the paper's release.
    """

    phi_d: float = 1.0
    gamma_d: float = 1.0
    phi: float = 1.0 / math.radians(20.0) ** 2
    gamma: float = 1.0 / math.radians(5.0) ** 2
    dC_mu: float = 1.0 / 0.02 ** 2

    def __post_init__(self) -> None:
        for n in WEIGHT_NAMES:
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise BadWeights(f"weights: {n}: expected a finite number >= 0, got {v!r}")
        if not self.dC_mu > 0:
            raise BadWeights("weights: dC_mu: must be > 0 (the Riccati equation needs R > 0)")

    @classmethod
    def parse(cls, text: str) -> "LQRWeights":
        """From ``"phi=3283,gamma=8207,dC_mu=1111"`` (names of ``WEIGHT_NAMES``)."""
        vals: dict[str, float] = {}
        for item in (s.strip() for s in text.split(",")):
            if not item:
                continue
            if "=" not in item:
                raise BadWeights(f"weights: {item!r}: expected name=value")
            k, v = (s.strip() for s in item.split("=", 1))
            if k not in WEIGHT_NAMES:
                raise BadWeights(f"weights: {k}: unknown (use {', '.join(WEIGHT_NAMES)})")
            try:
                vals[k] = float(v)
            except ValueError:
                raise BadWeights(f"weights: {k}: {v!r} is not a number") from None
        return cls(**vals)

    def Q(self) -> np.ndarray:
        """(8, 8) state weight in LIN_STATE_NAMES order (zeros on the lags)."""
        return np.diag([self.phi_d, self.gamma_d, self.phi, self.gamma, 0.0, 0.0, 0.0, 0.0])

    def to_dict(self) -> dict[str, float]:
        return {n: float(getattr(self, n)) for n in WEIGHT_NAMES}


@dataclass(frozen=True, eq=False)
class Margins:
    """Stability margins of the loop broken at the input.

    Attributes
    ----------
    gain_low, gain_high : float
        Closed loop stable for scalar gain factors in (gain_low, gain_high) around 1
        (``inf`` if no upper limit up to 1e3; NaN if unstable at k = 1) [-].
    phase_margin_deg : float
        Smallest over the crossovers |L(jw)| = 1 [deg] (inf if |L| never crosses 1).
    crossover : float
        Crossover frequency of that margin [rad/s].
    delay_margin : float
        Largest pure input delay kept stable, min of PM / w_c over the crossovers [s].
    """

    gain_low: float
    gain_high: float
    phase_margin_deg: float
    crossover: float
    delay_margin: float

    def to_dict(self) -> dict[str, Any]:
        return jsonable({"gain_low": self.gain_low, "gain_high": self.gain_high,
                         "phase_margin_deg": self.phase_margin_deg, "crossover_rad_s": self.crossover,
                         "delay_margin_s": self.delay_margin})


def _sorted_eigs(M: np.ndarray) -> np.ndarray:
    ev = np.linalg.eigvals(M)
    return ev[np.lexsort((ev.imag, -ev.real))]


def _stable(A: np.ndarray, B: np.ndarray, K: np.ndarray, k: float) -> bool:
    return bool(np.max(np.linalg.eigvals(A - k * np.outer(B, K)).real) < 0)


def _edge(A: np.ndarray, B: np.ndarray, K: np.ndarray, lo: float, hi: float) -> float:
    """Bisection (in log k) for the stability boundary between a stable and an unstable k."""
    s_lo = _stable(A, B, K, lo)
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        if _stable(A, B, K, mid) == s_lo:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


def margins(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> Margins:
    """Gain, phase and delay margins of ``u = -K x`` on ``x' = A x + B u``.

    Parameters
    ----------
    A : ndarray
        (n, n) [1/s].
    B : ndarray
        (n,).
    K : ndarray
        (n,).

    Returns
    -------
    Margins
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(-1)
    K = np.asarray(K, float).reshape(-1)
    nan = float("nan")
    if not _stable(A, B, K, 1.0):
        return Margins(nan, nan, nan, nan, nan)
    ks = np.geomspace(1e-3, 1e3, 121)
    st = np.array([_stable(A, B, K, k) for k in ks])
    i1 = int(np.searchsorted(ks, 1.0))
    lo = 0.0
    for i in range(i1 - 1, -1, -1):
        if not st[i]:
            lo = _edge(A, B, K, float(ks[i]), 1.0)
            break
    hi = math.inf
    for i in range(i1, ks.size):
        if not st[i]:
            hi = _edge(A, B, K, 1.0, float(ks[i]))
            break
    # loop transfer on a log grid, each crossing of |L| = 1 refined by bisection
    n = A.shape[0]

    def L(w: float) -> complex:
        return complex(K @ np.linalg.solve(1j * w * np.eye(n) - A, B))

    ws = np.geomspace(1e-2, 1e4, 800)
    mag = np.array([abs(L(w)) for w in ws])
    cross = np.flatnonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) <= 0)
    if cross.size == 0:
        return Margins(lo, hi, math.inf, nan, math.inf)
    best = (math.inf, nan, math.inf)
    for j in cross:
        a, b = float(ws[j]), float(ws[j + 1])
        for _ in range(50):
            m = math.sqrt(a * b)
            if (abs(L(a)) - 1.0) * (abs(L(m)) - 1.0) <= 0:
                b = m
            else:
                a = m
        wc = math.sqrt(a * b)
        # 1 + L = 0 at the margin: the distance of arg L from -180 deg
        pm = 180.0 - math.degrees(abs(float(np.angle(L(wc)))))
        dm = math.radians(pm) / wc
        if pm < best[0]:
            best = (pm, wc, min(dm, best[2]))
        else:
            best = (best[0], best[1], min(dm, best[2]))
    return Margins(lo, hi, best[0], best[1], best[2])


@dataclass(frozen=True, eq=False)
class LQRResult:
    """A state-feedback gain with its closed-loop properties.

    Attributes
    ----------
    K : ndarray
        (8,) gain, ``dC_mu = -K x``, state order LIN_STATE_NAMES [1/(state unit)].
    A, B : ndarray
        The linear model it was designed on / is evaluated on.
    P : ndarray or None
        Riccati solution (None for a given gain).
    weights : LQRWeights or None
    eig_open, eig_closed : ndarray
        Eigenvalues of A and of A - B K [1/s], decreasing real part.
    margins : Margins
    label : str
        ``"lqr"`` or ``"paper"`` (or what the caller called it).
    """

    K: np.ndarray
    A: np.ndarray
    B: np.ndarray
    P: np.ndarray | None
    weights: LQRWeights | None
    eig_open: np.ndarray
    eig_closed: np.ndarray
    margins: Margins
    label: str = "lqr"

    @property
    def stable(self) -> bool:
        return bool(self.eig_closed.real.max() < 0)

    def to_dict(self) -> dict[str, Any]:
        def ev(e: np.ndarray) -> list[list[float]]:
            return [[float(x.real), float(x.imag)] for x in e]

        return {
            "label": self.label,
            "state": list(LIN_STATE_NAMES),
            "K": self.K.tolist(),
            "weights": None if self.weights is None else self.weights.to_dict(),
            "eigenvalues_open": ev(self.eig_open),
            "eigenvalues_closed": ev(self.eig_closed),
            "stable": self.stable,
            "margins": self.margins.to_dict(),
        }


def gain_result(A: np.ndarray, B: np.ndarray, K: Any, label: str = "given",
                P: np.ndarray | None = None, weights: LQRWeights | None = None) -> LQRResult:
    """Closed-loop eigenvalues and margins of a given gain ``K`` on (A, B)."""
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(-1)
    K = np.asarray(K, float).reshape(-1)
    if K.shape != B.shape:
        raise ValueError(f"K has {K.size} entries, the state {B.size}")
    return LQRResult(K=K, A=A, B=B, P=P, weights=weights, eig_open=_sorted_eigs(A),
                     eig_closed=_sorted_eigs(A - np.outer(B, K)), margins=margins(A, B, K), label=label)


class LQR:
    """Continuous-time LQR on the linearised model.

    Parameters
    ----------
    weights : LQRWeights or mapping, optional
        Default :class:`LQRWeights`.
    """

    def __init__(self, weights: LQRWeights | Mapping[str, float] | None = None) -> None:
        if weights is None:
            weights = LQRWeights()
        elif not isinstance(weights, LQRWeights):
            unknown = set(weights) - set(WEIGHT_NAMES)
            if unknown:
                raise BadWeights(f"weights: {', '.join(sorted(unknown))}: unknown")
            weights = LQRWeights(**{k: float(v) for k, v in weights.items()})
        self.weights = weights

    def fit(self, A: np.ndarray, B: np.ndarray) -> LQRResult:
        """Solve the Riccati equation for (A, B).

        Parameters
        ----------
        A : ndarray
            (8, 8) [1/s], LIN_STATE_NAMES order.
        B : ndarray
            (8,) input column for dC_mu.

        Returns
        -------
        LQRResult

        Raises
        ------
        numpy.linalg.LinAlgError
            When the pair is not stabilisable (no stabilising solution).
        """
        A = np.asarray(A, float)
        b = np.asarray(B, float).reshape(-1, 1)
        r = self.weights.dC_mu
        P = solve_continuous_are(A, b, self.weights.Q(), np.array([[r]]))
        K = (b.T @ P).reshape(-1) / r
        return gain_result(A, b.reshape(-1), K, label="lqr", P=P, weights=self.weights)
