"""The rig's sensor chain: clocks, sync line, balance, potentiometers, accelerometers.

Pure functions of the physical signals and a random generator; the campaign module
strings them together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G0 = 9.80665


@dataclass(frozen=True)
class Clock:
    """A computer clock against the acquisition clock: ``t_acq = offset + (1 + drift) t``.

    Attributes
    ----------
    offset : float
        [s]
    drift_ppm : float
        [ppm]
    rate : float
        Sample rate on the computer's own clock [Hz].
    """

    offset: float
    drift_ppm: float
    rate: float

    def to_acq(self, t: np.ndarray) -> np.ndarray:
        """This computer's times ``t`` [s] on the acquisition clock [s]."""
        return self.offset + (1.0 + 1e-6 * self.drift_ppm) * t

    def from_acq(self, t_acq: np.ndarray | float) -> np.ndarray:
        """Acquisition-clock times [s] on this computer's clock [s] (the inverse of ``to_acq``)."""
        return (np.asarray(t_acq) - self.offset) / (1.0 + 1e-6 * self.drift_ppm)

    def sample_times(self, t0_acq: float, t1_acq: float, rng: np.random.Generator) -> np.ndarray:
        """Own-clock sample times covering [t0_acq, t1_acq] with a random phase and margin."""
        a, b = self.from_acq(t0_acq - rng.uniform(0.005, 0.03)), self.from_acq(t1_acq + rng.uniform(0.005, 0.03))
        start = float(a) + rng.uniform(0.0, 1.0 / self.rate)
        n = int(math.floor((float(b) - start) * self.rate)) + 1
        return start + np.arange(n) / self.rate


def sync_transitions(t0: float, t1: float, lo: float, hi: float, rng: np.random.Generator) -> np.ndarray:
    """Acquisition times of the sync line's transitions, a pseudo-random interval each."""
    n_guess = int((t1 - t0) / lo) + 2
    gaps = rng.uniform(lo, hi, size=n_guess)
    times = t0 + np.cumsum(gaps)
    return times[times < t1]


def sync_level(t_acq: np.ndarray, transitions: np.ndarray, initial: int) -> np.ndarray:
    """Level of the sync line (0/1) at ``t_acq``."""
    n = np.searchsorted(transitions, t_acq, side="right")
    return ((initial + n) % 2).astype(np.uint8)


def quantise(volts: np.ndarray, bits: int, full_scale: float) -> np.ndarray:
    """ADC quantisation and clipping to +-full_scale [V], returned as float32."""
    lsb = 2.0 * full_scale / 2**bits
    v = np.clip(np.round(volts / lsb) * lsb, -full_scale, full_scale - lsb)
    return v.astype(np.float32)


def calibration_matrix(diag: np.ndarray, crosstalk: float, rng: np.random.Generator) -> np.ndarray:
    """A 6x6 balance calibration (loads per volt) with relative cross-talk."""
    C = np.diag(diag) * (1.0 + rng.normal(0.0, 0.01, 6))
    off = rng.normal(0.0, crosstalk, (6, 6)) * np.sqrt(np.outer(diag, diag))
    np.fill_diagonal(off, 0.0)
    return C + off * 0.3


def gravity_body(alpha: float, phi: np.ndarray) -> np.ndarray:
    """Gravity direction times g in body axes, daq-format.md's ``g_b(phi)`` [m/s^2]."""
    phi = np.asarray(phi, float)
    return G0 * np.stack(
        [np.full_like(phi, -math.sin(alpha)), math.cos(alpha) * np.sin(phi), math.cos(alpha) * np.cos(phi)],
        axis=-1,
    )


def inertia_tensor(I_Mx: float, I_My: float, I_Mz: float, I_Mxz: float) -> np.ndarray:
    """Inertia about P' in body axes, signed so that model.md's equations follow."""
    return np.array([[I_Mx, 0.0, I_Mxz], [0.0, I_My, 0.0], [I_Mxz, 0.0, I_Mz]])


def body_rates(phi, gamma_d, phi_d, phi_dd, gamma_dd):
    """Angular velocity and acceleration of the model in body axes (model.md)."""
    s, c = np.sin(phi), np.cos(phi)
    w = np.stack([phi_d, gamma_d * s, gamma_d * c], axis=-1)
    wd = np.stack([phi_dd, gamma_dd * s + gamma_d * phi_d * c, gamma_dd * c - gamma_d * phi_d * s], axis=-1)
    return w, wd


def transmitted_loads(
    *,
    F_aero: np.ndarray,
    M_aero: np.ndarray,
    phi: np.ndarray,
    phi_d: np.ndarray,
    phi_dd: np.ndarray,
    gamma_d: np.ndarray,
    gamma_dd: np.ndarray,
    inertia: np.ndarray,
    mass: float,
    cg: np.ndarray,
    alpha: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Zeroed loads the carried part passes to the roll shaft, about P' (docs/architecture.md).

    Returns
    -------
    F, M_P : numpy.ndarray
        Force [N] and moment about P' [N m], shape (n, 3), body axes, relative to the wind-off
        zero at phi = gamma = 0.
    """
    w, wd = body_rates(phi, gamma_d, phi_d, phi_dd, gamma_dd)
    Iw = w @ inertia.T
    dH = wd @ inertia.T + np.cross(w, Iw)
    a_cg = np.cross(wd, cg) + np.cross(w, np.cross(w, cg))
    dF_w = mass * (gravity_body(alpha, phi) - gravity_body(alpha, np.zeros(1))[0])
    F = F_aero + dF_w - mass * a_cg
    M = M_aero + np.cross(cg, dF_w) - dH
    return F, M
