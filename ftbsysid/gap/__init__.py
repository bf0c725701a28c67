"""Sim-to-real gap diagnosis (issue 4): where the fitted model misses the data, which
unmodelled effect explains it, and how far the gap shrinks once it is added.

``GapDiagnosis(settings).fit(campaign, base=..., tables=...)`` -> :class:`GapResult`.
"""

from ftbsysid.gap.diagnose import GapDiagnosis, GapResult, GapSettings

__all__ = ["GapDiagnosis", "GapResult", "GapSettings"]
