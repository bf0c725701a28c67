"""Engineering units, one time base, weight tare and inertial correction.

All outputs are SI with angles in radians, sampled at the acquisition computer's own
sample times (``/daq/t``, the clock of ``/setpoints`` and ``/events``).

Slices
    A run is converted in slices of :data:`CHUNK` acquisition samples
    (:func:`convert_slice`), each read with a halo of samples either side so that the
    filters give the same values however the run is cut; long runs need memory for one
    slice (plus the result, for :func:`~ftbsysid.ingest.load`).

Masks
    Samples of a channel clipped at an ADC limit are NaN, and so is every column
    computed from them (the six loads for any bridge; phi, gamma, gamma_dd and the
    moments for the attitude channels); derivatives are NaN within half a filter window
    of a masked sample or of a gap in ``/daq/t``; the columns of another computer are
    NaN inside its gaps (the command is a set value and is held across them).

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


#: Acquisition samples converted at a time (a one-hour run at 1 kHz is 28 slices).
CHUNK = 1 << 17


def _bisect(ds: Any, x: float, n: int, right: bool = False) -> int:
    """First index with ds[i] >= x (> x with right) of an increasing 1-D dataset, by
    reading single samples (no need to hold a long time axis in memory)."""
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        v = float(ds[mid])
        if v < x or (right and v == x):
            lo = mid + 1
        else:
            hi = mid
    return lo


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


@dataclass(frozen=True)
class Plan:
    """How a run is converted slice by slice (:func:`plan`).

    Attributes
    ----------
    k0, k1 : int
        Acquisition samples kept: ``k0 <= i < k1`` (the interval all three computers cover).
    dt : float
        Median acquisition interval [s].
    nbox : int
        Suspension samples averaged per acquisition period.
    w1, w2 : int
        Savitzky-Golay windows (first, second derivative) [samples].
    halo : int
        Samples read beyond each side of a slice so that a slice's values do not depend
        on where the run was cut.
    """

    k0: int
    k1: int
    dt: float
    nbox: int
    w1: int
    w2: int
    halo: int

    def slices(self, chunk: int = CHUNK) -> list[tuple[int, int]]:
        chunk = max(int(chunk), 4 * self.halo, 16)
        edges = list(range(self.k0, self.k1, chunk)) + [self.k1]
        if len(edges) > 2 and edges[-1] - edges[-2] < 2 * self.halo:
            del edges[-2]  # a tiny last slice joins the one before
        return list(zip(edges[:-1], edges[1:]))


def plan(h: Any, hdr: Any, clocks: dict[str, ClockAlignment], warn: list[str]) -> Plan:
    """Common interval of the three recordings and the filter windows.

    Raises
    ------
    BadRunFile
        When the recordings do not overlap after clock alignment.
    """
    d, s, b = (hdr.streams[k] for k in ("daq", "suspension", "blowing"))
    dt = d.dt
    nbox = max(1, int(round(dt / (s.dt * (1.0 + clocks["suspension"].drift_ppm * 1e-6)))))
    nb = min(nbox, s.n)
    ts = h["suspension/t"]
    cs = clocks["suspension"]
    sb0 = float(cs.to_acq(np.mean(np.asarray(ts[:nb], float))))
    sb1 = float(cs.to_acq(np.mean(np.asarray(ts[s.n - nb:], float))))
    cb = clocks["blowing"]
    tb0, tb1 = float(cb.to_acq(b.t_first)), float(cb.to_acq(b.t_last))
    lo = max(d.t_first, sb0, tb0)
    hi = min(d.t_last, sb1, tb1)
    tdaq = h["daq/t"]
    k0 = _bisect(tdaq, lo, d.n)
    k1 = _bisect(tdaq, hi, d.n, right=True)
    if k1 - k0 < 3:
        raise BadRunFile(hdr.path, "/daq/t", "the three computers' recordings do not overlap "
                         "(after clock alignment)")
    if k0 > 0 or k1 < d.n:
        who = [n for n, (a, z) in {"suspension": (sb0, sb1), "blowing": (tb0, tb1)}.items()
               if a > d.t_first or z < d.t_last]
        msg = (f"{os.path.basename(hdr.path)}: /daq/t: trimmed to the common interval "
               f"{lo:.4f}..{hi:.4f} s ({d.n - (k1 - k0)} acquisition samples dropped; "
               f"not covered by {', '.join(who) or 'the other computers'})")
        warn.append(msg)
        warnings.warn(msg, IngestWarning, stacklevel=3)
    n = k1 - k0
    w1 = _odd_window(SG_D1_WINDOW_S, dt, n, SG_D1_ORDER)
    w2 = _odd_window(SG_D2_WINDOW_S, dt, n, SG_D2_ORDER)
    return Plan(k0, k1, dt, nbox, w1, w2, max(w1, w2) // 2 + max(nbox, 2) + 2)


#: Columns of :func:`convert_slice` besides the balance loads.
CONVERTED = ("t", "phi", "gamma", "phi_d", "gamma_d", "phi_dd", "gamma_dd", "cmu_right",
             "cmu_left", "cmu", "cmu_command", "motor_torque")


def _mask_clipped(x: np.ndarray, clip: dict[str, Any] | None) -> np.ndarray:
    """Boolean mask of samples at a clipped extreme."""
    m = np.zeros(x.shape, bool)
    if clip:
        if clip["hi"] is not None:
            m |= x == clip["hi"]
        if clip["lo"] is not None:
            m |= x == clip["lo"]
    return m


def _gap_mask(t_acq: np.ndarray, t_src_acq_pairs: np.ndarray) -> np.ndarray:
    """Samples strictly inside any (start, end) interval of another computer's gaps."""
    m = np.zeros(t_acq.size, bool)
    for a, z in t_src_acq_pairs:
        i, j = np.searchsorted(t_acq, [a, z], side="right")
        m[i:j] |= t_acq[i:j] < z
    return m


