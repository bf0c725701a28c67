"""Step-response fit of the blowing lags tau_l and tau_n (paper Eq. 10, Section V).

With the model locked, a step in blowing changes the moments by the lagged increments
``tau_l zeta1' + zeta1 = F1(C_mu)`` and ``tau_n zeta2' + zeta2 = F2(C_mu)``. For each
step run the increments of the fitted channels (default ``M_phi`` -> tau_l and
``M_gamma`` -> tau_n) after the step, relative to the pre-step mean, are fitted with

    dM(t) = K * lag_tau(u(t - T_d - s)) + b,     u = (cmd - cmd_before) / (cmd_after - cmd_before)

driven by the *recorded command history* ``cmu_command`` (ramps and odd commands are
handled as they were commanded), with ``K`` the static gain of the whole step [N m],
``b`` a baseline offset, ``T_d`` an optional dead time (``delay=True``, one per channel,
``>= 0``) and ``s`` the timing correction of the recorded command (below).

Discretisation
    The command is taken piecewise linear between the acquisition samples; the lag is
    then integrated exactly on the sample grid (a two-tap IIR filter, one
    :func:`scipy.signal.lfilter` call), started in the steady state of the first sample
    of the run. The dead time shifts the piecewise-linear input (linear interpolation),
    so the model is continuous in every parameter.

Command timing
    ``cmu_command`` is a zero-order hold of the blowing computer's samples of the set
    value. A change recorded at a blowing sample happened somewhere in the blowing
    sample interval before it: on average half an interval earlier. ``timing="auto"``
    (default) shifts the command earlier by half the blowing sample interval
    (``0.5 / run.meta.rates_hz["blowing"]``, nothing if the rate is unknown);
    ``timing=0.0`` uses the record as is; any float is a shift in seconds.

Fits
    Per run (every parameter of its own), and jointly over all runs (one tau_l, one tau_n
    and, with ``delay``, one T_d per channel shared; gains and baselines per run), with
    lmfit (``least_squares``), started from a grid search over tau (and T_d) with the
    linear parameters solved exactly. Any parameter can be fixed, bounded or tied by
    the ``params=`` hook. The channels are weighted by the inverse pre-step noise
    variance of each run.

Uncertainty
    Cramer-Rao bounds from :func:`ftbsysid.uncertainty.colored.cramer_rao`: the
    coloured-residual (Morelli-Klein) sigma is ``stderr``, the conventional white one
    ``stderr_white``.

Diagnostics (warnings of the result)
    Residual rms much larger than the pre-step noise; residuals non-white at short lags
    beyond what the pre-step noise is; a systematic misfit in the transient common to
    the runs (a hint that the first-order lag is too simple, e.g. the roll transient the
    paper mentions); per-run taus that disagree with the joint one beyond their sigmas
    (chi-square test); strongly correlated parameters.

>>> from ftbsysid.fits.step import StepFit, fitted_curves      # doctest: +SKIP
>>> res = StepFit(delay=True).fit(campaign)                     # doctest: +SKIP
>>> print(res.report())                                         # doctest: +SKIP
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from scipy import stats
from scipy.signal import lfilter

from ftbsysid.fits.result import (
    Estimate,
    FitInfo,
    FitResult,
    Provenance,
    correlation_warnings,
    jsonable,
)

__all__ = [
    "StepFit", "StepFitResult", "StepFitError", "NotAStepRun", "StepNotFound", "StepTooSmall",
    "fitted_curves", "first_order_lag", "delayed_lag",
]

#: Which lag each channel belongs to.
CHANNEL_LAG: dict[str, str] = {"M_phi": "l", "C_l": "l", "M_gamma": "n", "C_n": "n"}
#: The coefficient (or moment) twin of each channel, whose gain is also reported.
TWIN: dict[str, str] = {"M_phi": "C_l", "C_l": "M_phi", "M_gamma": "C_n", "C_n": "M_gamma"}
_UNIT: dict[str, str] = {"M_phi": "N m", "M_gamma": "N m", "C_l": "-", "C_n": "-"}

TAU_MIN = 1e-4  # [s]
N_TAU_GRID = 36
SHORT_LAGS = 5  # samples, for the whiteness diagnostic


# --------------------------------------------------------------------------- errors
class StepFitError(ValueError):
    """A step fit that cannot be made; the message names the run."""


class NotAStepRun(StepFitError):
    """A run that is not a step run was given to the step fit."""


class StepNotFound(StepFitError):
    """No step event and the command never changes."""


class StepTooSmall(StepFitError):
    """The commanded step, or the moment increment it causes, is too small to fit."""


# --------------------------------------------------------------------------- the lag
def first_order_lag(u: np.ndarray, h: float, tau: float) -> np.ndarray:
    """Exact response of ``tau y' + y = u`` to ``u`` piecewise linear on a uniform grid.

    ``y`` starts in the steady state of ``u[0]``. Over one step ``h`` with
    ``a = exp(-h / tau)``: ``y1 = a y0 + (1 - a) u0 + (1 - tau (1 - a) / h) (u1 - u0)``.

    Parameters
    ----------
    u : ndarray
        Input on the grid (any trailing shape is not supported: 1-D).
    h : float
        Sample interval [s].
    tau : float
        Time constant [s] (> 0).
    """
    tau = max(float(tau), 1e-9)
    x = h / tau
    a = math.exp(-x)
    oma = -math.expm1(-x)  # 1 - a, accurate for small x
    b0 = 1.0 - oma / x
    b1 = oma - b0
    zi = np.array([(b1 + a) * u[0]])
    y, _ = lfilter([b0, b1], [1.0, -a], u, zi=zi)
    return y


def delayed_lag(u: np.ndarray, h: float, tau: float, delay: float,
                y: np.ndarray | None = None) -> np.ndarray:
    """Exact samples of ``y(t - delay)``, ``y`` the lag of the piecewise-linear ``u``.

    The system is time invariant, so delaying the input delays the output. Between
    samples the output is known exactly: over ``s`` of a ramp from ``u0`` with slope
    ``c``, ``y(s) = a y0 + (1 - a) u0 + c (s - tau (1 - a))`` with ``a = exp(-s / tau)``.
    The result is smooth in ``delay`` (no kinks at whole samples). Before the start the
    lag is in the steady state of ``u[0]``; after the end ``u`` is held. ``delay`` may be
    negative (an advance).

    Parameters
    ----------
    y : ndarray, optional
        ``first_order_lag(u, h, tau)`` if already computed.
    """
    if y is None:
        y = first_order_lag(u, h, tau)
    if delay == 0.0:
        return y
    n = u.size
    tau = max(float(tau), 1e-9)
    a1 = math.exp(-h / tau)
    up = np.append(u, u[-1])
    yp = np.append(y, a1 * y[-1] + (1.0 - a1) * u[-1])
    pos = np.arange(n) - delay / h
    j = np.clip(np.floor(pos).astype(np.int64), 0, n - 1)
    s = np.maximum(pos - j, 0.0) * h  # beyond the end u0 == u1: exact for any s
    s = np.where(pos < 0, 0.0, s)
    a = np.exp(-s / tau)
    u0, u1 = up[j], up[j + 1]
    return a * yp[j] + (1.0 - a) * u0 + (u1 - u0) / h * (s - tau * (1.0 - a))


# --------------------------------------------------------------------------- prepared data
def _safe(run_id: str) -> str:
    s = re.sub(r"\W", "_", str(run_id))
    return s if s and not s[0].isdigit() else f"r_{s}"


@dataclass(frozen=True, eq=False)
class _StepData:
    """One step run, ready to fit (uniform grid, normalised command, increments)."""

    run_id: str
    key: str  # identifier-safe run id for parameter names
    file: str
    path: str
    t: np.ndarray  # uniform grid [s]
    h: float
    u: np.ndarray  # normalised command, timing-corrected not yet applied
    t_step: float
    step_source: str
    cmd_before: float
    cmd_after: float
    timing_shift: float  # [s], command moved earlier by this
    win: np.ndarray  # indices of the fit window
    i_step: int  # first grid index at or after the step
    y: dict[str, np.ndarray]  # channel -> increment (whole run) relative to the pre-step mean
    noise: dict[str, float]  # channel -> pre-step std
    noise_rho: dict[str, np.ndarray]  # channel -> pre-step autocorrelation, lags 0..SHORT_LAGS
    n_pre: int

    @property
    def step_size(self) -> float:
        return self.cmd_after - self.cmd_before

    def drive(self, tau: float, T_d: float) -> np.ndarray:
        """Lagged normalised command on the whole grid."""
        return delayed_lag(self.u, self.h, tau, T_d - self.timing_shift)


def _acf(x: np.ndarray, L: int) -> np.ndarray:
    x = np.asarray(x, float) - np.mean(x)
    n = x.size
    v = float(np.dot(x, x)) / max(n, 1)
    if n < 2 or v <= 0:
        return np.r_[1.0, np.zeros(L)]
    return np.array([1.0] + [float(np.dot(x[k:], x[: n - k])) / n / v for k in range(1, L + 1)])


def _label(run: Any) -> str:
    rid = getattr(run, "run_id", None) or "?"
    path = getattr(getattr(run, "meta", None), "path", "") or ""
    return f"{rid} ({os.path.basename(path)})" if path else str(rid)


# --------------------------------------------------------------------------- the estimator
class StepFit:
    """Fit the blowing lags to step runs (scikit-learn shaped: configure, then ``fit``).

    Parameters
    ----------
    delay : bool
        Also fit a dead time per channel (``T_d_l``, ``T_d_n``, bounded ``>= 0``).
    channels : (str, str)
        The moment channels fitted, one per lag: ``M_phi`` or ``C_l`` (tau_l) and
        ``M_gamma`` or ``C_n`` (tau_n). The twin of each (``C_l`` for ``M_phi`` ...) gets
        its gain reported at the fitted lag.
    window : (float, float or None), optional
        Fit window relative to the step [s]: from ``window[0]`` (negative: before the
        step) to ``window[1]`` (None: the end of the run). Default ``(-0.1, None)``.
    params : mapping or callable, optional
        Overrides of the lmfit parameters, applied to the joint and the per-run fits:
        ``{"tau_l": 0.04}`` fixes a value; ``{"tau_n": {"min": 0.01, "max": 0.05}}`` or
        ``{"T_d_l": {"value": 0.002, "vary": False}}`` sets attributes (``value, vary,
        min, max, expr``); a callable gets the ``lmfit.Parameters`` (and the list of run
        keys) and may change them in place. Names: ``tau_l, tau_n, T_d_l, T_d_n`` and per
        run ``K_l_<run>, K_n_<run>, b_l_<run>, b_n_<run>`` (``<run>`` the run id with
        non-word characters replaced by ``_``).
    timing : "auto" or float
        Correction of the recorded command timing (module docstring) [s].
    min_step : float
        Smallest commanded change of C_mu that is fitted [-].
    min_snr : float
        The moment increment of at least one channel must exceed this many standard
        errors of the difference of the pre- and post-step means.
    max_delay : float
        Upper bound of T_d [s].
    per_run : bool
        Also fit every run alone (needed for the spread).
    rms_ratio_warn : float
        Warn when the residual rms exceeds the pre-step noise by this factor.
    p_warn : float
        Warn when the chi-square consistency test of the per-run taus has a p-value
        below this.
    method : str
        lmfit minimiser (default ``least_squares``).
    """

    def __init__(
        self,
        delay: bool = False,
        channels: Sequence[str] = ("M_phi", "M_gamma"),
        window: tuple[float, float | None] | None = None,
        *,
        params: Mapping[str, Any] | Callable[..., Any] | None = None,
        timing: str | float = "auto",
        min_step: float = 1e-3,
        min_snr: float = 5.0,
        max_delay: float = 0.1,
        per_run: bool = True,
        rms_ratio_warn: float = 1.3,
        p_warn: float = 0.01,
        method: str = "least_squares",
    ) -> None:
        self.delay = bool(delay)
        self.channels = tuple(channels)
        self.window = window
        self.params = params
        self.timing = timing
        self.min_step = float(min_step)
        self.min_snr = float(min_snr)
        self.max_delay = float(max_delay)
        self.per_run = bool(per_run)
        self.rms_ratio_warn = float(rms_ratio_warn)
        self.p_warn = float(p_warn)
        self.method = method
        self._check()

    def _check(self) -> None:
        if not self.channels:
            raise ValueError("StepFit: no channels")
        lags = []
        for c in self.channels:
            if c not in CHANNEL_LAG:
                raise ValueError(f"StepFit: unknown channel {c!r} (expected one of {sorted(CHANNEL_LAG)})")
            lags.append(CHANNEL_LAG[c])
        if len(set(lags)) != len(lags):
            raise ValueError(f"StepFit: channels {self.channels} fit the same lag twice "
                             "(M_phi and C_l are the same moment: choose one of each pair)")
        if self.window is not None:
            if len(self.window) != 2:
                raise ValueError("StepFit: window must be (start, end) relative to the step [s]")
            a, b = self.window
            if b is not None and b <= a:
                raise ValueError(f"StepFit: empty window {self.window}")
        if not (isinstance(self.timing, (int, float)) or self.timing == "auto"):
            raise ValueError(f"StepFit: timing must be 'auto' or a float, got {self.timing!r}")

    def get_params(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in (
            "delay", "channels", "window", "params", "timing", "min_step", "min_snr",
            "max_delay", "per_run", "rms_ratio_warn", "p_warn", "method")}

    # ---------------------------------------------------------------- preparation
    def _lags(self) -> list[tuple[str, str]]:
        return [(CHANNEL_LAG[c], c) for c in self.channels]

    def prepare(self, run: Any) -> _StepData:
        """Check one run and put it in the form the fit uses (raises :class:`StepFitError`)."""
        lab = _label(run)
        kind = getattr(run, "kind", None)
        if kind != "step":
            raise NotAStepRun(f"{lab}: a {kind!r} run, not a step run: the step fit takes step runs only")
        d = run.data
        t = d["t"].to_numpy(float)
        if t.size < 10:
            raise StepTooSmall(f"{lab}: only {t.size} samples")
        cmd = d["cmu_command"].to_numpy(float)
        ok = np.isfinite(t) & np.isfinite(cmd)
        chans = set(self.channels) | {TWIN[c] for c in self.channels}
        ys = {c: d[c].to_numpy(float) for c in chans if c in d.columns}
        for c in self.channels:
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
        # the step
        t_step, source = None, "given"
        for e in getattr(run.meta, "events", ()):
            if e.label == "step":
                t_step, source = float(e.t), e.source
                break
        if t_step is None:
            from ftbsysid.ingest.segment import detect_step

            t_step = detect_step(t, cmd)
            source = "detected"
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
        pre = t < t_step
        n_pre = int(pre.sum())
        if n_pre < 10:
            raise StepTooSmall(f"{lab}: only {n_pre} samples before the step at {t_step:.4f} s: "
                               "no baseline")
        tail = t >= t[-1] - 0.25 * (t[-1] - t_step)
        before = float(np.median(cmd[pre]))
        after = float(np.median(cmd[tail]))
        if abs(after - before) < self.min_step:
            if np.ptp(cmd) <= 1e-9:
                raise StepNotFound(f"{lab}: no step found: the command never changes "
                                   f"(range {np.ptp(cmd):.3g}) around the {source} step event "
                                   f"at {t_step:.4f} s")
            raise StepTooSmall(f"{lab}: the command changes by {after - before:+.3g} "
                               f"(C_mu {before:.4g} -> {after:.4g}), less than min_step "
                               f"{self.min_step:g}: too small to fit")
        u = (cmd - before) / (after - before)
        # timing of the recorded command
        if self.timing == "auto":
            rb = (getattr(run.meta, "rates_hz", None) or {}).get("blowing")
            shift = 0.5 / float(rb) if rb and float(rb) > 0 else 0.0
        else:
            shift = float(self.timing)
        # window
        w0, w1 = self.window if self.window is not None else (-0.1, None)
        a = t_step + w0
        b = t[-1] if w1 is None else t_step + w1
        win = np.flatnonzero((t >= a) & (t <= b))
        i_step = int(np.searchsorted(t, t_step))
        n_post = int(np.sum(t[win] >= t_step))
        if n_post < 10:
            raise StepTooSmall(f"{lab}: only {n_post} samples after the step in the fit window")
        # increments, noise
        guard = t < t_step - 2 * h
        if guard.sum() < 10:
            guard = pre
        yinc, noise, rho = {}, {}, {}
        for c, v in ys.items():
            if not np.isfinite(v).all():
                continue
            base = v[guard]
            m = float(np.mean(base))
            yinc[c] = v - m
            noise[c] = float(np.std(base, ddof=1))
            rho[c] = _acf(base, SHORT_LAGS)
        # is there anything to fit?
        post = t >= t_step + 0.5 * (t[-1] - t_step)
        snr = {}
        for c in self.channels:
            dm = float(np.mean(yinc[c][post]))
            # standard error of the difference of the means, inflated for correlated noise
            r = rho[c]
            infl = max(1.0, 1.0 + 2.0 * float(np.sum(r[1:])))
            se = noise[c] * math.sqrt(infl * (1.0 / guard.sum() + 1.0 / max(post.sum(), 1)))
            snr[c] = abs(dm) / se if se > 0 else (math.inf if dm != 0 else 0.0)
        if max(snr.values()) < self.min_snr:
            raise StepTooSmall(
                f"{lab}: the moment increments after the step (C_mu {before:.4g} -> {after:.4g}) "
                "are within the noise (" + ", ".join(f"{c}: {s:.1f} sigma" for c, s in snr.items())
                + f"; need {self.min_snr:g}): too small to fit")
        return _StepData(
            run_id=str(run.run_id), key=_safe(run.run_id), file=os.path.basename(getattr(run.meta, "path", "") or ""),
            path=str(getattr(run.meta, "path", "") or ""),
            t=t, h=h, u=u, t_step=float(t_step), step_source=str(source), cmd_before=before,
            cmd_after=after, timing_shift=shift, win=win, i_step=i_step, y=yinc, noise=noise,
            noise_rho=rho, n_pre=int(guard.sum()),
        )

    # ---------------------------------------------------------------- parameters
    def _initial(self, sd: _StepData, lag: str, ch: str) -> tuple[float, float, float, float]:
        """Grid search: (tau, T_d, K, b) minimising the squared residual in the window."""
        w = sd.win
        y = sd.y[ch][w]
        span = float(sd.t[w[-1]] - sd.t_step)
        taus = np.geomspace(max(TAU_MIN, 0.3 * sd.h), max(0.5 * span, 10 * sd.h), N_TAU_GRID)
        delays = [0.0]
        if self.delay:
            delays = [0.0] + list(np.geomspace(sd.h, max(min(self.max_delay, 0.25 * span), 2 * sd.h), 5))
        best = (math.inf, taus[0], 0.0, 0.0, 0.0)
        yc = y - y.mean()
        syy = float(np.dot(yc, yc))
        base = {tau: first_order_lag(sd.u, sd.h, tau) for tau in taus}
        for T_d in delays:
            for tau in taus:
                g = delayed_lag(sd.u, sd.h, tau, T_d - sd.timing_shift, base[tau])[w]
                gc = g - g.mean()
                den = float(np.dot(gc, gc))
                if den <= 0:
                    continue
                num = float(np.dot(gc, yc))
                sse = syy - num * num / den
                if sse < best[0]:
                    K = num / den
                    best = (sse, float(tau), float(T_d), K, float(y.mean() - K * g.mean()))
        return best[1], best[2], best[3], best[4]

    def _make_params(self, data: Sequence[_StepData], init: Mapping[str, float]):
        import lmfit

        p = lmfit.Parameters()
        span = max(float(sd.t[sd.win[-1]] - sd.t_step) for sd in data)
        for lag, ch in self._lags():
            p.add(f"tau_{lag}", value=init[f"tau_{lag}"], min=TAU_MIN, max=max(10 * span, 1.0))
            if self.delay:
                p.add(f"T_d_{lag}", value=min(max(init.get(f"T_d_{lag}", 0.0), 0.0), self.max_delay),
                      min=0.0, max=self.max_delay)
            for sd in data:
                p.add(f"K_{lag}_{sd.key}", value=init[f"K_{lag}_{sd.key}"])
                p.add(f"b_{lag}_{sd.key}", value=init[f"b_{lag}_{sd.key}"])
        self._apply_overrides(p, [sd.key for sd in data])
        return p

    def _apply_overrides(self, p, keys: list[str]) -> None:
        ov = self.params
        if ov is None:
            return
        if callable(ov):
            try:
                ov(p, keys)
            except TypeError:
                ov(p)
            return
        for name, spec in ov.items():
            if name not in p:
                continue  # e.g. a per-run name in another run's fit, or T_d without delay
            par = p[name]
            if isinstance(spec, Mapping):
                for attr in ("min", "max"):
                    if attr in spec:
                        setattr(par, attr, float(spec[attr]))
                if "value" in spec:
                    par.value = float(spec["value"])
                if "vary" in spec:
                    par.vary = bool(spec["vary"])
                if "expr" in spec:
                    par.expr = spec["expr"]
            else:
                par.value = float(spec)
                par.vary = False

    # ---------------------------------------------------------------- model
    def _predict(self, data: Sequence[_StepData], pv: dict[str, float],
                 solve: frozenset[str] = frozenset()) -> list[np.ndarray]:
        """Per run: (N_win, no) model increments of the fitted channels.

        Gains and baselines named in ``solve`` are not taken from ``pv`` but solved by
        linear least squares at the given lags (variable projection) and written to ``pv``.
        """
        out = []
        for sd in data:
            cols = []
            for lag, ch in self._lags():
                T_d = pv.get(f"T_d_{lag}", 0.0) if self.delay else 0.0
                g = sd.drive(pv[f"tau_{lag}"], T_d)[sd.win]
                kn, bn = f"K_{lag}_{sd.key}", f"b_{lag}_{sd.key}"
                if kn in solve or bn in solve:
                    y = sd.y[ch][sd.win]
                    if kn in solve and bn in solve:
                        gm, ym = float(g.mean()), float(y.mean())
                        gc = g - gm
                        den = float(np.dot(gc, gc))
                        K = float(np.dot(gc, y - ym)) / den if den > 0 else 0.0
                        pv[kn], pv[bn] = K, ym - K * gm
                    elif kn in solve:
                        den = float(np.dot(g, g))
                        pv[kn] = float(np.dot(g, y - pv[bn])) / den if den > 0 else 0.0
                    else:
                        pv[bn] = float(np.mean(y - pv[kn] * g))
                cols.append(pv[kn] * g + pv[bn])
            out.append(np.column_stack(cols))
        return out

    def _observed(self, sd: _StepData) -> np.ndarray:
        return np.column_stack([sd.y[ch][sd.win] for _, ch in self._lags()])

    def _scales(self, sd: _StepData) -> np.ndarray:
        return np.array([1.0 / sd.noise[ch] if sd.noise[ch] > 0 else 1.0 for _, ch in self._lags()])

    @staticmethod
    def _projectable(params) -> frozenset[str]:
        """Free, unbounded, untied gains and baselines no expression refers to."""
        exprs = " ".join(par.expr for par in params.values() if par.expr)
        used = set(re.findall(r"[A-Za-z_]\w*", exprs))
        return frozenset(
            n for n, par in params.items()
            if n.startswith(("K_", "b_")) and par.vary and not par.expr and n not in used
            and not np.isfinite(par.min) and not np.isfinite(par.max)
        )

    def _fit_group(self, data: Sequence[_StepData], init: Mapping[str, float]) -> dict[str, Any]:
        import lmfit

        params = self._make_params(data, init)
        obs = [self._observed(sd) for sd in data]
        scl = [self._scales(sd) for sd in data]
        solve = self._projectable(params)
        work = params.copy()
        for n in solve:
            work[n].vary = False

        def resid(p):
            pv = p.valuesdict()
            pred = self._predict(data, pv, solve)
            return np.concatenate([((o - m) * s).ravel() for o, m, s in zip(obs, pred, scl)])

        if any(par.vary and not par.expr for par in work.values()):
            kws = {}
            if self.method == "least_squares":
                kws = dict(x_scale="jac", xtol=1e-10, ftol=1e-10, gtol=1e-10)
            mres = lmfit.minimize(resid, work, method=self.method, **kws)
            best = mres.params
        else:  # nothing nonlinear left to fit: the linear solution is the fit
            r0 = resid(work)
            mres = SimpleNamespace(success=True, message="linear least squares", nfev=1,
                                   residual=r0, params=work)
            best = work
        pv = best.valuesdict()
        pred = self._predict(data, pv, solve)  # writes the solved gains and baselines
        for n in solve:
            best[n].set(value=pv[n], vary=True)
        best.update_constraints()
        pv = best.valuesdict()
        pred = self._predict(data, pv)
        res = [o - m for o, m in zip(obs, pred)]
        free = [n for n, par in best.items() if par.vary and not par.expr]
        sens = self._sensitivities(data, best, free)
        from ftbsysid.uncertainty.colored import correlation

        if free:
            cov, cov_w = self._covariance(sens, res, scl, len(free))
            se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
            se_w = np.sqrt(np.clip(np.diag(cov_w), 0.0, None))
            corr = correlation(cov)
        else:
            se = se_w = np.zeros(0)
            cov = corr = np.zeros((0, 0))
        return dict(params=best, pv=pv, free=free, stderr=dict(zip(free, se)),
                    stderr_white=dict(zip(free, se_w)), cov=cov, corr=corr, resid=res, pred=pred,
                    obs=obs, mres=mres, scales=scl)

    def _covariance(self, sens, res, scl, p: int) -> tuple[np.ndarray, np.ndarray]:
        """Coloured and white Cramer-Rao covariances (``cramer_rao``), channel by channel
        when no parameter acts on two channels (then the information matrix is block
        diagonal and the per-channel sandwiches give its diagonal blocks exactly; the
        cross-channel blocks, from cross-correlated residuals only, are left at zero)."""
        from ftbsysid.uncertainty.colored import cramer_rao

        no = len(self.channels)
        S_w = [S * s[None, :, None] for S, s in zip(sens, scl)]
        r_w = [r * s[None, :] for r, s in zip(res, scl)]
        acts = np.zeros((no, p), bool)
        for S in S_w:
            acts |= np.any(S != 0.0, axis=0)
        groups = [np.flatnonzero(acts[c]) for c in range(no)]
        if no == 1 or np.any(acts.sum(axis=0) > 1):
            cr = cramer_rao(S_w, r_w, np.ones(no))
            return cr.cov, cr.cov_white
        cov = np.zeros((p, p))
        cov_w = np.zeros((p, p))
        for c, idx in enumerate(groups):
            if idx.size == 0:
                continue
            cr = cramer_rao([S[:, c:c + 1, :][:, :, idx] for S in S_w], [r[:, c:c + 1] for r in r_w],
                            np.ones(1))
            cov[np.ix_(idx, idx)] = cr.cov
            cov_w[np.ix_(idx, idx)] = cr.cov_white
        return cov, cov_w

    def _sensitivities(self, data, best, free: list[str]) -> list[np.ndarray]:
        """Per run (N_win, no, p): d model / d parameter (central differences; through
        the lmfit constraint expressions)."""
        base = best.copy()
        tied = any(par.expr for par in base.values())
        pv0 = base.valuesdict()
        sens = [np.zeros((sd.win.size, len(self.channels), len(free))) for sd in data]
        for j, name in enumerate(free):
            v = float(base[name].value)
            if name.startswith("K_") or name.startswith("b_"):  # linear: any step is exact
                step = 1e-3 * max(abs(v), 1e-6)
            elif name.startswith("tau_"):
                step = 1e-4 * max(abs(v), 1e-3)
            else:  # dead time
                step = 1e-4 * max(abs(v), data[0].h)
            preds = []
            for sgn in (+1.0, -1.0):
                if tied:
                    p = base.copy()
                    p[name].set(value=v + sgn * step, min=-np.inf, max=np.inf)
                    p.update_constraints()
                    pv = p.valuesdict()
                else:
                    pv = dict(pv0)
                    pv[name] = v + sgn * step
                preds.append(self._predict(data, pv))
            for i in range(len(data)):
                sens[i][:, :, j] = (preds[0][i] - preds[1][i]) / (2 * step)
        return sens

    # ---------------------------------------------------------------- fit
    def fit(self, runs: Any, provenance: Provenance | None = None) -> "StepFitResult":
        """Fit step runs: a list of :class:`~ftbsysid.ingest.Run`, one Run, or a Campaign.

        Raises
        ------
        NotAStepRun, StepNotFound, StepTooSmall (all :class:`StepFitError`, a ValueError)
        """
        runs = _as_runs(runs)
        data = [self.prepare(r) for r in runs]
        lags = self._lags()
        # per-run starting values (grid search)
        init_run: list[dict[str, float]] = []
        for sd in data:
            d: dict[str, float] = {}
            for lag, ch in lags:
                tau, T_d, K, b = self._initial(sd, lag, ch)
                d.update({f"tau_{lag}": tau, f"T_d_{lag}": T_d, f"K_{lag}_{sd.key}": K, f"b_{lag}_{sd.key}": b})
            init_run.append(d)
        # per-run fits
        per: list[dict[str, Any]] = []
        if self.per_run or len(data) == 1:
            per = [self._fit_group([sd], ini) for sd, ini in zip(data, init_run)]
        # joint fit, started from the per-run results
        src = [g["pv"] for g in per] if per else init_run
        init: dict[str, float] = {}
        for lag, _ in lags:
            init[f"tau_{lag}"] = float(np.median([s[f"tau_{lag}"] for s in src]))
            if self.delay:
                init[f"T_d_{lag}"] = float(np.median([s.get(f"T_d_{lag}", 0.0) for s in src]))
        for s in src:
            init.update({k: v for k, v in s.items() if k.startswith(("K_", "b_"))})
        joint = per[0] if len(data) == 1 else self._fit_group(data, init)
        return self._assemble(data, joint, per, provenance)

    # ---------------------------------------------------------------- result
    def _estimate(self, g: Mapping[str, Any], name: str, unit: str) -> Estimate:
        par = g["params"][name]
        if name in g["stderr"]:
            note = ""
            v = float(par.value)
            tol = 1e-9 * max(1.0, abs(v))
            if np.isfinite(par.min) and v - par.min <= tol:
                note = "at its lower bound: the sigma is that of an interior point"
            elif np.isfinite(par.max) and par.max - v <= tol:
                note = "at its upper bound: the sigma is that of an interior point"
            return Estimate(v, float(g["stderr"][name]), unit,
                            stderr_white=float(g["stderr_white"][name]), note=note)
        if par.expr:
            return Estimate(float(par.value), None, unit, note=f"tied: {par.expr}")
        return Estimate(float(par.value), None, unit, fixed=True)

    def _twin_gain(self, sd: _StepData, lag: str, ch: str, pv: Mapping[str, float]):
        """Gain of the twin channel (C_l for M_phi ...) at the fitted lag: linear fit."""
        tw = TWIN[ch]
        if tw not in sd.y:
            return None
        from ftbsysid.uncertainty.colored import cramer_rao

        T_d = pv.get(f"T_d_{lag}", 0.0) if self.delay else 0.0
        g = sd.drive(pv[f"tau_{lag}"], T_d)[sd.win]
        y = sd.y[tw][sd.win]
        A = np.column_stack([g, np.ones_like(g)])
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        r = y - A @ coef
        cr = cramer_rao([A[:, None, :]], [r[:, None]], np.ones(1))
        return tw, float(coef[0]), float(cr.stderr[0]), float(cr.stderr_white[0])

    def _diagnostics(self, data, g, warn: list[str]) -> dict[str, Any]:
        """Residual rms vs noise, short-lag whiteness, common transient misfit, per channel."""
        out: dict[str, Any] = {}
        for j, (lag, ch) in enumerate(self._lags()):
            res = [r[:, j] for r in g["resid"]]
            rms = float(np.sqrt(np.mean(np.concatenate(res) ** 2)))
            noise = float(np.sqrt(np.mean([sd.noise[ch] ** 2 for sd in data])))
            ratio = rms / noise if noise > 0 else math.inf
            # whiteness at short lags, against what the pre-step noise is
            rho_r = np.mean([_acf(r, SHORT_LAGS) for r in res], axis=0)
            rho_n = np.mean([sd.noise_rho[ch] for sd in data], axis=0)
            n_tot = sum(r.size for r in res)
            excess = float(np.max(np.abs(rho_r[1:] - rho_n[1:])))
            white_lim = max(0.1, 5.0 / math.sqrt(n_tot))
            # transient misfit common to the runs: residuals / gain, aligned on the step
            tau = float(g["pv"][f"tau_{lag}"])
            hmax = max(sd.h for sd in data)
            n_win = max(5, int(round(5 * tau / hmax)))
            acc = np.zeros(n_win)
            wsum = 0.0
            n_runs_used = 0
            for sd, r in zip(data, res):
                K = float(g["pv"][f"K_{lag}_{sd.key}"])
                if K == 0 or sd.noise[ch] <= 0:
                    continue
                k0 = int(np.searchsorted(sd.win, sd.i_step))
                seg = r[k0:k0 + n_win] / K
                if seg.size < n_win:
                    continue
                w = (K / sd.noise[ch]) ** 2
                acc += w * seg
                wsum += w
                n_runs_used += 1
            q = z = float("nan")
            if wsum > 0:
                m = acc / wsum  # ensemble mean of the normalised residual
                q = float(np.sum(m ** 2) * wsum) / n_win  # 1 for noise only
                s2 = float(np.sum(rho_n[1:] ** 2))
                z = (q - 1.0) * n_win / math.sqrt(2.0 * n_win * (1.0 + 2.0 * s2))
            out[ch] = dict(rms=rms, noise=noise, rms_ratio=ratio, acf_residual=rho_r.tolist(),
                           acf_noise=rho_n.tolist(), acf_excess=excess, transient_ratio=q,
                           transient_z=z, transient_samples=n_win)
            if ratio > self.rms_ratio_warn:
                warn.append(f"{ch}: residual rms {rms:.3g} is {ratio:.2f} x the pre-step noise "
                            f"{noise:.3g}: the first-order lag does not describe the response "
                            "(or the noise changed after the step)")
            if excess > white_lim:
                warn.append(f"{ch}: residuals are non-white at short lags beyond the pre-step noise "
                            f"(autocorrelation excess {excess:.2f} > {white_lim:.2f}): first order "
                            "may be too simple for this channel")
            if math.isfinite(z) and z > 5.0 and q > 1.3:
                warn.append(f"{ch}: systematic misfit in the first {n_win * hmax * 1e3:.0f} ms after the "
                            f"step, common to the runs (mean residual power {q:.1f} x noise, z = {z:.1f}): "
                            "the transient is not first order (e.g. a faster, higher-order part)")
        return out

    def _lag_estimates(self, g: Mapping[str, Any], lags) -> dict[str, Estimate]:
        """tau (and dead time) of each channel from one fit's values and sigmas."""
        params = {f"tau_{lag}": self._estimate(g, f"tau_{lag}", "s") for lag, _ in lags}
        if self.delay:
            params.update({f"T_d_{lag}": self._estimate(g, f"T_d_{lag}", "s") for lag, _ in lags})
        return params

    def _assemble(self, data, joint, per, provenance) -> "StepFitResult":
        lags = self._lags()
        warn: list[str] = []
        params = self._lag_estimates(joint, lags)
        for lag, ch in lags:
            for sd in data:
                params[f"K_{lag}_{sd.key}"] = self._estimate(joint, f"K_{lag}_{sd.key}", _UNIT[ch])
        shown = [n for n in params if n in joint["free"]]
        idx = [joint["free"].index(n) for n in shown]
        corr = joint["corr"][np.ix_(idx, idx)] if idx else None
        if idx:
            warn += correlation_warnings(shown, corr, 0.95)
        diag = self._diagnostics(data, joint, warn)
        # per-run table
        per_rows: list[dict[str, Any]] = []
        for i, sd in enumerate(data):
            g = per[i] if per else None
            row: dict[str, Any] = dict(
                run_id=sd.run_id, file=sd.file, t_step=sd.t_step, step_source=sd.step_source,
                cmu_before=sd.cmd_before, cmu_after=sd.cmd_after, timing_shift=sd.timing_shift,
                n_data=int(sd.win.size), converged=bool(g["mres"].success) if g else None,
            )
            for j, (lag, ch) in enumerate(lags):
                sub: dict[str, Any] = {"channel": ch}
                if g is not None:
                    sub["tau"] = self._estimate(g, f"tau_{lag}", "s").to_dict()
                    K = self._estimate(g, f"K_{lag}_{sd.key}", _UNIT[ch])
                    sub["gain"] = K.to_dict()
                    sub["delay"] = (self._estimate(g, f"T_d_{lag}", "s").to_dict() if self.delay else None)
                    r = g["resid"][0][:, j]
                    sub["rms"] = float(np.sqrt(np.mean(r ** 2)))
                    pv_run = g["pv"]
                else:
                    pv_run = joint["pv"]
                    sub["rms"] = float(np.sqrt(np.mean(joint["resid"][i][:, j] ** 2)))
                Kj = joint["pv"][f"K_{lag}_{sd.key}"]
                Kse = joint["stderr"].get(f"K_{lag}_{sd.key}")
                sub["gain_joint"] = {"value": Kj, "stderr": Kse, "unit": _UNIT[ch]}
                sub["gain_per_cmu"] = {"value": Kj / sd.step_size,
                                       "stderr": None if Kse is None else Kse / abs(sd.step_size),
                                       "unit": _UNIT[ch]}
                sub["rms_joint"] = float(np.sqrt(np.mean(joint["resid"][i][:, j] ** 2)))
                sub["noise"] = sd.noise[ch]
                tw = self._twin_gain(sd, lag, ch, joint["pv"])
                if tw is not None:
                    sub["twin"] = {"channel": tw[0], "gain": tw[1], "stderr": tw[2], "stderr_white": tw[3],
                                   "gain_per_cmu": tw[1] / sd.step_size,
                                   "unit": _UNIT[tw[0]]}
                row[ch] = sub
                row[f"lag_{lag}"] = ch
                del pv_run
            per_rows.append(row)
        # spread between runs
        spread: dict[str, Any] = {}
        if per and len(data) > 1:
            names = [f"tau_{lag}" for lag, _ in lags] + ([f"T_d_{lag}" for lag, _ in lags] if self.delay else [])
            for name in names:
                vals = np.array([g["pv"][name] for g in per])
                sig = np.array([g["stderr"].get(name, np.nan) for g in per])
                jv = float(joint["pv"][name])
                ent: dict[str, Any] = dict(values=vals.tolist(), stderr=sig.tolist(), joint=jv,
                                           std=float(np.std(vals, ddof=1)), mean=float(np.mean(vals)))
                good = np.isfinite(sig) & (sig > 0)
                if good.sum() >= 2 and name in joint["free"]:
                    chi2 = float(np.sum(((vals[good] - jv) / sig[good]) ** 2))
                    dof = int(good.sum() - 1)
                    p = float(stats.chi2.sf(chi2, dof))
                    ent.update(chi2=chi2, dof=dof, p_value=p)
                    if p < self.p_warn and name.startswith("tau_"):
                        warn.append(f"per-run {name} disagree beyond their sigmas (chi2 = {chi2:.1f} for "
                                    f"{dof} dof, p = {p:.2g}; run-to-run std {ent['std']:.3g} s): the runs "
                                    "do not share one lag, or the sigmas are too small")
                spread[name] = ent
        for i, g in enumerate(per):
            if not g["mres"].success:
                warn.append(f"{data[i].run_id}: per-run fit did not converge ({g['mres'].message})")
        mres = joint["mres"]
        rms: dict[str, float] = {}
        for lag, ch in lags:
            rms[ch] = diag[ch]["rms"]
            rms[f"{ch}_noise"] = diag[ch]["noise"]
        info = FitInfo(
            cost=float(np.sum(mres.residual ** 2)) if mres.residual is not None else None,
            rms=rms, iterations=int(mres.nfev), converged=bool(mres.success),
            status="ok" if mres.success else f"not converged: {mres.message}",
            warnings=tuple(warn), n_data=int(sum(sd.win.size for sd in data) * len(lags)),
            n_runs=len(data),
        )
        if provenance is None:
            provenance = _provenance(data)
        extra = dict(
            per_run=per_rows, spread=spread, diagnostics=diag,
            baselines={n: joint["pv"][n] for n in joint["pv"] if n.startswith("b_")},
            settings=dict(delay=self.delay, channels=list(self.channels),
                          window=list(self.window) if self.window is not None else [-0.1, None],
                          timing=self.timing, method=self.method,
                          model="dM = K lag_tau(u(t - T_d)) + b, u the normalised commanded C_mu"),
        )
        fr = FitResult(kind="step", parameters=params, correlation_names=tuple(shown),
                       correlation=corr, fit=info, extra=jsonable(extra), provenance=provenance)
        per_results = tuple(self._per_fit_result(sd, g) for sd, g in zip(data, per)) if per else ()
        return StepFitResult(result=fr, per_run=per_results, run_ids=tuple(sd.run_id for sd in data),
                             options=self.get_params(),
                             _values={"joint": dict(joint["pv"]),
                                      **{sd.run_id: dict(g["pv"]) for sd, g in zip(data, per)}})

    def _per_fit_result(self, sd: _StepData, g: Mapping[str, Any]) -> FitResult:
        lags = self._lags()
        params = self._lag_estimates(g, lags)
        for lag, ch in lags:
            params[f"K_{lag}"] = self._estimate(g, f"K_{lag}_{sd.key}", _UNIT[ch])
        rms = {ch: float(np.sqrt(np.mean(g["resid"][0][:, j] ** 2))) for j, (lag, ch) in enumerate(lags)}
        for lag, ch in lags:
            rms[f"{ch}_noise"] = sd.noise[ch]
        m = g["mres"]
        info = FitInfo(cost=float(np.sum(m.residual ** 2)), rms=rms, iterations=int(m.nfev),
                       converged=bool(m.success), status="ok" if m.success else str(m.message),
                       n_data=int(sd.win.size * len(lags)), n_runs=1)
        return FitResult(kind="step", parameters=params, fit=info,
                         extra={"run_id": sd.run_id, "file": sd.file, "t_step": sd.t_step,
                                "step_source": sd.step_source, "cmu_before": sd.cmd_before,
                                "cmu_after": sd.cmd_after})


