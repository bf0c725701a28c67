"""Weight tare: from the rig constants (:func:`rig_tare`) or from wind_off holds (:class:`Tare`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np
from scipy.interpolate import LinearNDInterpolator

from ftbsysid.util import blas_limited

G0 = 9.80665  # [m/s^2], the value the contract uses


def rig_tare(phi: np.ndarray, alpha: float, rig: dict[str, Any]) -> np.ndarray:
    """Weight tare from the rig constants (daq-format.md).

    Parameters
    ----------
    phi : numpy.ndarray
        (N,) roll angle [rad].
    alpha : float
        Angle of attack [rad].
    rig : dict
        Rig constants as read (file names: ``model_mass_kg``, ``cg_from_balance_m``).

    Returns
    -------
    numpy.ndarray
        (N, 6) change of the weight loads at the balance centre from the zero attitude,
        (F [N], M [N m]), body axes: ``F_w(phi) - F_w(0)`` and ``cg x`` that.
    """
    phi = np.atleast_1d(np.asarray(phi, float))
    m = float(rig["model_mass_kg"])
    cg = np.asarray(rig["cg_from_balance_m"], float)
    ca, sa = np.cos(alpha), np.sin(alpha)
    gb = G0 * np.column_stack([np.full_like(phi, -sa), ca * np.sin(phi), ca * np.cos(phi)])
    gb0 = G0 * np.array([-sa, 0.0, ca])
    dF = m * (gb - gb0)
    dM = np.cross(cg, dF)
    return np.hstack([dF, dM])


def _interp1_extrap(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of fp (n, 6); constant beyond the ends."""
    return np.column_stack([np.interp(x, xp, fp[:, j]) for j in range(fp.shape[1])])


