"""Tidy runs and campaigns from ``ftb-daq`` v1 files.

``Run.data`` columns (pandas DataFrame, one row per acquisition sample, SI, radians):

=================  =========  ===============================================================
column             unit       meaning
=================  =========  ===============================================================
``t``              s          acquisition clock (``/daq/t``; the clock of setpoints and events)
``phi``            rad        roll angle, positive right wing down (``/daq/pot_phi``)
``gamma``          rad        second angle ("yaw"), positive nose right (``/suspension``)
``phi_d``          rad/s      Savitzky-Golay derivative of phi (cubic, 51 ms)
``gamma_d``        rad/s      Savitzky-Golay derivative of gamma (cubic, 51 ms)
``phi_dd``         rad/s^2    Savitzky-Golay second derivative of phi (quartic, 101 ms)
``gamma_dd``       rad/s^2    from the two accelerometers, ``(a0 - a1) / (r0 - r1)``
``M_phi``          N m        aerodynamic roll moment about P', ``= Mx``
``M_gamma``        N m        aerodynamic moment about the gamma axis, ``My sin phi + Mz cos phi``
``C_l``            1          ``Mx / (q S b)``; NaN when q = 0 (wind_off runs)
``C_n``            1          ``Mz / (q S b)``; NaN when q = 0
``cmu``            1          ``cmu_right - cmu_left`` (signed, + = starboard blowing)
``cmu_right``      1          measured C_mu of the starboard slot (>= 0)
``cmu_left``       1          measured C_mu of the port slot (>= 0)
``cmu_command``    1          commanded C_mu, signed (zero-order hold of ``/blowing/command``)
``Fx, Fy, Fz``     N          aerodynamic force at the balance, body axes, after the tare
``Mx, My, Mz``     N m        aerodynamic moment about P', body axes, after tare and
                              inertial correction
``motor_torque``   N m        torque sensor on the gamma axle
``hold``           int        index into ``meta.holds`` of the hold the sample is in, -1 outside
=================  =========  ===============================================================

Loads: see :mod:`ftbsysid.ingest.units` (tare, transfer to P', inertial correction).
"""

from .build import ALPHA_MATCH, Prepared, finish, prepare
from .loading import Duplicates, iter_chunks, load, load_campaign
from .records import COLUMNS, STOP_GUARD_S, Campaign, Run, RunMeta
from .summary import format_inspect, format_inspect_doc, inspect_path, inspect_run

__all__ = [
    "ALPHA_MATCH", "COLUMNS", "Duplicates", "STOP_GUARD_S", "Campaign", "Prepared", "Run", "RunMeta",
    "finish", "format_inspect", "format_inspect_doc", "inspect_path", "inspect_run",
    "iter_chunks", "load", "load_campaign", "prepare",
]
