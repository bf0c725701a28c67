"""Region modes at every blowing level the free runs use, on a stress tunnel-day campaign."""

import warnings

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
from ftbsysid.datasets.presets import OFF_PAPER_MODEL
from ftbsysid.fits.free.data import prepare_free_runs
from ftbsysid.fits.free.tables import select_modes
from ftbsysid.fits.static import build_static_database, load_static_database

DEG = np.pi / 180.0


@pytest.fixture(scope="module")
def day(tmp_path_factory):
    out = tmp_path_factory.mktemp("stress_day") / "campaign"
    spec = CampaignSpec().updated({"model": OFF_PAPER_MODEL}).chosen(family="stress", plan_preset="tunnel-day")
    make_campaign(out, seed=103, spec=spec, truth_series=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(out)
        db = build_static_database(camp)
    return camp, db, load_truth(out)


@pytest.mark.slow
def test_blown_run_gets_joint_modes_that_reproduce_both_slices(day):
    camp, db, _ = day
    data = prepare_free_runs(list(camp.free), ("phi", "gamma"))
    assert any(np.any(d.cmu > 0.005) for d in data)
    modes, n_lead = select_modes(db, data, True)
    assert n_lead is not None and len(modes) > 100
    tb = db.tables
    k0 = int(np.flatnonzero(tb.cmu == 0.0)[0])
    kb = int(np.argmin(np.abs(tb.cmu - 0.01)))
    for c in ("M_phi", "M_gamma"):
        V = sum(getattr(m, c) ** 2 for m in modes)
        for k in (k0, kb):
            inside = V[:, :, k] > 0
            assert inside.sum() > 50
            ratio = np.sqrt(V[:, :, k][inside]) / db.node_std[c][:, :, k][inside]
            # the modes stand for the posterior there, not a truncated part of it
            assert np.min(ratio) > 0.98 and np.max(ratio) < 1.02
    # one set of modes moves both slices (their errors are correlated through M0)
    both = [m for m in modes if np.any(m.delta[:, :, k0]) and np.any(m.delta[:, :, kb])]
    assert len(both) > 0.5 * len(modes)


@pytest.mark.slow
def test_blown_level_sigma_covers_the_truth_off_its_sweeps(day):
    _, db, truth = day
    tb = db.tables
    kb = int(np.argmin(np.abs(tb.cmu - 0.01)))
    k0 = int(np.flatnonzero(tb.cmu == 0.0)[0])
    assert db.hyperparameters[f"{tb.cmu[kb]:.6g}"]["M_gamma"]["kind"] == "cross"
    P, G = np.meshgrid(tb.phi, tb.gamma, indexing="ij")
    off = (np.abs(P) > 7 * DEG) & (np.abs(P) <= 20 * DEG) & (np.abs(G) > 7 * DEG) & (np.abs(G) <= 28 * DEG)
    srf = db.surfaces[kb]
    Q = np.column_stack([P[off], G[off]])
    for c, i in (("M_phi", 0), ("M_gamma", 1)):
        tab = tb.M_phi if c == "M_phi" else tb.M_gamma
        inc = (tab[:, :, kb] - tab[:, :, k0])[off]
        true = np.subtract(*(truth.spec.aero.gamma_moment(Q[:, 0], Q[:, 1], cu)[i] for cu in (tb.cmu[kb], 0.0)))
        # the increment's own posterior sd there (the no-blowing part's error cancels)
        sd = np.sqrt(srf.gps[c].predict(Q[:, list(srf.dims)])[1])
        z = (inc - true) / sd
        assert np.sqrt(np.mean(z**2)) < 1.2 and np.max(np.abs(z)) < 3.0, (c, np.sqrt(np.mean(z**2)),
                                                                         np.max(np.abs(z)))


@pytest.mark.slow
def test_surfaces_survive_the_file(day, tmp_path):
    camp, db, _ = day
    db2 = load_static_database(db.save_hdf5(tmp_path / "static.h5"))
    assert set(db2.surfaces) == set(db.surfaces)
    data = prepare_free_runs(list(camp.free), ("phi", "gamma"))
    m1, _ = select_modes(db, data, True)
    m2, _ = select_modes(db2, data, True)
    assert len(m1) == len(m2)
    np.testing.assert_allclose(sum(m.M_gamma**2 for m in m2), sum(m.M_gamma**2 for m in m1), rtol=1e-8, atol=1e-18)
