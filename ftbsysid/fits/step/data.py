"""One step run made ready to fit: uniform grid, the step, normalised command, increments.

:func:`prepare_run` checks the run and raises a :class:`~ftbsysid.fits.step.errors.StepFitError`
naming it when it cannot be fitted (not a step run, no step, a step too small).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ftbsysid.fits.step.common import SHORT_LAGS, TWIN
from ftbsysid.fits.step.errors import NotAStepRun, StepFitError, StepNotFound, StepTooSmall
from ftbsysid.fits.step.lag import delayed_lag
from ftbsysid.uncertainty.colored import autocorrelation


def safe_key(run_id: str) -> str:
    """The run id as an identifier (for parameter names): non-word characters -> ``_``."""
    s = re.sub(r"\W", "_", str(run_id))
    return s if s and not s[0].isdigit() else f"r_{s}"


def run_label(run: Any) -> str:
    """``run_id (file name)``, how error messages name a run."""
    rid = getattr(run, "run_id", None) or "?"
    path = getattr(getattr(run, "meta", None), "path", "") or ""
    return f"{rid} ({os.path.basename(path)})" if path else str(rid)


def normalised_acf(x: np.ndarray, L: int) -> np.ndarray:
    """Autocorrelation coefficients of ``x`` about its mean at lags 0..L (lag 0 is 1;
    all 0 beyond lag 0 for fewer than 2 samples or a constant ``x``)."""
    x = np.asarray(x, float) - np.mean(x)
    out = np.zeros(L + 1)
    out[0] = 1.0
    if x.size < 2:
        return out
    R = autocorrelation(x, L)[:, 0, 0]
    if not R[0] > 0:
        return out
    out[: R.size] = R / R[0]
    return out


@dataclass(frozen=True, eq=False)
class StepData:
    """One step run, ready to fit (uniform grid, normalised command, increments).

    Attributes
    ----------
    run_id, key, file, path : str
        The run id, its identifier form (:func:`safe_key`), file name and path.
    t : ndarray
        Uniform time grid [s]; ``h`` its interval [s].
    u : ndarray
        Normalised command ``(cmd - cmd_before) / (cmd_after - cmd_before)``, before the
        timing correction.
    t_step : float
        Time of the step [s]; ``step_source`` ``"given"`` (an event) or ``"detected"``.
    cmd_before, cmd_after : float
        Commanded C_mu before and after the step [-].
    timing_shift : float
        The command is moved earlier by this [s].
    win : ndarray
        Grid indices of the fit window; ``i_step`` the first index at or after the step.
    y : dict
        Channel -> increment over the whole run relative to the pre-step mean.
    noise : dict
        Channel -> pre-step standard deviation.
    noise_rho : dict
        Channel -> pre-step autocorrelation coefficients at lags 0..SHORT_LAGS.
    n_pre : int
        Samples of the pre-step baseline.
    """

    run_id: str
    key: str
    file: str
    path: str
    t: np.ndarray
    h: float
    u: np.ndarray
    t_step: float
    step_source: str
    cmd_before: float
    cmd_after: float
    timing_shift: float
    win: np.ndarray
    i_step: int
    y: dict[str, np.ndarray]
    noise: dict[str, float]
    noise_rho: dict[str, np.ndarray]
    n_pre: int

    @property
    def step_size(self) -> float:
        """Commanded change of C_mu [-]."""
        return self.cmd_after - self.cmd_before

    def drive(self, tau: float, T_d: float) -> np.ndarray:
        """Lagged normalised command on the whole grid (lag ``tau``, dead time ``T_d`` [s])."""
        return delayed_lag(self.u, self.h, tau, T_d - self.timing_shift)


def _series(run: Any, lab: str, channels: Sequence[str]
            ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], float]:
    """Time, command and channels (with their twins) on a uniform grid, finite samples only."""
    d = run.data
    t = d["t"].to_numpy(float)
    if t.size < 10:
        raise StepTooSmall(f"{lab}: only {t.size} samples")
    cmd = d["cmu_command"].to_numpy(float)
    ok = np.isfinite(t) & np.isfinite(cmd)
    chans = set(channels) | {TWIN[c] for c in channels}
    ys = {c: d[c].to_numpy(float) for c in chans if c in d.columns}
    for c in channels:
        if c not in ys:
            raise StepFitError(f"{lab}: no column {c!r}")
        ok &= np.isfinite(ys[c])
    t, cmd = t[ok], cmd[ok]
    ys = {c: v[ok] for c, v in ys.items()}
    dt = np.diff(t)
    h = float(np.median(dt))
    if not h > 0:
        raise StepFitError(f"{lab}: time is not increasing")
    if np.max(np.abs(dt - h)) > 0.01 * h:  # not uniform: resample onto a uniform grid
        tu = t[0] + h * np.arange(int(math.floor((t[-1] - t[0]) / h)) + 1)
        idx = np.clip(np.searchsorted(t, tu, side="right") - 1, 0, t.size - 1)
        cmd = cmd[idx]  # the command is a held value
        ys = {c: np.interp(tu, t, v) for c, v in ys.items()}
        t = tu
    return t, cmd, ys, h


def _find_step(run: Any, lab: str, t: np.ndarray, cmd: np.ndarray) -> tuple[float, str]:
    """Time of the step [s] and its source: the run's step event, else detected."""
    for e in getattr(run.meta, "events", ()):
        if e.label == "step":
            t_step, source = float(e.t), e.source
            break
    else:
        from ftbsysid.ingest.segment import detect_step

        t_step, source = detect_step(t, cmd), "detected"
        if t_step is None:
            rng_ = float(np.ptp(cmd))
            if rng_ > 1e-9:
                raise StepTooSmall(f"{lab}: no step event and the command changes by only "
                                   f"{rng_:.3g}: too small to fit")
            raise StepNotFound(f"{lab}: no step found: no step event and the command "
                               "never changes")
    if not (t[0] < t_step < t[-1]):
        raise StepNotFound(f"{lab}: the step at {t_step:.4f} s is outside the data "
                           f"({t[0]:.4f}..{t[-1]:.4f} s)")
    return t_step, source


