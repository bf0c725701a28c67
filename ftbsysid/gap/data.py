"""The runs a gap diagnosis looks at, with the noise floor each one gives.

Two kinds of record carry the model's errors:

* free runs (and closed-loop runs): the measured phi and gamma from release to just
  before the stop, against the model's output-error prediction from fitted initial
  conditions (as in the free fit);
* step runs: the moment increments M_phi, M_gamma (relative to the pre-step mean)
  against the locked model's, each with its own gain and offset projected out, so the
  *shape* of the transient (lag, dead time, order) is what is compared, not the static
  table's level at that attitude.

The noise floor comes from the data: the locked record before release (free runs),
the records before the step and once it has settled (step runs), pooled over the runs
of one blowing level whose records agree (:func:`pooled_sigma`). Never from the generator's settings. For the free
runs it is the standard deviation of the locked record (until ``ACCEL_RELEASE_S``
before release) about its linear trend, not the
free fit's second-difference estimate: the reader's anti-alias boxcar and the resampling
of the suspension channel onto the acquisition clock colour that channel's noise, and
second differences of coloured noise under-read its variance (by some 10-20 % for
gamma), which would show as a "gap" of pure noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.fits.free import FreeRunData, prepare_free_runs
from ftbsysid.uncertainty.colored import autocorrelation

#: Channels of the free runs (fitted) and of the step runs (increments). The free runs'
#: balance moment about the gamma axis is compared too (as ``M_gamma_free``, to keep it
#: apart from the step runs' increments): it is the aerodynamic moment only, so it
#: separates what the suspension does (a residual inertia, gravity, delay of the motor's
#: cancellation) from an aerodynamic derivative (D_gdd, D_gd) that moves phi and gamma
#: the same way; in phi and gamma alone a residual inertia is absorbed by D_gdd.
#: The suspension's accelerometer (``gamma_dd``) is compared too: it is the only record
#: of the motion that no potentiometer lag delays and that an accelerometer's scale error
#: alone changes, so a sensor's dynamics or calibration show against the other channels.
FREE_CHANNELS = ("phi", "gamma", "M_gamma_free", "gamma_dd")
#: The run columns those channels are read from.
FREE_COLUMNS = ("phi", "gamma", "M_gamma", "gamma_dd")
STEP_CHANNELS = ("M_phi", "M_gamma")
#: The free runs are compared from this long after release [s]: gamma_dd steps at
#: release (the lock lets go of a model out of equilibrium), and the reader's boxcar and
#: interpolation (and any analogue filter of the rig) smear that step over a few samples
#: whose value hangs on where in the sample the release fell, far off any model. The
#: initial conditions are fitted, so starting a few samples later loses nothing else.
ACCEL_RELEASE_S = 0.005
#: After this long past the step a step run is settled: a hold at the new blowing level,
#: whose scatter about its own trend is noise floor too [s].
SETTLED_S = 0.5


class GapDataError(ValueError):
    """The campaign has nothing the diagnosis can use."""


@dataclass(frozen=True)
class StepRunData:
    """One step run: locked attitude, command on the grid, measured increments.

    Attributes
    ----------
    run_id, path : str
    t : ndarray
        Uniform grid of the run [s] (acquisition clock).
    cmu : ndarray
        Blowing command on ``t``, corrected for the recorded timing [-].
    phi, gamma : float
        Locked attitude (mean of the record) [rad].
    y : ndarray
        (N, 2) increments of M_phi, M_gamma relative to the pre-step mean [N m].
    win : ndarray
        Indices of the compared window (from just before the step to the end).
    sigma : ndarray
        (2,) pre-step noise [N m].
    t_step : float
        Time of the step [s].
    noise : ndarray
        (n, 2) the noise record: the pre-step increments about their mean, then the
        settled part (from ``SETTLED_S`` after the step) about its linear trend [N m].
    """

    run_id: str
    path: str
    t: np.ndarray
    cmu: np.ndarray
    phi: float
    gamma: float
    y: np.ndarray
    win: np.ndarray
    sigma: np.ndarray
    t_step: float
    noise: np.ndarray


@dataclass(frozen=True)
class FloorError:
    """How well one run's noise floor is known, per channel.

    Attributes
    ----------
    rel_se : ndarray
        Relative standard error of the floor's variance [-]: ``sqrt(2 phi / N)`` for the
        N degrees of freedom behind it and the inflation ``phi`` of a sample variance by
        the noise's own correlation (:func:`variance_inflation`); NaN where unknown.
    phi : ndarray
        That inflation of the noise's records [-] (1 for white noise): a sum of ``n``
        squared samples of the noise over its variance scatters by ``sqrt(2 n phi)``.
    pool : tuple of str
        Per channel, the estimate the floor is: runs with the same key share one pooled
        floor (:func:`pooled_sigma`), so they share its error too.
    """

    rel_se: np.ndarray
    phi: np.ndarray
    pool: tuple[str, ...]


@dataclass(frozen=True)
class GapData:
    """Free and step runs of a campaign, ready for the diagnosis.

    Attributes
    ----------
    free : tuple of FreeRunData
    step : tuple of StepRunData
    free_noise : tuple of ndarray
        Per free run, the (n, 4) locked record before release (phi, gamma, M_gamma, gamma_dd)
        about its linear trend [rad, rad, N m, rad/s^2], for the noise floor and its spectrum
        (may have zero rows).
    floor_error : dict
        run_id -> :class:`FloorError` of its floor (empty: unknown).
    """

    free: tuple[FreeRunData, ...]
    step: tuple[StepRunData, ...]
    free_noise: tuple[np.ndarray, ...] = field(default_factory=tuple)
    floor_error: Mapping[str, FloorError] = field(default_factory=dict)

    @property
    def run_ids(self) -> tuple[str, ...]:
        return tuple(d.run_id for d in self.free) + tuple(s.run_id for s in self.step)

    def head(self, fraction: float) -> "GapData":
        """The same data with each free run cut to its first ``fraction`` [-]."""
        return replace(self, free=tuple(d.head(fraction) for d in self.free))

    def subset(self, run_ids: Sequence[str]) -> "GapData":
        keep = set(run_ids)
        fi = [i for i, d in enumerate(self.free) if d.run_id in keep]
        return GapData(tuple(self.free[i] for i in fi), tuple(s for s in self.step if s.run_id in keep),
                       tuple(self.free_noise[i] for i in fi) if self.free_noise else (),
                       {r: e for r, e in self.floor_error.items() if r in keep})


def _detrended(arr: np.ndarray) -> np.ndarray:
    """(n, c) record about its linear trend (about its mean below 3 samples)."""
    if len(arr) < 3:
        return arr - arr.mean(axis=0) if len(arr) else arr
    k = np.arange(len(arr), dtype=float)
    return arr - np.polyval(np.polyfit(k, arr, 1), k[:, None])


def _after_release(d: FreeRunData, skip: float, head_s: float = 0.03) -> FreeRunData:
    """``d`` from ``skip`` after release on, its clock restarted there [s].

    The first guess of the initial conditions moves along: released from rest, the
    model starts as ``x0 + a t^2 / 2``, with ``a`` fitted to phi and gamma over the first
    ``head_s`` (a guess at rest would be some 0.05 rad/s off after 5 ms, and a scan of a
    large effect with the initial conditions held at the guess picks the wrong basin)."""
    k = int(np.searchsorted(d.t, skip - 1e-9))
    if k == 0 or d.t.size - k < 100:
        return d
    t0 = float(d.t[k])
    head = d.t <= max(head_s, 3 * t0)
    tt = d.t[head]
    x0 = np.array(d.x0, float)
    for c in (0, 1):
        a = float(np.sum((d.y[head, c] - d.x0[c]) * tt ** 2 / 2) / np.sum(tt ** 4 / 4))
        x0[c] += 0.5 * a * t0 ** 2
        x0[c + 2] += a * t0
    return replace(d, t0=d.t0 + t0, t=d.t[k:] - t0, y=d.y[k:], cmu=d.cmu[k:], x0=x0,
                   eq={c: v[k:] for c, v in d.eq.items()},
                   t_stop=None if d.t_stop is None else d.t_stop - t0)


def _step_data(run: Any) -> StepRunData:
    from ftbsysid.fits.step import StepFit

    sd = StepFit(per_run=False).prepare(run)
    cmd = sd.cmd_before + (sd.cmd_after - sd.cmd_before) * sd.u
    # the recorded command is late by sd.timing_shift: the model sees it earlier
    cmu = np.interp(sd.t + sd.timing_shift, sd.t, cmd)
    d = run.data
    phi = float(np.nanmean(d["phi"].to_numpy(float)))
    gamma = float(np.nanmean(d["gamma"].to_numpy(float)))
    y = np.column_stack([sd.y[c] for c in STEP_CHANNELS])
    pre = sd.t < sd.t_step - 2 * sd.h
    sig = np.array([max(sd.noise[c], 1e-12) for c in STEP_CHANNELS])
    noise = y[pre] - y[pre].mean(axis=0)
    # the settled part after the step is a hold too (at the new blowing): with it the
    # floor rests on three times the samples, and a floor from the short pre-step record
    # alone is uncertain by about as much as a small blowing effect's whole gap
    settled = y[sd.t >= sd.t_step + SETTLED_S]
    if len(settled) >= 50 and len(noise) >= 10:
        settled = _detrended(settled)
        dof = (len(noise) - 1) + (len(settled) - 2)
        sig = np.maximum(np.sqrt((np.sum(noise ** 2, axis=0) + np.sum(settled ** 2, axis=0)) / dof), 1e-12)
        noise = np.vstack([noise, settled])
    return StepRunData(run_id=sd.run_id, path=sd.path, t=sd.t - sd.t[0], cmu=np.ascontiguousarray(cmu),
                       phi=phi, gamma=gamma, y=y, win=np.asarray(sd.win), sigma=sig,
                       t_step=float(sd.t_step - sd.t[0]), noise=noise)


def gap_data(campaign: Any, use_steps: bool = True) -> GapData:
    """Collect the free (and closed-loop) and step runs of ``campaign``.

    Raises
    ------
    GapDataError
        When the campaign has neither free nor usable step runs.
    """
    runs = list(getattr(campaign, "free", ())) + list(getattr(campaign, "closed_loop", ()) or ())
    # a clipped accelerometer or balance leaves gaps in gamma_dd or M_gamma only: those
    # samples get no weight; phi and gamma carry the motion and must be complete
    free = prepare_free_runs(runs, FREE_COLUMNS, maskable=("M_gamma", "gamma_dd")) if runs else []
    noise = []
    for run in runs:
        try:
            locked = run.segment("locked")
            # the reader's boxcar smears gamma_dd's step at release into the last samples
            # before it: those are not noise, and one of them would inflate a pooled floor
            locked = locked[locked["t"].to_numpy(float) < run.meta.event("release") - ACCEL_RELEASE_S]
            arr = np.column_stack([locked[c].to_numpy(float) for c in FREE_COLUMNS])
            arr = arr[np.all(np.isfinite(arr), axis=1)]
        except KeyError:
            arr = np.zeros((0, len(FREE_COLUMNS)))
        noise.append(_detrended(arr))
    free = [_after_release(d, ACCEL_RELEASE_S) for d in free]
    # the noise floor of each free run: the locked record's variance (see module doc)
    free = [replace(d, sigma=np.where(np.std(nz, axis=0, ddof=2) > 0, np.std(nz, axis=0, ddof=2), d.sigma))
            if len(nz) >= 50 else d for d, nz in zip(free, noise)]
    steps = []
    if use_steps:
        from ftbsysid.fits.step import StepFitError

        for run in getattr(campaign, "step", ()):
            try:
                steps.append(_step_data(run))
            except StepFitError:
                continue  # a step too small to see cannot show a transient's shape
    if not free and not steps:
        raise GapDataError("the campaign has no free and no usable step runs: nothing to compare the model with")
    free, errors = _pool_floors(free, list(noise), "free")
    steps, step_errors = _pool_floors(steps, [s.noise for s in steps], "step")
    errors.update(step_errors)
    return GapData(tuple(free), tuple(steps), tuple(noise), errors)


def _pool_floors(runs: list[Any], records: list[np.ndarray], kind: str) -> tuple[list[Any], dict[str, FloorError]]:
    """``runs`` (free or step data) with their floors pooled by blowing level
    (:func:`pooled_sigma`), and run_id -> the error of each floor."""
    if not runs:
        return runs, {}
    levels = [float(d.cmu[0]) for d in runs]
    pools = floor_pools(records, levels)
    sig = pooled_sigma([d.sigma for d in runs], records, levels, pools=pools)
    errors = dict(zip([d.run_id for d in runs], floor_errors(records, pools, kind)))
    return [replace(d, sigma=sg) for d, sg in zip(runs, sig)], errors


def floor_pools(records: Sequence[np.ndarray], levels: Sequence[float], alpha: float = 0.01,
                min_samples: int = 50) -> list[list[list[int]]]:
    """Which runs' noise floors are one pooled estimate, per channel.

    Runs of one blowing level whose records' variances a Brown-Forsythe (Levene, median)
    test at ``alpha`` cannot tell apart are pooled; records shorter than ``min_samples``
    are never pooled.

    Returns
    -------
    list
        Per channel, the groups (lists of run indices, two runs or more) pooled.
    """
    from scipy import stats

    groups: dict[float, list[int]] = {}
    for i, (lv, rec) in enumerate(zip(levels, records)):
        if len(rec) >= min_samples:
            groups.setdefault(round(float(lv), 4), []).append(i)
    n_ch = max((np.asarray(r).shape[1] for r in records if np.ndim(r) == 2), default=0)
    out: list[list[list[int]]] = [[] for _ in range(n_ch)]
    for idx in groups.values():
        if len(idx) < 2:
            continue
        for c in range(n_ch):
            xs = [np.asarray(records[i][:, c], float) for i in idx]
            if any(np.std(x) <= 0 for x in xs) or stats.levene(*xs, center="median").pvalue < alpha:
                continue
            out[c].append(list(idx))
    return out


def floor_errors(records: Sequence[np.ndarray], pools: Sequence[Sequence[Sequence[int]]], kind: str,
                 min_samples: int = 50) -> list[FloorError]:
    """:class:`FloorError` of each run's floor, for the ``pools`` of :func:`floor_pools`.

    A pooled floor rests on the degrees of freedom of all its records, a run's own on
    its record's; a record shorter than ``min_samples`` (the floor then came from
    elsewhere) gives NaN and an inflation of 1. ``kind`` names the runs in the pool keys.
    """
    n_runs = len(records)
    n_ch = len(pools)
    se = np.full((n_runs, n_ch), np.nan)
    infl = np.ones((n_runs, n_ch))
    keys = [[f"{kind}:{i}:{c}" for c in range(n_ch)] for i in range(n_runs)]
    for c in range(n_ch):
        groups = [list(g) for g in pools[c]]
        pooled = {i for g in groups for i in g}
        groups += [[i] for i in range(n_runs) if i not in pooled and len(records[i]) >= min_samples]
        for g in groups:
            xs = [np.asarray(records[i][:, c], float) for i in g]
            dof = np.array([x.size - 1 for x in xs], float)
            phi = float(np.sum(dof * np.array([variance_inflation(x) for x in xs])) / np.sum(dof))
            for i in g:
                se[i, c] = math.sqrt(2.0 * phi / float(np.sum(dof)))
                infl[i, c] = phi
                keys[i][c] = f"{kind}:{g[0]}:{c}"
    return [FloorError(se[i].copy(), infl[i].copy(), tuple(keys[i])) for i in range(n_runs)]


def chi2_noise_sd(errors: Mapping[str, FloorError], ids: Sequence[str], sizes: Sequence[int], c: int,
                  noise: bool = True) -> float:
    """Standard deviation of the chi-square that noise alone leaves over runs ``ids``
    (``sizes`` samples each) on channel ``c``.

    ``sqrt(sum_r 2 n_r phi_r + sum over pooled floors (rel_se n)^2)``: the first term is
    the noise's own scatter (``phi`` its correlation's inflation, 1 where unknown; left
    out with ``noise=False``), the second the floors' errors, a floor's relative
    variance error ``rel_se`` moving the chi-square of its ``n`` samples by ``rel_se n``
    in every run whose floor is that one pooled estimate (0 where unknown).

    Parameters
    ----------
    errors : mapping
        run_id -> :class:`FloorError` (:attr:`GapData.floor_error`).
    ids : sequence of str
    sizes : sequence of int
        Samples of each run in the chi-square.
    c : int
        Channel index within the runs' kind (free or step).
    noise : bool
        Include the noise's own scatter.
    """
    own = 0.0
    per_pool: dict[str, list[float]] = {}
    for r, m in zip(ids, sizes):
        e = errors.get(r)
        known = e is not None and c < len(e.pool)
        own += 2.0 * m * (float(e.phi[c]) if known else 1.0)
        if known and np.isfinite(e.rel_se[c]):
            per_pool.setdefault(e.pool[c], [0.0, float(e.rel_se[c])])[0] += m
    return math.sqrt((own if noise else 0.0) + sum((se * m) ** 2 for m, se in per_pool.values()))


def pooled_sigma(sigmas: Sequence[np.ndarray], records: Sequence[np.ndarray], levels: Sequence[float],
                 alpha: float = 0.01, min_samples: int = 50,
                 pools: Sequence[Sequence[Sequence[int]]] | None = None) -> list[np.ndarray]:
    """Noise floors pooled over the runs that share one: same blowing level, variances
    that a Brown-Forsythe (Levene, median) test at ``alpha`` cannot tell apart
    (:func:`floor_pools`).

    One run's record before release or before the step has a few hundred samples of
    coloured noise, so its standard deviation is uncertain by some 3 %, 6 % in the
    chi-square that every score of the diagnosis is measured against: of the order of
    a small effect's whole gap (a 20 ms blowing dead time raises the step runs'
    chi-square by 10 %). The instrument is the same for all runs of a test day, so where
    the records agree, their pooled variance (``sum (n_i - 1) s_i^2 / sum (n_i - 1)``)
    is the floor of each; a run whose noise differs keeps its own.

    Parameters
    ----------
    sigmas : sequence of ndarray
        Per run, the (n_channels,) floor from its own record [channel units].
    records : sequence of ndarray
        Per run, the (n, n_channels) noise record about its trend [channel units].
    levels : sequence of float
        Per run, the blowing level of the record [-] (runs are pooled within a level).
    alpha : float
        Level of the homogeneity test [-].
    min_samples : int
        Records shorter than this keep their own floor.
    pools : sequence, optional
        The groups of :func:`floor_pools` (computed here when not given).

    Returns
    -------
    list of ndarray
        The floors, pooled where the test allows.
    """
    out = [np.array(s, float).copy() for s in sigmas]
    if pools is None:
        pools = floor_pools(records, levels, alpha, min_samples)
    for c, groups in enumerate(pools):
        for idx in groups:
            dof = np.array([records[i].shape[0] - 1 for i in idx], float)
            var = np.array([out[i][c] ** 2 for i in idx])
            pooled = math.sqrt(float(np.sum(dof * var) / np.sum(dof)))
            for i in idx:
                out[i][c] = pooled
    return out


def significant_acf(x: np.ndarray, max_lag: int = 50) -> tuple[np.ndarray, int]:
    """Autocorrelation of ``x`` at lags 1, 2, ... up to the first one whose value is
    inside the white-noise bound ``2 / sqrt(n)`` (that lag excluded), and the window
    length L + 1 of :func:`inflation`'s Bartlett weights (L = min(max_lag, n / 4)).

    The biased sample autocorrelation is
    :func:`ftbsysid.uncertainty.colored.autocorrelation`'s, over the record's variance.
    Empty for fewer than 20 finite samples or a constant record."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    n = x.size
    if n < 20:
        return np.zeros(0), 1
    x = x - x.mean()
    v = float(np.dot(x, x))
    if v <= 0:
        return np.zeros(0), 1
    L = min(max_lag, n // 4)
    acf = autocorrelation(x, L)[:, 0, 0] * (n / v)
    bound = 2.0 / math.sqrt(n)
    k = 1
    while k <= L and abs(acf[k]) >= bound:
        k += 1
    return acf[1:k], L + 1


def inflation(x: np.ndarray, max_lag: int = 50) -> float:
    """Variance inflation of a mean of ``x`` for its own autocorrelation:
    ``1 + 2 sum_k (1 - k/L) rho_k`` over the lags where the correlation is still
    significant (Bartlett window), at least 1. Used to turn sample counts into
    effective ones for coloured noise."""
    rho, w = significant_acf(x, max_lag)
    s = 0.0
    for k in range(1, rho.size + 1):
        s += (1.0 - k / w) * rho[k - 1]
    return max(1.0, 1.0 + 2.0 * s)


def variance_inflation(x: np.ndarray, max_lag: int = 50) -> float:
    """Variance inflation of a sample *variance* of ``x`` for its own autocorrelation:
    ``1 + 2 sum_k rho_k^2`` over the lags where the correlation is still significant,
    at least 1 (Bartlett's formula for Gaussian noise: ``var(s^2) = 2 sigma^4 phi / n``).
    White noise gives 1; AR(1) with coefficient a, ``(1 + a^2) / (1 - a^2)``."""
    rho, _ = significant_acf(x, max_lag)
    return max(1.0, 1.0 + 2.0 * float(np.sum(rho ** 2)))
