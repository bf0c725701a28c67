"""Parts of the gap diagnosis that need no refit: testability, localisation, the sparse
hint, the campaign spec's effects section and the CLI's input errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import BadSpec, CampaignSpec, load_truth
from ftbsysid.gap import candidates as cand
from ftbsysid.gap.candidates import p_value
from ftbsysid.gap.data import FREE_CHANNELS, gap_data, inflation
from ftbsysid.gap.residuals import localise
from ftbsysid.gap.sindy import sparse_hint
from ftbsysid.model import StaticTables


@pytest.fixture(scope="module")
def null_data(null_campaign):
    return gap_data(ftbsysid.load_campaign(null_campaign)), load_truth(null_campaign)


def test_untestable_effects_are_named_with_the_reason(null_data):
    data, truth = null_data
    tables = truth.tables()  # covers phi +-110, gamma +-35 deg: wider than any free run
    assert max(abs(d.eq["phi"]).max() for d in data.free) < math.radians(40)
    assert "40 deg" in cand.testability("tubing_stiffness_roll", data, tables)
    assert "range" in cand.testability("static_extrapolation", data, tables)
    assert cand.testability("accel_scale", data, tables) is None  # the free runs' gamma_dd shows it
    assert cand.testability("blowing_dependent_damping", data, tables) is not None  # free runs unblown
    assert cand.testability("blowing_dead_time", data, tables) is None  # the step runs show it
    assert cand.testability("coulomb_friction_gamma", data, tables) is None
    # a table narrower than the free motion (gamma +-10 deg) makes the extrapolation testable
    narrow = StaticTables.from_function(truth.spec.aero.gamma_moment, np.radians(np.arange(-30, 31, 5.0)),
                                        np.radians(np.arange(-10, 11, 5.0)), np.array([0.0, 0.02]))
    assert cand.testability("static_extrapolation", data, narrow) is None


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


def test_inflation_of_white_and_coloured_noise():
    rng = np.random.default_rng(1)
    w = rng.standard_normal(5000)
    assert inflation(w) < 1.2
    ar = np.zeros(5000)
    for i in range(1, 5000):  # AR(1), rho = 0.8: inflation (1 + rho) / (1 - rho) = 9
        ar[i] = 0.8 * ar[i - 1] + w[i]
    assert 5.0 < inflation(ar) < 12.0


def test_boundary_p_value_is_half_the_chi2():
    from scipy import stats

    assert p_value("blowing_dead_time", 4.0, 1)[0] == pytest.approx(0.5 * stats.chi2.sf(4.0, 1))
    assert p_value("cancellation_gravity", 4.0, 1)[0] == pytest.approx(stats.chi2.sf(4.0, 1))
    assert p_value("blowing_dead_time", -1.0, 1)[0] == 1.0


def test_spec_effects_section_round_trips():
    spec = CampaignSpec.from_dict({"effects": {"T_d": 0.005}})
    assert spec.effects.T_d == 0.005 and spec.effects.active() == ("blowing_dead_time",)
    assert spec.to_dict()["effects"]["T_d"] == 0.005
    assert CampaignSpec().updated(spec.to_dict()).effects == spec.effects
    with pytest.raises(BadSpec, match="T_d"):
        CampaignSpec.from_dict({"effects": {"T_d": -1.0}})
    with pytest.raises(BadSpec, match="bogus"):
        CampaignSpec.from_dict({"effects": {"bogus": 1.0}})


def test_cli_bad_candidate_and_effects_are_usage_errors(null_campaign, tmp_path):
    from typer.testing import CliRunner

    from ftbsysid.cli import app

    r = CliRunner().invoke(app, ["gap", str(null_campaign), "--candidates", "warp_drive", "--fit",
                                 str(_fit_doc(tmp_path, null_campaign))])
    assert r.exit_code == 2 and "warp_drive" in r.output
    r = CliRunner().invoke(app, ["datasets", "make", str(tmp_path / "x"), "--effects", "nonsense"])
    assert r.exit_code == 2 and "nonsense" in r.output


def _fit_doc(tmp_path, folder):
    import json

    m = load_truth(folder).spec.model.to_dict()
    p = tmp_path / "fit.json"
    p.write_text(json.dumps({"parameters": {k: {"value": v} for k, v in m.items()}}))
    return p


def test_gap_closed_counts_only_channels_the_candidate_demonstrably_changes():
    """``gap_closed`` on constructed held-out residuals (4000 samples per channel, unit noise
    ``e`` scaled to sum e^2 = N exactly, model errors orthogonal to it, so every chi-square
    is exact):

    * channel 0, a real gap: base ``e + m`` (sum m^2 = 5000), candidate ``e + 0.3 m``:
      closes 4550 of 5000, and the 450 it leaves are significant (beyond
      norm.isf(1e-3) = 3.09 times the sd sqrt(2 N) = 89.4 of white noise's chi-square: 276);
    * channel 1, a floor 3 % low in sd and nothing to close: base ``1.03 e`` (a "gap" of
      0.0609 N = 243.6), candidate ``1.03 e - 0.05 u`` with u a unit noise correlated 0.039
      with e: gain 2 x 1.03 x 0.05 x 0.039 N - 0.05^2 N = 6.1, one paired sd (2 sqrt(10) = 6.3);
    * channel 2, a floor 2 % high: base ``0.98 e + m2`` (sum m2^2 = 120, below N in all),
      candidate ``0.98 e``: gain 120, 5.5 paired sd.

    Counting every channel that improves at all gives (4550 + 6.1) / (5000 + 243.6) =
    0.869 and leaves channel 2 out; the fraction over what the candidate demonstrably
    changes, the gap of channel 2 taken as its gain, is (4550 + 120) / (5000 + 120) =
    0.912. Channel 1 alone: nothing demonstrable, 0. Channel 0 with a candidate ``e + 0.1
    m`` (it leaves 50, within the noise): all the data can show is closed, 1."""
    import types

    from ftbsysid.gap.scoring import gap_closed

    rng = np.random.default_rng(3)
    n = 4000

    def unit_orth(e, *others):
        v = rng.standard_normal(n)
        for o in (e,) + others:
            v -= (v @ o) / (o @ o) * o
        return v * math.sqrt(n / (v @ v))

    e = rng.standard_normal((n, 3))
    e *= np.sqrt(n / np.sum(e ** 2, axis=0))
    m = unit_orth(e[:, 0]) * math.sqrt(5000 / n)
    rho = 0.039
    u = rho * e[:, 1] + math.sqrt(1 - rho ** 2) * unit_orth(e[:, 1])
    m2 = unit_orth(e[:, 2]) * math.sqrt(120 / n)
    before = np.column_stack([e[:, 0] + m, 1.03 * e[:, 1], 0.98 * e[:, 2] + m2])
    after = np.column_stack([e[:, 0] + 0.3 * m, 1.03 * e[:, 1] - 0.05 * u, 0.98 * e[:, 2]])
    g1 = float(np.sum(before[:, 1] ** 2) - np.sum(after[:, 1] ** 2))
    assert 0 < g1 < 2 * 2 * math.sqrt(float(np.sum((before[:, 1] - after[:, 1]) ** 2)))  # not demonstrable
    data = types.SimpleNamespace(free=[types.SimpleNamespace(run_id="a"), types.SimpleNamespace(run_id="b")],
                                 step=[], floor_error={})
    split = lambda x: {"a": x[: n // 2], "b": x[n // 2:]}  # noqa: E731
    assert gap_closed(data, split(before), split(after)) == pytest.approx(4670 / 5120, abs=1e-3)
    assert gap_closed(data, split(before[:, 1:2]), split(after[:, 1:2])) == 0.0
    assert gap_closed(data, split(before[:, :1]), split(after[:, :1])) == pytest.approx(0.91, abs=1e-3)
    close = (e[:, 0] + 0.1 * m)[:, None]
    assert gap_closed(data, split(before[:, :1]), split(close)) == 1.0


def test_gap_closed_leaves_what_the_floor_error_allows():
    """What a candidate leaves above the floor counts as gap only beyond the floor's own
    error. Channel 0 of the test above (4000 white samples, base ``e + m``, sum m^2 =
    5000), the candidate ``e + sqrt(0.12) m`` leaving 600. Without a floor error the sd of
    the chi-square is sqrt(2 N) = 89.4 and 600 > 3.09 x 89.4: closed 4400 / 5000 = 0.88.
    With the floor of runs a and b one pooled estimate, 5 % uncertain in variance, it moves
    their chi-square by 0.05 x 4000 = 200 together: sd sqrt(8000 + 200^2) = 219, and 600 <
    3.09 x 219 = 677: closed 1. Taken as two independent floors (100 each) the sd would be
    sqrt(8000 + 2 x 100^2) = 167 and 600 > 518 (0.88): the pooling must be known."""
    import types

    from ftbsysid.gap.data import FloorError, chi2_noise_sd
    from ftbsysid.gap.scoring import gap_closed

    rng = np.random.default_rng(4)
    n = 4000
    e = rng.standard_normal(n)
    e *= math.sqrt(n / (e @ e))
    v = rng.standard_normal(n)
    v -= (v @ e) / (e @ e) * e
    m = v * math.sqrt(5000 / (v @ v))
    before, after = (e + m)[:, None], (e + math.sqrt(0.12) * m)[:, None]
    split = lambda x: {"a": x[: n // 2], "b": x[n // 2:]}  # noqa: E731
    runs = [types.SimpleNamespace(run_id="a"), types.SimpleNamespace(run_id="b")]
    bare = types.SimpleNamespace(free=runs, step=[], floor_error={})
    assert gap_closed(bare, split(before), split(after)) == pytest.approx(0.88, abs=1e-3)

    def errs(pools):
        return {r: FloorError(np.array([0.05]), np.array([1.0]), (p,)) for r, p in zip("ab", pools)}

    pooled = types.SimpleNamespace(free=runs, step=[], floor_error=errs(["f:0:0", "f:0:0"]))
    assert chi2_noise_sd(pooled.floor_error, ["a", "b"], [2000, 2000], 0) == pytest.approx(math.sqrt(48000))
    assert gap_closed(pooled, split(before), split(after)) == 1.0
    apart = types.SimpleNamespace(free=runs, step=[], floor_error=errs(["f:0:0", "f:1:0"]))
    assert gap_closed(apart, split(before), split(after)) == pytest.approx(0.88, abs=1e-3)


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
