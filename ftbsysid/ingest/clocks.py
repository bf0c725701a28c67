"""Put another computer's clock on the acquisition clock by matching sync transitions.

The acquisition computer drives a pseudo-random TTL line (a transition every 10 to
100 ms); each computer samples it on its own clock. A transition is located at the
midpoint of the two samples that bracket it (error uniform within +-half a sample
period), with its polarity (rising/falling). The clock model is affine,

    t_acq = offset_s + (1 + drift_ppm * 1e-6) * t_other,

and is found in three steps:

1. **Coarse offset (voting).** A chunk of ~64 consecutive transitions of the other
   computer is compared with every acquisition transition of the same polarity within
   ``MAX_OFFSET_S`` (600 s) of it: every
   pair gives a candidate offset, and the candidate that is confirmed by the most chunk
   transitions (within a tolerance of about a sample period) wins. Because the intervals
   are pseudo-random, a wrong offset collects only a few chance coincidences; the winner
   must beat the best candidate further than 20 ms away by a factor two, otherwise the
   match is ambiguous. Three chunks (at 25, 50 and 75 % of the run) are tried and the
   best-scoring one is used, so a partial overlap of the recordings does not matter.
2. **Pairing.** Starting around the chunk, each transition is paired with the nearest
   same-polarity acquisition transition predicted by the current fit, the window doubles
   and the line is refitted until all transitions are covered. Same-polarity transitions
   are at least 20 ms apart, so a pairing tolerance of a few ms is unambiguous even
   before the drift is known.
3. **Least squares** on the pairs, repeated after dropping pairs further than
   ``1.25 *`` the slower sample period from the line (missing or spurious transitions).

A :class:`~ftbsysid.ingest.errors.ClockSyncError` is raised when a line has too few
transitions (or is stuck), when no unambiguous coarse match exists, when too small a
fraction of the transitions in the common interval can be paired, or when the residual
RMS exceeds about half the slower sample period (the quantisation alone gives about
0.3 of it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import ClockSyncError

MIN_TRANSITIONS = 10
#: Largest clock offset searched for [s] (the format promises "up to a few seconds").
MAX_OFFSET_S = 600.0
_CHUNK = 64
_SEPARATION_S = 0.020  # two same-polarity transitions are at least 2 x 10 ms apart


@dataclass(frozen=True)
class ClockAlignment:
    """Affine map from a computer's clock to the acquisition clock.

    Attributes
    ----------
    offset_s : float
        Acquisition time at other-clock time 0 [s].
    drift_ppm : float
        Rate difference: ``t_acq = offset_s + (1 + drift_ppm * 1e-6) * t_other`` [ppm].
    residual_rms_s, residual_max_s : float
        RMS and largest absolute residual of the matched transitions [s].
    n_matched : int
        Number of transitions paired and used in the fit.
    center_s : float
        Other-clock time about which the uncertainty is given (the centre of the
        matched transitions) [s].
    stderr_center_s : float
        Standard error of the mapped time at ``center_s`` [s] (the residual rms as the
        timing noise of one transition pair, the drift prior included).
    stderr_drift_ppm : float
        Standard error of the drift [ppm].
    """

    offset_s: float
    drift_ppm: float
    residual_rms_s: float
    residual_max_s: float
    n_matched: int
    center_s: float = 0.0
    stderr_center_s: float = float("nan")
    stderr_drift_ppm: float = float("nan")

    def to_acq(self, t_other: np.ndarray) -> np.ndarray:
        """Map other-clock times [s] onto the acquisition clock [s]."""
        return self.offset_s + (1.0 + self.drift_ppm * 1e-6) * np.asarray(t_other, float)

    def stderr_at(self, t_acq: float | np.ndarray) -> float | np.ndarray:
        """Standard error of the map at acquisition times ``t_acq`` [s].

        The offset at the centre and the drift are independent in a fit centred
        there, so ``var = se_c^2 + (se_k (t - t_c))^2``. NaN for an alignment read
        back without its uncertainty.
        """
        dt = np.asarray(t_acq, float) - self.to_acq(self.center_s)
        out = np.sqrt(self.stderr_center_s ** 2 + (self.stderr_drift_ppm * 1e-6 * dt) ** 2)
        return float(out) if out.ndim == 0 else out

    def to_dict(self) -> dict[str, float | int]:
        return {k: (int(v) if k == "n_matched" else float(v)) for k, v in asdict(self).items()}

    @classmethod
    def identity(cls) -> "ClockAlignment":
        return cls(0.0, 0.0, 0.0, 0.0, 0)


def transitions(t: np.ndarray, sync: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Locate the transitions of a sampled 0/1 line.

    Parameters
    ----------
    t : numpy.ndarray
        (n,) sample times [s].
    sync : numpy.ndarray
        (n,) line values in {0, 1}.

    Returns
    -------
    times : numpy.ndarray
        Midpoints of the bracketing samples [s].
    rising : numpy.ndarray
        True for 0 -> 1 transitions.
    """
    s = np.asarray(sync).astype(np.int8)
    i = np.flatnonzero(np.diff(s) != 0)
    t = np.asarray(t, float)
    return 0.5 * (t[i] + t[i + 1]), s[i + 1] == 1


