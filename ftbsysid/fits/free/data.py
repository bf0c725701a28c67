"""Data preparation of the free fit: free segments, noise levels, rig constants, lags.

Each free run becomes a :class:`FreeRunData` on a uniform time grid from its release,
with the noise of every fitted output measured on the locked record before release
(the weights of the output-error fit) and a first guess of its initial state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.fits.result import FitResult
from ftbsysid.model import ModelParams

#: Output channels a free fit can use, and their column in the simulator output.
OUTPUT_COLUMNS = {"phi": 0, "gamma": 1, "gamma_dd": 5, "M_phi": 10, "M_gamma": 11}
#: Measured channels the equation-error start regresses on.
EQ_COLUMNS = ("phi", "gamma", "phi_d", "gamma_d", "phi_dd", "gamma_dd", "M_phi", "M_gamma")
#: Outputs logged by the suspension computer, whose clock is aligned to the acquisition
#: clock through the sync line only to a fraction of a sample: a per-run time offset of
#: these channels is a nuisance parameter of the fit (``FreeFit(clock_offsets=True)``).
SUSPENSION_OUTPUTS = ("gamma", "gamma_dd")
#: Prior sigma of that offset [s] when the run has no clock alignment to tell it
#: (half a millisecond: a loose bound for sync lines sampled at 1 kHz or faster).
CLOCK_OFFSET_PRIOR_S = 5e-4


class FreeFitError(ValueError):
    """The free runs cannot be fitted (no free segment, too short, ...)."""


def clock_offset_sigma(run: Any, t_acq: float, computer: str = "suspension") -> float:
    """Uncertainty of a computer's aligned time base at acquisition time ``t_acq`` [s].

    From the sync-line fit (:meth:`ftbsysid.ingest.clocks.ClockAlignment.stderr_at`):
    the residual rms of the matched transitions over their number, plus the drift's
    share away from their centre, because the alignment is exact only where the
    transitions are. ``CLOCK_OFFSET_PRIOR_S`` when the run carries no alignment.

    Parameters
    ----------
    run : Run
        A loaded run (its ``meta.clocks`` holds the alignments).
    t_acq : float
        Acquisition time [s].
    computer : str
        Which computer's alignment.

    Returns
    -------
    float
        One-sigma time-base error [s].
    """
    c = getattr(getattr(run, "meta", None), "clocks", {}).get(computer)
    if c is None:
        return CLOCK_OFFSET_PRIOR_S
    se = c.stderr_at(t_acq)
    if not math.isfinite(se) or se <= 0:
        return CLOCK_OFFSET_PRIOR_S
    return float(max(se, 1e-7))


@dataclass(frozen=True)
class FreeRunData:
    """One free run, ready for the fitter.

    Attributes
    ----------
    run_id, path : str
    t0 : float
        Acquisition time of the first fitted sample (the release) [s].
    t : ndarray
        Uniform grid from 0 [s].
    y : ndarray
        (N, no) measured outputs [SI].
    cmu : ndarray
        (N,) blowing command [-].
    x0 : ndarray
        (4,) first guess of phi0, gamma0, phi_d0, gamma_d0 [rad, rad/s].
    sigma : ndarray
        (no,) noise of each output from the locked segment before release [SI].
    t_stop : float or None
        Measured time of the stop after release [s], None if the run did not stop.
    eq : mapping
        Measured channels for the equation-error start (may be empty).
    clock_sigma : float
        Uncertainty of the suspension computer's time base against the acquisition
        clock over this run [s] (:func:`clock_offset_sigma`): the prior sigma of the
        run's clock-offset nuisance parameter.
    cmu_pre : float or None
        Blowing command held while the model was locked before release [-]: the lags
        start steady at it. None: ``cmu[0]`` (a free run's blowing is constant; a
        closed-loop run's controller switches on at release, from no blowing).
    """

    run_id: str
    path: str
    t0: float
    t: np.ndarray
    y: np.ndarray
    cmu: np.ndarray
    x0: np.ndarray
    sigma: np.ndarray
    t_stop: float | None
    eq: Mapping[str, np.ndarray] = field(default_factory=dict)
    clock_sigma: float = CLOCK_OFFSET_PRIOR_S
    cmu_pre: float | None = None

    @property
    def cmu0(self) -> float:
        """Blowing the lags are steady at when the run starts [-] (see ``cmu_pre``)."""
        return float(self.cmu[0] if self.cmu_pre is None else self.cmu_pre)

    def head(self, fraction: float) -> "FreeRunData":
        """The first ``fraction`` of the run (at least 100 samples)."""
        n = max(100, int(round(fraction * self.t.size)))
        if n >= self.t.size:
            return self
        return replace(self, t=self.t[:n], y=self.y[:n], cmu=self.cmu[:n],
                       eq={k: v[:n] for k, v in self.eq.items()})


def _noise(x: np.ndarray) -> float:
    """Noise level of a channel: std of the locked record, or from second differences."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size < 20:
        return float("nan")
    d2 = np.diff(x, 2)
    # white noise: var(d2) = 6 var(x); median absolute deviation for robustness
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def _free_segment(run: Any) -> Any:
    """The run's free segment, checked: a free run, long enough, uniformly sampled."""
    if run.kind not in ("free", "closed_loop"):
        raise FreeFitError(f"{run.meta.path}: run {run.run_id} is a {run.kind} run, not a free run")
    try:
        seg = run.free_segment()
    except KeyError as e:
        raise FreeFitError(f"{run.meta.path}: {e.args[0]}") from None
    if len(seg) < 50:
        raise FreeFitError(f"{run.meta.path}: free segment of run {run.run_id} too short ({len(seg)} samples)")
    t = seg["t"].to_numpy()
    dt = float(np.median(np.diff(t)))
    # The simulation runs on a uniform grid: a gap (dropped samples) would shift the
    # measured time history against the model's.
    jump = np.flatnonzero(np.diff(t) > 1.5 * dt)
    if jump.size:
        raise FreeFitError(f"{run.meta.path}: run {run.run_id}: {jump.size} gap(s) in time in the free "
                           f"segment (first after t={t[jump[0]]:.4f} s); the free fit needs uniform sampling")
    return seg


def _measured_outputs(run: Any, seg: Any, outputs: Sequence[str], maskable: Sequence[str]) -> np.ndarray:
    """(N, no) fitted outputs; NaN only in the ``maskable`` ones."""
    t = seg["t"].to_numpy()
    y = np.column_stack([seg[k].to_numpy(float) for k in outputs])
    strict = [i for i, k in enumerate(outputs) if k not in maskable]
    bad = ~np.all(np.isfinite(y[:, strict]), axis=1)
    if bad.any():
        raise FreeFitError(f"{run.meta.path}: run {run.run_id}: {int(bad.sum())} masked (NaN) samples of "
                           f"{', '.join(outputs)} in the free segment (first at t={t[bad][0]:.4f} s; "
                           "clipped or missing data, see the run's warnings); the free fit needs them all")
    return y


def _noise_levels(seg: Any, locked: Any, outputs: Sequence[str]) -> np.ndarray:
    """Noise of each output: from the locked record, else from the free segment."""
    sig = []
    for k in outputs:
        s = _noise(locked[k].to_numpy()) if len(locked) >= 50 else float("nan")
        if not math.isfinite(s) or s <= 0:
            s = _noise(seg[k].to_numpy())
        sig.append(max(s, 1e-12))
    return np.array(sig)


def _one_run(run: Any, outputs: Sequence[str], maskable: Sequence[str]) -> FreeRunData:
    seg = _free_segment(run)
    t = seg["t"].to_numpy()
    dt = float(np.median(np.diff(t)))
    y = _measured_outputs(run, seg, outputs, maskable)
    try:
        locked = run.segment("locked")
    except KeyError:
        locked = seg.iloc[:0]
    pre = locked.iloc[-200:] if len(locked) else seg.iloc[:5]
    x0 = np.array([pre["phi"].mean(), pre["gamma"].mean(), 0.0, 0.0])
    # the blowing before release sets the lags' start: a closed-loop run's controller
    # switches on at release (its first command is not what the lags were steady at)
    c_pre = pre["cmu_command"].to_numpy(float)
    c_pre = c_pre[np.isfinite(c_pre)]
    cmu_pre = float(np.median(c_pre[-50:])) if len(locked) and c_pre.size else None
    t_stop = run.meta.event("stop")
    eq = {k: seg[k].to_numpy(float) for k in EQ_COLUMNS if k in seg}
    return FreeRunData(
        run_id=run.run_id, path=str(run.meta.path), t0=float(t[0]),
        t=np.arange(t.size) * dt, y=y, cmu=np.ascontiguousarray(seg["cmu_command"].to_numpy(float)),
        x0=x0, sigma=_noise_levels(seg, locked, outputs),
        t_stop=None if t_stop is None else float(t_stop - t[0]), eq=eq,
        clock_sigma=clock_offset_sigma(run, 0.5 * float(t[0] + t[-1])), cmu_pre=cmu_pre,
    )


def prepare_free_runs(runs: Sequence[Any], outputs: Sequence[str] = ("phi", "gamma"),
                      maskable: Sequence[str] = ()) -> list[FreeRunData]:
    """Free segments of ``runs`` (``kind`` free or closed_loop) as :class:`FreeRunData`.

    Masked (NaN) samples of an output are an error, except in the ``maskable`` outputs,
    where they stay NaN (the caller gives them no weight).

    Parameters
    ----------
    runs : sequence of Run
        Loaded free or closed-loop runs.
    outputs : sequence of str
        Fitted channels (keys of ``OUTPUT_COLUMNS``).
    maskable : sequence of str
        Outputs allowed to hold NaN samples.

    Returns
    -------
    list of FreeRunData

    Raises
    ------
    FreeFitError
        A run is not free, its free segment is too short, has a gap in time or masked
        samples.
    """
    return [_one_run(run, outputs, maskable) for run in runs]


def base_params_from_run(run: Any, **overrides: float) -> ModelParams:
    """Model parameters with the rig constants of a run's ``/rig`` group.

    Parameters
    ----------
    run : Run
        Any loaded run of the campaign.
    **overrides : float
        Further parameter values [SI] (e.g. the blowing lags).

    Returns
    -------
    ModelParams
    """
    rig = run.meta.rig
    names = {
        "I_Mx": "I_Mx_kgm2", "I_My": "I_My_kgm2", "I_Mz": "I_Mz_kgm2", "I_Mxz": "I_Mxz_kgm2",
        "I_A": "I_A_kgm2", "k_G": "k_G_Nm", "k_T": "k_T_Nm", "C_F": "C_F_Nms", "D_F": "D_F_Nms",
        "phi_limit": "phi_limit", "gamma_limit": "gamma_limit",
    }
    vals = {k: float(rig[v]) for k, v in names.items() if v in rig and rig[v] is not None}
    vals.update(overrides)
    return ModelParams().replace(**vals)


def blowing_lags(blowing: Any) -> dict[str, float]:
    """tau_l and tau_n [s] from a step-fit result, a fit document, or a mapping.

    Parameters
    ----------
    blowing : StepFitResult, FitResult, mapping or None
        A result object with ``result``, a :class:`FitResult`, a ``--json`` document
        or a plain mapping name -> value.

    Returns
    -------
    dict
        The lags found (empty for None).
    """
    if blowing is None:
        return {}
    if not isinstance(blowing, (FitResult, Mapping)) and isinstance(getattr(blowing, "result", None), FitResult):
        blowing = blowing.result
    if isinstance(blowing, FitResult):
        return {k: blowing.parameters[k].value for k in ("tau_l", "tau_n") if k in blowing.parameters}
    if isinstance(blowing, Mapping):
        src = blowing.get("parameters", blowing)
        out = {}
        for k in ("tau_l", "tau_n"):
            if k in src:
                v = src[k]
                out[k] = float(v["value"] if isinstance(v, Mapping) else v)
        return out
    raise TypeError(f"cannot read blowing lags from {type(blowing).__name__}")