def _command_levels(lab: str, t: np.ndarray, cmd: np.ndarray, t_step: float, source: str,
                    min_step: float) -> tuple[float, float]:
    """Commanded C_mu before (median before the step) and after (median of the last
    quarter after it) [-]; refuses a change below ``min_step``."""
    pre = t < t_step
    n_pre = int(pre.sum())
    if n_pre < 10:
        raise StepTooSmall(f"{lab}: only {n_pre} samples before the step at {t_step:.4f} s: "
                           "no baseline")
    tail = t >= t[-1] - 0.25 * (t[-1] - t_step)
    before = float(np.median(cmd[pre]))
    after = float(np.median(cmd[tail]))
    if abs(after - before) < min_step:
        if np.ptp(cmd) <= 1e-9:
            raise StepNotFound(f"{lab}: no step found: the command never changes "
                               f"(range {np.ptp(cmd):.3g}) around the {source} step event "
                               f"at {t_step:.4f} s")
        raise StepTooSmall(f"{lab}: the command changes by {after - before:+.3g} "
                           f"(C_mu {before:.4g} -> {after:.4g}), less than min_step "
                           f"{min_step:g}: too small to fit")
    return before, after


def _timing_shift(run: Any, timing: str | float) -> float:
    """How much earlier the recorded command is moved [s]: half the blowing sample
    interval for ``"auto"`` (a recorded change happened within the interval before it)."""
    if timing == "auto":
        rb = (getattr(run.meta, "rates_hz", None) or {}).get("blowing")
        return 0.5 / float(rb) if rb and float(rb) > 0 else 0.0
    return float(timing)


def _increments(ys: dict[str, np.ndarray], guard: np.ndarray
                ) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, np.ndarray]]:
    """Per channel: the increment relative to the baseline mean, the baseline's std and
    its autocorrelation coefficients."""
    yinc, noise, rho = {}, {}, {}
    for c, v in ys.items():
        if not np.isfinite(v).all():
            continue
        base = v[guard]
        m = float(np.mean(base))
        yinc[c] = v - m
        noise[c] = float(np.std(base, ddof=1))
        rho[c] = normalised_acf(base, SHORT_LAGS)
    return yinc, noise, rho


