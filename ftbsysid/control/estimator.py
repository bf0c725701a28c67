"""State reconstruction from the measured phi and gamma, as the paper did (Section VI).

The estimator is defined with the controller the synthetic rig flies, in
:mod:`ftbsysid.model.closed_loop`; this module is its place in the control toolbox.
"""

from ftbsysid.model.closed_loop import EstimatorMatrices, PaperEstimator

__all__ = ["EstimatorMatrices", "PaperEstimator"]
