"""Holds and events of a run, given by the file or detected from the data.

Holds come from ``/setpoints``; each :class:`Hold` also carries the measured mean
attitude over its *analysis window*, the middle of the hold: from ``t_start + 20 %`` of
its length to ``t_end - 10 %`` (:func:`hold_window`). The start is skipped because the
lock and the blowing settle there, the very end in case the next move starts early.

Events (``release``, ``step``, ``stop``) come from ``/events`` (source ``"given"``);
when the file has none of a label that the kind of run should have, it is detected from
the data (source ``"detected"``):

* ``release`` (free, closed_loop): the measured gamma acceleration (accelerometers, no
  differentiation delay) leaves its locked baseline (first 0.2 s) by more than 8 noise
  standard deviations for 20 ms; the onset is the last sample before that where it was
  within 3 standard deviations. If gamma does not accelerate (gamma locked), the onset of
  the phi (or gamma) excursion is found by fitting ``sqrt|x - x0|`` linearly in time
  (a constant acceleration gives a parabola) and taking its zero.
* ``stop``: after release, the first time ``|phi|`` or ``|gamma|`` comes within 0.3 deg
  of its stop limit, or, failing that and only when the file has no ``/events`` at all,
  the motion is arrested abruptly (both rates fall below 0.05 rad/s within 50 ms of a
  speed above 0.2 rad/s and stay there for 100 ms, after the attitude has moved by more
  than 2 deg). A file that gives its events and no stop did not stop: a stable run
  settles smoothly and is not cut short.
* ``step`` (step runs): the first time the command has moved by half of its largest
  change from its initial value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HOLD_SKIP_START = 0.2
HOLD_SKIP_END = 0.1
BASELINE_S = 0.2
STOP_MARGIN = np.radians(0.3)


@dataclass(frozen=True)
class Hold:
    """One held condition (a row of ``/setpoints``), SI and radians.

    Attributes
    ----------
    t_start, t_end : float
        Hold interval on the acquisition clock [s].
    phi_set, gamma_set : float
        Where the model was locked [rad].
    cmu_right, cmu_left : float
        Blowing held (static) or before the step (step) [-].
    phi_mean, gamma_mean : float
        Measured mean attitude over the analysis window [rad] (NaN if no data).
    """

    t_start: float
    t_end: float
    phi_set: float
    gamma_set: float
    cmu_right: float
    cmu_left: float
    phi_mean: float
    gamma_mean: float

    def to_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class Event:
    """A labelled instant on the acquisition clock.

    Attributes
    ----------
    label : str
        ``"release"``, ``"step"`` or ``"stop"``.
    t : float
        Time [s].
    source : str
        ``"given"`` (from ``/events``) or ``"detected"``.
    """

    label: str
    t: float
    source: str

    def __iter__(self):  # so that ``label, t, source = event`` works
        return iter((self.label, self.t, self.source))


def hold_window(t_start: float, t_end: float) -> tuple[float, float]:
    """Analysis window of a hold: its middle [s] (see the module docstring)."""
    d = t_end - t_start
    return t_start + HOLD_SKIP_START * d, t_end - HOLD_SKIP_END * d


def make_holds(setpoints: dict[str, np.ndarray] | None, t: np.ndarray, phi: np.ndarray,
               gamma: np.ndarray) -> tuple[Hold, ...]:
    """Holds from the (file-unit) setpoints with measured mean attitudes."""
    if setpoints is None:
        return ()
    out = []
    for i in range(setpoints["t_start"].size):
        t0, t1 = float(setpoints["t_start"][i]), float(setpoints["t_end"][i])
        a, b = hold_window(t0, t1)
        m = (t >= a) & (t <= b)
        # masked (clipped) samples are skipped; NaN when nothing is left
        fp, fg = phi[m][np.isfinite(phi[m])], gamma[m][np.isfinite(gamma[m])]
        pm = float(np.mean(fp)) if fp.size else float("nan")
        gm = float(np.mean(fg)) if fg.size else float("nan")
        out.append(Hold(t0, t1, float(np.radians(setpoints["phi_deg"][i])),
                        float(np.radians(setpoints["gamma_deg"][i])),
                        float(setpoints["cmu_right"][i]), float(setpoints["cmu_left"][i]),
                        pm, gm))
    return tuple(out)


def hold_index(t: np.ndarray, holds: tuple[Hold, ...]) -> np.ndarray:
    """Index of the hold each sample is in (-1 outside any hold)."""
    idx = np.full(t.size, -1, dtype=np.int64)
    for i, h in enumerate(holds):
        idx[(t >= h.t_start) & (t <= h.t_end)] = i
    return idx


# --------------------------------------------------------------------------- detection


def _baseline(t: np.ndarray, x: np.ndarray) -> tuple[float, float, np.ndarray]:
    m = t <= t[0] + BASELINE_S
    if m.sum() < 20:
        m = np.arange(t.size) < max(20, t.size // 10)
    base = float(np.median(x[m]))
    sd = float(1.4826 * np.median(np.abs(x[m] - base))) or float(np.std(x[m])) or 1e-12
    return base, sd, m


def _sustained(flag: np.ndarray, n: int, start: int = 0) -> int | None:
    """First index >= start where flag holds for n consecutive samples."""
    if n <= 1:
        k = np.flatnonzero(flag[start:])
        return int(k[0]) + start if k.size else None
    c = np.convolve(flag[start:].astype(int), np.ones(n, int), "valid")
    k = np.flatnonzero(c == n)
    return int(k[0]) + start if k.size else None


def _accel_onset(t: np.ndarray, acc: np.ndarray, dt: float) -> float | None:
    n = max(1, int(round(0.005 / dt)))
    sm = np.convolve(acc, np.ones(n) / n, "same")
    base, sd, m = _baseline(t, sm)
    dev = np.abs(sm - base)
    start = int(np.flatnonzero(m)[-1]) + 1
    k = _sustained(dev > max(8 * sd, 0.2), max(2, int(round(0.02 / dt))), start)
    if k is None:
        return None
    quiet = np.flatnonzero(dev[:k] < 3 * sd)
    j = int(quiet[-1]) if quiet.size else k
    # The smoothing spreads the edge over n samples: report the middle of the rise.
    return float(t[min(j + 1, t.size - 1)])


def _excursion_onset(t: np.ndarray, x: np.ndarray) -> float | None:
    base, sd, m = _baseline(t, x)
    dev = np.abs(x - base)
    start = int(np.flatnonzero(m)[-1]) + 1
    dt = float(np.median(np.diff(t)))
    k = _sustained(dev > max(10 * sd, np.radians(0.3)), max(2, int(round(0.02 / dt))), start)
    if k is None:
        return None
    # Fit sqrt(dev) = c (t - t_r) on the early rise, from 3 sd up to the detection.
    lo = np.flatnonzero(dev[:k] < 3 * sd)
    i0 = int(lo[-1]) if lo.size else start
    i1 = min(t.size, k + int(round(0.05 / dt)))
    sel = slice(i0, i1)
    if i1 - i0 < 5:
        return float(t[i0])
    p = np.polyfit(t[sel], np.sqrt(dev[sel]), 1)
    if p[0] <= 0:
        return float(t[i0])
    return float(np.clip(-p[1] / p[0], t[0], t[k]))


def detect_release(t: np.ndarray, phi: np.ndarray, gamma: np.ndarray,
                   gamma_dd: np.ndarray) -> float | None:
    """Time the model is let go [s], or None if it never moves (see module docstring)."""
    dt = float(np.median(np.diff(t)))
    ta = _accel_onset(t, gamma_dd, dt)
    if ta is not None:
        return ta
    cands = [c for c in (_excursion_onset(t, phi), _excursion_onset(t, gamma)) if c is not None]
    return min(cands) if cands else None


def detect_stop(t: np.ndarray, phi: np.ndarray, gamma: np.ndarray, phi_d: np.ndarray,
                gamma_d: np.ndarray, phi_limit: float, gamma_limit: float,
                t_release: float, allow_arrest: bool = True) -> float | None:
    """Time the motion reaches a stop or is arrested [s], or None.

    An arrest away from the limits counts only with ``allow_arrest`` and only when it is
    abrupt (the speed exceeded 0.2 rad/s in the 50 ms before): a stable run that settles
    slows down smoothly and is not stopped."""
    after = t > t_release
    hit = after & ((np.abs(phi) >= phi_limit - STOP_MARGIN) |
                   (np.abs(gamma) >= gamma_limit - STOP_MARGIN))
    k = _sustained(hit, 2)
    if k is not None:
        return float(t[k])
    dt = float(np.median(np.diff(t)))
    i_r = int(np.searchsorted(t, t_release))
    moved = np.maximum.accumulate(np.hypot(phi - phi[i_r], gamma - gamma[i_r])) > np.radians(2)
    if not allow_arrest:
        return None
    speed = np.hypot(phi_d, gamma_d)
    w = max(1, int(round(0.05 / dt)))
    recent = np.array([speed[max(0, i - w): i + 1].max() for i in range(speed.size)]) > 0.2
    still = after & moved & (np.abs(phi_d) < 0.05) & (np.abs(gamma_d) < 0.05) & recent
    k = _sustained(still, 2)
    if k is None:
        return None
    # sustained: the rates stay low for 100 ms after the arrest
    n = max(2, int(round(0.1 / dt)))
    tail = slice(k, min(k + n, speed.size))
    return float(t[k]) if np.all(speed[tail] < 0.05) else None


def detect_step(t: np.ndarray, command: np.ndarray) -> float | None:
    """Time the blowing command steps [s], or None if it never changes."""
    dev = command - command[0]
    big = float(np.max(np.abs(dev)))
    if big < 1e-4:
        return None
    k = np.flatnonzero(np.abs(dev) >= 0.5 * big)
    return float(t[k[0]])
