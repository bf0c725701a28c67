"""Engineering units, one time base, weight tare and inertial correction.

All outputs are SI with angles in radians, sampled at the acquisition computer's own
sample times (``/daq/t``, the clock of ``/setpoints`` and ``/events``).

Resampling
    ``/suspension`` (2 kHz) is first averaged over one acquisition period (a boxcar of
    ``round(rate_sus / rate_daq)`` samples, which removes what would alias) and then
    interpolated linearly; ``/blowing`` (500 Hz) is interpolated linearly, except the
    command, which is a set value and is held (zero-order hold) so that steps stay
    sharp. Where another computer's data do not cover the acquisition interval the run
    is trimmed to the common interval, with a warning.

Attitude and rates
    ``phi = deg_per_volt * (v - zero)``, ``gamma`` likewise (then radians);
    ``gamma_dd = (a0 - a1) / (r0 - r1)`` with ``a_i = mps2_per_volt_i * (v_i - zero_i)``
    (measured, not differentiated). ``phi_d`` and ``gamma_d`` are Savitzky-Golay first
    derivatives (cubic, 51 ms window) and ``phi_dd`` a Savitzky-Golay second derivative
    (quartic, 101 ms window). At 5 Hz the first derivative keeps 99.9 % of the amplitude
    and the second 99.3 % (at 10 Hz: 98.8 % and 90 %); no phase error (symmetric windows).

Loads
    ``L_B = calibration @ (volts - zero_volts)`` gives (F, M_B) at the balance centre,
    zeroed at wind off, phi = gamma = 0. Then (docs/architecture.md)::

        F_a   = F - tare_F(phi, gamma)
        M_B,a = M_B - tare_M(phi, gamma)
        M_P'  = M_B,a + balance_from_pivot_m x F_a
        M_aero = M_P' + dH/dt,  dH/dt = I w_dot + w x (I w),
        w = (phi_d, gamma_d sin phi, gamma_d cos phi)

    with the inertia tensor about P' ``[[I_Mx, 0, I_Mxz], [0, I_My, 0], [I_Mxz, 0,
    I_Mz]]``: the sign for which dH/dt reproduces model.md's equations of motion (its
    roll equation carries ``+ cos(phi) I_Mxz gamma_dd``); the samples have ``I_Mxz = 0``. The correction is applied everywhere: while the model is locked it
    only adds noise of zero mean.

Tare
    See :class:`Tare`. Without wind_off data the tare comes from the rig constants
    exactly as daq-format.md gives it (:func:`rig_tare`).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np
from scipy.interpolate import LinearNDInterpolator
from scipy.signal import savgol_filter

from .clocks import ClockAlignment
from .errors import BadRunFile, IngestWarning
from .reader import RawRun

G0 = 9.80665  # [m/s^2], the value the contract uses
SG_D1_WINDOW_S = 0.051
SG_D1_ORDER = 3
SG_D2_WINDOW_S = 0.101
SG_D2_ORDER = 4


# --------------------------------------------------------------------------- rig tare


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


# --------------------------------------------------------------------------- Tare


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


# --------------------------------------------------------------------------- helpers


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
    """Mean of n consecutive samples (and of their times), sliding by one."""
    if n <= 1:
        return t, y
    c = np.cumsum(np.concatenate([np.zeros((1,) + y.shape[1:]), y]), axis=0)
    ct = np.cumsum(np.concatenate([[0.0], t]))
    return (ct[n:] - ct[:-n]) / n, (c[n:] - c[:-n]) / n


def _interp(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    if fp.ndim == 1:
        return np.interp(x, xp, fp)
    return np.column_stack([np.interp(x, xp, fp[:, j]) for j in range(fp.shape[1])])


def _hold(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, xp.size - 1)
    return fp[i]


def inertial_reaction(phi, phi_d, phi_dd, gamma_d, gamma_dd, rig: dict[str, Any]) -> np.ndarray:
    """dH_P'/dt (N, 3) [N m] of the model about P' in body axes (docs/architecture.md).

    Parameters
    ----------
    phi, phi_d, phi_dd : numpy.ndarray
        Roll angle [rad], rate [rad/s], acceleration [rad/s^2].
    gamma_d, gamma_dd : numpy.ndarray
        Gamma rate [rad/s] and acceleration [rad/s^2].
    rig : dict
        Rig constants (file names, ``I_Mx_kgm2`` ...).
    """
    s, c = np.sin(phi), np.cos(phi)
    w = np.column_stack([phi_d, gamma_d * s, gamma_d * c])
    wd = np.column_stack([phi_dd, gamma_dd * s + gamma_d * phi_d * c,
                          gamma_dd * c - gamma_d * phi_d * s])
    ixz = rig["I_Mxz_kgm2"]
    inertia = np.array([[rig["I_Mx_kgm2"], 0.0, ixz], [0.0, rig["I_My_kgm2"], 0.0],
                        [ixz, 0.0, rig["I_Mz_kgm2"]]])
    H = w @ inertia.T
    return wd @ inertia.T + np.cross(w, H)


# --------------------------------------------------------------------------- main


@dataclass(frozen=True)
class Converted:
    """Columns on the acquisition clock plus what the loads need (see :func:`convert`)."""

    columns: dict[str, np.ndarray]
    balance: np.ndarray  # (N, 6) zeroed loads at the balance centre, before tare
    warnings: tuple[str, ...]


def convert(raw: RawRun, clocks: dict[str, ClockAlignment]) -> Converted:
    """Resample to the acquisition clock and convert to engineering units (no tare).

    Parameters
    ----------
    raw : RawRun
        A validated file.
    clocks : dict
        ``"suspension"`` and ``"blowing"`` alignments.

    Returns
    -------
    Converted
        Columns ``t, phi, gamma, phi_d, gamma_d, phi_dd, gamma_dd, cmu_right, cmu_left,
        cmu, cmu_command, motor_torque`` and the untared balance loads.
    """
    warn: list[str] = []
    d, s, b = raw.daq, raw.suspension, raw.blowing
    ts = clocks["suspension"].to_acq(s.t)
    tb = clocks["blowing"].to_acq(b.t)
    dt = float(np.median(np.diff(d.t)))
    nbox = max(1, int(round(dt / float(np.median(np.diff(ts))))))
    ts_box, sus_box = _boxcar(ts, np.column_stack([s.channels["pot_gamma"],
                                                   s.channels["accel"],
                                                   s.channels["motor_torque_Nm"]]), nbox)
    lo = max(d.t[0], ts_box[0], tb[0])
    hi = min(d.t[-1], ts_box[-1], tb[-1])
    keep = (d.t >= lo) & (d.t <= hi)
    if keep.sum() < 3:
        raise BadRunFile(raw.path, "/daq/t", "the three computers' recordings do not overlap "
                         "(after clock alignment)")
    if not keep.all():
        who = [n for n, (a, z) in {"suspension": (ts_box[0], ts_box[-1]),
                                   "blowing": (tb[0], tb[-1])}.items()
               if a > d.t[0] or z < d.t[-1]]
        msg = (f"{os.path.basename(raw.path)}: /daq/t: trimmed to the common interval "
               f"{lo:.4f}..{hi:.4f} s ({int((~keep).sum())} acquisition samples dropped; "
               f"not covered by {', '.join(who)})")
        warn.append(msg)
        warnings.warn(msg, IngestWarning, stacklevel=3)
    t = d.t[keep]
    bal = d.attrs["balance"]
    volts = d.channels["balance"][keep]
    L = (volts - bal["zero_volts"]) @ bal["calibration"].T
    pp = d.attrs["pot_phi"]
    phi = np.radians(pp["deg_per_volt"] * (d.channels["pot_phi"][keep] - pp["zero_volts"]))
    sus = _interp(t, ts_box, sus_box)
    pg = s.attrs["pot_gamma"]
    gamma = np.radians(pg["deg_per_volt"] * (sus[:, 0] - pg["zero_volts"]))
    ac = s.attrs["accel"]
    a = ac["mps2_per_volt"] * (sus[:, 1:3] - ac["zero_volts"])
    r = ac["radius_m"]
    gamma_dd = (a[:, 0] - a[:, 1]) / (r[0] - r[1])
    cr = np.interp(t, tb, b.channels["cmu_right"])
    cl = np.interp(t, tb, b.channels["cmu_left"])
    cols = dict(
        t=t,
        phi=phi,
        gamma=gamma,
        phi_d=smooth_derivative(phi, dt, 1),
        gamma_d=smooth_derivative(gamma, dt, 1),
        phi_dd=smooth_derivative(phi, dt, 2),
        gamma_dd=gamma_dd,
        cmu_right=cr,
        cmu_left=cl,
        cmu=cr - cl,
        cmu_command=_hold(t, tb, b.channels["command"]),
        motor_torque=sus[:, 3],
    )
    return Converted(cols, L, tuple(warn))


def aero_loads(cols: dict[str, np.ndarray], balance: np.ndarray, tare6: np.ndarray,
               rig: dict[str, Any], q_Pa: float) -> dict[str, np.ndarray]:
    """Aerodynamic loads about P' from the zeroed balance loads.

    Parameters
    ----------
    cols : dict
        Output columns of :func:`convert` (attitude and rates).
    balance : numpy.ndarray
        (N, 6) zeroed balance loads at the balance centre [N, N m].
    tare6 : numpy.ndarray
        (N, 6) weight tare at the balance centre [N, N m].
    rig : dict
        Rig constants (file names).
    q_Pa : float
        Dynamic pressure [Pa]; 0 (wind off) gives NaN coefficients.

    Returns
    -------
    dict
        ``Fx, Fy, Fz`` (aerodynamic force at the balance [N]), ``Mx, My, Mz``
        (aerodynamic moment about P' [N m]), ``M_phi, M_gamma`` [N m], ``C_l, C_n`` [-].
    """
    F = balance[:, :3] - tare6[:, :3]
    MB = balance[:, 3:] - tare6[:, 3:]
    MP = MB + np.cross(np.asarray(rig["balance_from_pivot_m"], float), F)
    M = MP + inertial_reaction(cols["phi"], cols["phi_d"], cols["phi_dd"], cols["gamma_d"],
                               cols["gamma_dd"], rig)
    phi = cols["phi"]
    qSb = q_Pa * rig["S_ref_m2"] * rig["b_m"]
    with np.errstate(invalid="ignore", divide="ignore"):
        cl = M[:, 0] / qSb if qSb > 0 else np.full(phi.size, np.nan)
        cn = M[:, 2] / qSb if qSb > 0 else np.full(phi.size, np.nan)
    return dict(Fx=F[:, 0], Fy=F[:, 1], Fz=F[:, 2], Mx=M[:, 0], My=M[:, 1], Mz=M[:, 2],
                M_phi=M[:, 0], M_gamma=M[:, 1] * np.sin(phi) + M[:, 2] * np.cos(phi),
                C_l=cl, C_n=cn)
