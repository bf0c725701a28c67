"""Filters on a uniform grid: Savitzky-Golay derivatives (tolerant of masked samples),
the boxcar before resampling, interpolation and the zero-order hold."""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

SG_D1_WINDOW_S = 0.051
SG_D1_ORDER = 3
SG_D2_WINDOW_S = 0.101
SG_D2_ORDER = 4


def _odd_window(seconds: float, dt: float, n: int, order: int) -> int:
    w = int(round(seconds / dt)) | 1
    w = max(w, order + 2 | 1)
    if w > n:
        w = n if n % 2 else n - 1
    return w


def smooth_derivative(x: np.ndarray, dt: float, deriv: int) -> np.ndarray:
    """Savitzky-Golay derivative on a uniform grid (windows in the module docstring).

    Parameters
    ----------
    x : numpy.ndarray
        (N,) signal.
    dt : float
        Sample period [s].
    deriv : int
        1 or 2.
    """
    win_s, order = (SG_D1_WINDOW_S, SG_D1_ORDER) if deriv == 1 else (SG_D2_WINDOW_S, SG_D2_ORDER)
    w = _odd_window(win_s, dt, x.size, order)
    if w <= order:
        return np.gradient(x, dt) if deriv == 1 else np.gradient(np.gradient(x, dt), dt)
    return savgol_filter(x, w, order, deriv=deriv, delta=dt, mode="interp")


def _boxcar(t: np.ndarray, y: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of n consecutive samples (and of their times), sliding by one.

    A plain sum of shifted slices (n is 1 to 4): exact whatever the slice of a long run it
    is applied to, and a NaN (masked sample) only spoils the windows that hold it."""
    if n <= 1:
        return t, y
    m = t.size - n + 1
    if m <= 0:
        return t[:0], y[:0]
    return (sum(t[i:i + m] for i in range(n)) / n, sum(y[i:i + m] for i in range(n)) / n)


def _interp(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    if fp.ndim == 1:
        return np.interp(x, xp, fp)
    return np.column_stack([np.interp(x, xp, fp[:, j]) for j in range(fp.shape[1])])


def _hold(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, xp.size - 1)
    return fp[i]


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    if r <= 0 or not mask.any():
        return mask
    return np.convolve(mask.astype(np.int32), np.ones(2 * r + 1, np.int32), "same") > 0


def _sg(x: np.ndarray, dt: float, w: int, order: int, deriv: int, seeds: np.ndarray) -> np.ndarray:
    """Savitzky-Golay derivative that tolerates masked samples: NaNs are bridged for the
    filter, and every output within half a window of a NaN or of a gap (``seeds``) is
    NaN, since it would depend on what was not measured."""
    nan = ~np.isfinite(x)
    if nan.all():
        return np.full(x.size, np.nan)
    if nan.any():
        i = np.arange(x.size)
        x = x.copy()
        x[nan] = np.interp(i[nan], i[~nan], x[~nan])
    if w <= order or x.size < w:
        out = np.gradient(x, dt) if deriv == 1 else np.gradient(np.gradient(x, dt), dt)
    else:
        out = savgol_filter(x, w, order, deriv=deriv, delta=dt, mode="interp")
    bad = _dilate(nan | seeds, w // 2)
    if bad.any():
        out[bad] = np.nan
    return out

