"""Conversion of a run slice by slice: the common interval and windows (:func:`plan`), then
each slice of acquisition samples in engineering units (:func:`convert_slice`)."""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..clocks import ClockAlignment
from ..errors import BadRunFile, IngestWarning
from .filters import (SG_D1_ORDER, SG_D1_WINDOW_S, SG_D2_ORDER, SG_D2_WINDOW_S, _boxcar, _hold,
                      _interp, _odd_window, _sg)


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
        """(a, b) acquisition sample ranges of about ``chunk`` samples covering k0..k1."""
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


def _note_clipped(masked: dict[str, dict[str, Any]] | None, hdr: Any, label: str,
                  m: np.ndarray, tt: np.ndarray) -> None:
    """Add the clipped samples ``m`` (at times ``tt``) of channel ``label`` to ``masked``."""
    if masked is None or not m.any():
        return
    e = masked.setdefault(label, {"n": int(hdr.streams[label.split("/")[1]].clip[label]["n"]),
                                  "t_first": float("inf"), "t_last": -float("inf")})
    e["t_first"] = min(e["t_first"], float(tt[m].min()))
    e["t_last"] = max(e["t_last"], float(tt[m].max()))


def _daq_part(h: Any, hdr: Any, ea: int, eb: int, core: slice,
              masked: dict[str, dict[str, Any]] | None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Acquisition samples ea..eb: time, zeroed balance loads (N, 6), phi [rad] and the
    samples next to a gap in ``/daq/t`` (the filters assume a uniform grid)."""
    d, cal = hdr.streams["daq"], hdr.cal["daq"]
    g = h["daq"]
    t = np.asarray(g["t"][ea:eb], float)
    volts = np.asarray(g["balance"][ea:eb], float)
    pot = np.asarray(g["pot_phi"][ea:eb], float)
    for j, name in enumerate(("Fx", "Fy", "Fz", "Mx", "My", "Mz")):
        lab = f"/daq/balance[{name}]"
        m = _mask_clipped(volts[:, j], d.clip.get(lab))
        if m.any():
            volts[m, j] = np.nan
            _note_clipped(masked, hdr, lab, m[core], t[core])
    m = _mask_clipped(pot, d.clip.get("/daq/pot_phi"))
    if m.any():
        pot[m] = np.nan
        _note_clipped(masked, hdr, "/daq/pot_phi", m[core], t[core])
    bc = cal["balance"]
    L = (volts - bc["zero_volts"]) @ bc["calibration"].T
    pp = cal["pot_phi"]
    phi = np.radians(pp["deg_per_volt"] * (pot - pp["zero_volts"]))
    seeds = np.zeros(t.size, bool)
    gi = d.gaps[(d.gaps >= ea) & (d.gaps < eb - 1)] - ea
    seeds[gi] = True
    seeds[gi + 1] = True
    return t, L, phi, seeds


def _suspension_part(h: Any, hdr: Any, clocks: dict[str, ClockAlignment], p: Plan,
                     t: np.ndarray, core: slice, masked: dict[str, dict[str, Any]] | None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """gamma [rad], gamma_dd [rad/s^2] and the motor torque [N m] at the acquisition times
    ``t``: a boxcar over one acquisition period, then linear interpolation."""
    s, cal = hdr.streams["suspension"], hdr.cal["suspension"]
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
            _note_clipped(masked, hdr, lab, m & (ts >= t[core][0]) & (ts <= t[core][-1]), ts)
    torque = np.asarray(gs["motor_torque_Nm"][i0:i1], float)
    ts_box, sus_box = _boxcar(ts, np.column_stack([pg, acc, torque]), p.nbox)
    sus = _interp(t, ts_box, sus_box)
    sus[_gap_mask(t, _gaps_between(s, gs["t"], cs, i0, i1))] = np.nan
    pgc = cal["pot_gamma"]
    gamma = np.radians(pgc["deg_per_volt"] * (sus[:, 0] - pgc["zero_volts"]))
    ac = cal["accel"]
    acc_si = ac["mps2_per_volt"] * (sus[:, 1:3] - ac["zero_volts"])
    r = ac["radius_m"]
    gamma_dd = (acc_si[:, 0] - acc_si[:, 1]) / (r[0] - r[1])
    return gamma, gamma_dd, sus[:, 3]


def _blowing_part(h: Any, hdr: Any, clocks: dict[str, ClockAlignment], t: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """C_mu right, left (linear interpolation) and the command (zero-order hold, so that
    steps stay sharp) at the acquisition times ``t``."""
    bl = hdr.streams["blowing"]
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
    return cr, cl, cmd


def convert_slice(h: Any, hdr: Any, clocks: dict[str, ClockAlignment], p: Plan, a: int, b: int,
                  masked: dict[str, dict[str, Any]] | None = None
                  ) -> tuple[dict[str, np.ndarray], np.ndarray]:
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
    ea, eb = max(p.k0, a - p.halo), min(p.k1, b + p.halo)
    core = slice(a - ea, b - ea)
    t, L, phi, seeds = _daq_part(h, hdr, ea, eb, core, masked)
    gamma, gamma_dd, torque = _suspension_part(h, hdr, clocks, p, t, core, masked)
    cr, cl, cmd = _blowing_part(h, hdr, clocks, t)
    cols = dict(
        t=t, phi=phi, gamma=gamma,
        phi_d=_sg(phi, p.dt, p.w1, SG_D1_ORDER, 1, seeds),
        gamma_d=_sg(gamma, p.dt, p.w1, SG_D1_ORDER, 1, seeds),
        phi_dd=_sg(phi, p.dt, p.w2, SG_D2_ORDER, 2, seeds),
        gamma_dd=gamma_dd, cmu_right=cr, cmu_left=cl, cmu=cr - cl, cmu_command=cmd,
        motor_torque=torque,
    )
    return {k: np.ascontiguousarray(v[core]) for k, v in cols.items()}, np.ascontiguousarray(L[core])
