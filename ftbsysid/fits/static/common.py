"""Names every module of the static database shares: channels, settings, the error."""

from __future__ import annotations

import math

DEG = math.pi / 180.0
CHANNELS: tuple[str, str] = ("M_phi", "M_gamma")
GRID_STEP = 2.5 * DEG          # default table spacing [rad]
GRID_MARGIN = 10.0 * DEG       # default extension of the tables beyond the holds [rad]
DIM_SPAN = 2.0 * DEG           # a level "spans" an attitude variable beyond this range [rad]
N_OWN_HYPER = 8                # holds a level needs for its own hyperparameter fit
MAX_MODES_ZERO = 20            # no-blowing perturbation modes per channel, at most
MAX_MODES_LEVEL = 4            # perturbation modes per channel and blowing level, at most
MODE_FRACTION = 0.99           # share of the (correlation) trace the modes keep
WINDOW = 12.0 * DEG            # local-regression half-window about the equilibrium [rad]
COVER_TOL_DEG = 1.0            # distance from the holds' hull still "covered" [deg]
LS_MIN = 1.5 * DEG             # shortest GP length scale [rad]
LS_MAX_SPAN = 1.0              # longest length scale, as a fraction of the holds' span
CROSS_REL = 0.2                # prior rms of a blowing increment's change off its sweeps, relative [-]
CROSS_WIDTH = 15.0 * DEG       # distance from a sweep over which that change grows to full size [rad]


class StaticFitError(ValueError):
    """The static runs cannot give a database (no holds, no no-blowing level, ...)."""


def cmu_tol(c: float) -> float:
    """Tolerance [-] within which a C_mu belongs to the blowing level ``c`` [-].

    Relative for large levels and absolute near zero, so that the scatter of measured
    C_mu about one set point never splits a level.
    """
    return max(2.5e-4, 0.05 * abs(c))
