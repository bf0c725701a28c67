"""Synthetic campaigns: the rig simulated end to end and written as ``ftb-daq`` files.

>>> from ftbsysid.datasets import make_campaign, load_truth
>>> info = make_campaign("day1", seed=3)          # doctest: +SKIP
>>> truth = load_truth("day1")                     # doctest: +SKIP
"""

from ftbsysid.datasets.aero import AeroTruth
from ftbsysid.datasets.campaign import CampaignExists, CampaignInfo, Truth, load_truth, make_campaign, truth_tables
from ftbsysid.datasets.spec import BadSpec, CampaignSpec, PlanSpec, RigSpec, SensorSpec

__all__ = [
    "AeroTruth", "BadSpec", "CampaignExists", "CampaignInfo", "CampaignSpec", "PlanSpec", "RigSpec",
    "SensorSpec", "Truth", "load_truth", "make_campaign", "truth_tables",
]
