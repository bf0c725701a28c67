"""Linearisation from a fit document, LQR design and margins.

Reference values: model.md ("Linearised model (paper Eqs. 16 to 20), reconstructed"):
from the paper's Tables 1 and 2 the entries of A the paper prints legibly are -4.64
(phi_dd row, gamma_d column), -2.51 (gamma_dd, gamma_d), 0.24 (gamma_dd, phi_d), -0.71 and
0.63 (lambda1' row, phi and gamma columns), -6.22 and 6.22 (lambda2' row), and
B = [0, 0, 0, 0, 0, 0, 7.0, 220]; A has one real unstable eigenvalue of about +2.35 1/s;
the paper's K (Eq. 22) places the slowest closed-loop pair at about -2.0 +- 7.7j 1/s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from ftbsysid.control.lqr import LQR, PAPER_K, BadWeights, LQRWeights, gain_result, margins
from ftbsysid.control.plant import plant_from_dict


def test_paper_tables_reproduce_model_md_matrices(paper_doc: dict) -> None:
    plant = plant_from_dict(paper_doc, "paper.json")
    A, B = plant.matrices()
    # printed to two decimals in the paper: agree within the rounding (0.24 is printed for
    # D_pd / (I_Mz - D_gdd) = 0.234, hence the 0.01)
    printed = {(0, 1): -4.64, (1, 1): -2.51, (1, 0): 0.24, (4, 2): -0.71, (4, 3): 0.63,
               (5, 2): -6.22, (5, 3): 6.22}
    for (i, j), v in printed.items():
        assert A[i, j] == pytest.approx(v, abs=0.011), (i, j)
    assert B[:6] == pytest.approx(np.zeros(6))
    assert B[6] == pytest.approx(7.0, rel=1e-3)      # C_B / tau_l = 0.28 / 0.040
    assert B[7] == pytest.approx(220.0, rel=0.005)   # D_B / tau_n = 5.05 / 0.023 = 219.6
    # the structural entries follow from the parameters: kinematics and the lags
    assert A[2, 0] == 1.0 and A[3, 1] == 1.0
    assert A[6, 6] == pytest.approx(-1 / 0.040) and A[7, 7] == pytest.approx(-1 / 0.023)
    assert A[0, 4] == pytest.approx(1 / (2.6e-4 - 0.4e-4))
    ev = np.linalg.eigvals(A)
    unstable = ev[ev.real > 0]
    assert unstable.size == 1 and abs(unstable[0].imag) < 1e-9
    assert unstable[0].real == pytest.approx(2.35, abs=0.01)
    assert plant.defaulted == ()


def test_paper_gain_closed_loop_pair(paper_doc: dict) -> None:
    A, B = plant_from_dict(paper_doc).matrices()
    r = gain_result(A, B, PAPER_K, "paper")
    assert r.stable
    slow = r.eig_closed[0]
    assert slow.real == pytest.approx(-2.0, abs=0.05)
    assert abs(slow.imag) == pytest.approx(7.7, abs=0.1)


def _cost(A: np.ndarray, B: np.ndarray, K: np.ndarray, Q: np.ndarray, R: float) -> float:
    """Expected LQR cost for x0 ~ N(0, I): trace of the Lyapunov solution."""
    Acl = A - np.outer(B, K)
    X = solve_continuous_lyapunov(Acl.T, -(Q + R * np.outer(K, K)))
    return float(np.trace(X))


def test_lqr_gain_is_optimal(paper_doc: dict) -> None:
    """K = R^-1 B' P is the minimum of the quadratic cost among stabilising gains: the
    paper's gain and random perturbations of K must all cost more."""
    A, B = plant_from_dict(paper_doc).matrices()
    w = LQRWeights()
    res = LQR(w).fit(A, B)
    assert res.stable and res.label == "lqr"
    Q, R = w.Q(), w.dC_mu
    J = _cost(A, B, res.K, Q, R)
    assert _cost(A, B, PAPER_K, Q, R) > J
    rng = np.random.default_rng(3)
    n_better = 0
    for _ in range(40):
        Kp = res.K * (1 + 0.1 * rng.standard_normal(8))
        if np.max(np.linalg.eigvals(A - np.outer(B, Kp)).real) < 0:
            n_better += _cost(A, B, Kp, Q, R) < J * (1 - 1e-9)
    assert n_better == 0
    # Riccati residual
    P = res.P
    Bc = B.reshape(-1, 1)
    resid = A.T @ P + P @ A - P @ Bc @ Bc.T @ P / R + Q
    assert np.max(np.abs(resid)) < 1e-8 * np.max(np.abs(P)) * np.max(np.abs(A))