def _as_runs(runs: Any) -> list[Any]:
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


def _provenance(data: Sequence[_StepData]) -> Provenance:
    paths = [sd.path for sd in data if sd.path and os.path.isfile(sd.path)]
    try:
        return Provenance.collect(paths, command="StepFit.fit")
    except OSError:  # pragma: no cover - a file vanished since it was read
        return Provenance(command="StepFit.fit", version=_version())


def _version() -> str:
    try:
        from ftbsysid import __version__

        return str(__version__)
    except Exception:  # pragma: no cover
        return ""


# --------------------------------------------------------------------------- result
def _fmt(x: Any, nd: int = 4) -> str:
    if x is None:
        return "-"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f"{x:.{nd}g}" if math.isfinite(x) else "-"


def _pm(e: Mapping[str, Any] | None, scale: float = 1.0, nd: int = 4) -> str:
    if not e:
        return "-"
    v = e.get("value")
    s = e.get("stderr")
    if v is None:
        return "-"
    vs = v * scale
    if s is not None and abs(vs) < 1e-6 * abs(s * scale):
        vs = 0.0
    if e.get("fixed"):
        return f"{_fmt(vs, nd)} (fixed)"
    mark = "*" if "bound" in str(e.get("note", "")) else ""
    return f"{_fmt(vs, nd)}{mark} +- {_fmt(None if s is None else s * scale, 2)}"


