"""State reconstruction from the measured phi and gamma, as the paper did (Section VI).

Only phi and gamma are measured. The paper reconstructs the rest of the state with the
linearised aerodynamic model, Eqs. 16:

* the rates phi_d, gamma_d by differentiating the measured attitude (here a first-order
  filtered derivative ``s / (tau_f s + 1)``: the filter keeps potentiometer noise out of
  the blowing command; its discrete gain is chosen so that a ramp's rate is exact),
* lambda1, lambda2 by running the lags ``tau_phi lambda1' + lambda1 = C_phi phi +
  C_gamma gamma`` and ``tau_gamma lambda2' + lambda2 = D_phi phi + D_gamma gamma`` on the
  measured attitude,
* zeta1, zeta2 by running ``tau_l zeta1' + zeta1 = C_B dC_mu`` and
  ``tau_n zeta2' + zeta2 = D_B dC_mu`` on the blowing increment actually commanded.

Everything is discretised exactly for inputs held over the controller's sample period
(zero-order hold), so the estimator is one discrete linear system

    s[k+1] = F s[k] + Gy y[k] + Gu u[k],     x_hat[k] = H s[k] + Dy y[k]

with ``y = (phi - phi_E, gamma - gamma_E)`` and ``u = dC_mu`` as applied. ``x_hat[k]``
does not depend on ``u[k]``, so ``u[k] = -K x_hat[k]`` has no algebraic loop.
Estimator state ``s = [f_phi, f_gamma, lambda1, lambda2, zeta1, zeta2]`` (filter states
of the derivatives, then the lags).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ftbsysid.model import LinearBlowing, ModelParams


@dataclass(frozen=True, eq=False)
class EstimatorMatrices:
    """The discrete estimator (see the module docstring).

    Attributes
    ----------
    F : ndarray
        (6, 6).
    Gy : ndarray
        (6, 2).
    Gu : ndarray
        (6,).
    H : ndarray
        (8, 6).
    Dy : ndarray
        (8, 2).
    dt : float
        Sample period [s].
    """

    F: np.ndarray
    Gy: np.ndarray
    Gu: np.ndarray
    H: np.ndarray
    Dy: np.ndarray
    dt: float

    def initial(self, y0: Any, u0: float = 0.0) -> np.ndarray:
        """Estimator state at rest at the measured attitude ``y0`` under ``u0`` held.

        The model held still before release: zero rates, the lags steady.
        """
        y0 = np.asarray(y0, float).reshape(2)
        # steady state of s = F s + Gy y + Gu u
        return np.linalg.solve(np.eye(6) - self.F, self.Gy @ y0 + self.Gu * u0)

    def run(self, y: Any, u: Any, s0: Any | None = None) -> np.ndarray:
        """Estimates (N, 8) from measured deviations ``y`` (N, 2) and applied ``u`` (N,)."""
        y = np.asarray(y, float)
        u = np.asarray(u, float).reshape(-1)
        s = self.initial(y[0], 0.0) if s0 is None else np.asarray(s0, float).copy()
        out = np.empty((y.shape[0], 8))
        for k in range(y.shape[0]):
            out[k] = self.H @ s + self.Dy @ y[k]
            s = self.F @ s + self.Gy @ y[k] + self.Gu * u[k]
        return out


class PaperEstimator:
    """The paper's reconstruction of the state from phi and gamma.

    Parameters
    ----------
    rate_hz : float
        Controller sample rate [Hz].
    tau_f : float
        Time constant of the filtered derivative [s] (default two sample periods at
        200 Hz; 0 gives the plain backward difference).
    """

    def __init__(self, rate_hz: float = 200.0, tau_f: float = 0.01) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be > 0")
        if not tau_f >= 0:
            raise ValueError("tau_f must be >= 0")
        self.rate_hz = float(rate_hz)
        self.tau_f = float(tau_f)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "paper", "rate_hz": self.rate_hz, "tau_f": self.tau_f}

    def fit(self, params: ModelParams, blowing: LinearBlowing) -> EstimatorMatrices:
        """Discrete estimator for the model's lags and gains.

        Parameters
        ----------
        params : ModelParams
            tau_phi, tau_gamma, tau_l, tau_n [s].
        blowing : LinearBlowing
            C_phi, C_gamma, D_phi, D_gamma [N m/rad], C_B, D_B [N m].
        """
        dt = 1.0 / self.rate_hz
        F = np.zeros((6, 6))
        Gy = np.zeros((6, 2))
        Gu = np.zeros(6)
        H = np.zeros((8, 6))
        Dy = np.zeros((8, 2))
        # filtered derivative: f' = (y - f)/tau_f, rate = (y - f)/tau_f, discretised with
        # the gain (1 - a)/dt instead of 1/tau_f so that a ramp's rate comes out unbiased
        # (tau_f = 0: a = 0, the backward difference)
        a = math.exp(-dt / self.tau_f) if self.tau_f > 0 else 0.0
        g = (1.0 - a) / dt
        for i in range(2):
            F[i, i] = a
            Gy[i, i] = 1.0 - a
            H[i, i] = -g
            Dy[i, i] = g
            Dy[2 + i, i] = 1.0
        b = blowing
        e1 = math.exp(-dt / params.tau_phi)
        e2 = math.exp(-dt / params.tau_gamma)
        F[2, 2], Gy[2] = e1, (1.0 - e1) * np.array([b.C_phi, b.C_gamma])
        F[3, 3], Gy[3] = e2, (1.0 - e2) * np.array([b.D_phi, b.D_gamma])
        el = math.exp(-dt / params.tau_l)
        en = math.exp(-dt / params.tau_n)
        F[4, 4], Gu[4] = el, (1.0 - el) * b.C_B
        F[5, 5], Gu[5] = en, (1.0 - en) * b.D_B
        for i in range(4):
            H[4 + i, 2 + i] = 1.0
        return EstimatorMatrices(F=F, Gy=Gy, Gu=Gu, H=H, Dy=Dy, dt=dt)
