"""Tests of the linearised model (ftbsysid.model.linearise) against model.md."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftbsysid.model import (
    PAPER_TABLE1,
    PAPER_TABLE2,
    NoEquilibriumError,
    StaticTables,
    describing_function,
    describing_function_gain,
    find_equilibrium,
    linear_matrices,
    linearise,
    numerical_jacobian,
    static_derivatives,
)

P, LIN = PAPER_TABLE1, PAPER_TABLE2


def test_paper_entries() -> None:
    """With Table 1 and 2: a = I_Mx - C_pdd = 2.2e-4, c = I_Mz - D_gdd = 4.4e-3, so
    C_gd/a = -4.636, (D_gd - D_F)/c = -2.500, D_pd/c = 0.234, C_phi/tau_phi = -0.714,
    C_gamma/tau_phi = 0.629, D_phi/tau_gamma = -6.217, D_gamma/tau_gamma = 6.217,
    C_B/tau_l = 7.0, D_B/tau_n = 219.6. The paper prints -4.64, -2.51, 0.24, -0.71, 0.63,
    -6.22, 6.22, B = 7.0, 220: all within 0.01 (two-decimal printing of values computed
    from unrounded inputs; -2.51 and 0.24 are the loosest, 0.01 and 0.006 off)."""
    A, B = linear_matrices(P, LIN)
    printed = {(0, 1): -4.64, (1, 1): -2.51, (1, 0): 0.24, (4, 2): -0.71, (4, 3): 0.63,
               (5, 2): -6.22, (5, 3): 6.22}
    for (i, j), v in printed.items():
        assert abs(A[i, j] - v) <= 0.0101, (i, j, A[i, j], v)
    assert abs(B[6] - 7.0) < 1e-12
    assert abs(B[7] - 220.0) < 0.5
    # exact structure from the formulas
    np.testing.assert_allclose(A[0], [-7.0, -1.02e-3 / 2.2e-4, 0, 0, 1 / 2.2e-4, 0, 1 / 2.2e-4, 0])
    assert A[2, 0] == 1 and A[3, 1] == 1 and A[6, 6] == -1 / P.tau_l and A[7, 7] == -1 / P.tau_n
    assert B[:6].tolist() == [0.0] * 6


def test_unstable_eigenvalue_and_lqr() -> None:
    """A has exactly one eigenvalue in the right half plane, real, about +2.35 1/s; the
    paper's LQR gain K makes A - B K stable with slowest pair about -2.0 +- 7.7j."""
    A, B = linear_matrices(P, LIN)
    ev = np.linalg.eigvals(A)
    unstable = ev[ev.real > 0]
    assert unstable.size == 1
    assert abs(unstable[0].imag) < 1e-12 and abs(unstable[0].real - 2.35) < 0.01
    K = np.array([0.00102, 0.03198, 0.00271, 0.25156, -0.29918, 0.11332, -0.29918, 0.11332])
    evc = np.linalg.eigvals(A - np.outer(B, K))
    assert np.all(evc.real < 0)
    slow = evc[np.argmax(evc.real)]
    assert abs(slow.real + 2.0) < 0.15 and abs(abs(slow.imag) - 7.7) < 0.2


def test_linearise_linear_table_reproduces_matrices() -> None:
    """A table linear in attitude and cmu, C_mu0 = 0: the describing function of
    F = C_B c is C_B, the slopes are the table's, so linearise == linear_matrices."""
    tb = StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi, LIN.D_gamma, LIN.C_B, LIN.D_B)
    lm = linearise(P, tb, C_mu0=0.0, amplitude=0.01)
    A, B = linear_matrices(P, LIN)
    np.testing.assert_allclose(lm.A, A, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lm.B, B, rtol=1e-12)
    assert abs(lm.eigenvalues[0].real - 2.349) < 1e-3
    np.testing.assert_allclose(lm.x_E, 0.0, atol=1e-15)


def test_linearise_with_bias_uses_describing_function() -> None:
    """Linear F = C_B c under the scheme c = sign(u)(C_mu0 + |u|) is a relay of amplitude
    C_B C_mu0 plus slope C_B, so the gain is 4 C_B C_mu0 / (pi A) + C_B."""
    tb = StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi, LIN.D_gamma, LIN.C_B, LIN.D_B)
    lm = linearise(P, tb, C_mu0=0.01, amplitude=0.02)
    np.testing.assert_allclose(lm.blowing.C_B, describing_function_gain(LIN.C_B * 0.01, LIN.C_B, 0.02),
                               rtol=1e-10)
    np.testing.assert_allclose(lm.B[7], describing_function_gain(LIN.D_B * 0.01, LIN.D_B, 0.02) / P.tau_n,
                               rtol=1e-10)


