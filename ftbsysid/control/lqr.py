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

from ftbsysid.util import jsonable
from ftbsysid.model.closed_loop import PAPER_K, WEIGHT_NAMES, BadWeights, LQRWeights, lqr_gain
from ftbsysid.model.linearise import LIN_STATE_NAMES

from .result import ControlResult, fmt

__all__ = ["LQR", "PAPER_K", "WEIGHT_NAMES", "BadWeights", "LQRResult", "LQRWeights", "Margins", "gain_result",
           "margins"]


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
        """The margins by name with their units (``crossover_rad_s``, ``delay_margin_s``), JSON-safe."""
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
class LQRResult(ControlResult):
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
        """Every eigenvalue of A - B K in the left half plane."""
        return bool(self.eig_closed.real.max() < 0)

    @property
    def title(self) -> str:
        return f"{self.label} gain on the linear model"

    def rows(self) -> list[tuple[str, str]]:
        m = self.margins
        return [*((f"K {n}", fmt(k, 5)) for n, k in zip(LIN_STATE_NAMES, self.K)),
                ("closed loop stable", "yes" if self.stable else "no"),
                ("slowest closed-loop eigenvalue [1/s]", fmt(complex(self.eig_closed[0]))),
                ("gain margin [-]", f"{fmt(m.gain_low, 3)} .. {fmt(m.gain_high, 3)}"),
                ("phase margin [deg]", fmt(m.phase_margin_deg, 3)), ("crossover [rad/s]", fmt(m.crossover, 3)),
                ("delay margin [s]", fmt(m.delay_margin, 3))]

    def to_dict(self) -> dict[str, Any]:
        """Gain, weights, open and closed-loop eigenvalues ([re, im] [1/s]) and margins."""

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

    Attributes
    ----------
    result_ : LQRResult
        The last design, set by :meth:`fit`.
    """

    def __init__(self, weights: LQRWeights | Mapping[str, float] | None = None) -> None:
        self.weights = LQRWeights.coerce(weights)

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
        K, P = lqr_gain(A, B, self.weights)
        self.result_ = gain_result(A, B, K, label="lqr", P=P, weights=self.weights)
        return self.result_
