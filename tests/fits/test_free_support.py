"""The warning on free runs that leave the static holds' support."""

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from ftbsysid.fits.free.support import SUPPORT_DEG, hold_distance, suggested_holds, support_warnings

DEG = np.pi / 180.0


def _static(points_deg, cmu):
    P = np.radians(np.asarray(points_deg, float))
    levels = sorted(set(cmu))
    lv = [levels.index(c) for c in cmu]
    holds = pd.DataFrame({"phi": P[:, 0], "gamma": P[:, 1], "level": lv})
    return SimpleNamespace(holds=holds, levels=tuple({"cmu": c} for c in levels))


def _run(phi_deg, gamma_deg, cmu):
    phi, gamma = np.radians(phi_deg), np.radians(gamma_deg)
    return SimpleNamespace(eq={"phi": phi, "gamma": gamma}, y=np.column_stack([phi, gamma]), cmu=np.full(phi.size, cmu),
                           t=np.arange(phi.size))


def _axes_and_grid(step):
    axes = [(p, 0.0) for p in range(-30, 31, 5)] + [(0.0, g) for g in range(-25, 26, 5)]
    grid = [(p, g) for p in range(-30, 31, step) for g in range(-30, 31, step)] if step else []
    return axes + grid


def test_distance_is_to_the_holds_of_the_samples_own_level():
    st = _static([(0.0, 0.0), (10.0, 0.0), (0.0, 20.0)], [0.0, 0.0, 0.01])
    d = hold_distance(st, np.radians([0.0, 10.0, 3.0]), np.radians([0.0, 4.0, 16.0]), np.array([0.0, 0.0, 0.01]))
    assert np.allclose(d, [0.0, 4.0, 5.0])


def test_warns_on_a_blown_run_far_from_the_blown_sweeps_and_names_holds():
    pts = _axes_and_grid(0)
    st = _static(pts + pts, [0.0] * len(pts) + [0.01] * len(pts))
    g = np.linspace(0.0, 28.0, 400)
    runs = [_run(0.5 * g, g, 0.01)]   # reaches (14, 28) deg: 14 deg off the gamma sweep
    w = support_warnings(st, runs, ["D_gd"], np.array([1.0]), np.array([0.8]))
    assert len(w) == 1
    assert "C_mu = 0.01" in w[0] and "D_gd 80 %" in w[0] and "(+15, +25) deg at C_mu 0.01" in w[0]


def test_silent_where_a_dense_grid_covers_the_runs():
    pts = _axes_and_grid(5)
    st = _static(pts + pts, [0.0] * len(pts) + [0.01] * len(pts))
    g = np.linspace(0.0, 28.0, 400)
    runs = [_run(0.5 * g, g, 0.01), _run(-g, -g, 0.0)]
    assert np.max(hold_distance(st, *(np.radians(a) for a in (0.5 * g, g)), np.full(g.size, 0.01))) < SUPPORT_DEG
    assert support_warnings(st, runs, ["D_gd"], np.array([1.0]), np.array([0.8])) == []


def test_suggested_holds_are_the_most_visited_raster_points():
    s = suggested_holds(np.radians([21.0, 19.0, 20.5, 5.0]), np.radians([24.0, 26.0, 25.0, 5.0]), np.zeros(4))
    assert s.startswith("(phi, gamma) = (+20, +25) deg at C_mu 0")


@pytest.mark.slow
def test_stress_day_with_a_blown_free_run_is_covered_and_warned(tmp_path):
    """Seed 103 of the stress tunnel-day campaigns: with the database's global modes the
    fit put C_pd 11 and tau_phi 13 sigma off; with the region modes at both levels all
    eight are covered, the table carries part of every sigma, and the free runs' far
    excursions are named."""
    import warnings

    import ftbsysid
    from ftbsysid.datasets import CampaignSpec, make_campaign
    from ftbsysid.datasets.presets import OFF_PAPER_MODEL
    from ftbsysid.fits.free import FreeFit
    from ftbsysid.fits.static import build_static_database
    from ftbsysid.fits.step import StepFit
    from ftbsysid.model.params import FREE_FIT_NAMES

    spec = CampaignSpec().updated({"model": OFF_PAPER_MODEL}).chosen(family="stress", plan_preset="tunnel-day")
    make_campaign(tmp_path / "c", seed=103, spec=spec, truth_series=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(tmp_path / "c")
        db = build_static_database(camp)
        lags = StepFit().fit(camp.step)
        res = FreeFit(divergence=False).fit(camp, db, blowing=lags)
    assert any(np.all(r.free_segment()["cmu"].to_numpy(float) > 0.005) for r in camp.free)
    P = res.result.parameters
    for n in FREE_FIT_NAMES:
        z = (P[n].value - OFF_PAPER_MODEL[n]) / P[n].stderr
        assert abs(z) < 3.0, (n, z)
        assert 0.05 * P[n].stderr < P[n].stderr_table <= P[n].stderr, n
    assert any(w.startswith("free runs spend") and "C_mu = 0, 0.01" in w for w in res.result.fit.warnings)
