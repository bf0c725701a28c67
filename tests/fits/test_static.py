"""Static database: truth-based checks on synthetic campaigns (fixed seeds)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ftbsysid.fits.gp import fit_gp, modes_from_cov
from ftbsysid.fits.result import Provenance

DEG = math.pi / 180.0

#: truth away from the paper's values
AERO = {"D_gamma": 0.11, "C_phi": -0.04, "phi_E": 0.02, "gamma_E": -0.01, "relay_n": 0.018,
        "slope_n": 0.8}
#: a reduced test day: sweeps at a few blowing levels, a gamma sweep, C_mu sweeps, a grid
PLAN = {
    "phi_sweep_deg": [-30, -20, -10, -5, 0, 5, 10, 20, 30],
    "gamma_sweep_deg": [-20, -10, -5, 0, 5, 10, 20],
    "grid_phi_deg": [-20, 20],
    "grid_gamma_deg": [-15, 15],
    "phi_sweep_cmu": [0.0, 0.01, -0.01, 0.02, -0.02],
    "gamma_sweep_cmu": [0.0],
    "cmu_sweep": [-0.04, -0.02, -0.01, -0.005, 0.0, 0.005, 0.01, 0.02, 0.04],
    "cmu_sweep_phi_deg": [-5.0, 0.0, 5.0],
    "grid_cmu": [0.0],
    "step_cmu": [],
    "step_repeats": 0,
    "n_free": 2,
    "hold_s": 0.8,
    "move_s": 0.4,
}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    import ftbsysid
    from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
    from ftbsysid.fits.static import build_static_database

    out = tmp_path_factory.mktemp("static_campaign")
    make_campaign(out, seed=5, spec=CampaignSpec().updated({"aero": AERO, "plan": PLAN}),
                  truth_series=False)
    camp = ftbsysid.load_campaign(out)
    return camp, load_truth(out), build_static_database(camp)


# ----------------------------------------------------------------------------- the GP


def test_gp_calibrated_and_consistent():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (40, 2))

    def f(X):
        return np.sin(2 * X[:, 0]) + 0.5 * X[:, 1] + 0.3 * X[:, 0] * X[:, 1]

    se = np.full(40, 0.01)
    y = f(X) + rng.normal(0, 0.01, 40)
    gp = fit_gp(X, y, se**2)
    Xs = rng.uniform(-1, 1, (400, 2))
    mu, var = gp.predict(Xs)
    z = (mu - f(Xs)) / np.sqrt(var)
    assert np.mean(np.abs(z) < 2) > 0.9
    mu5, cov = gp.predict(Xs[:5], full_cov=True)
    np.testing.assert_allclose(np.diag(cov), var[:5], rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(gp.weights(Xs[:5]) @ y, mu5, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(gp.joint_cov(Xs[:5], Xs[:5]), cov, rtol=1e-8, atol=1e-14)
    # the explicit linear mean is reproduced exactly by the weights
    np.testing.assert_allclose(gp.weights(Xs[:5]) @ (2 + 3 * X[:, 0] - X[:, 1]),
                               2 + 3 * Xs[:5, 0] - Xs[:5, 1], atol=1e-8)
    V, lam = modes_from_cov(cov, 1.0, 5)
    np.testing.assert_allclose(V @ V.T, cov, atol=1e-10 * np.max(cov) + 1e-16)


# ----------------------------------------------------------------------------- tables


@pytest.mark.slow
def test_tables_match_truth_within_sigma(built):
    _, truth, db = built
    t = db.tables
    k0 = int(np.flatnonzero(t.cmu == 0.0)[0])
    P, G = np.meshgrid(t.phi, t.gamma, indexing="ij")
    inside = db.covers(P, G, 0.0)
    assert inside.sum() > 50
    for q, ch in enumerate(("M_phi", "M_gamma")):
        true = truth.spec.aero.gamma_moment(P, G, 0.0)[q]
        z = (getattr(t, ch)[:, :, k0] - true) / db.node_std[ch][:, :, k0]
        assert np.mean(np.abs(z[inside]) < 3) > 0.9, ch
        assert np.mean(np.abs(z[inside]) < 2) > 0.75, ch      # ~95 % expected (correlated)
        assert np.mean(np.abs(z) < 2) > 0.75, ch
    # the table is what the simulator reads: M_AS at cmu = 0
    m1, _ = t.M_AS(truth.spec.aero.phi_E, truth.spec.aero.gamma_E)
    assert abs(float(m1)) < 5 * float(np.max(db.node_std["M_phi"][:, :, k0]))


@pytest.mark.slow
def test_modes_reproduce_node_variance(built):
    _, _, db = built
    k0 = int(np.flatnonzero(db.tables.cmu == 0.0)[0])
    mv = db.mode_variance()
    P, G = np.meshgrid(db.tables.phi, db.tables.gamma, indexing="ij")
    inside = db.covers(P, G, 0.0)
    for ch in ("M_phi", "M_gamma"):
        v = db.node_std[ch] ** 2
        r = mv[ch][:, :, k0] / v[:, :, k0]
        assert np.all(r <= 1.0 + 1e-6)                 # modes never add variance
        assert 0.8 < mv[ch][:, :, k0].sum() / v[:, :, k0].sum()   # truncated at 20 modes
        assert np.median(r[inside]) > 0.7
        assert 0.8 < mv[ch].sum() / v.sum() <= 1.0 + 1e-6
    n0 = sum(1 for m in db.modes if m.level == 0.0)
    assert n0 <= 40
    # perturbed / sampled tables: Monte Carlo variance matches
    rng = np.random.default_rng(3)
    S = np.array([s.M_gamma[:, :, k0] for s in db.sample_tables(400, rng)])
    ratio = S.var(0).sum() / mv["M_gamma"][:, :, k0].sum()
    assert 0.8 < ratio < 1.2
    z = np.zeros(db.n_modes)
    np.testing.assert_array_equal(db.perturbed(z).M_phi, db.tables.M_phi)


@pytest.mark.slow
def test_equilibrium_and_derivatives(built):
    _, truth, db = built
    eq = db.equilibrium
    te = truth.derived["equilibrium"]
    assert abs(eq["phi"] - te["phi"]) < 3 * eq["sigma_phi"]
    assert abs(eq["gamma"] - te["gamma"]) < 3 * eq["sigma_gamma"]
    lin = truth.derived["linear"]
    for src in ("regression", "gp"):
        for n in ("C_phi", "C_gamma", "D_phi", "D_gamma"):
            d = db.derivatives[src][n]
            assert abs(d["value"] - lin[n]) < 3 * d["sigma"] + 1e-4, (src, n, d, lin[n])


@pytest.mark.slow
def test_blowing_gains(built):
    _, truth, db = built
    lin = truth.derived["linear"]
    for name in ("C_B", "D_B"):
        assert abs(db.blowing[name] - lin[name]) < 3 * db.blowing[f"{name}_sigma"], (name, db.blowing)
    for ch, name in (("M_phi", "C_B"), ("M_gamma", "D_B")):
        b = db.blowing[ch]
        assert abs(b["N_table"] - lin[name]) < 3 * b["N_table_sigma"] + 0.02 * abs(lin[name])


@pytest.mark.slow
def test_coverage(built):
    camp, _, db = built
    assert bool(db.covers(0.0, 0.0, 0.0))
    assert not bool(db.covers(-25 * DEG, 18 * DEG, 0.0))   # between grid corner and sweeps
    assert not bool(db.covers(60 * DEG, 0.0, 0.0))
    # a phi sweep at gamma = 0 covers a band about gamma = 0 only
    assert bool(db.covers(10 * DEG, 0.0, 0.01))
    assert not bool(db.covers(10 * DEG, 8 * DEG, 0.01))
    rep = db.coverage_report(camp.free)
    assert len(rep) == len(camp.free)
    for r in rep:
        assert 0.0 <= r["fraction_outside"] <= 1.0
        assert r["max_excursion_deg"] >= 0.0


@pytest.mark.slow
def test_result_and_round_trip(built, tmp_path):
    from ftbsysid.fits.static import load_static_database

    camp, _, db = built
    res = db.to_result(Provenance(command="test"), runs=camp.free)
    doc = json.loads(res.to_json())
    assert doc["kind"] == "static"
    assert set(doc["parameters"]) >= {"C_phi", "C_gamma", "D_phi", "D_gamma", "C_B", "D_B",
                                      "C_mu0", "phi_E", "gamma_E"}
    assert doc["parameters"]["C_mu0"]["fixed"] is True
    assert set(doc["fit"]["rms"]) == {"M_phi", "M_gamma"}
    assert "report" not in doc and "static database" in db.report()
    # the one result surface: the document without options is ``result``
    assert db.result is db.result and db.to_dict() == db.result.to_dict()
    assert db.result.parameters.keys() == res.parameters.keys()
    assert db.stderr["phi_E"] == db.equilibrium["sigma_phi"]
    assert db.value("D_B") == db.blowing["D_B"] and db.warnings == db.result.fit.warnings
    p = db.save_hdf5(tmp_path / "static.h5")
    db2 = load_static_database(p)
    np.testing.assert_array_equal(db2.tables.M_gamma, db.tables.M_gamma)
    np.testing.assert_array_equal(db2.node_std["M_phi"], db.node_std["M_phi"])
    assert db2.n_modes == db.n_modes
    z = np.random.default_rng(1).standard_normal(db.n_modes)
    np.testing.assert_allclose(db2.perturbed(z).M_phi, db.perturbed(z).M_phi)
    assert db2.equilibrium["phi"] == db.equilibrium["phi"]
    assert db2.blowing["D_B"] == db.blowing["D_B"]
    assert len(db2.holds) == len(db.holds)
    assert bool(db2.covers(0.0, 0.0)) and not bool(db2.covers(60 * DEG, 0.0))
    assert db2.result.to_json() == db2.to_json()


def test_sparse_grid_gives_larger_sigma_off_axis(tmp_path):
    import ftbsysid
    from ftbsysid.datasets import CampaignSpec, make_campaign
    from ftbsysid.fits.static import build_static_database

    plan = {"phi_sweep_deg": [-30, -20, -10, 0, 10, 20, 30], "gamma_sweep_deg": [-20, -10, 0, 10, 20],
            "grid_phi_deg": [-25, 25], "grid_gamma_deg": [-18, 18], "phi_sweep_cmu": [0.0],
            "gamma_sweep_cmu": [0.0], "cmu_sweep": [], "cmu_sweep_phi_deg": [], "grid_cmu": [0.0],
            "step_cmu": [], "step_repeats": 0, "n_free": 0, "hold_s": 0.6, "move_s": 0.3}
    make_campaign(tmp_path, seed=2, spec=CampaignSpec().updated({"aero": AERO, "plan": plan}),
                  truth_series=False)
    db = build_static_database(ftbsysid.load_campaign(tmp_path))
    t = db.tables
    ip = lambda a: int(np.argmin(np.abs(t.phi - a * DEG)))  # noqa: E731
    ig = lambda a: int(np.argmin(np.abs(t.gamma - a * DEG)))  # noqa: E731
    for ch in ("M_phi", "M_gamma"):
        s = db.node_std[ch][:, :, 0]
        on = max(s[ip(15), ig(0)], s[ip(0), ig(10)])
        off = s[ip(12.5), ig(10)]
        assert off > 1.5 * on, (ch, on, off)
    assert not bool(db.covers(0.0, 25 * DEG))


@pytest.mark.slow
def test_region_modes_complete_where_the_runs_go(built, tmp_path):
    """Modes restricted to a region (what the free fit refines): inside it they carry the
    no-blowing posterior variance of the nodes (the node std is the GP's own, so the sum
    of squares of the modes must approach it: >= 90 % at the median node with 30 modes
    per channel), outside it they are exactly zero, and they survive a save/load."""
    from ftbsysid.fits.static import load_static_database

    _, _, db = built
    phi = np.radians([-5.0, 5.0])
    gam = np.radians([-10.0, 10.0])
    modes = db.region_modes(phi, gam)
    k0 = int(np.flatnonzero(db.tables.cmu == 0.0)[0])
    tb = db.tables
    inside = ((tb.phi[:, None] >= -5 * DEG - 1e-9) & (tb.phi[:, None] <= 5 * DEG + 1e-9)
              & (tb.gamma[None, :] >= -10 * DEG - 1e-9) & (tb.gamma[None, :] <= 10 * DEG + 1e-9))
    far = (np.abs(tb.phi[:, None]) > 20 * DEG) | (np.abs(tb.gamma[None, :]) > 25 * DEG)
    for ch in ("M_phi", "M_gamma"):
        ms = [m for m in modes if m.channel == ch]
        assert 0 < len(ms) <= 30
        var = sum(m.delta[:, :, k0] ** 2 for m in ms)
        ratio = var[inside] / db.node_std[ch][:, :, k0][inside] ** 2
        assert np.median(ratio) > 0.9 and np.all(ratio < 1.0 + 1e-6)
        assert all(np.all(m.delta[:, :, k0][far] == 0.0) for m in ms)
        assert all(np.all(np.delete(m.delta, k0, axis=2) == 0.0) for m in ms)
    db2 = load_static_database(db.save_hdf5(tmp_path / "s.h5"))
    for a, b in zip(modes, db2.region_modes(phi, gam)):
        np.testing.assert_allclose(a.delta, b.delta, atol=1e-12 * max(1e-300, np.abs(a.delta).max()))


@pytest.mark.slow
def test_hold_standard_errors_include_the_tare(built):
    """Each static hold mean minus the true static moment, over its standard error.

    The weight tare subtracted from a static hold is interpolated between wind_off hold
    means, whose noise is about as large as the static hold's own, so it belongs in the
    SE: then z has a spread near 1 (the band 0.75 to 1.3 on the ~100 holds here), which
    SEs without the tare's part fail."""
    from ftbsysid.fits.static import collect_holds

    camp, truth, _ = built
    df, _ = collect_holds(camp.runs)
    tt = truth.tables()
    true = np.array(tt.evaluate(df["phi"].to_numpy(), df["gamma"].to_numpy(), df["cmu"].to_numpy()))
    for i, c in enumerate(("M_phi", "M_gamma")):
        z = (df[c].to_numpy() - true[i]) / df[f"{c}_se"].to_numpy()
        assert 0.75 < np.std(z) < 1.3, c
