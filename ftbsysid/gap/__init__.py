"""Sim-to-real gap diagnosis: where the fitted model misses the data, which unmodelled
effect explains it, and how far the gap shrinks once it is added.

``GapDiagnosis(settings).fit(campaign, base=..., tables=...)`` -> :class:`GapResult`.
"""

from ftbsysid.gap.diagnose import GapDiagnosis, GapSettings
from ftbsysid.gap.result import GapResult

__all__ = ["GapDiagnosis", "GapResult", "GapSettings"]