def _coarse(ta: np.ndarray, ra: np.ndarray, tb: np.ndarray, rb: np.ndarray, tol: float,
            path: str, field: str) -> tuple[float, int, int]:
    """Best coarse offset (t_acq - t_other) and its score over a few chunks."""
    best = (0.0, -1, 0, 0)  # offset, score, second, chunk size
    n = tb.size
    m = min(_CHUNK, n)
    for frac in (0.5, 0.25, 0.75):
        i0 = int(np.clip(round(frac * n - m / 2), 0, n - m))
        cand = []
        for pol in (True, False):
            sel_b = tb[i0:i0 + m][rb[i0:i0 + m] == pol]
            a = ta[ra == pol]
            if sel_b.size:
                # Offsets beyond MAX_OFFSET_S are not considered: it keeps the vote's
                # memory bounded on long runs (the format promises a few seconds).
                a = a[(a >= sel_b[0] - MAX_OFFSET_S) & (a <= sel_b[-1] + MAX_OFFSET_S)]
            if sel_b.size and a.size:
                cand.append((a[None, :] - sel_b[:, None]).ravel())
        if not cand:
            continue
        d = np.sort(np.concatenate(cand))
        # Score of each candidate: pairs within +-tol of it (each chunk transition can
        # contribute at most once because same-polarity transitions are >= 20 ms apart).
        score = np.searchsorted(d, d + tol, "right") - np.searchsorted(d, d - tol, "left")
        k = int(np.argmax(score))
        far = np.abs(d - d[k]) > _SEPARATION_S
        second = int(score[far].max()) if far.any() else 0
        if score[k] > best[1]:
            # Use the median of the supporting candidates: less biased than one pair.
            sup = d[np.abs(d - d[k]) <= tol]
            best = (float(np.median(sup)), int(score[k]), second, m)
    off, score, second, m = best
    if score < max(MIN_TRANSITIONS, 0.5 * m) or second > 0.5 * score:
        raise ClockSyncError(path, field, f"no unambiguous match of the sync transitions "
                             f"with /daq/sync (best offset {off:+.4f} s supported by {score} "
                             f"of {m} transitions, next best by {second})")
    return off, score, m


def _pair(ta, ra, tb, rb, off, k, tol):
    """Indices (ia, ib) of one-to-one same-polarity pairs within tol of the prediction."""
    ia_all, ib_all, err_all = [], [], []
    for pol in (True, False):
        ja = np.flatnonzero(ra == pol)
        jb = np.flatnonzero(rb == pol)
        if ja.size == 0 or jb.size == 0:
            continue
        a = ta[ja]
        pred = off + k * tb[jb]
        pos = np.clip(np.searchsorted(a, pred), 1, a.size - 1) if a.size > 1 else np.zeros(jb.size, int)
        if a.size > 1:
            left = pos - 1
            use_left = np.abs(a[left] - pred) < np.abs(a[pos] - pred)
            pos = np.where(use_left, left, pos)
        err = np.abs(a[pos] - pred)
        ok = err <= tol
        ia_all.append(ja[pos[ok]])
        ib_all.append(jb[ok])
        err_all.append(err[ok])
    if not ia_all:
        return np.array([], int), np.array([], int)
    ia = np.concatenate(ia_all)
    ib = np.concatenate(ib_all)
    err = np.concatenate(err_all)
    # One-to-one: when two transitions claim the same acquisition transition, keep the
    # closer one.
    order = np.lexsort((err, ia))
    ia, ib = ia[order], ib[order]
    keep = np.ones(ia.size, bool)
    keep[1:] = ia[1:] != ia[:-1]
    return ia[keep], ib[keep]


