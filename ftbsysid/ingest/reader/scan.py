"""The validation pass over the time series, slice by slice, keeping only what is small.

The pass keeps the sync transitions, the median interval, the gaps and the extremes of the
ADC channels, so that its memory does not grow with the run's length.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import h5py
import numpy as np

from .checker import Checker
from .contract import ADC_CHANNELS, CLIP_MIN_SAMPLES, CLIP_PILEUP, GAP_FACTOR, SCAN_CHUNK


class Extremes:
    """Top two and bottom two distinct values of a channel with their counts, mergeable
    over chunks (exact: a global top-two value is a top-two value of every chunk that
    holds it), plus how many first differences are zero away from the extremes."""

    def __init__(self) -> None:
        self.top: dict[float, list[int]] = {}   # value -> [count, zero diffs at it]
        self.bot: dict[float, list[int]] = {}
        self.n_diff = 0
        self.n_zero = 0

    def add(self, x: np.ndarray) -> None:
        if x.size == 0:
            return
        d0 = np.diff(x) == 0
        self.n_diff += d0.size
        self.n_zero += int(d0.sum())
        for store, sign in ((self.top, 1.0), (self.bot, -1.0)):
            y = sign * x
            v1 = float(y.max())
            at1 = y == v1
            vals = [(v1, at1)]
            rest = y[~at1]
            if rest.size:
                v2 = float(rest.max())
                vals.append((v2, y == v2))
            for v, at in vals:
                e = store.setdefault(sign * v, [0, 0])
                e[0] += int(at.sum())
                e[1] += int((d0 & at[1:]).sum())
            keep = sorted(store, key=lambda k: -sign * k)[:2]
            for k in list(store):
                if k not in keep:
                    del store[k]

    def limit(self, which: str) -> tuple[float, int] | None:
        """(value, count) when the channel piles up at its max ("hi") or min ("lo")."""
        store, sign = (self.top, 1.0) if which == "hi" else (self.bot, -1.0)
        if len(store) < 2:  # a constant channel is stuck, not clipped
            return None
        (v1, (n1, z1)), (v2, (n2, z2)) = sorted(store.items(), key=lambda kv: -sign * kv[0])
        other = self.top if which == "lo" else self.bot
        z_other = max(other.values(), key=lambda e: e[0])[1] if other else 0
        flat_elsewhere = self.n_zero - z1 - z_other
        moving = self.n_diff - z1 - z_other
        # A noise-free (quantised, slowly varying) channel stays on one code for long
        # stretches anyway: the pile-up says nothing there.
        if moving <= 0 or flat_elsewhere > 0.5 * moving:
            return None
        if n1 >= CLIP_MIN_SAMPLES and n1 >= CLIP_PILEUP * n2:
            return v1, n1
        return None


@dataclass(frozen=True)
class StreamInfo:
    """What the validation pass learnt about one computer's group (small, any run length).

    Attributes
    ----------
    name : str
    rate_hz : float
        Nominal rate from the file [Hz].
    n : int
        Number of samples.
    t_first, t_last : float
        First and last sample time, own clock [s].
    dt : float
        Median sample interval [s] (median of the per-chunk medians).
    trans_t, trans_rising : numpy.ndarray
        Sync transitions (midpoints, own clock [s]) and their polarity.
    gaps : numpy.ndarray
        Indices i with ``t[i+1] - t[i] > GAP_FACTOR * dt``.
    gap_dt : numpy.ndarray
        Their lengths [s].
    clip : dict
        ADC channel label -> ``{"hi": value or None, "lo": value or None, "n": count}``
        for channels that pile up at an extreme (clipped at the ADC limit).
    minima : dict
        Channel dataset -> its smallest value.
    constant : dict
        ADC channel label -> its one value, for channels that never change (dead).
    """

    name: str
    rate_hz: float
    n: int
    t_first: float
    t_last: float
    dt: float
    trans_t: np.ndarray
    trans_rising: np.ndarray
    gaps: np.ndarray
    gap_dt: np.ndarray
    clip: dict[str, dict[str, Any]]
    minima: dict[str, float] = field(default_factory=dict)
    constant: dict[str, float] = field(default_factory=dict)


def stream_header(c: Checker, h: h5py.File, name: str,
                   spec: Mapping[str, int | None]) -> tuple[h5py.Group, float, int]:
    """Group, rate and length of a stream; dtypes, shapes and lengths checked, no data read."""
    where = f"/{name}"
    g = c.group(h, name)
    rate = c.num_attr(g, "rate_hz", where, big=1e7)
    if not rate > 0:
        raise c.fail(f"{where}@rate_hz", f"must be > 0, got {rate!r}")
    t = c.numeric_ds(g, "t", where)
    n = t.shape[0]
    if n < 2:
        raise c.fail(f"{where}/t", f"too short ({n} samples)")
    for k, nc in spec.items():
        d = c.numeric_ds(g, k, where, ncols=nc)
        if d.shape[0] != n:
            raise c.fail(f"{where}/{k}", f"length {d.shape[0]} differs from {where}/t length {n}")
    d = c.dataset(g, "sync", where)
    if d.dtype.kind not in "iub":
        raise c.fail(f"{where}/sync", f"expected an integer or bool line, got dtype {d.dtype}")
    if d.ndim != 1:
        raise c.fail(f"{where}/sync", f"expected shape (n,), got {d.shape}")
    if d.shape[0] != n:
        raise c.fail(f"{where}/sync", f"length {d.shape[0]} differs from {where}/t length {n}")
    return g, rate, n


def read_slice(c: Checker, d: h5py.Dataset, fld: str, a: int, b: int) -> np.ndarray:
    """Samples a..b of a dataset as float64 (BadRunFile when the data cannot be read)."""
    try:
        return np.asarray(d[a:b], dtype=np.float64)
    except Exception as exc:  # truncated file: the header is there, the data not
        raise c.fail(fld, f"cannot read data ({exc})") from exc


class _Scan:
    """What the pass over one stream carries from slice to slice."""

    def __init__(self, name: str, spec: Mapping[str, int | None]) -> None:
        self.dt_med: list[tuple[float, int]] = []
        self.tr_t: list[np.ndarray] = []
        self.tr_r: list[np.ndarray] = []
        self.gaps: list[tuple[np.ndarray, np.ndarray]] = []
        self.ext = {lab: Extremes() for _, _, lab in ADC_CHANNELS[name]}
        self.mins = {k: float("inf") for k in spec}
        self.prev_t: float | None = None
        self.prev_s: int | None = None
        self.t_first = self.t_last = float("nan")

    def time(self, c: Checker, g: h5py.Group, where: str, a: int, b: int
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Samples a..b of ``t`` checked finite and increasing (across slices too); returns
        them, them with the previous slice's last sample in front, and their intervals."""
        t = read_slice(c, g["t"], f"{where}/t", a, b)
        if not np.all(np.isfinite(t)):
            i = a + int(np.flatnonzero(~np.isfinite(t))[0])
            raise c.fail(f"{where}/t", f"contains {'NaN' if np.isnan(t).any() else 'Inf'} "
                         f"(first at sample {i})")
        tt = t if self.prev_t is None else np.concatenate([[self.prev_t], t])
        dt = np.diff(tt)
        if not np.all(dt > 0):
            i = int(np.flatnonzero(dt <= 0)[0])
            i0 = a + i - (0 if self.prev_t is None else 1)
            raise c.fail(f"{where}/t", f"time not strictly increasing at sample {i0 + 1} "
                         f"({float(tt[i])!r} then {float(tt[i + 1])!r})")
        if a == 0:
            self.t_first = float(t[0])
        self.t_last = float(t[-1])
        if dt.size:
            self.dt_med.append((float(np.median(dt)), dt.size))
        return t, tt, dt

    def channels(self, c: Checker, g: h5py.Group, name: str, spec: Mapping[str, int | None],
                 a: int, b: int) -> None:
        """Samples a..b of every channel checked finite; minima and ADC extremes kept."""
        where = f"/{name}"
        for k in spec:
            x = read_slice(c, g[k], f"{where}/{k}", a, b)
            if not np.all(np.isfinite(x)):
                bad = ~np.isfinite(x)
                i = a + int(np.flatnonzero(bad.reshape(len(x), -1).any(axis=1))[0])
                kind = "NaN" if np.isnan(x).any() else "Inf"
                raise c.fail(f"{where}/{k}", f"contains {kind} (first at sample {i})")
            if x.size:
                self.mins[k] = min(self.mins[k], float(x.min()))
            for ds, col, lab in ADC_CHANNELS[name]:
                if ds == k:
                    self.ext[lab].add(x if col is None else x[:, col])

    def sync(self, c: Checker, g: h5py.Group, where: str, a: int, b: int,
             tt: np.ndarray) -> np.ndarray:
        """Samples a..b of ``sync`` checked in {0, 1}; their transitions kept."""
        try:
            s = np.asarray(g["sync"][a:b])
        except Exception as exc:
            raise c.fail(f"{where}/sync", f"cannot read data ({exc})") from exc
        if s.size and not np.all((s == 0) | (s == 1)):
            bad = s[(s != 0) & (s != 1)][0]
            raise c.fail(f"{where}/sync", f"values must be 0 or 1, found {bad.item()!r}")
        s = s.astype(np.int8)
        ss = s if self.prev_s is None else np.concatenate([[self.prev_s], s]).astype(np.int8)
        i = np.flatnonzero(np.diff(ss) != 0)
        self.tr_t.append(0.5 * (tt[i] + tt[i + 1]))
        self.tr_r.append(ss[i + 1] == 1)
        return s

    def gap_candidates(self, dt: np.ndarray, a: int) -> None:
        """Intervals that may be gaps; the global median, known at the end, decides (a
        slice whose median is 10 % off the run's would mean a changing rate anyway)."""
        if dt.size:
            k = np.flatnonzero(dt > 0.9 * GAP_FACTOR * self.dt_med[-1][0])
            self.gaps.append((k + a - (0 if self.prev_t is None else 1), dt[k]))

    def median_dt(self) -> float:
        """The median of the per-slice medians: one value however the run is read later."""
        vals = np.array([m for m, _ in self.dt_med])
        return float(np.median(vals)) if vals.size else float("nan")

    def gaps_beyond(self, med: float) -> tuple[np.ndarray, np.ndarray]:
        """Indices and lengths [s] of the intervals longer than ``GAP_FACTOR * med``."""
        gi, gd = [], []
        for idx, dts in self.gaps:
            k = dts > GAP_FACTOR * med
            gi.append(idx[k])
            gd.append(dts[k])
        gi_a = np.concatenate(gi).astype(np.int64) if gi else np.zeros(0, np.int64)
        gd_a = np.concatenate(gd) if gd else np.zeros(0)
        return gi_a, gd_a

    def clipped(self) -> dict[str, dict[str, Any]]:
        """ADC channels that pile up at an extreme (see :class:`StreamInfo`)."""
        clip: dict[str, dict[str, Any]] = {}
        for lab, e in self.ext.items():
            hi, lo = e.limit("hi"), e.limit("lo")
            if hi or lo:
                clip[lab] = {"hi": hi[0] if hi else None, "lo": lo[0] if lo else None,
                             "n": (hi[1] if hi else 0) + (lo[1] if lo else 0)}
        return clip

    def constant(self) -> dict[str, float]:
        """ADC channels holding one value over the whole stream (a dead bridge or sensor)."""
        return {lab: next(iter(e.top)) for lab, e in self.ext.items() if len(e.top) == 1}


