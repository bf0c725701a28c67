"""The first-order lag of the blowing, exact for a piecewise-linear input on a uniform grid."""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter


def first_order_lag(u: np.ndarray, h: float, tau: float) -> np.ndarray:
    """Exact response of ``tau y' + y = u`` to ``u`` piecewise linear on a uniform grid.

    ``y`` starts in the steady state of ``u[0]``. Over one step ``h`` with
    ``a = exp(-h / tau)``: ``y1 = a y0 + (1 - a) u0 + (1 - tau (1 - a) / h) (u1 - u0)``.

    Parameters
    ----------
    u : ndarray
        Input on the grid (any trailing shape is not supported: 1-D).
    h : float
        Sample interval [s].
    tau : float
        Time constant [s] (> 0).
    """
    tau = max(float(tau), 1e-9)
    x = h / tau
    a = math.exp(-x)
    oma = -math.expm1(-x)  # 1 - a, accurate for small x
    b0 = 1.0 - oma / x
    b1 = oma - b0
    zi = np.array([(b1 + a) * u[0]])
    y, _ = lfilter([b0, b1], [1.0, -a], u, zi=zi)
    return y


def delayed_lag(u: np.ndarray, h: float, tau: float, delay: float,
                y: np.ndarray | None = None) -> np.ndarray:
    """Exact samples of ``y(t - delay)``, ``y`` the lag of the piecewise-linear ``u``.

    The system is time invariant, so delaying the input delays the output. Between
    samples the output is known exactly: over ``s`` of a ramp from ``u0`` with slope
    ``c``, ``y(s) = a y0 + (1 - a) u0 + c (s - tau (1 - a))`` with ``a = exp(-s / tau)``.
    The result is smooth in ``delay`` (no kinks at whole samples). Before the start the
    lag is in the steady state of ``u[0]``; after the end ``u`` is held. ``delay`` may be
    negative (an advance).

    Parameters
    ----------
    y : ndarray, optional
        ``first_order_lag(u, h, tau)`` if already computed.
    """
    if y is None:
        y = first_order_lag(u, h, tau)
    if delay == 0.0:
        return y
    n = u.size
    tau = max(float(tau), 1e-9)
    a1 = math.exp(-h / tau)
    up = np.append(u, u[-1])
    yp = np.append(y, a1 * y[-1] + (1.0 - a1) * u[-1])
    pos = np.arange(n) - delay / h
    j = np.clip(np.floor(pos).astype(np.int64), 0, n - 1)
    s = np.maximum(pos - j, 0.0) * h  # beyond the end u0 == u1: exact for any s
    s = np.where(pos < 0, 0.0, s)
    a = np.exp(-s / tau)
    u0, u1 = up[j], up[j + 1]
    return a * yp[j] + (1.0 - a) * u0 + (u1 - u0) / h * (s - tau * (1.0 - a))