#: Prior on the drift: the format promises at most 100 ppm.
DRIFT_PRIOR_PPM = 100.0


def _uncertainty(xb: np.ndarray, sigma_t: float) -> tuple[float, float]:
    """Standard errors of the map at the mean of ``xb`` [s] and of the rate [-] of
    :func:`_fit`'s least squares, with timing noise ``sigma_t`` per transition pair and
    the drift prior. Centred at the mean the normal matrix is diagonal:
    ``n / sigma_t^2`` and ``sum((xb - mean)^2) / sigma_t^2 + 1 / sk^2``."""
    d = np.asarray(xb, float) - float(np.mean(xb))
    sk = DRIFT_PRIOR_PPM * 1e-6
    return float(sigma_t / np.sqrt(d.size)), float(1.0 / np.sqrt((d * d).sum() / sigma_t ** 2 + 1.0 / sk ** 2))


def _fit(xa: np.ndarray, xb: np.ndarray, b0: float, sigma_t: float) -> tuple[float, float]:
    """Least squares xa = off + k * xb, centred at b0 for conditioning.

    A Gaussian prior k - 1 ~ N(0, DRIFT_PRIOR_PPM) regularises the drift: on a run of two
    seconds with 40 transitions quantised to 2 ms the data alone leave the drift
    uncertain by a few hundred ppm, which the prior brings back to the format's range;
    on long runs the data dominate. ``sigma_t`` is the timing noise of one transition
    pair [s] (the sample quantisation of both clocks).
    """
    if xb.size < 2 or np.ptp(xb) == 0:
        return float(np.mean(xa - xb)), 1.0
    w = 1.0 / sigma_t
    sk = DRIFT_PRIOR_PPM * 1e-6
    A = np.vstack([np.column_stack([np.ones_like(xb), xb - b0]) * w, [0.0, 1.0 / sk]])
    y = np.concatenate([xa * w, [1.0 / sk]])
    c, *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(c[0] - c[1] * b0), float(c[1])


#: Consecutive unmatched acquisition transitions that mean a clock jump (with the other
#: side's transitions unmatched there too): a sporadic glitch never makes four in a row.
JUMP_RUN = 4


