"""What the report plots, computed from the public result objects (no drawing here).

The fits do not keep their simulated histories: the report re-simulates each free run
with the fitted parameters, the tables the fit ended with, the fitted initial conditions
and clock offsets, which is what the fit's residuals were made of (tested: the rms of
these residuals is the fit's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

#: Display of each output channel: label, unit on the axis, factor from SI.
CHANNEL_DISPLAY: dict[str, tuple[str, str, float]] = {
    "phi": ("phi", "deg", 180.0 / math.pi),
    "gamma": ("gamma", "deg", 180.0 / math.pi),
    "gamma_dd": ("gamma_dd", "deg/s^2", 180.0 / math.pi),
    "M_phi": ("M_phi", "N m", 1.0),
    "M_gamma": ("M_gamma", "N m", 1.0),
}

#: The simulator's output that a fitted channel is compared with (as in the free fit).
_SIM_COLUMN = {"phi": "phi", "gamma": "gamma", "gamma_dd": "gamma_dd", "M_phi": "M_phi_A", "M_gamma": "M_gamma_A"}


def display(channel: str) -> tuple[str, str, float]:
    """(label, unit, factor from SI) of a channel; SI as is for unknown ones."""
    return CHANNEL_DISPLAY.get(channel, (channel, "SI", 1.0))


@dataclass(frozen=True, eq=False)
class RunHistory:
    """One free run, measured and simulated with the fitted model.

    Attributes
    ----------
    run_id : str
    t : ndarray
        (N,) time after release [s].
    measured, simulated : ndarray
        (N, no) fitted outputs [SI].
    sigma : ndarray
        (no,) noise floor of each output, from the locked record before release [SI].
    """

    run_id: str
    t: np.ndarray
    measured: np.ndarray
    simulated: np.ndarray
    sigma: np.ndarray

    @property
    def residual(self) -> np.ndarray:
        """measured - simulated, (N, no) [SI]."""
        return self.measured - self.simulated


def free_histories(free: Any, runs: Sequence[Any], tables: Any = None, effects: Any = None
                   ) -> tuple[tuple[str, ...], list[RunHistory]]:
    """Measured and simulated outputs of every free run of a free fit.

    Parameters
    ----------
    free : FreeFitResult
        The fit (``.params``, ``.tables``, ``.initial_conditions``, ``.result``).
    runs : sequence of Run
        The free runs that were fitted.
    tables : StaticTables, optional
        Used when the result carries no tables of its own.
    effects : Effects, optional
        Unmodelled effects the fit had in its model (gap diagnosis).

    Returns
    -------
    outputs : tuple of str
        The fitted channels, in column order.
    histories : list of RunHistory
    """
    from ftbsysid.fits.free import prepare_free_runs
    from ftbsysid.model import initial_state, simulate

    from ftbsysid.fits import free as free_module

    outputs = tuple(free.result.extra.get("outputs") or ("phi", "gamma"))
    # the fit may have seen the suspension computer's channels through a per-run clock
    # offset s: model y(t + s) ~ y + s dy/dt, as in the fit
    shifted = getattr(free_module, "SUSPENSION_OUTPUTS", ())
    offsets = {r.get("run_id"): r.get("clock_offset_s") for r in free.result.extra.get("per_run", ())}
    tb = free.tables if free.tables is not None else tables
    if tb is None:
        raise ValueError("free_histories: the fit result has no tables; pass tables=")
    out = []
    for d in prepare_free_runs(runs, outputs):
        ic = free.initial_conditions.get(d.run_id, tuple(d.x0))
        x0 = initial_state(free.params, tb, ic[0], ic[1], ic[2], ic[3], d.cmu0)
        tr = simulate(free.params, tb, d.t, d.cmu, x0, effects=effects)
        sim = np.column_stack([getattr(tr, _SIM_COLUMN[k]) for k in outputs])
        s = offsets.get(d.run_id)
        if s:
            dt = float(d.t[1] - d.t[0])
            for i, k in enumerate(outputs):
                if k in shifted:
                    sim[:, i] += float(s) * np.gradient(sim[:, i], dt)
        out.append(RunHistory(d.run_id, d.t, d.y, sim, np.asarray(d.sigma, float)))
    return outputs, out


@dataclass(frozen=True, eq=False)
class ResidualACF:
    """Normalised residual autocorrelation, per run and pooled over runs.

    Attributes
    ----------
    lags : ndarray
        (L+1,) lag [s].
    pooled : ndarray
        (L+1, no): ``sum_r sum_i e_r[i+k] e_r[i] / sum_r sum_i e_r[i]^2`` per channel.
    per_run : tuple of ndarray
        (L+1, no) per run, each normalised by its own lag-0 value.
    n_samples : tuple of int
        Samples of each run.
    bound : float
        95 % band of the pooled estimate for white residuals, ``1.96 / sqrt(sum N)``.
    outside : ndarray
        (no,) fraction of lags 1..L where the pooled estimate leaves the band (about
        0.05 for white residuals).
    """

    lags: np.ndarray
    pooled: np.ndarray
    per_run: tuple[np.ndarray, ...]
    n_samples: tuple[int, ...]
    bound: float
    outside: np.ndarray

    def run_bound(self, i: int) -> float:
        """95 % white-noise band of run i's own estimate, ``1.96 / sqrt(N_i)``."""
        return 1.96 / math.sqrt(self.n_samples[i])


