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
    coloured-residual (Morelli-Klein) sigma is each estimate's ``stderr`` (and the
    result's ``stderr`` dict), the conventional white one ``stderr_white``.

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

from ftbsysid.fits.step.common import CHANNEL_LAG, TWIN, UNIT
from ftbsysid.fits.step.curves import fitted_curves
from ftbsysid.fits.step.data import StepData
from ftbsysid.fits.step.errors import NotAStepRun, StepFitError, StepNotFound, StepTooSmall
from ftbsysid.fits.step.estimator import StepFit
from ftbsysid.fits.step.lag import delayed_lag, first_order_lag
from ftbsysid.fits.step.result import StepFitResult

__all__ = [
    "StepFit", "StepFitResult", "StepFitError", "NotAStepRun", "StepNotFound", "StepTooSmall",
    "StepData", "fitted_curves", "first_order_lag", "delayed_lag", "CHANNEL_LAG", "TWIN", "UNIT",
]