@pytest.mark.parametrize("w", [LQRWeights(), LQRWeights(phi=1.0, gamma=50.0, dC_mu=100.0),
                               LQRWeights(phi_d=0.0, gamma_d=0.0, phi=1e3, gamma=1e4, dC_mu=1e4)])
def test_lqr_guaranteed_margins(paper_doc: dict, w: LQRWeights) -> None:
    """Single-input full-state LQR: gain margin [1/2, inf), phase margin >= 60 deg."""
    A, B = plant_from_dict(paper_doc).matrices()
    m = LQR(w).fit(A, B).margins
    assert m.gain_low <= 0.5 + 1e-6
    assert m.gain_high == math.inf
    assert m.phase_margin_deg >= 60.0 - 1e-6
    assert m.delay_margin == pytest.approx(math.radians(m.phase_margin_deg) / m.crossover)


def test_margins_first_order_analytic() -> None:
    """x' = a x + u, u = -k x: L(s) = k / (s - a). Stable for k > a, so the gain margin is
    (a/k, inf); |L(jw)| = 1 at w = sqrt(k^2 - a^2), phase margin = 180 deg - |arg L|
    with arg L = -atan2(w, -a)."""
    a, k = 2.0, 5.0
    m = margins(np.array([[a]]), np.array([1.0]), np.array([k]))
    assert m.gain_low == pytest.approx(a / k, rel=1e-6)
    assert m.gain_high == math.inf
    wc = math.sqrt(k * k - a * a)
    assert m.crossover == pytest.approx(wc, rel=1e-6)
    pm = 180.0 - math.degrees(math.atan2(wc, -a))
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-6)
    # an unstable loop has no margins
    bad = margins(np.array([[a]]), np.array([1.0]), np.array([1.0]))
    assert math.isnan(bad.gain_low) and math.isnan(bad.phase_margin_deg)


def test_margins_gain_limits_routh() -> None:
    """Triple integrator with a lag: x1' = x2, x2' = x3, x3' = -x3 + u, u = -g K x gives
    s^3 + (1 + g k3) s^2 + g k2 s + g k1: stable iff 1 + g k3 > 0, g k1 > 0 and
    (1 + g k3) k2 > k1 (Routh)."""
    A = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -1.0]])
    B = np.array([0, 0, 1.0])
    # (1 + 0.5 g) 3 > 4  <=>  g > 2/3, no upper limit
    m = margins(A, B, np.array([4.0, 3.0, 0.5]))
    assert m.gain_low == pytest.approx(2.0 / 3.0, rel=1e-6)
    assert m.gain_high == math.inf
    # (1 - 0.2 g) 3 > 1  <=>  g < 10/3, stable down to g -> 0
    m = margins(A, B, np.array([1.0, 3.0, -0.2]))
    assert m.gain_low == 0.0
    assert m.gain_high == pytest.approx(10.0 / 3.0, rel=1e-6)


def test_weights_parse_and_refuse() -> None:
    w = LQRWeights.parse("phi=3, gamma=4,dC_mu=2500")
    assert (w.phi, w.gamma, w.dC_mu, w.phi_d) == (3.0, 4.0, 2500.0, 1.0)
    for bad, word in [("phi=-1", "phi"), ("psi=1", "psi"), ("phi", "phi"), ("gamma=x", "gamma"),
                      ("dC_mu=0", "dC_mu")]:
        with pytest.raises(BadWeights, match=word):
            LQRWeights.parse(bad)
    with pytest.raises(BadWeights):
        LQR({"phi": 1.0, "yaw": 2.0})
