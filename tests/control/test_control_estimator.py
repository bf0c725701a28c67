"""The paper's state reconstruction and the sampled closed loop.

Derivations: the linear model sampled exactly with a zero-order-hold input
(``discretise``, the matrix exponential) is the reference; the estimator's zeta lags see
exactly that held input, so they must match to rounding; lambda and the rates come from
the measured attitude and carry a discretisation error of first order in the sample
period. The nonlinear stepper with linear tables, no blowing bias and small angles is
the linear sampled loop, so the two must agree sample by sample.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftbsysid.control.closed_loop import (
    ClosedLoopPredictor,
    ClosedLoopSettings,
    discretise,
    sampled_eigenvalues,
    sampled_loop,
)
from ftbsysid.control.estimator import PaperEstimator
from ftbsysid.control.lqr import LQR
from ftbsysid.control.plant import plant_from_dict
from ftbsysid.model import StaticTables


def _linear_run(plant, rate: float, seconds: float = 1.0, seed: int = 0):
    """Exact samples of the open-loop linear model under a random held input."""
    A, B = plant.matrices()
    dt = 1.0 / rate
    Ad, Bd = discretise(A, B, dt)
    n = int(seconds * rate)
    rng = np.random.default_rng(seed)
    # input held for 20 ms blocks, so the attitude is smooth on the sample scale
    u = np.repeat(rng.normal(0.0, 0.01, n // max(1, int(0.02 * rate)) + 1), max(1, int(0.02 * rate)))[:n]
    b = plant.blowing
    phi0, gam0 = math.radians(2.0), math.radians(-1.0)
    x = np.zeros((n, 8))
    x[0] = [0, 0, phi0, gam0, b.C_phi * phi0 + b.C_gamma * gam0, b.D_phi * phi0 + b.D_gamma * gam0, 0, 0]
    for k in range(n - 1):
        x[k + 1] = Ad @ x[k] + Bd * u[k]
    return x, u


def test_estimator_reconstructs_the_linear_state(paper_doc: dict) -> None:
    plant = plant_from_dict(paper_doc)
    errs = {}
    for rate in (200.0, 1000.0):
        x, u = _linear_run(plant, rate)
        est = PaperEstimator(rate, tau_f=0.0).fit(plant.params, plant.blowing)
        xh = est.run(x[:, 2:4], u)
        scale = np.max(np.abs(x), axis=0)
        # attitude passes through, zeta lags see exactly the held input
        assert np.allclose(xh[:, 2:4], x[:, 2:4], rtol=0, atol=1e-15)
        assert np.max(np.abs(xh[:, 6:8] - x[:, 6:8]) / scale[6:8]) < 1e-9
        errs[rate] = np.max(np.abs(xh - x), axis=0) / scale
    # lambda and the rates: small and of first order in the sample period
    assert np.all(errs[200.0][[0, 1, 4, 5]] < 0.05)
    ratio = errs[200.0][[0, 1, 4, 5]] / errs[1000.0][[0, 1, 4, 5]]
    assert np.all(ratio > 3.0) and np.all(ratio < 8.0)


def test_filtered_derivative_lags_by_tau_f(paper_doc: dict) -> None:
    """For a ramp y = v t the filtered derivative settles at v (no bias)."""
    plant = plant_from_dict(paper_doc)
    est = PaperEstimator(500.0, tau_f=0.01).fit(plant.params, plant.blowing)
    t = np.arange(500) / 500.0
    y = np.column_stack([0.3 * t, -0.1 * t])
    xh = est.run(y, np.zeros(t.size))
    assert xh[-1, 0] == pytest.approx(0.3, rel=1e-3)
    assert xh[-1, 1] == pytest.approx(-0.1, rel=1e-3)
    # and after one tau_f it has reached about 1 - 1/e of it (first-order filter)
    k = int(0.01 * 500)
    assert xh[k, 0] / 0.3 == pytest.approx(1 - math.exp(-1), abs=0.1)


def test_sampled_loop_tends_to_the_continuous_loop(paper_doc: dict) -> None:
    plant = plant_from_dict(paper_doc)
    A, B = plant.matrices()
    K = LQR().fit(A, B).K
    cont = np.linalg.eigvals(A - np.outer(B, K))
    slow = cont[np.argmax(cont.real)]
    est = PaperEstimator(5000.0, tau_f=0.0).fit(plant.params, plant.blowing)
    samp = sampled_eigenvalues(A, B, K, est)
    near = samp[np.argmin(np.abs(samp - slow))]
    assert abs(near - slow) < 0.02 * abs(slow)
    # at 200 Hz with the filter the slowest pair moves, but stays stable
    est200 = PaperEstimator(200.0, tau_f=0.01).fit(plant.params, plant.blowing)
    assert np.max(np.abs(np.linalg.eigvals(sampled_loop(A, B, K, est200)))) < 1.0


def test_nonlinear_stepper_equals_sampled_linear_loop(paper_doc: dict) -> None:
    """Linear tables, C_mu0 = 0 (blowing = dC_mu), 0.2 deg release: the compiled closed
    loop and the (14 x 14) sampled linear loop must give the same attitude."""
    doc = paper_doc
    doc["parameters"]["C_mu0"] = 0.0
    plant = plant_from_dict(doc)
    b = plant.blowing
    tables = StaticTables.linear(b.C_phi, b.C_gamma, b.D_phi, b.D_gamma, b.C_B, b.D_B)
    A, B = plant.matrices()
    K = LQR().fit(A, B).K
    st = ClosedLoopSettings(rate_hz=200.0, n_sub=10, duration=2.0, cmu_max=0.09, C_mu0=0.0)
    pred = ClosedLoopPredictor(st)
    phi0, gam0 = math.radians(0.2), math.radians(-0.1)
    res = pred.predict(plant.params, tables, plant.params, b, K, phi0, gam0, 0.0, 0.0)
    est = pred.estimator(plant.params, b)
    T = sampled_loop(A, B, K, est)
    z = np.zeros(14)
    z[:8] = [0, 0, phi0, gam0, b.C_phi * phi0 + b.C_gamma * gam0, b.D_phi * phi0 + b.D_gamma * gam0, 0, 0]
    z[8:] = est.initial([phi0, gam0])
    n = res.t_ctrl.size
    lin = np.empty((n, 2))
    for k in range(n):
        lin[k] = z[2:4]
        z = T @ z
    nl = np.column_stack([res.trajectory.phi[:: st.n_sub][:n], res.trajectory.gamma[:: st.n_sub][:n]])
    assert np.max(np.abs(res.cmu)) < 0.09  # never limited: the comparison is linear
    assert np.max(np.abs(nl - lin)) < 2e-3 * phi0
    # and it really moved (a regulated transient, not a constant)
    assert np.max(np.abs(lin[:, 0])) >= phi0 and abs(lin[-1, 0]) < 0.05 * phi0
