"""Free-motion fit: output-error least squares of the damping derivatives and lags.

Paper Section V: C_pd, C_gd, C_pdd, D_pd, D_gd, D_gdd, tau_phi and tau_gamma are fitted
to the phi and gamma histories of all free runs at once, from release to just before
the stop, with the static tables and the blowing lags identified beforehand. The
initial attitude and rates of each run are nuisance parameters.

Shape (scikit-learn's habit): settings in ``FreeFit(...)``, data in ``.fit(...)``,
results in the returned :class:`FreeFitResult` and on the estimator as ``result_``.

The package's rooms, in the order a fit goes through them:

``data``
    Free segments as :class:`FreeRunData`, noise levels, rig constants, blowing lags.
``problem``
    :class:`OutputErrorProblem`: residuals and sensitivities over all runs.
``starts``
    Parameter set-up, the equation-error start, further starts, the bounds of x.
``solve``
    Levenberg-Marquardt, continued over horizons and starts.
``tables``
    Which table modes are refined, which propagated; the informed rotation.
``covariance``
    Coloured Cramer-Rao bound, propagated table modes, bootstrap over runs.
``diagnostics``
    The fit's warnings and the inputs of its divergence check.
``estimator``
    :class:`FreeFit` and :class:`FreeFitResult`.
"""

from ftbsysid.fits.free.covariance import Uncertainty, bootstrap_refit, bootstrap_sd, fit_uncertainty
from ftbsysid.fits.free.data import (
    CLOCK_OFFSET_PRIOR_S,
    EQ_COLUMNS,
    OUTPUT_COLUMNS,
    SUSPENSION_OUTPUTS,
    FreeFitError,
    FreeRunData,
    base_params_from_run,
    blowing_lags,
    clock_offset_sigma,
    prepare_free_runs,
)
from ftbsysid.fits.free.estimator import FreeFit, FreeFitResult
from ftbsysid.fits.free.problem import (
    KMAX,
    N_NUISANCE,
    NUISANCE_SCALE,
    NUISANCE_STEPS,
    PARAM_SCALE,
    OutputErrorProblem,
    mode_arrays,
)
from ftbsysid.fits.free.solve import minimise, solve
from ftbsysid.fits.free.starts import (
    Bounds,
    apply_user_params,
    default_parameters,
    equation_error_start,
    initial_vector,
    start_points,
)
from ftbsysid.fits.free.tables import (
    LIS_FTOL,
    LIS_MAX_REFINED,
    LIS_THRESHOLD,
    REFINE_PER_CHANNEL,
    REGION_FRACTION,
    REGION_MAX_MODES,
    fitted_tables,
    informed_rotation,
    lead_and_tail,
    refit_informed,
    relevant_modes,
    select_modes,
)

__all__ = [
    "CLOCK_OFFSET_PRIOR_S", "EQ_COLUMNS", "KMAX", "LIS_FTOL", "LIS_MAX_REFINED", "LIS_THRESHOLD", "N_NUISANCE",
    "NUISANCE_SCALE", "NUISANCE_STEPS", "OUTPUT_COLUMNS", "PARAM_SCALE", "REFINE_PER_CHANNEL", "REGION_FRACTION",
    "REGION_MAX_MODES", "SUSPENSION_OUTPUTS", "Bounds", "FreeFit", "FreeFitError", "FreeFitResult", "FreeRunData",
    "OutputErrorProblem", "Uncertainty", "apply_user_params", "base_params_from_run", "blowing_lags",
    "bootstrap_refit", "bootstrap_sd", "clock_offset_sigma", "default_parameters", "equation_error_start",
    "fit_uncertainty", "fitted_tables", "informed_rotation", "initial_vector", "lead_and_tail", "minimise",
    "mode_arrays", "prepare_free_runs", "refit_informed", "relevant_modes", "select_modes", "solve",
    "start_points",
]