def _check_snr(lab: str, channels: Sequence[str], t: np.ndarray, t_step: float,
               yinc: dict[str, np.ndarray], noise: dict[str, float], rho: dict[str, np.ndarray],
               n_guard: int, before: float, after: float, min_snr: float) -> None:
    """Refuse the run when no channel's increment (mean of the second half after the
    step) exceeds ``min_snr`` standard errors of the difference of the means, inflated
    for correlated noise."""
    post = t >= t_step + 0.5 * (t[-1] - t_step)
    snr = {}
    for c in channels:
        dm = float(np.mean(yinc[c][post]))
        r = rho[c]
        infl = max(1.0, 1.0 + 2.0 * float(np.sum(r[1:])))
        se = noise[c] * math.sqrt(infl * (1.0 / n_guard + 1.0 / max(post.sum(), 1)))
        snr[c] = abs(dm) / se if se > 0 else (math.inf if dm != 0 else 0.0)
    if max(snr.values()) < min_snr:
        raise StepTooSmall(
            f"{lab}: the moment increments after the step (C_mu {before:.4g} -> {after:.4g}) "
            "are within the noise (" + ", ".join(f"{c}: {s:.1f} sigma" for c, s in snr.items())
            + f"; need {min_snr:g}): too small to fit")


def prepare_run(run: Any, channels: Sequence[str], window: tuple[float, float | None] | None,
                timing: str | float, min_step: float, min_snr: float) -> StepData:
    """Check one run and put it in the form the fit uses (the estimator's settings,
    see :class:`~ftbsysid.fits.step.StepFit`).

    Raises
    ------
    NotAStepRun, StepNotFound, StepTooSmall, StepFitError
    """
    lab = run_label(run)
    kind = getattr(run, "kind", None)
    if kind != "step":
        raise NotAStepRun(f"{lab}: a {kind!r} run, not a step run: the step fit takes step runs only")
    t, cmd, ys, h = _series(run, lab, channels)
    t_step, source = _find_step(run, lab, t, cmd)
    before, after = _command_levels(lab, t, cmd, t_step, source, min_step)
    u = (cmd - before) / (after - before)
    shift = _timing_shift(run, timing)
    w0, w1 = window if window is not None else (-0.1, None)
    a = t_step + w0
    b = t[-1] if w1 is None else t_step + w1
    win = np.flatnonzero((t >= a) & (t <= b))
    i_step = int(np.searchsorted(t, t_step))
    n_post = int(np.sum(t[win] >= t_step))
    if n_post < 10:
        raise StepTooSmall(f"{lab}: only {n_post} samples after the step in the fit window")
    guard = t < t_step - 2 * h  # the baseline keeps clear of the step
    if guard.sum() < 10:
        guard = t < t_step
    yinc, noise, rho = _increments(ys, guard)
    _check_snr(lab, channels, t, t_step, yinc, noise, rho, int(guard.sum()), before, after, min_snr)
    path = str(getattr(run.meta, "path", "") or "")
    return StepData(
        run_id=str(run.run_id), key=safe_key(run.run_id), file=os.path.basename(path), path=path,
        t=t, h=h, u=u, t_step=float(t_step), step_source=str(source), cmd_before=before,
        cmd_after=after, timing_shift=shift, win=win, i_step=i_step, y=yinc, noise=noise,
        noise_rho=rho, n_pre=int(guard.sum()),
    )


def as_runs(runs: Any) -> list[Any]:
    """The step runs of a Campaign, one Run as a list, or the given runs as a list."""
    if hasattr(runs, "runs") and hasattr(runs, "of_kind"):  # a Campaign
        steps = list(runs.step)
        if not steps:
            raise StepFitError("the campaign holds no step runs")
        return steps
    if hasattr(runs, "meta") and hasattr(runs, "data"):  # one Run
        return [runs]
    out = list(runs)
    if not out:
        raise StepFitError("no runs given to the step fit")
    return out
