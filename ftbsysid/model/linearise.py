"""Linearised model (paper Eqs. 12 to 20, model.md) and its ingredients.

State order of everything returned here: [phi_d, gamma_d, phi, gamma, lambda1,
lambda2, zeta1, zeta2] (model.md's), input u = dC_mu.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from scipy.optimize import root

from .effects import Effects
from .params import LinearBlowing, ModelParams
from .simulate import state_derivative
from .tables import StaticTables

#: Permutation from the simulator state order to the linear-model order.
SIM_TO_LIN = np.array([2, 3, 0, 1, 4, 5, 6, 7])
LIN_STATE_NAMES: tuple[str, ...] = (
    "phi_d", "gamma_d", "phi", "gamma", "lambda1", "lambda2", "zeta1", "zeta2",
)


class NoEquilibriumError(ValueError):
    """The static moments have no zero near the guess (or only outside the tables)."""


def linear_matrices(params: ModelParams, lin: LinearBlowing) -> tuple[np.ndarray, np.ndarray]:
    """A (8 x 8) and B (8,) of model.md's linearised model.

    With ``a = I_Mx - C_pdd`` and ``c = I_Mz - D_gdd`` (the apparent masses moved to the
    left; phi_E = 0 so the inertia about gamma is I_Mz).

    Parameters
    ----------
    params : ModelParams
        Dynamic parameters.
    lin : LinearBlowing
        Static derivatives [N m/rad] and blowing gains C_B, D_B [N m].

    Returns
    -------
    A : ndarray
        (8, 8) [1/s and mixed], state [phi_d, gamma_d, phi, gamma, l1, l2, z1, z2].
    B : ndarray
        (8,) input column for u = dC_mu.
    """
    p = params
    a = p.I_Mx - p.C_pdd
    c = p.I_Mz - p.D_gdd
    A = np.zeros((8, 8))
    A[0, :] = [(p.C_pd - p.C_F) / a, p.C_gd / a, 0, 0, 1 / a, 0, 1 / a, 0]
    A[1, :] = [p.D_pd / c, (p.D_gd - p.D_F) / c, 0, 0, 0, 1 / c, 0, 1 / c]
    A[2, 0] = 1.0
    A[3, 1] = 1.0
    A[4, 2:5] = [lin.C_phi / p.tau_phi, lin.C_gamma / p.tau_phi, -1 / p.tau_phi]
    A[5, 2:4] = [lin.D_phi / p.tau_gamma, lin.D_gamma / p.tau_gamma]
    A[5, 5] = -1 / p.tau_gamma
    A[6, 6] = -1 / p.tau_l
    A[7, 7] = -1 / p.tau_n
    B = np.zeros(8)
    B[6] = lin.C_B / p.tau_l
    B[7] = lin.D_B / p.tau_n
    return A, B


def find_equilibrium(
    tables: StaticTables,
    cmu: float = 0.0,
    guess: tuple[float, float] = (0.0, 0.0),
    allow_extrapolation: bool = False,
    tol: float = 1e-10,
) -> tuple[float, float]:
    """Attitude where the total static moments at ``cmu`` vanish (M_AS + F = 0).

    Newton-type root finding (scipy ``hybr``) from ``guess`` with the interpolant's
    analytic Jacobian.

    Parameters
    ----------
    tables : StaticTables
        Static tables.
    cmu : float
        Constant blowing [-] (0: the no-blowing equilibrium of the paper).
    guess : (float, float)
        Start (phi, gamma) [rad].
    allow_extrapolation : bool
        Accept a root outside the tables' axes (in the linear continuation).
    tol : float
        Accepted residual [N m].

    Returns
    -------
    (phi_E, gamma_E) : (float, float)
        [rad].

    Raises
    ------
    NoEquilibriumError
        If the solver does not reach ``|M| < tol`` (no zero near the guess, or a
        singular Jacobian, e.g. a table that does not depend on gamma at all), or the
        root lies outside the tables and ``allow_extrapolation`` is false.
    """

    def fun(z: np.ndarray) -> np.ndarray:
        m1, m2 = tables.evaluate(z[0], z[1], cmu)
        return np.array([float(m1), float(m2)])

    def jac(z: np.ndarray) -> np.ndarray:
        return tables.gradient(z[0], z[1], cmu)

    sol = root(fun, np.asarray(guess, dtype=float), jac=jac, method="hybr")
    z = sol.x
    res = np.max(np.abs(fun(z)))
    if not np.isfinite(res) or res > tol:
        raise NoEquilibriumError(
            f"no static equilibrium found from guess {guess} at cmu={cmu}: "
            f"residual {res:.3g} N m ({sol.message})")
    if not allow_extrapolation and not bool(tables.covers(z[0], z[1], cmu)):
        raise NoEquilibriumError(
            f"the only zero found, phi={z[0]:.4g} rad, gamma={z[1]:.4g} rad, lies outside "
            "the tables (extrapolated); pass allow_extrapolation=True to accept it")
    return float(z[0]), float(z[1])


def static_derivatives(
    tables: StaticTables, phi_E: float, gamma_E: float, cmu: float = 0.0
) -> tuple[float, float, float, float]:
    """Slopes of the static moments at (phi_E, gamma_E) and constant blowing ``cmu``.

    Analytic derivatives of the interpolant (cmu = 0: the slopes of M^AS, paper Eq. 12).

    Returns
    -------
    C_phi, C_gamma, D_phi, D_gamma : float
        [N m/rad].
    """
    g = tables.gradient(phi_E, gamma_E, cmu)
    return float(g[0, 0]), float(g[0, 1]), float(g[1, 0]), float(g[1, 1])


def describing_function_gain(D: float, m: float, A: float) -> float:
    """Describing-function gain of a relay of amplitude D plus slope m (paper Eq. 14).

    Parameters
    ----------
    D : float
        Relay amplitude [N m].
    m : float
        Slope [N m].
    A : float
        Amplitude of the sinusoidal input dC_mu [-].

    Returns
    -------
    float
        N(A) = 4 D / (pi A) + m [N m].
    """
    return 4.0 * D / (np.pi * A) + m


def describing_function(
    F: Callable[[np.ndarray], np.ndarray], C_mu0: float, A: float, n: int = 200
) -> float:
    """Numerical describing function of F under the blowing scheme of paper Eq. 13.

    The blowing is ``C_mu = sign(u) (C_mu0 + |u|)`` with ``u = A sin(theta)``; the gain
    is the first Fourier sine coefficient of ``F(C_mu(theta))`` divided by A:
    ``N = 1/(pi A) * integral_0^2pi F(C_mu(theta)) sin(theta) dtheta``. The integrand
    jumps only where u changes sign (theta = 0, pi), so each half period is integrated
    separately with n-point Gauss-Legendre.

    Parameters
    ----------
    F : callable
        Vectorised characteristic F(C_mu) [N m].
    C_mu0 : float
        Blowing bias [-].
    A : float
        Input amplitude [-].
    n : int
        Gauss points per half period.

    Returns
    -------
    float
        Equivalent gain [N m].
    """
    x, w = np.polynomial.legendre.leggauss(n)
    total = 0.0
    for lo in (0.0, np.pi):
        th = lo + 0.5 * np.pi * (x + 1.0)
        u = A * np.sin(th)
        c = np.sign(u) * (C_mu0 + np.abs(u))
        total += 0.5 * np.pi * np.sum(w * np.asarray(F(c), dtype=float) * np.sin(th))
    return float(total / (np.pi * A))


@dataclass(frozen=True, eq=False)
class LinearModel:
    """Linearised model about a static equilibrium.

    Attributes
    ----------
    A : ndarray
        (8, 8), state [phi_d, gamma_d, phi, gamma, lambda1, lambda2, zeta1, zeta2].
    B : ndarray
        (8,), input dC_mu.
    x_E : ndarray
        (8,) equilibrium in that order [rad/s, rad/s, rad, rad, N m x 4].
    blowing : LinearBlowing
        Static derivatives and describing-function gains used.
    eigenvalues : ndarray
        Eigenvalues of A [1/s], sorted by decreasing real part.
    """

    A: np.ndarray
    B: np.ndarray
    x_E: np.ndarray
    blowing: LinearBlowing
    eigenvalues: np.ndarray


def linearise(
    params: ModelParams,
    tables: StaticTables,
    C_mu0: float = 0.01,
    amplitude: float = 0.01,
    equilibrium: tuple[float, float] | None = None,
) -> LinearModel:
    """Linearise the nonlinear model the way the paper does.

    Static derivatives: slopes of M^AS at the no-blowing equilibrium. Blowing gains:
    describing functions of F1, F2 (at the equilibrium attitude) under the scheme
    ``C_mu = sign(u)(C_mu0 + |u|)`` at input amplitude ``amplitude``. As in model.md the
    attitude dependence of F and the phi-dependence of the gamma inertia are dropped
    (``linear_matrices`` then builds A, B with a = I_Mx - C_pdd, c = I_Mz - D_gdd).

    Parameters
    ----------
    params : ModelParams
        Parameters.
    tables : StaticTables
        Static tables.
    C_mu0 : float
        Blowing bias [-] (0: plain linearisation of F at cmu = 0 if F is smooth there).
    amplitude : float
        Input amplitude of the describing function [-] (the paper's "average amplitude"
        is not given; 0.01 is of the order of its C_mu0).
    equilibrium : (float, float), optional
        (phi_E, gamma_E) [rad]; default ``find_equilibrium(tables)``.

    Returns
    -------
    LinearModel
    """
    phi_E, gamma_E = find_equilibrium(tables) if equilibrium is None else equilibrium
    C_phi, C_gamma, D_phi, D_gamma = static_derivatives(tables, phi_E, gamma_E, 0.0)

    def f1(c: np.ndarray) -> np.ndarray:
        return tables.F(phi_E, gamma_E, c)[0]

    def f2(c: np.ndarray) -> np.ndarray:
        return tables.F(phi_E, gamma_E, c)[1]

    C_B = describing_function(f1, C_mu0, amplitude)
    D_B = describing_function(f2, C_mu0, amplitude)
    lin = LinearBlowing(C_phi=C_phi, C_gamma=C_gamma, D_phi=D_phi, D_gamma=D_gamma,
                        C_mu0=C_mu0, C_B=C_B, D_B=D_B)
    A, B = linear_matrices(params, lin)
    m1, m2 = tables.M_AS(phi_E, gamma_E)
    x_E = np.array([0.0, 0.0, phi_E, gamma_E, float(m1), float(m2), 0.0, 0.0])
    ev = np.linalg.eigvals(A)
    ev = ev[np.argsort(-ev.real, kind="stable")]
    return LinearModel(A=A, B=B, x_E=x_E, blowing=lin, eigenvalues=ev)


def numerical_jacobian(
    params: ModelParams,
    tables: StaticTables,
    x_E: Any,
    cmu_E: float = 0.0,
    effects: Effects | None = None,
    rel_step: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference Jacobian of the nonlinear right-hand side (the kernel's).

    Parameters
    ----------
    x_E : array_like
        (8,) operating point in the *linear-model* order.
    cmu_E : float
        Operating blowing [-]; B is d(x')/d(cmu) there (no blowing scheme).
    effects : Effects, optional
        Passed to the right-hand side (delays ignored, see ``state_derivative``).
    rel_step : float
        Step as a fraction of max(1, |x_j|) (|cmu| scale 0.01 for the input).

    Returns
    -------
    A_num : ndarray
        (8, 8) in the linear-model order.
    B_num : ndarray
        (8,).
    """
    xl = np.asarray(x_E, dtype=float)
    lin_to_sim = np.argsort(SIM_TO_LIN)
    xs = xl[lin_to_sim]  # simulator order

    def f(x_sim: np.ndarray, c: float) -> np.ndarray:
        return state_derivative(params, tables, x_sim, c, effects)[0][SIM_TO_LIN]

    A = np.zeros((8, 8))
    for jl in range(8):
        js = SIM_TO_LIN[jl]  # the simulator index of linear state jl
        h = rel_step * max(1.0, abs(xs[js]))
        xp, xm = xs.copy(), xs.copy()
        xp[js] += h
        xm[js] -= h
        A[:, jl] = (f(xp, cmu_E) - f(xm, cmu_E)) / (2 * h)
    hc = rel_step * max(0.01, abs(cmu_E))
    B = (f(xs, cmu_E + hc) - f(xs, cmu_E - hc)) / (2 * hc)
    return A, B
