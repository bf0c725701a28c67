"""Where the gap lies: the localisation of a residual against the noise floor."""

from __future__ import annotations

import math

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.gap.data import FREE_CHANNELS, gap_data
from ftbsysid.gap.residuals import localise


@pytest.fixture(scope="module")
def null_data(null_campaign):
    return gap_data(ftbsysid.load_campaign(null_campaign)), load_truth(null_campaign)


def test_localise_finds_an_injected_residual_where_it_was_put(null_data):
    data, _ = null_data
    rng = np.random.default_rng(0)
    nf = len(FREE_CHANNELS)  # phi, gamma, M_gamma_free, gamma_dd
    res = {rid: rng.standard_normal((d.t.size, nf)) for rid, d in ((d.run_id, d) for d in data.free)}
    res.update({s.run_id: rng.standard_normal((s.win.size, 2)) for s in data.step})
    found, _ = localise(data, res)
    assert not any(f.significant for f in found)  # white unit noise: nothing
    # a gap only at |gamma| >= 20 deg in the gamma channel, 3 x the noise
    for d in data.free:
        m = np.abs(d.eq["gamma"]) >= math.radians(20)
        res[d.run_id][m, 1] *= 3.0
    found, summary = localise(data, res)
    top = next(f for f in found if f.significant)
    assert top.channel == "gamma"
    assert top.key in ("state:gamma_abs:20-inf",) or top.kind == "state", top
    assert any(f.key == "state:gamma_abs:20-inf" and f.significant for f in found)
    assert not any(f.significant and f.channel == "phi" for f in found)
    assert summary["gamma"]["rms_ratio"] > 1.2
    # the floor's own error, in the rms: half its relative variance error; 4 unblown
    # free runs of some 450 locked samples, pooled: sqrt(2 / 1800) / 2 = 1.7 %
    fse = {ch: summary[ch]["floor_rms_se"] for ch in FREE_CHANNELS}
    assert all(0.012 < v < 0.025 for v in fse.values()), fse


def test_the_leading_finding_is_the_most_intense_of_overlapping_regions(null_data):
    """Two descriptions of much the same samples, as in a run released at 45 deg of roll
    (tubing seed 2 of the bench): the gap is densest at |phi| >= 15 deg (7 x the noise)
    and weaker at smaller |phi| while phi decreases (5 x). The region "while phi
    decreases" then holds more of the excess than the |phi| bin and the excess ranking,
    ``(ms - 1) * share``, puts it first; the leading finding must be the |phi| bin, where
    the residual is densest and which names the variable the gap depends on."""
    data, _ = null_data
    rng = np.random.default_rng(1)
    nf = len(FREE_CHANNELS)
    res = {d.run_id: rng.standard_normal((d.t.size, nf)) for d in data.free}
    res.update({s.run_id: rng.standard_normal((s.win.size, 2)) for s in data.step})
    for d in data.free:
        phi, phid = np.abs(d.eq["phi"]), d.eq["phi_d"]
        res[d.run_id][(phi >= math.radians(15)), 0] *= 7.0
        res[d.run_id][(phi < math.radians(15)) & (phid < 0), 0] *= 5.0
    found, _ = localise(data, res)
    sig = [f for f in found if f.significant]
    by_key = {f.key: f for f in sig if f.channel == "phi"}
    dec, band = by_key["state:phi_d:-"], by_key["state:phi_abs:15-30"]
    # the construction: by excess the decreasing half would lead ...
    assert (dec.ratio ** 2 - 1) * dec.share > (band.ratio ** 2 - 1) * band.share
    # ... by intensity the |phi| bin does, and it holds a material share
    assert found[0] is band, found[0]
    assert band.share >= 0.25 and 6.0 < band.ratio < 8.0
    # the rest keep the excess order
    rest = [f for f in found[1:] if f.significant]
    keys = [(f.ratio ** 2 - 1) * (f.share if f.share == f.share else 0.5) for f in rest]
    assert keys == sorted(keys, reverse=True)