def test_equilibrium_off_origin() -> None:
    tb = StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi, LIN.D_gamma, phi_E=0.3,
                             gamma_E=-0.1)
    assert np.allclose(find_equilibrium(tb), (0.3, -0.1), atol=1e-10)
    lm = linearise(P, tb, C_mu0=0.0)
    np.testing.assert_allclose(lm.x_E[2:4], [0.3, -0.1], atol=1e-10)


def test_no_equilibrium() -> None:
    """A constant roll moment never vanishes: NoEquilibriumError. A root only in the
    extrapolated region is refused unless allowed."""
    tb = StaticTables.from_function(lambda p, g, c: (0.1 + 0 * p, p - g), [-1.0, 1.0],
                                    [-1.0, 1.0], [0.0])
    with pytest.raises(NoEquilibriumError):
        find_equilibrium(tb)
    tb2 = StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi, LIN.D_gamma, phi_E=3.0,
                              gamma_E=0.0)
    with pytest.raises(NoEquilibriumError, match="outside"):
        find_equilibrium(tb2)
    assert abs(find_equilibrium(tb2, allow_extrapolation=True)[0] - 3.0) < 1e-9


def test_static_derivatives_quadratic() -> None:
    """On a biquadratic table (reproduced exactly) the derivatives are the analytic ones:
    M_phi = 0.3 p^2 + 0.5 p g -> (0.6 p + 0.5 g, 0.5 p)."""
    tb = StaticTables.from_function(lambda p, g, c: (0.3 * p**2 + 0.5 * p * g, -g**2 + 0 * p),
                                    np.linspace(-1, 1, 9), np.linspace(-0.5, 0.5, 7), [0.0])
    C_phi, C_gamma, D_phi, D_gamma = static_derivatives(tb, 0.2, -0.1)
    np.testing.assert_allclose([C_phi, C_gamma, D_phi, D_gamma],
                               [0.6 * 0.2 - 0.05, 0.1, 0.0, 0.2], atol=1e-12)


def test_describing_function_relay() -> None:
    """F(c) = sign(c)(D + m(|c| - C_mu0)) under the scheme is D sign(u) + m u: the first
    Fourier coefficient over A sin(theta) gives 4D/(pi A) + m (paper Eq. 14)."""
    D, m, c0 = 0.04, 1.5, 0.01
    F = lambda c: np.sign(c) * (D + m * (np.abs(c) - c0))  # noqa: E731
    for A in (0.005, 0.02, 0.1):
        np.testing.assert_allclose(describing_function(F, c0, A), describing_function_gain(D, m, A),
                                   rtol=1e-10)
    assert describing_function_gain(D, m, 0.02) == pytest.approx(4 * D / (math.pi * 0.02) + m)


def test_numerical_jacobian_matches_analytic() -> None:
    """Central differences of the compiled nonlinear right-hand side at the equilibrium
    of a linear table (phi_E = 0 so the gamma inertia is I_Mz) equal model.md's A and B
    within 1e-6 relative (the sin/cos curvature enters only at O(step^2))."""
    tb = StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi, LIN.D_gamma, LIN.C_B, LIN.D_B)
    lm = linearise(P, tb, C_mu0=0.0)
    An, Bn = numerical_jacobian(P, tb, lm.x_E)
    scale = np.maximum(np.abs(lm.A), 1e-300)
    mask = lm.A != 0
    assert np.all(np.abs(An[mask] - lm.A[mask]) <= 1e-6 * scale[mask])
    assert np.all(np.abs(An[~mask]) <= 1e-9)
    np.testing.assert_allclose(Bn, lm.B, rtol=1e-6, atol=1e-9)


def test_jacobian_sees_coupling_away_from_origin() -> None:
    """Control: at phi_E = 0.5 the gamma inertia is I_My sin^2 + I_Mz cos^2 - D_gdd, not
    c, so the nonlinear Jacobian differs from model.md's A (the check above can fail)."""
    p = P.replace(I_My=2.0e-3)
    tb = StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi, LIN.D_gamma, phi_E=0.5)
    lm = linearise(p, tb, C_mu0=0.0)
    An, _ = numerical_jacobian(p, tb, lm.x_E)
    J = p.I_My * math.sin(0.5) ** 2 + p.I_Mz * math.cos(0.5) ** 2 - p.D_gdd
    np.testing.assert_allclose(An[1, 5], 1 / J, rtol=1e-6)
    assert abs(An[1, 5] - lm.A[1, 5]) > 1e-3 * abs(lm.A[1, 5])