def _runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs of the runs of True in flag."""
    d = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _check_no_jump(ta: np.ndarray, tb_acq: np.ndarray, ia: np.ndarray, ib: np.ndarray,
                   lo: float, hi: float, path: str, field: str) -> None:
    """Refuse a clock that steps during the run.

    With the right affine map the unmatched transitions are sporadic. A run of at least
    JUMP_RUN consecutive unmatched acquisition transitions, with at least two unmatched
    transitions of the other computer in the same span, means one of the clocks jumped
    (its data from there on would be put at the wrong time). Dropped samples on one side
    leave the other side's transitions unmatched, but not both sides'."""
    ua = np.ones(ta.size, bool)
    ua[ia] = False
    ua &= (ta >= lo) & (ta <= hi)
    ub = np.ones(tb_acq.size, bool)
    ub[ib] = False
    ub &= (tb_acq >= lo) & (tb_acq <= hi)
    tbu = np.sort(tb_acq[ub])
    for a, z in _runs(ua):
        if z - a < JUMP_RUN:
            continue
        t0, t1 = ta[a], ta[z - 1]
        nb = int(np.searchsorted(tbu, t1, "right") - np.searchsorted(tbu, t0, "left"))
        if nb >= 2:
            raise ClockSyncError(path, field, f"the clocks stop matching at t = {t0:.4f} s "
                                 f"(acquisition clock): {z - a} consecutive sync transitions "
                                 f"to {t1:.4f} s find no partner; a clock jumped")


def align(t_acq: np.ndarray, sync_acq: np.ndarray, t_other: np.ndarray,
          sync_other: np.ndarray, *, path: str = "<memory>",
          field: str = "/other/sync") -> ClockAlignment:
    """Align another computer's clock to the acquisition clock.

    Parameters
    ----------
    t_acq, sync_acq : numpy.ndarray
        Acquisition sample times [s] and its sync line.
    t_other, sync_other : numpy.ndarray
        The other computer's sample times [s] (own clock) and its sync line.
    path, field : str
        Used in error messages (file and e.g. ``/suspension/sync``).

    Returns
    -------
    ClockAlignment

    Raises
    ------
    ClockSyncError
        Too few transitions, stuck line, ambiguous or inconsistent match, residual
        too large.
    """
    ta, ra = transitions(t_acq, sync_acq)
    tb, rb = transitions(t_other, sync_other)
    return align_transitions(ta, ra, tb, rb, float(np.median(np.diff(t_acq))),
                             float(np.median(np.diff(t_other))), path=path, field=field)


def align_transitions(ta: np.ndarray, ra: np.ndarray, tb: np.ndarray, rb: np.ndarray,
                      dt_a: float, dt_b: float, *, path: str = "<memory>",
                      field: str = "/other/sync") -> ClockAlignment:
    """:func:`align` from the transitions (:func:`transitions`) and the median sample
    intervals [s] of both lines: what a chunked read of a long run keeps."""
    for name, tt in (("/daq/sync", ta), (field, tb)):
        if tt.size < MIN_TRANSITIONS:
            what = "stuck line: no transitions" if tt.size == 0 else f"only {tt.size} transitions"
            raise ClockSyncError(path, name, f"{what}; at least {MIN_TRANSITIONS} are needed "
                                 "to match clocks")
    dt_slow = max(dt_a, dt_b)
    sig_t = float(np.sqrt((dt_a**2 + dt_b**2) / 12.0))
    tol_c = dt_a / 2 + dt_b / 2 + 0.5e-3
    off, _, m = _coarse(ta, ra, tb, rb, tol_c, path, field)
    k = 1.0
    # Pairing tolerance: the quantisation plus what a 100 ppm drift error can add
    # before the first refit, kept well under the 20 ms same-polarity separation.
    tol_p = min(dt_a / 2 + dt_b / 2 + 3e-3, 0.45 * _SEPARATION_S)
    centre = float(np.median(tb))
    half = max(2.0, 0.5 * (tb[-1] - tb[0]) / 8)
    ia = ib = np.array([], int)
    while True:
        inwin = np.abs(tb - centre) <= half
        ia, ib = _pair(ta, ra, tb[inwin], rb[inwin], off, k, tol_p)
        ib = np.flatnonzero(inwin)[ib]
        if ia.size >= 2:
            off, k = _fit(ta[ia], tb[ib], centre, sig_t)
        if inwin.all():
            break
        half *= 2
    # Final pairing with the full fit, then trim outliers and refit.
    tol_f = 1.25 * dt_slow
    for _ in range(3):
        ia, ib = _pair(ta, ra, tb, rb, off, k, tol_f)
        if ia.size < MIN_TRANSITIONS:
            break
        off, k = _fit(ta[ia], tb[ib], centre, sig_t)
        res = ta[ia] - (off + k * tb[ib])
        good = np.abs(res) <= tol_f
        if good.all():
            break
        off, k = _fit(ta[ia[good]], tb[ib[good]], centre, sig_t)
    n = int(ia.size)
    # How many transitions each side has in the common interval.
    tb_acq = off + k * tb
    lo, hi = max(ta[0], tb_acq[0]), min(ta[-1], tb_acq[-1])
    na = int(np.count_nonzero((ta >= lo) & (ta <= hi)))
    nb = int(np.count_nonzero((tb_acq >= lo) & (tb_acq <= hi)))
    need = max(MIN_TRANSITIONS, int(np.ceil(0.7 * max(na, nb))))
    if n < need:
        raise ClockSyncError(path, field, f"no consistent match: only {n} transitions paired "
                             f"of {na} (acquisition) and {nb} ({field}) in the common "
                             "interval")
    _check_no_jump(ta, tb_acq, ia, ib, lo, hi, path, field)
    res = ta[ia] - (off + k * tb[ib])
    rms = float(np.sqrt(np.mean(res**2)))
    mx = float(np.max(np.abs(res)))
    drift_ppm = (k - 1.0) * 1e6
    if rms > 0.5 * dt_slow or abs(drift_ppm) > 1000:
        raise ClockSyncError(path, field, f"residual too large: rms {rms * 1e3:.3g} ms, max "
                             f"{mx * 1e3:.3g} ms for a slower sample period of "
                             f"{dt_slow * 1e3:.3g} ms (drift {drift_ppm:.1f} ppm)")
    t_c = float(np.mean(tb[ib]))
    se_c, se_k = _uncertainty(tb[ib], max(rms, 1e-9))
    return ClockAlignment(offset_s=off, drift_ppm=drift_ppm, residual_rms_s=rms,
                          residual_max_s=mx, n_matched=n, center_s=t_c,
                          stderr_center_s=se_c, stderr_drift_ppm=se_k * 1e6)
