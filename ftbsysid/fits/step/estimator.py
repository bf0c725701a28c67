"""The step-fit estimator: settings, run preparation, and the fit as named steps."""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ftbsysid.fits.result import Provenance
from ftbsysid.fits.step.assemble import ResultAssembly
from ftbsysid.fits.step.common import CHANNEL_LAG
from ftbsysid.fits.step.data import StepData, as_runs, prepare_run
from ftbsysid.fits.step.fitting import GroupFitting
from ftbsysid.fits.step.result import StepFitResult


class StepFit(GroupFitting, ResultAssembly):
    """Fit the blowing lags to step runs (scikit-learn shaped: configure, then ``fit``,
    which also sets ``result_``).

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
        Correction of the recorded command timing (see :mod:`ftbsysid.fits.step`) [s].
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
        """The settings, by constructor argument name."""
        return {k: getattr(self, k) for k in (
            "delay", "channels", "window", "params", "timing", "min_step", "min_snr",
            "max_delay", "per_run", "rms_ratio_warn", "p_warn", "method")}

    def prepare(self, run: Any) -> StepData:
        """Check one run and put it in the form the fit uses (raises :class:`StepFitError`)."""
        return prepare_run(run, self.channels, self.window, self.timing, self.min_step,
                           self.min_snr)

    # ---------------------------------------------------------------- fit
    def _starting_values(self, data: Sequence[StepData]) -> list[dict[str, float]]:
        """Per run: tau, T_d, gain and baseline of each lag from a grid search."""
        init_run: list[dict[str, float]] = []
        for sd in data:
            d: dict[str, float] = {}
            for lag, ch in self._lags():
                tau, T_d, K, b = self._initial(sd, lag, ch)
                d.update({f"tau_{lag}": tau, f"T_d_{lag}": T_d, f"K_{lag}_{sd.key}": K,
                          f"b_{lag}_{sd.key}": b})
            init_run.append(d)
        return init_run

    def _joint_start(self, src: Sequence[Mapping[str, float]]) -> dict[str, float]:
        """Start of the joint fit: the median of the runs' lags (and dead times), every
        run's own gains and baselines."""
        init: dict[str, float] = {}
        for lag, _ in self._lags():
            init[f"tau_{lag}"] = float(np.median([s[f"tau_{lag}"] for s in src]))
            if self.delay:
                init[f"T_d_{lag}"] = float(np.median([s.get(f"T_d_{lag}", 0.0) for s in src]))
        for s in src:
            init.update({k: v for k, v in s.items() if k.startswith(("K_", "b_"))})
        return init

    def fit(self, runs: Any, provenance: Provenance | None = None) -> StepFitResult:
        """Fit step runs: a list of :class:`~ftbsysid.ingest.Run`, one Run, or a Campaign.

        Per-run fits (with ``per_run``, or for one run) start from a grid search each;
        the joint fit starts from them. The result is also ``self.result_``.

        Raises
        ------
        NotAStepRun, StepNotFound, StepTooSmall (all :class:`StepFitError`, a ValueError)
        """
        data = [self.prepare(r) for r in as_runs(runs)]
        init_run = self._starting_values(data)
        per: list[dict[str, Any]] = []
        if self.per_run or len(data) == 1:
            per = [self._fit_group([sd], ini) for sd, ini in zip(data, init_run)]
        src = [g["pv"] for g in per] if per else init_run
        joint = per[0] if len(data) == 1 else self._fit_group(data, self._joint_start(src))
        self.result_ = self._assemble(data, joint, per, provenance)
        return self.result_
