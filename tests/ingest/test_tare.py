"""The wind_off tare interpolation scheme on synthetic holds."""

from __future__ import annotations

import math

import numpy as np

from ftbsysid.ingest import Tare, rig_tare

RIG = {"model_mass_kg": 0.4, "cg_from_balance_m": np.array([-0.0125, 0.001, 0.002])}
ALPHA = math.radians(45)


def _truth(phi, gamma):
    # Weight tare plus a made-up gamma effect that is additive in phi and gamma.
    t = rig_tare(phi, ALPHA, RIG)
    t[:, 5] += 0.01 * np.sin(gamma)
    return t


def test_phi_sweep_only_uses_rig_increments_beyond():
    phi = np.radians(np.arange(-30, 31, 5.0))
    tare = Tare(phi, np.zeros_like(phi), rig_tare(phi, ALPHA, RIG), ALPHA, RIG, ("w",))
    q = np.radians(np.array([-90.0, -27.0, 0.0, 12.5, 60.0]))
    np.testing.assert_allclose(tare(q, np.zeros_like(q)), rig_tare(q, ALPHA, RIG), atol=5e-3)
    np.testing.assert_allclose(tare(phi, 0 * phi), rig_tare(phi, ALPHA, RIG), atol=1e-12)


def test_cross_and_grid():
    ps = np.radians(np.arange(-30, 31, 5.0))
    gs = np.radians(np.arange(-25, 26, 5.0))
    pg = np.radians(np.array([-30, -15, 15, 30.0]))
    gg = np.radians(np.array([-20, -10, 10, 20.0]))
    P, G = np.meshgrid(pg, gg)
    phi = np.concatenate([ps, 0 * gs, P.ravel()])
    gam = np.concatenate([0 * ps, gs, G.ravel()])
    tare = Tare(phi, gam, _truth(phi, gam), ALPHA, RIG, ("w",))
    rng = np.random.default_rng(0)
    qp = rng.uniform(-0.6, 0.6, 500)  # also outside the hull (corners, beyond the sweeps)
    qg = rng.uniform(-0.5, 0.5, 500)
    err = tare(qp, qg) - _truth(qp, qg)
    assert np.all(np.isfinite(err))
    assert np.max(np.abs(err[:, 3:])) < 3e-3
    assert np.max(np.abs(err[:, :3])) < 0.1  # chord error of a cosine on a 15 deg grid