def _gaps_between(info: Any, ds: Any, clock: ClockAlignment, a_src: int, b_src: int) -> np.ndarray:
    """(start, end) acquisition times of the stream's gaps within samples a..b."""
    g = info.gaps[(info.gaps >= a_src) & (info.gaps < b_src - 1)]
    if g.size == 0:
        return np.zeros((0, 2))
    t0 = np.array([float(ds[int(i)]) for i in g])
    t1 = np.array([float(ds[int(i) + 1]) for i in g])
    return np.column_stack([clock.to_acq(t0), clock.to_acq(t1)])


def convert_slice(h: Any, hdr: Any, clocks: dict[str, ClockAlignment], p: Plan, a: int, b: int,
                  masked: dict[str, dict[str, Any]] | None = None) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Acquisition samples a..b (within ``p.k0..p.k1``) in engineering units (no tare).

    Reads only this slice (and ``p.halo`` samples either side) of every stream. Samples of
    an ADC channel at its clipped limit are masked (NaN) and so is everything computed
    from them; so are samples inside another computer's gap in time, and the derivatives
    within half a filter window of a masked sample or of a gap in ``/daq/t``. When given,
    ``masked`` collects per channel the count and time span of the clipped samples met.

    Returns
    -------
    columns : dict
        :data:`CONVERTED` columns for the b - a samples (SI, radians).
    balance : numpy.ndarray
        (b - a, 6) zeroed loads at the balance centre before the tare [N, N m].
    """
    d, s, bl = (hdr.streams[k] for k in ("daq", "suspension", "blowing"))
    cal = hdr.cal
    ea, eb = max(p.k0, a - p.halo), min(p.k1, b + p.halo)
    core = slice(a - ea, b - ea)
    g = h["daq"]
    t = np.asarray(g["t"][ea:eb], float)
    volts = np.asarray(g["balance"][ea:eb], float)
    pot = np.asarray(g["pot_phi"][ea:eb], float)

    def note(label: str, m: np.ndarray, tt: np.ndarray) -> None:
        if masked is None or not m.any():
            return
        e = masked.setdefault(label, {"n": int(hdr.streams[label.split("/")[1]].clip[label]["n"]),
                                      "t_first": float("inf"), "t_last": -float("inf")})
        e["t_first"] = min(e["t_first"], float(tt[m].min()))
        e["t_last"] = max(e["t_last"], float(tt[m].max()))

    for j, name in enumerate(("Fx", "Fy", "Fz", "Mx", "My", "Mz")):
        lab = f"/daq/balance[{name}]"
        m = _mask_clipped(volts[:, j], d.clip.get(lab))
        if m.any():
            volts[m, j] = np.nan
            note(lab, m[core], t[core])
    m = _mask_clipped(pot, d.clip.get("/daq/pot_phi"))
    if m.any():
        pot[m] = np.nan
        note("/daq/pot_phi", m[core], t[core])
    bc = cal["daq"]["balance"]
    L = (volts - bc["zero_volts"]) @ bc["calibration"].T
    pp = cal["daq"]["pot_phi"]
    phi = np.radians(pp["deg_per_volt"] * (pot - pp["zero_volts"]))
    # gaps in the acquisition clock: the filters assume a uniform grid
    seeds = np.zeros(t.size, bool)
    gi = d.gaps[(d.gaps >= ea) & (d.gaps < eb - 1)] - ea
    seeds[gi] = True
    seeds[gi + 1] = True

    # suspension: boxcar over one acquisition period, then linear interpolation
    cs = clocks["suspension"]
    k = 1.0 + cs.drift_ppm * 1e-6
    gs = h["suspension"]
    i0 = max(0, _bisect(gs["t"], (t[0] - cs.offset_s) / k, s.n) - p.nbox - 2)
    i1 = min(s.n, _bisect(gs["t"], (t[-1] - cs.offset_s) / k, s.n) + p.nbox + 2)
    ts = cs.to_acq(np.asarray(gs["t"][i0:i1], float))
    pg = np.asarray(gs["pot_gamma"][i0:i1], float)
    acc = np.asarray(gs["accel"][i0:i1], float)
    for lab, x in (("/suspension/pot_gamma", pg), ("/suspension/accel[0]", acc[:, 0]),
                   ("/suspension/accel[1]", acc[:, 1])):
        m = _mask_clipped(x, s.clip.get(lab))
        if m.any():
            x[m] = np.nan
            note(lab, m & (ts >= t[core][0]) & (ts <= t[core][-1]), ts)
    ts_box, sus_box = _boxcar(ts, np.column_stack([pg, acc, np.asarray(gs["motor_torque_Nm"][i0:i1], float)]),
                              p.nbox)
    sus = _interp(t, ts_box, sus_box)
    sus[_gap_mask(t, _gaps_between(s, gs["t"], cs, i0, i1))] = np.nan
    pgc = cal["suspension"]["pot_gamma"]
    gamma = np.radians(pgc["deg_per_volt"] * (sus[:, 0] - pgc["zero_volts"]))
    ac = cal["suspension"]["accel"]
    acc_si = ac["mps2_per_volt"] * (sus[:, 1:3] - ac["zero_volts"])
    r = ac["radius_m"]
    gamma_dd = (acc_si[:, 0] - acc_si[:, 1]) / (r[0] - r[1])

    # blowing: linear interpolation of the flow meters, zero-order hold of the command
    cb = clocks["blowing"]
    kb = 1.0 + cb.drift_ppm * 1e-6
    gb = h["blowing"]
    j0 = max(0, _bisect(gb["t"], (t[0] - cb.offset_s) / kb, bl.n) - 2)
    j1 = min(bl.n, _bisect(gb["t"], (t[-1] - cb.offset_s) / kb, bl.n) + 2)
    tb = cb.to_acq(np.asarray(gb["t"][j0:j1], float))
    cr = np.interp(t, tb, np.asarray(gb["cmu_right"][j0:j1], float))
    cl = np.interp(t, tb, np.asarray(gb["cmu_left"][j0:j1], float))
    bgap = _gap_mask(t, _gaps_between(bl, gb["t"], cb, j0, j1))
    cr[bgap] = np.nan
    cl[bgap] = np.nan
    cmd = _hold(t, tb, np.asarray(gb["command"][j0:j1], float))

    cols = dict(
        t=t, phi=phi, gamma=gamma,
        phi_d=_sg(phi, p.dt, p.w1, SG_D1_ORDER, 1, seeds),
        gamma_d=_sg(gamma, p.dt, p.w1, SG_D1_ORDER, 1, seeds),
        phi_dd=_sg(phi, p.dt, p.w2, SG_D2_ORDER, 2, seeds),
        gamma_dd=gamma_dd, cmu_right=cr, cmu_left=cl, cmu=cr - cl, cmu_command=cmd,
        motor_torque=sus[:, 3],
    )
    return {k: np.ascontiguousarray(v[core]) for k, v in cols.items()}, np.ascontiguousarray(L[core])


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