def scan_stream(c: Checker, g: h5py.Group, name: str, rate: float, n: int,
                spec: Mapping[str, int | None], chunk: int = SCAN_CHUNK) -> StreamInfo:
    """One pass over a stream in chunks: validate the data, keep what is small.

    Checks ``t`` finite and strictly increasing, every channel finite, ``sync`` in {0, 1};
    collects the sync transitions, the gaps, the median interval and the extremes of the
    ADC channels (clipping).

    Parameters
    ----------
    c : Checker
        The file's checker (errors and warnings).
    g : h5py.Group
        The stream's group.
    name : str
        ``"daq"``, ``"suspension"`` or ``"blowing"``.
    rate : float
        Nominal rate from the file [Hz].
    n : int
        Number of samples.
    spec : mapping
        Channel datasets -> columns (``STREAM_SPECS[name]``).
    chunk : int
        Samples read at a time.

    Returns
    -------
    StreamInfo
    """
    where = f"/{name}"
    st = _Scan(name, spec)
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        t, tt, dt = st.time(c, g, where, a, b)
        st.channels(c, g, name, spec, a, b)
        s = st.sync(c, g, where, a, b, tt)
        st.gap_candidates(dt, a)
        st.prev_t, st.prev_s = float(t[-1]), int(s[-1])
    med = st.median_dt()
    gi_a, gd_a = st.gaps_beyond(med)
    if abs(med * rate - 1.0) > 0.01:
        c.warn(f"{where}@rate_hz", f"rate_hz={rate:g} but the median sample interval "
               f"is {med * 1e3:.4g} ms; using the time stamps")
    if gi_a.size:
        j = int(np.argmax(gd_a))
        c.warn(f"{where}/t", f"{gi_a.size} gap(s) in time (dropped samples; largest "
               f"{gd_a[j] * 1e3:.4g} ms after t={float(g['t'][int(gi_a[j])]):.4f} s): "
               "samples that depend on them are masked (NaN)")
    return StreamInfo(name, rate, n, st.t_first, st.t_last, med,
                      np.concatenate(st.tr_t) if st.tr_t else np.zeros(0),
                      np.concatenate(st.tr_r) if st.tr_r else np.zeros(0, bool), gi_a, gd_a,
                      st.clipped(), st.mins, st.constant())
