"""Measured increments and fitted curves of a step fit, for plotting."""

from __future__ import annotations

from typing import Any

from ftbsysid.fits.step.common import CHANNEL_LAG
from ftbsysid.fits.step.estimator import StepFit
from ftbsysid.fits.step.result import StepFitResult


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
