"""The GP regression's kernels: the "cross" kernel on holds along two crossing sweeps."""

import numpy as np

from ftbsysid.fits.gp import Hyper, cross_factor, fit_gp
from ftbsysid.fits.static.surfaces import cross_shape

DEG = np.pi / 180.0


def _truth(p, g, cross):
    """An increment that is additive on the axes and changes off both by ``cross``."""
    add = 0.02 * (1.0 + 0.15 * np.tanh(p / (20 * DEG)) + 0.1 * np.tanh(g / (15 * DEG)))
    return add + 0.02 * cross * np.tanh(p / (20 * DEG)) * np.tanh(g / (15 * DEG))


def _sweeps(rng, noise):
    ps = np.radians(np.arange(-30, 31, 5.0))
    gs = np.radians(np.arange(-25, 26, 5.0))
    X = np.vstack([np.column_stack([ps, np.zeros_like(ps)]), np.column_stack([np.zeros_like(gs), gs])])
    y = _truth(X[:, 0], X[:, 1], 0.15) + noise * rng.standard_normal(len(X))
    return X, y


def test_cross_factor_vanishes_on_both_lines():
    X = np.radians([[0.0, 10.0], [10.0, 0.0], [10.0, 10.0]])
    t = cross_factor(X, (0.0, 0.0), (15 * DEG, 15 * DEG))
    assert abs(t[0]) < 1e-15 and abs(t[1]) < 1e-15 and t[2] > 0.3


def test_cross_kernel_covers_an_interaction_no_sweep_sees():
    rng = np.random.default_rng(3)
    noise = 2e-5
    X, y = _sweeps(rng, noise)
    shape = cross_shape(X, y)
    assert shape is not None and shape.kind == "cross"
    gp = fit_gp(X, y, np.full(len(y), noise**2), shape=shape)
    plain = fit_gp(X, y, np.full(len(y), noise**2))
    P, G = np.meshgrid(np.radians(np.arange(-20, 21, 5.0)), np.radians(np.arange(-25, 26, 5.0)), indexing="ij")
    Q = np.column_stack([P.ravel(), G.ravel()])
    off = (np.abs(Q[:, 0]) > 7 * DEG) & (np.abs(Q[:, 1]) > 7 * DEG)
    truth = _truth(Q[:, 0], Q[:, 1], 0.15)
    mu, var = gp.predict(Q)
    z = (mu - truth) / np.sqrt(var)
    mu_p, var_p = plain.predict(Q)
    z_p = (mu_p - truth) / np.sqrt(var_p)
    # the cross kernel covers the off-axis change; the plain one claims far too much there
    assert np.max(np.abs(z[off])) < 2.0
    assert np.max(np.abs(z_p[off])) > 3.5
    # on the sweeps the cross kernel is as sharp as the data: sigma within a few noise sd
    on = (np.abs(Q[:, 0]) < 1e-9) | (np.abs(Q[:, 1]) < 1e-9)
    assert np.max(np.sqrt(var[on])) < 5 * noise
    # and its sigma grows away from the sweeps
    far = np.argmin(np.abs(Q[:, 0] - 20 * DEG) + np.abs(Q[:, 1] - 25 * DEG))
    near = np.argmin(np.abs(Q[:, 0] - 5 * DEG) + np.abs(Q[:, 1] - 5 * DEG))
    assert np.sqrt(var[far]) > 3 * np.sqrt(var[near])


def test_grid_holds_keep_the_plain_kernel():
    P, G = np.meshgrid(np.radians([-20.0, 0.0, 20.0]), np.radians([-10.0, 0.0, 10.0]), indexing="ij")
    X = np.column_stack([P.ravel(), G.ravel()])
    assert cross_shape(X, np.ones(len(X))) is None


def test_hyper_document_names_the_kind():
    h = Hyper((0.3, 0.2), 1e-4, 1e-9, "cross", 2e-5, (0.0, 0.0), (0.26, 0.26))
    d = h.to_dict()
    assert d["kind"] == "cross" and d["cross_var"] == 2e-5
    assert "kind" not in Hyper((0.3,), 1e-4, 1e-9).to_dict()
