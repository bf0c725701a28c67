"""The stress family meets its definition on drawn truths (ftbsysid.datasets.stress).

Reference figures are the definition's own (issue text and module docstring): on every
drawn truth the local slope of M_phi and M_gamma at 30 deg from the equilibrium is at most
half of that at 15 deg, along phi (gamma = gamma_E) and along gamma (phi = phi_E), on both
sides; the two sides differ in shape; the phi-gamma coupling is not a product of
functions of one angle; the blowing increments change with attitude by 25-35 % at most
over the envelope; and no rule that combines the two sweeps' increments reproduces them
off the axes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftbsysid.datasets.stress import (ENVELOPE_DEG, StressAeroTruth, blowing_spread,
                                      draw_stress_truth, saturate)

D = math.pi / 180.0
SEEDS = range(40)


def _truths():
    return [draw_stress_truth(np.random.default_rng(s)) for s in SEEDS]


def _slope(f, x, h=1e-5):
    return (f(x + h) - f(x - h)) / (2 * h)


def test_saturate_is_smooth_at_zero_and_saturates():
    x = np.array([-1e-6, 0.0, 1e-6])
    y = saturate(x, 0.3, 0.2)
    assert y[1] == 0.0 and np.allclose(np.diff(y) / 1e-6, 1.0, rtol=1e-6)
    assert abs(saturate(np.array(10.0), 0.3, 0.2)) == pytest.approx(0.3, rel=1e-6)
    assert saturate(np.array(-10.0), 0.3, 0.2) == pytest.approx(-0.2, rel=1e-6)


@pytest.mark.parametrize("channel", [0, 1], ids=["M_phi", "M_gamma"])
@pytest.mark.parametrize("axis", ["phi", "gamma"])
def test_the_local_slope_falls_by_half_between_15_and_30_deg(channel, axis):
    for t in _truths():
        def f(x):
            if axis == "phi":
                return t.gamma_moment(t.phi_E + x, t.gamma_E, 0.0)[channel]
            return t.gamma_moment(t.phi_E, t.gamma_E + x, 0.0)[channel]
        for sign in (1.0, -1.0):
            s15, s30 = abs(_slope(f, sign * 15 * D)), abs(_slope(f, sign * 30 * D))
            assert s30 <= 0.5 * s15, (axis, sign, s30 / s15)


def test_positive_and_negative_angles_differ_in_shape():
    for t in _truths():
        for axis in ("phi", "gamma"):
            x = 25 * D
            if axis == "phi":
                mp, mn = (t.gamma_moment(t.phi_E + s * x, t.gamma_E, 0.0)[0] for s in (1, -1))
            else:
                mp, mn = (t.gamma_moment(t.phi_E, t.gamma_E + s * x, 0.0)[1] for s in (1, -1))
            # an odd function would give mp = -mn
            assert abs(mp + mn) > 0.05 * abs(mp), (axis, mp, mn)


def test_the_coupling_is_not_separable():
    """A separable f(phi) + g(gamma) has a zero mixed difference; a product f(phi) g(gamma)
    has mixed differences in a fixed ratio to the sweeps; the truth has neither."""
    for t in _truths():
        def m(p, g):
            return t.gamma_moment(t.phi_E + p * D, t.gamma_E + g * D, 0.0)[0]
        mixed = m(25, 20) - m(25, 0) - m(0, 20) + m(0, 0)
        assert abs(mixed) > 1e-4 * abs(t.C_phi), mixed
        # product rule from the sweeps: m(p, g) m(0, 0) = m(p, 0) m(0, g) fails (m(0,0) = 0)
        prod = m(25, 0) * m(0, 20)
        assert abs(prod - m(25, 20) * m(0, 0)) > 0.0


def test_blowing_increments_vary_by_25_to_35_percent_over_the_envelope():
    for t in _truths():
        spread = blowing_spread(t, ENVELOPE_DEG)
        assert 0.25 - 1e-9 <= spread <= 0.35 + 1e-9


def test_no_combination_of_the_sweeps_recovers_the_increments_off_the_axes():
    """The increment at (phi, gamma) against the additive and the multiplicative rule from
    the increment along the phi sweep (gamma = gamma_E) and the gamma sweep (phi = phi_E)."""
    worst_add, worst_mul = [], []
    for t in _truths():
        cmu = 0.01

        def inc(p, g):
            return (t.gamma_moment(t.phi_E + p * D, t.gamma_E + g * D, cmu)[1]
                    - t.gamma_moment(t.phi_E + p * D, t.gamma_E + g * D, 0.0)[1])
        p, g = 15.0, 20.0
        d0, dp, dg, dpg = inc(0, 0), inc(p, 0), inc(0, g), inc(p, g)
        worst_add.append(abs(dpg - (dp + dg - d0)) / abs(d0))
        worst_mul.append(abs(dpg - dp * dg / d0) / abs(d0))
    # a few per cent of the increment at the equilibrium, in every truth
    assert min(worst_add) > 0.02 and min(worst_mul) > 0.02


def test_the_truth_round_trips_and_names_its_family():
    t = draw_stress_truth(np.random.default_rng(3))
    d = t.to_dict()
    assert d["family"] == "stress"
    assert StressAeroTruth.from_dict(d) == t


def test_the_equilibrium_is_the_truths_zero_and_the_seed_decides_the_shapes():
    a, b = draw_stress_truth(np.random.default_rng(5)), draw_stress_truth(np.random.default_rng(5))
    c = draw_stress_truth(np.random.default_rng(6))
    assert a == b and a != c
    m_phi, m_gamma = a.gamma_moment(a.phi_E, a.gamma_E, 0.0)
    assert abs(m_phi) < 1e-12 and abs(m_gamma) < 1e-12


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="sat_phi_pos"):
        StressAeroTruth(sat_phi_pos=0.0)


def test_a_parameter_file_selects_the_family_and_the_preset_and_the_truth_file_reproduces_it():
    from ftbsysid.datasets import CampaignSpec

    s = CampaignSpec().updated({"aero": {"family": "stress", "C_phi": -0.02},
                                "plan": {"preset": "tunnel-day", "n_free": 5}})
    assert isinstance(s.aero, StressAeroTruth) and s.aero_keep == ("C_phi",)
    assert s.plan.n_free == 5 and s.plan.free_cmu[-1] == 0.01 and 0.01 in s.plan.gamma_sweep_cmu
    r3, r4 = s.resolved(3), s.resolved(4)
    assert r3.aero.C_phi == -0.02 and r3.aero != r4.aero and r3.aero_keep is None
    # the drawn truth as truth.json records it reads back to the same truth
    assert CampaignSpec.from_dict(r3.to_dict()) == r3
    # and the spec before the draw reads back to the same draw
    assert CampaignSpec.from_dict(s.to_dict()).resolved(3) == r3
    assert s.chosen(family="default").aero == CampaignSpec().aero


@pytest.mark.parametrize("overrides,match", [
    ({"aero": {"family": "foo"}}, "aero.family: unknown family 'foo'"),
    ({"plan": {"preset": "foo"}}, "plan.preset: unknown preset 'foo'"),
    ({"aero": {"family": "stress", "draw": "yes"}}, "aero.draw: expected true or false"),
    ({"aero": {"family": "stress", "sat_phi_pos": -1.0}}, "sat_phi_pos"),
])
def test_bad_family_or_preset_names_the_field(overrides, match):
    from ftbsysid.datasets import BadSpec, CampaignSpec

    with pytest.raises(BadSpec, match=match):
        CampaignSpec().updated(overrides)


@pytest.mark.slow
def test_a_stress_tunnel_day_campaign_carries_blowing_off_the_axes(tmp_path):
    """The tunnel-day plan's free runs diverge to the gamma stop through |gamma| 20-28 deg,
    beyond the off-axis grid, and its one blown free run passes off-axis attitudes."""
    from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign

    spec = CampaignSpec().chosen(family="stress", plan_preset="tunnel-day")
    info = make_campaign(tmp_path / "c", seed=2, spec=spec)
    truth = load_truth(tmp_path / "c")
    assert isinstance(truth.spec.aero, StressAeroTruth)
    assert truth.spec.aero == spec.resolved(2).aero
    free = [r for r, k in info.kinds.items() if k == "free"]
    assert len(free) == 6
    beyond, blown_phi = [], []
    for i, rid in enumerate(free):
        s = truth.series(rid)
        g = np.degrees(np.abs(s["gamma"]))
        beyond.append(np.mean(g > 20.0))
        if i == len(free) - 1:  # free_cmu cycles to 0.01 on the last run
            assert np.max(np.abs(s["cmu_command"])) == pytest.approx(0.01)
            blown_phi.append(np.degrees(np.max(np.abs(s["phi"]))))
    assert min(beyond) > 0.05
    assert blown_phi[0] > 10.0