def residual_acf(residuals: Sequence[np.ndarray], dt: float, max_lag: int | None = None) -> ResidualACF:
    """Autocorrelation of output-error residuals with its white-noise confidence band.

    The residuals are not de-meaned: a bias left by the model is part of what the
    coloured-residual correction of the Cramer-Rao bound sees
    (:func:`ftbsysid.uncertainty.colored.autocorrelation`, the same biased estimate).

    Parameters
    ----------
    residuals : sequence of ndarray
        Per run, (N_r,) or (N_r, no) residuals [any unit].
    dt : float
        Sample interval [s].
    max_lag : int, optional
        Largest lag [samples]; default a quarter of the shortest run.
    """
    from ftbsysid.uncertainty.colored import autocorrelation

    res = [np.asarray(r, float).reshape(len(r), -1) for r in residuals]
    if not res:
        raise ValueError("residual_acf: no residuals")
    n = [r.shape[0] for r in res]
    L = max(1, min(n) // 4) if max_lag is None else int(min(max_lag, min(n) - 1))
    no = res[0].shape[1]
    num = np.zeros((L + 1, no))
    per = []
    for r in res:
        R = autocorrelation(r, L)
        diag = np.stack([R[:, a, a] for a in range(no)], axis=1)  # (L+1, no), sum / N_r
        num += diag * r.shape[0]
        per.append(diag / np.where(diag[0] > 0, diag[0], 1.0))
    pooled = num / np.where(num[0] > 0, num[0], 1.0)
    bound = 1.96 / math.sqrt(sum(n))
    outside = np.mean(np.abs(pooled[1:]) > bound, axis=0)
    return ResidualACF(np.arange(L + 1) * float(dt), pooled, tuple(per), tuple(n), bound, outside)


def sigma_note(e: Any, factor: float = 2.0) -> str:
    """Where the bootstrap and the Cramer-Rao sigma disagree by more than ``factor``."""
    s, b = e.stderr, e.stderr_bootstrap
    if e.fixed or s is None or b is None or not (s > 0 and b > 0) or not (math.isfinite(s) and math.isfinite(b)):
        return ""
    ratio = b / s
    if ratio > factor:
        return f"bootstrap {ratio:.1f}x the Cramer-Rao sigma: treat the bound as too small"
    if ratio < 1.0 / factor:
        return f"bootstrap {ratio:.2f}x the Cramer-Rao sigma (few runs make the bootstrap coarse)"
    return ""
