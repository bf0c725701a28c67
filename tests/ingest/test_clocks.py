"""Clock alignment on synthetic sync trains (fixed seeds)."""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.ingest import ClockSyncError, align


def train(rng, duration: float) -> np.ndarray:
    """Transition times [s, acquisition clock]: pseudo-random, every 10 to 100 ms."""
    gaps = rng.uniform(0.010, 0.100, size=int(duration / 0.010) + 10)
    t = np.cumsum(gaps) - 0.5
    return t[t < duration + 1.0]


def sample_line(edges: np.ndarray, times_acq: np.ndarray) -> np.ndarray:
    return (np.searchsorted(edges, times_acq, side="right") % 2).astype(np.uint8)


def make(rng, offset: float, drift_ppm: float, rate: float, duration: float = 60.0,
         other_start: float = 1.3, drop: int = 0, glitches: int = 0):
    edges = train(rng, duration)
    t_acq = np.arange(0.0, duration, 1e-3) + 0.3e-3
    s_acq = sample_line(edges, t_acq)
    k = 1 + drift_ppm * 1e-6
    # The other computer's clock: t_acq = offset + k * t_other.
    t_o = other_start + np.arange(0.0, duration, 1.0 / rate)
    e_other = edges.copy()
    if drop:  # the other computer misses a few short pulses (pairs of transitions)
        idx = rng.choice(np.arange(10, e_other.size - 10, 2), size=drop, replace=False)
        e_other = np.delete(e_other, np.concatenate([idx, idx + 1]))
    s_o = sample_line(e_other, offset + k * t_o)
    if glitches:  # one-sample spikes
        j = rng.choice(s_o.size, size=glitches, replace=False)
        s_o[j] ^= 1
    return t_acq, s_acq, t_o, s_o


@pytest.mark.parametrize("seed,offset,drift,rate", [
    (1, 2.7, 100.0, 2000.0),
    (2, -3.1, -100.0, 500.0),
    (3, 0.4, 37.0, 2000.0),
    (4, -1.9, -64.0, 500.0),
    (5, 4.2, 0.0, 1000.0),
])
def test_synthetic_alignment(seed, offset, drift, rate):
    rng = np.random.default_rng(seed)
    ta, sa, to, so = make(rng, offset, drift, rate)
    a = align(ta, sa, to, so)
    print(f"seed {seed}: offset {a.offset_s:+.6f} (true {offset:+.6f}) drift "
          f"{a.drift_ppm:+.2f} (true {drift:+.2f}) rms {a.residual_rms_s * 1e3:.3f} ms")
    assert abs(a.offset_s - offset) < 0.3e-3
    assert abs(a.drift_ppm - drift) < 5.0
    assert a.residual_rms_s < 0.5 * max(1e-3, 1 / rate)
    assert a.n_matched > 500


@pytest.mark.parametrize("seed", [11, 12])
def test_missing_and_spurious_transitions(seed):
    rng = np.random.default_rng(seed)
    ta, sa, to, so = make(rng, -2.35, 80.0, 2000.0, drop=3, glitches=4)
    a = align(ta, sa, to, so)
    assert abs(a.offset_s + 2.35) < 0.3e-3
    assert abs(a.drift_ppm - 80.0) < 5.0


def test_partial_overlap():
    # The other computer starts 20 s late and covers only part of the run.
    rng = np.random.default_rng(7)
    ta, sa, to, so = make(rng, 1.1, -40.0, 500.0)
    keep = to > 25.0
    a = align(ta, sa, to[keep], so[keep])
    assert abs(a.offset_s - 1.1) < 0.3e-3
    assert abs(a.drift_ppm + 40.0) < 5.0


def test_too_few_transitions():
    rng = np.random.default_rng(8)
    ta, sa, to, so = make(rng, 1.0, 0.0, 2000.0, duration=0.3)
    with pytest.raises(ClockSyncError, match="transitions"):
        align(ta, sa, to, so, path="x.h5", field="/suspension/sync")


def test_stuck_line():
    rng = np.random.default_rng(9)
    ta, sa, to, so = make(rng, 1.0, 0.0, 2000.0, duration=5.0)
    with pytest.raises(ClockSyncError, match="stuck") as ei:
        align(ta, sa, to, np.ones_like(so), path="x.h5", field="/suspension/sync")
    assert ei.value.field == "/suspension/sync"


def test_periodic_line_is_ambiguous():
    # A square wave matches at every period: there is no unambiguous offset.
    ta = np.arange(0.0, 10.0, 1e-3)
    sa = ((ta // 0.05) % 2).astype(np.uint8)
    to = np.arange(0.0, 10.0, 5e-4)
    so = (((to + 0.013) // 0.05) % 2).astype(np.uint8)
    with pytest.raises(ClockSyncError, match="unambiguous"):
        align(ta, sa, to, so)


def test_unrelated_lines():
    rng = np.random.default_rng(10)
    ta, sa, _, _ = make(rng, 0.0, 0.0, 2000.0, duration=10.0)
    _, _, to, so = make(np.random.default_rng(99), 0.0, 0.0, 2000.0, duration=10.0)
    with pytest.raises(ClockSyncError):
        align(ta, sa, to, so)


def test_stderr_of_the_map_is_calibrated():
    """``ClockAlignment.stderr_at`` against the actual error of the map, over 150 short
    alignments (5 s, sync every 10-100 ms, a 1 kHz acquisition and a 2 kHz other
    computer, random offsets, drifts and sampling phases; fixed seed).

    Each transition's time is known to within a sample on each side (uniform errors of
    1 ms and 0.5 ms: sd 0.32 ms per pair) and about 90 transitions are matched, so the
    map at the centre is good to about 0.035 ms. Honest standard errors make
    ``z = error / stderr`` have unit spread: |z| <= 1 in 68 % of cases (band 0.58-0.78,
    about +-2.6 binomial sigma for 150 draws) and |z| <= 2 in at least 90 %. A stderr
    that forgot the drift share, or counted the quantisation of one side only, fails.
    """
    rng = np.random.default_rng(2024)
    z = []
    for _ in range(150):
        offset, drift = rng.uniform(-3, 3), rng.uniform(-100, 100)
        k = 1 + drift * 1e-6
        ta, sa, to, so = make(rng, offset, drift, 2000.0, duration=5.0, other_start=rng.uniform(0, 1e-3))
        a = align(ta, sa, to, so)
        for t_acq in (a.to_acq(a.center_s), 0.5, 4.5):
            t_other = (t_acq - offset) / k
            err = float(a.to_acq(t_other)) - t_acq
            z.append(err / a.stderr_at(t_acq))
    z = np.array(z)
    c1, c2 = float(np.mean(np.abs(z) <= 1)), float(np.mean(np.abs(z) <= 2))
    print(f"|z|<=1 {c1:.2f}  |z|<=2 {c2:.2f}  std {z.std():.2f}")
    assert 0.58 <= c1 <= 0.78
    assert c2 >= 0.90
