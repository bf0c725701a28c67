"""Synthetic campaigns: a test day of the rig, written in the ``ftb-daq`` v1 format.

``scripts`` (the run plan), ``physics`` (the true motion and loads of a run),
``controller`` (the truth's controller of the closed_loop runs), ``sense`` (the three
computers' sensor chain) and ``make`` (the campaign on disk and its truth).
"""

from .make import CampaignExists, CampaignInfo, Truth, load_truth, make_campaign
from .physics import truth_tables
from .scripts import OVERSAMPLE, Hold

__all__ = ["OVERSAMPLE", "CampaignExists", "CampaignInfo", "Hold", "Truth", "load_truth", "make_campaign",
           "truth_tables"]