@dataclass(frozen=True)
class StepFitResult:
    """Joint and per-run results of a step fit.

    Attributes
    ----------
    result : FitResult
        The joint fit (kind ``"step"``): ``tau_l``, ``tau_n`` (and ``T_d_l``, ``T_d_n``)
        [s]; per-run gains ``K_l_<run>``, ``K_n_<run>`` (of the whole step) [N m];
        ``extra.per_run``, ``extra.spread``, ``extra.diagnostics``.
    per_run : tuple of FitResult
        Every run fitted alone (``tau_l, tau_n, [T_d_l, T_d_n], K_l, K_n``).
    run_ids : tuple of str
    options : mapping
        The estimator's settings (what :func:`fitted_curves` re-prepares a run with).
    """

    result: FitResult
    per_run: tuple[FitResult, ...] = ()
    run_ids: tuple[str, ...] = ()
    options: Mapping[str, Any] = field(default_factory=dict)
    _values: Mapping[str, Mapping[str, float]] = field(default_factory=dict, repr=False)

    # shortcuts
    @property
    def parameters(self) -> Mapping[str, Estimate]:
        return self.result.parameters

    @property
    def warnings(self) -> tuple[str, ...]:
        return self.result.fit.warnings

    def value(self, name: str) -> float:
        return self.result.value(name)

    def stderr(self, name: str) -> float | None:
        return self.result.parameters[name].stderr

    def to_fit_result(self) -> FitResult:
        return self.result

    def to_dict(self) -> dict[str, Any]:
        """The :mod:`ftbsysid.fits.result` schema; ``extra.per_run`` and ``extra.spread``."""
        return self.result.to_dict()

    def to_json(self) -> str:
        return self.result.to_json()

    def report(self) -> str:
        """Text report: one table with the joint fit and every run, the spread, warnings."""
        r = self.result
        ex = r.extra
        rows_in = ex.get("per_run", [])
        chans = list(ex.get("settings", {}).get("channels", []))
        delay = bool(ex.get("settings", {}).get("delay"))
        lagname = {c: CHANNEL_LAG[c] for c in chans}
        head = ["run", "step [s]", "C_mu"]
        for c in chans:
            lg = lagname[c]
            head += [f"tau_{lg} [ms]"] + ([f"T_d_{lg} [ms]"] if delay else []) + [f"K_{lg} [{_UNIT[c]}]", f"rms/noise {c}"]
        table = [head]
        jrow = ["joint", "", ""]
        diag = ex.get("diagnostics", {})
        for c in chans:
            lg = lagname[c]
            jrow.append(_pm(r.parameters[f"tau_{lg}"].to_dict(), 1e3, 4))
            if delay:
                jrow.append(_pm(r.parameters[f"T_d_{lg}"].to_dict(), 1e3, 3))
            jrow.append("per run")
            d = diag.get(c, {})
            jrow.append(_fmt(d.get("rms_ratio"), 3))
        table.append(jrow)
        for row in rows_in:
            cells = [row["run_id"], f"{row['t_step']:.4f} {row['step_source'][:3]}",
                     f"{row['cmu_before']:+.4g}->{row['cmu_after']:+.4g}"]
            for c in chans:
                lg = lagname[c]
                sub = row.get(c, {})
                cells.append(_pm(sub.get("tau"), 1e3, 4))
                if delay:
                    cells.append(_pm(sub.get("delay"), 1e3, 3))
                cells.append(_pm(sub.get("gain") or sub.get("gain_joint"), 1.0, 4))
                n = sub.get("noise")
                cells.append(_fmt(sub.get("rms") / n if n else None, 3))
            table.append(cells)
        widths = [max(len(str(x[i])) for x in table) for i in range(len(head))]
        lines = [f"step fit: {r.fit.status} (converged: {'yes' if r.fit.converged else 'NO'}), "
                 f"{r.fit.n_runs} run(s), {r.fit.n_data} data"]
        for k, row in enumerate(table):
            lines.append("  " + "  ".join(str(c).ljust(w) if i == 0 else str(c).rjust(w)
                                          for i, (c, w) in enumerate(zip(row, widths))))
            if k == 1:
                lines.append("  " + "-" * (sum(widths) + 2 * (len(widths) - 1)))
        sp = ex.get("spread", {})
        for name, e in sp.items():
            s = f"  spread {name}: per-run std {_fmt(e['std'] * 1e3, 3)} ms"
            if "chi2" in e:
                s += f", chi2 {e['chi2']:.2f} / {e['dof']} dof (p = {_fmt(e['p_value'], 2)})"
            lines.append(s)
        if any("*" in str(c) for row in table for c in row):
            lines.append("  * at a bound of the parameter")
        for w in r.fit.warnings:
            lines.append(f"  warning: {w}")
        return "\n".join(lines)

    def __str__(self) -> str:  # pragma: no cover - convenience
        return self.report()


