"""ftbsysid.ingest: ``ftb-daq`` v1 run logs to tidy :class:`Run` and :class:`Campaign`.

Public API::

    load(path, tare=None) -> Run
    iter_chunks(path, seconds=60.0, tare=None) -> Iterator[DataFrame]   (long runs)
    load_campaign(folder) -> Campaign
    inspect_run(run) -> dict;  format_inspect(dict) -> str

The columns of ``Run.data`` are documented in :mod:`ftbsysid.ingest.run`
(:data:`COLUMNS`): ``t, phi, gamma, phi_d, gamma_d, phi_dd, gamma_dd, M_phi, M_gamma,
C_l, C_n, cmu, cmu_right, cmu_left, cmu_command, Fx, Fy, Fz, Mx, My, Mz, motor_torque,
hold`` (SI, radians, acquisition clock).
"""

from .clocks import ClockAlignment, align, align_transitions
from .errors import BadRunFile, ClockSyncError, IngestWarning
from .reader import read_raw
from .run import (COLUMNS, Campaign, Duplicates, Run, RunMeta, format_inspect, format_inspect_doc, inspect_path,
                  inspect_run, iter_chunks, load, load_campaign)
from .segment import Event, Hold
from .units import Tare, rig_tare

__all__ = [
    "load", "load_campaign", "iter_chunks", "Run", "RunMeta", "Campaign", "Hold", "Event",
    "ClockAlignment", "Duplicates", "Tare", "BadRunFile", "ClockSyncError", "IngestWarning",
    "inspect_run", "format_inspect", "inspect_path", "format_inspect_doc", "COLUMNS", "align", "align_transitions", "read_raw",
    "rig_tare",
]
