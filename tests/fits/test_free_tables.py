"""How the free fit treats the static tables' uncertainty modes (no simulation needed).

The table modes carry the prior N(0, I) on their coefficients; ``informed_rotation``
turns them, by an orthogonal matrix, onto the directions the data inform. An orthogonal
rotation V keeps the prior: sum_j m'_j m'_j^T = M V V^T M^T = M M^T for the node
covariance the modes stand for, so nothing is lost or added; and when only two
combinations of the modes move the outputs, exactly those two are refined.
"""

from __future__ import annotations

import numpy as np

from ftbsysid.fits.free import LIS_THRESHOLD, informed_rotation, lead_and_tail


class _Linear:
    """A stand-in for the fit's problem whose outputs are linear in the mode coefficients."""

    def __init__(self, J: np.ndarray, n_z: int, n_before: int = 3, n_after: int = 2):
        self.J = J  # (N, no, K): d output / d z_k
        self.w = np.ones(J.shape[:2])
        self.n_z = n_z
        self.i_z = n_before
        self.i_s = n_before + n_z
        self.n_after = n_after

    def mode_sensitivities(self, x, k_modes):
        return self.J[:, :, list(k_modes)]


def _modes(rng, K, shape=(6, 5, 1)):
    return [(rng.standard_normal(shape), rng.standard_normal(shape)) for _ in range(K)]


def test_rotation_keeps_the_prior_and_refines_what_the_data_see():
    rng = np.random.default_rng(7)
    K, N = 12, 400
    modes = _modes(rng, K)
    # the outputs see two combinations of the modes only, strongly
    a, b = rng.standard_normal(K), rng.standard_normal(K)
    J = np.zeros((N, 2, K))
    J[:, 0, :] = 5.0 * np.outer(rng.standard_normal(N), a)
    J[:, 1, :] = 3.0 * np.outer(rng.standard_normal(N), b)
    prob = _Linear(J, n_z=4)
    x = np.concatenate([[1.0, 2.0, 3.0], rng.standard_normal(4), [0.1, 0.2]])
    rotated, r, x_rot, info, _ = informed_rotation(prob, x, modes)
    assert r == 2 and info["largest_propagated"] < LIS_THRESHOLD
    # the prior is kept: same node covariance from the rotated modes
    M = np.stack([np.concatenate([p.ravel(), g.ravel()]) for p, g in modes], axis=1)
    Mr = np.stack([np.concatenate([p.ravel(), g.ravel()]) for p, g in rotated], axis=1)
    np.testing.assert_allclose(Mr @ Mr.T, M @ M.T, rtol=1e-10, atol=1e-10)
    # the refined directions span the informed combinations a and b
    V = np.linalg.lstsq(M, Mr[:, :r], rcond=None)[0]          # rotated = M V
    P = V @ V.T
    for v in (a, b):
        np.testing.assert_allclose(P @ v, v, atol=1e-8)
    # the globals and the clock offsets are carried over, the refined z rotated
    assert np.array_equal(x_rot[:3], x[:3]) and np.array_equal(x_rot[-2:], x[-2:])
    z_full = np.zeros(K)
    z_full[:4] = x[3:7]
    np.testing.assert_allclose(x_rot[3:3 + r], V.T @ z_full, atol=1e-10)


def test_leading_modes_of_each_channel_come_first():
    class M:
        def __init__(self, c, i):
            self.channel, self.i = c, i

    modes = [M("M_phi", i) for i in range(5)] + [M("M_gamma", i) for i in range(4)]
    out, n = lead_and_tail(modes, 2)
    assert n == 4
    assert [(m.channel, m.i) for m in out[:4]] == [("M_phi", 0), ("M_phi", 1), ("M_gamma", 0), ("M_gamma", 1)]
    assert {(m.channel, m.i) for m in out} == {(m.channel, m.i) for m in modes}