def fitted_curves(result: StepFitResult, run: Any, which: str = "joint") -> dict[str, Any]:
    """Measured increments and fitted curves of one run, for plotting.

    Parameters
    ----------
    result : StepFitResult
    run : Run
        One of the runs fitted (matched by run id).
    which : str
        ``"joint"`` (the joint parameters) or ``"per_run"`` (the run's own fit).

    Returns
    -------
    dict
        ``t`` [s] (the fit window), ``t_step`` [s], ``u`` (normalised command) and per
        fitted channel ``<ch>`` (measured increment minus the fitted baseline) and
        ``<ch>_fit`` (fitted curve ``K lag(u)``), same unit as the channel, plus
        ``<ch>_full`` / ``<ch>_fit_full`` and ``t_full`` over the whole run.
    """
    opts = dict(result.options)
    est = StepFit(**opts)
    sd = est.prepare(run)
    key = "joint" if which == "joint" else sd.run_id
    if key not in result._values:
        raise KeyError(f"{sd.run_id}: not among the fitted runs ({', '.join(result.run_ids)})"
                       if which != "joint" else "no joint values stored")
    pv = result._values[key]
    if f"K_{CHANNEL_LAG[est.channels[0]]}_{sd.key}" not in pv:
        raise KeyError(f"{sd.run_id}: not among the fitted runs ({', '.join(result.run_ids)})")
    out: dict[str, Any] = {"t": sd.t[sd.win], "t_step": sd.t_step, "u": sd.u[sd.win], "t_full": sd.t}
    for lag, ch in est._lags():
        T_d = pv.get(f"T_d_{lag}", 0.0) if est.delay else 0.0
        g = sd.drive(pv[f"tau_{lag}"], T_d)
        K, b = pv[f"K_{lag}_{sd.key}"], pv[f"b_{lag}_{sd.key}"]
        out[f"{ch}_full"] = sd.y[ch] - b
        out[f"{ch}_fit_full"] = K * g
        out[ch] = out[f"{ch}_full"][sd.win]
        out[f"{ch}_fit"] = out[f"{ch}_fit_full"][sd.win]
    return out
