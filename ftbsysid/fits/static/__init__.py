"""Static aerodynamic database: tables with uncertainty, equilibrium, derivatives, blowing gains.

From the static runs of a campaign (the wind_off runs are already used by ingestion as the
weight tare, and here for its standard error), :func:`build_static_database` makes

* per hold: mean and standard error of M_phi, M_gamma, C_l, C_n with the measured
  attitude and blowing, and the holds' **blowing levels** (:mod:`.holds`);
* **tables** (:class:`~ftbsysid.model.tables.StaticTables`): per channel, the
  no-blowing level ``M0(phi, gamma)`` is a Gaussian-process regression (universal
  kriging, see :mod:`ftbsysid.fits.gp`) of all no-blowing holds, and each blowing level
  ``M(c) = M0 + F_c`` with ``F_c`` a second GP over the attitude variables that level's
  holds span (:mod:`.surfaces`);
* **uncertainty**: the GP posterior covariance on the table nodes as perturbation modes
  ``tables + sum_k z_k mode_k``, ``z ~ N(0, I)`` (:mod:`.modes`);
* the no-blowing **equilibrium** with its covariance and the **static derivatives** at
  it (:mod:`.equilibrium`);
* **blowing gains** (paper Eq. 14) at the equilibrium (:mod:`.gains`);
* **coverage**: convex hull of each level's holds in (phi, gamma) (:mod:`.database`).

The result, :class:`StaticDatabase`, is saved and read with :mod:`.io`. Angles are
radians in the API (degrees only in reports and coverage distances).
"""

from ftbsysid.fits.static.build import build_static_database
from ftbsysid.fits.static.common import CHANNELS, DEG, StaticFitError
from ftbsysid.fits.static.database import NoLevelSurfaces, StaticDatabase
from ftbsysid.fits.static.holds import cluster_levels, collect_holds
from ftbsysid.fits.static.io import load_static_database
from ftbsysid.fits.static.modes import TableMode

__all__ = [
    "CHANNELS", "DEG", "StaticDatabase", "StaticFitError", "TableMode",
    "build_static_database", "cluster_levels", "collect_holds", "load_static_database",
]
