"""The sparse-regression hint of the missing term's form."""

from __future__ import annotations

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.gap.data import FREE_CHANNELS, gap_data
from ftbsysid.gap.sindy import sparse_hint


@pytest.fixture(scope="module")
def null_data(null_campaign):
    return gap_data(ftbsysid.load_campaign(null_campaign)), load_truth(null_campaign)


def test_sparse_hint_recovers_a_friction_like_term(null_data):
    data, _ = null_data
    res = {}
    for d in data.free:
        dt = d.t[1] - d.t[0]
        acc = -0.8 * np.tanh(d.eq["gamma_d"] / 0.02)  # missing gamma_dd [rad/s^2]
        e = np.cumsum(np.cumsum(acc) * dt) * dt
        r = np.zeros((d.t.size, len(FREE_CHANNELS)))
        r[:, 1] = e / d.sigma[1]
        res[d.run_id] = r
    for s in data.step:
        res[s.run_id] = np.zeros((s.win.size, 2))
    hint = sparse_hint(data, res)
    terms = hint["gamma"]["terms"]
    # in these divergent runs phi and gamma move together (phi_d and gamma_d share their
    # sign almost always), so the hint may name either rate's sign: the *form*
    # (Coulomb-like sign terms, their sum the right size) is what it must find
    signs = {k: v for k, v in terms.items() if k.startswith("sign(")}
    assert signs and set(signs) == set(terms), terms
    assert sum(signs.values()) == pytest.approx(-0.8, rel=0.2)
    assert hint["gamma"]["r2"] > 0.8
    assert len(terms) <= 4