def _merge_duplicates(x: np.ndarray, y: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Sort by x and average points closer than tol (repeated holds)."""
    o = np.argsort(x)
    x, y = x[o], y[o]
    groups: list[list[int]] = []
    for i in range(x.size):
        if groups and x[i] - x[groups[-1][0]] < tol:
            groups[-1].append(i)
        else:
            groups.append([i])
    return (np.array([x[g].mean() for g in groups]),
            np.array([y[g].mean(axis=0) for g in groups]))


@dataclass(frozen=True, eq=False)
class Tare:
    """Weight tare from wind_off holds, interpolated over (phi, gamma).

    Each wind_off hold gives one point: the measured mean attitude (phi, gamma) and the
    mean zeroed balance loads (6) over the middle of the hold. The tare at (phi, gamma):

    1. Inside the convex hull of the points (when they span both phi and gamma):
       piecewise-linear interpolation on their Delaunay triangulation. Points of a
       sweep are close together along it, so on a sweep line this reduces to linear
       interpolation along the sweep; the off-axis points fill the quadrants.
    2. Elsewhere, an additive model ``T = T_phi(phi) + T_gamma(gamma) - T_gamma(0)``:
       ``T_phi`` is linear interpolation on the phi sweep (holds with |gamma| < 1.5 deg),
       continued beyond its ends by the *increments* of the rig-constant tare (the
       weight is a sine of phi, so neither a constant nor a straight line is right at
       large roll angles); ``T_gamma`` is linear interpolation on the gamma sweep (holds
       with |phi| < 1.5 deg), constant beyond its ends (the rig model has no gamma
       effect to continue it with). Without a gamma sweep ``T = T_phi(phi)``; without a
       phi sweep the holds nearest in gamma are used with rig increments in phi.

    Attributes
    ----------
    phi, gamma : numpy.ndarray
        (n,) measured mean attitude of each hold [rad].
    loads : numpy.ndarray
        (n, 6) mean zeroed loads at the balance centre [N, N m].
    alpha : float
        Angle of attack of the wind_off runs [rad].
    rig : dict
        Rig constants used for the extrapolation in phi.
    sources : tuple of str
        run_ids of the wind_off runs.
    """

    phi: np.ndarray
    gamma: np.ndarray
    loads: np.ndarray
    alpha: float
    rig: dict[str, Any]
    sources: tuple[str, ...] = field(default=())

    _AXIS_TOL = np.radians(1.5)

    @classmethod
    def from_runs(cls, runs: Iterable[Any]) -> "Tare":
        """Build from loaded wind_off :class:`~ftbsysid.ingest.run.Run` objects."""
        runs = list(runs)
        if not runs:
            raise ValueError("Tare.from_runs needs at least one wind_off run")
        phi, gam, loads, ids = [], [], [], []
        for r in runs:
            for h, l6 in zip(r.meta.holds, r.meta.balance_hold_loads):
                phi.append(h.phi_mean)
                gam.append(h.gamma_mean)
                loads.append(l6)
            ids.append(r.meta.run_id)
        if not phi:
            raise ValueError("wind_off runs without holds cannot give a tare")
        return cls(np.array(phi), np.array(gam), np.array(loads, float), runs[0].meta.alpha,
                   dict(runs[0].meta.rig), tuple(ids))

    def describe(self) -> str:
        """One line naming the wind_off runs and the attitudes they cover."""
        return (f"wind_off holds ({len(self.phi)} points from {', '.join(self.sources)}; "
                f"phi {np.degrees(self.phi.min()):+.1f}..{np.degrees(self.phi.max()):+.1f} "
                f"deg, gamma {np.degrees(self.gamma.min()):+.1f}.."
                f"{np.degrees(self.gamma.max()):+.1f} deg)")

    def _t_phi(self, phi: np.ndarray, sel: np.ndarray) -> np.ndarray:
        xp, fp = _merge_duplicates(self.phi[sel], self.loads[sel], np.radians(0.5))
        if xp.size == 1:
            return fp[0] + rig_tare(phi, self.alpha, self.rig) - rig_tare(xp, self.alpha, self.rig)
        out = _interp1_extrap(phi, xp, fp)
        clipped = np.clip(phi, xp[0], xp[-1])
        return out + rig_tare(phi, self.alpha, self.rig) - rig_tare(clipped, self.alpha, self.rig)

    def _t_gamma(self, gamma: np.ndarray, sel: np.ndarray) -> np.ndarray:
        xp, fp = _merge_duplicates(self.gamma[sel], self.loads[sel], np.radians(0.5))
        return _interp1_extrap(gamma, xp, fp)

    def __call__(self, phi: np.ndarray, gamma: np.ndarray) -> np.ndarray:
        """Tare loads (N, 6) at the balance centre for attitudes phi, gamma [rad]."""
        phi = np.atleast_1d(np.asarray(phi, float))
        gamma = np.broadcast_to(np.asarray(gamma, float), phi.shape)
        on_phi = np.abs(self.gamma) < self._AXIS_TOL
        on_gam = np.abs(self.phi) < self._AXIS_TOL
        out = np.full((phi.size, 6), np.nan)
        spread = np.ptp(self.phi) > 2 * self._AXIS_TOL and np.ptp(self.gamma) > 2 * self._AXIS_TOL
        if spread and len(self.phi) >= 3:
            try:
                lin = LinearNDInterpolator(np.column_stack([self.phi, self.gamma]), self.loads)
                with blas_limited():  # its barycentric transforms: many tiny solves
                    out = lin(phi, gamma)
            except Exception:  # degenerate (collinear) point sets: use the additive model
                pass
        miss = np.isnan(out).any(axis=1)
        if miss.any():
            p, g = phi[miss], gamma[miss]
            if on_phi.any():
                t = self._t_phi(p, on_phi)
                if on_gam.sum() >= 1:
                    t = t + self._t_gamma(g, on_gam) - self._t_gamma(np.zeros(1), on_gam)
            elif on_gam.any():
                t = self._t_gamma(g, on_gam) + rig_tare(p, self.alpha, self.rig) - \
                    rig_tare(np.zeros(1), self.alpha, self.rig)
            else:
                # Scattered points only: nearest hold, rig increments in phi.
                d = (self.phi[None, :] - p[:, None]) ** 2 + (self.gamma[None, :] - g[:, None]) ** 2
                j = np.argmin(d, axis=1)
                t = self.loads[j] + rig_tare(p, self.alpha, self.rig) - \
                    rig_tare(self.phi[j], self.alpha, self.rig)
            out[miss] = t
        return out

