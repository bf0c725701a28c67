"""ftbsysid.control: from an identified model to a controller (paper Section VI).

``plant`` (the fit document read as a :class:`ControlPlant`), ``lqr`` (LQR design, closed-
loop eigenvalues, margins), ``estimator`` (the paper's state reconstruction from phi and
gamma), ``closed_loop`` (sampled-data prediction on the nonlinear model with the relay-like
blowing and its limits), ``robustness`` (Monte Carlo over the fit's covariance) and
``design`` (all of it as one call, the ``ftbsysid control`` command's document); every
result shares ``to_dict``, ``to_json``, ``report`` and ``_repr_html_`` (``result``). The
controller the synthetic rig flies is defined below, in :mod:`ftbsysid.model.closed_loop`,
and the HTML report is :mod:`ftbsysid.reports.control`.
"""

from .closed_loop import (
    ClosedLoopPrediction,
    ClosedLoopPredictor,
    ClosedLoopSettings,
    RunComparison,
    compare_runs,
    sampled_eigenvalues,
    sampled_loop,
)
from .design import ControlDesign, GainEvaluation, design_controller
from .estimator import EstimatorMatrices, PaperEstimator
from .lqr import LQR, PAPER_K, BadWeights, LQRResult, LQRWeights, Margins, gain_result, margins
from .plant import BadFitFile, ControlPlant, RelayBlowing, load_plant, plant_from_dict, relay_tables
from .result import ControlResult
from .robustness import Robustness, RobustnessResult

__all__ = [
    "ClosedLoopPrediction", "ClosedLoopPredictor", "ClosedLoopSettings", "RunComparison", "compare_runs",
    "sampled_eigenvalues", "sampled_loop", "ControlDesign", "GainEvaluation", "design_controller",
    "EstimatorMatrices", "PaperEstimator", "LQR", "PAPER_K", "BadWeights", "LQRResult", "LQRWeights",
    "Margins", "gain_result", "margins", "BadFitFile", "ControlPlant", "RelayBlowing", "load_plant",
    "plant_from_dict", "relay_tables", "Robustness", "RobustnessResult", "ControlResult",
]
