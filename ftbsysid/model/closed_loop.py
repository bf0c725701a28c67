"""The rig's digital controller flown on the nonlinear model (paper Section VI).

At each sample the controller reads phi and gamma, updates the paper's estimator
(:class:`PaperEstimator`), computes ``dC_mu = -K x_hat`` and commands the blowing of paper
Eq. 13, ``C_mu = sign(dC_mu) (C_mu0 + |dC_mu|)`` limited to ``|C_mu| <= cmu_max``; the
command is held until the next sample. The plant is the nonlinear model with its static
tables, so the blowing acts through the tables' own (relay-like) characteristic F(C_mu),
not through the describing-function gains of the design.

The model's simulator takes the whole input history up front, while here the input is
computed from the state during the integration: :func:`simulate_closed_loop` runs the RK4
loop of :func:`ftbsysid.model.kernel.simulate_into` with the controller inside, calling the
same compiled right-hand side, delay histories and stop logic, so that the physics is not
forked. Between two controller samples the model is integrated with ``n_sub`` RK4 steps at
the held command (a blowing dead time ``T_d`` of the effects is applied to the held
sequence).

This module sits in ``model`` because the synthetic campaigns fly this controller; the
design tools built on it are in :mod:`ftbsysid.control`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from numba import njit
from scipy.linalg import solve_continuous_are

from ftbsysid.model import kernel as _k
from ftbsysid.model.effects import NO_EFFECTS_ARRAY, Effects
from ftbsysid.model.params import LinearBlowing, ModelParams, pack_params
from ftbsysid.model.simulate import Trajectory, initial_state
from ftbsysid.model.tables import StaticTables

DEG = math.pi / 180.0
#: Default time constant of the estimator's filtered derivative [s]: two sample periods at
#: 200 Hz, enough to keep potentiometer noise out of the blowing command.
TAU_F = 0.01

# ------------------------------------------------------------------------ the gain

#: The paper's gain (Eq. 22, model.md), state order LIN_STATE_NAMES, u = -K x.
PAPER_K = np.array([0.00102, 0.03198, 0.00271, 0.25156, -0.29918, 0.11332, -0.29918, 0.11332])

#: The weighted quantities of :class:`LQRWeights`, in its order.
WEIGHT_NAMES: tuple[str, ...] = ("phi_d", "gamma_d", "phi", "gamma", "dC_mu")


class BadWeights(ValueError):
    """LQR weights that are unknown, negative or not numbers."""


@dataclass(frozen=True)
class LQRWeights:
    """Diagonal LQR weights (Bryson-style: 1 / acceptable value squared).

    The paper weights phi_d, gamma_d, phi, gamma and dC_mu; the lags lambda and zeta carry
    no weight. The defaults are this toolkit's choice (the paper does not print its
    weights): rates of about 1 rad/s, phi of 20 deg and gamma of 5 deg against a dC_mu of
    0.02, which gives gains and a closed-loop speed of the paper's size on its model.

    Attributes
    ----------
    phi_d, gamma_d : float
        On the rates [1/(rad/s)^2].
    phi, gamma : float
        On the attitude deviations [1/rad^2].
    dC_mu : float
        On the blowing increment [-], > 0.
    """

    phi_d: float = 1.0
    gamma_d: float = 1.0
    phi: float = 1.0 / math.radians(20.0) ** 2
    gamma: float = 1.0 / math.radians(5.0) ** 2
    dC_mu: float = 1.0 / 0.02 ** 2

    def __post_init__(self) -> None:
        for n in WEIGHT_NAMES:
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise BadWeights(f"weights: {n}: expected a finite number >= 0, got {v!r}")
        if not self.dC_mu > 0:
            raise BadWeights("weights: dC_mu: must be > 0 (the Riccati equation needs R > 0)")

    @classmethod
    def parse(cls, text: str) -> "LQRWeights":
        """From ``"phi=3283,gamma=8207,dC_mu=1111"`` (names of ``WEIGHT_NAMES``)."""
        vals: dict[str, float] = {}
        for item in (s.strip() for s in text.split(",")):
            if not item:
                continue
            if "=" not in item:
                raise BadWeights(f"weights: {item!r}: expected name=value")
            k, v = (s.strip() for s in item.split("=", 1))
            if k not in WEIGHT_NAMES:
                raise BadWeights(f"weights: {k}: unknown (use {', '.join(WEIGHT_NAMES)})")
            try:
                vals[k] = float(v)
            except ValueError:
                raise BadWeights(f"weights: {k}: {v!r} is not a number") from None
        return cls(**vals)

    @classmethod
    def coerce(cls, weights: "LQRWeights | Mapping[str, float] | None") -> "LQRWeights":
        """The weights themselves, the defaults for None, or weights from a name -> value mapping."""
        if weights is None:
            return cls()
        if isinstance(weights, LQRWeights):
            return weights
        unknown = set(weights) - set(WEIGHT_NAMES)
        if unknown:
            raise BadWeights(f"weights: {', '.join(sorted(unknown))}: unknown")
        return cls(**{k: float(v) for k, v in weights.items()})

    def Q(self) -> np.ndarray:
        """(8, 8) state weight in LIN_STATE_NAMES order (zeros on the lags)."""
        return np.diag([self.phi_d, self.gamma_d, self.phi, self.gamma, 0.0, 0.0, 0.0, 0.0])

    def to_dict(self) -> dict[str, float]:
        """The weights by name (``WEIGHT_NAMES``)."""
        return {n: float(getattr(self, n)) for n in WEIGHT_NAMES}


def lqr_gain(A: np.ndarray, B: np.ndarray, weights: LQRWeights | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time LQR gain ``u = -K x`` from the algebraic Riccati equation.

    Parameters
    ----------
    A : ndarray
        (8, 8) [1/s], LIN_STATE_NAMES order.
    B : ndarray
        (8,) input column for dC_mu.
    weights : LQRWeights, optional
        Default :class:`LQRWeights`.

    Returns
    -------
    K : ndarray
        (8,) gain [1/(state unit)].
    P : ndarray
        (8, 8) Riccati solution.

    Raises
    ------
    numpy.linalg.LinAlgError
        When the pair is not stabilisable (no stabilising solution).
    """
    w = weights or LQRWeights()
    A = np.asarray(A, float)
    b = np.asarray(B, float).reshape(-1, 1)
    r = w.dC_mu
    P = solve_continuous_are(A, b, w.Q(), np.array([[r]]))
    return (b.T @ P).reshape(-1) / r, P


# ------------------------------------------------------------------------ the estimator


@dataclass(frozen=True, eq=False)
class EstimatorMatrices:
    """The discrete estimator ``s[k+1] = F s[k] + Gy y[k] + Gu u[k]``, ``x_hat[k] = H s[k] + Dy y[k]``.

    ``y = (phi - phi_E, gamma - gamma_E)`` [rad], ``u = dC_mu`` as applied [-]; ``x_hat[k]``
    does not depend on ``u[k]``, so ``u[k] = -K x_hat[k]`` has no algebraic loop. Estimator
    state ``s = [f_phi, f_gamma, lambda1, lambda2, zeta1, zeta2]`` (filter states of the
    derivatives, then the lags).

    Attributes
    ----------
    F : ndarray
        (6, 6).
    Gy : ndarray
        (6, 2).
    Gu : ndarray
        (6,).
    H : ndarray
        (8, 6).
    Dy : ndarray
        (8, 2).
    dt : float
        Sample period [s].
    """

    F: np.ndarray
    Gy: np.ndarray
    Gu: np.ndarray
    H: np.ndarray
    Dy: np.ndarray
    dt: float

    def initial(self, y0: Any, u0: float = 0.0) -> np.ndarray:
        """Estimator state at rest at the measured attitude ``y0`` [rad] under ``u0`` held.

        The model is held still before release, so the rates are zero and the lags steady.
        """
        y0 = np.asarray(y0, float).reshape(2)
        return np.linalg.solve(np.eye(6) - self.F, self.Gy @ y0 + self.Gu * u0)

    def run(self, y: Any, u: Any, s0: Any | None = None) -> np.ndarray:
        """Estimates (N, 8) from measured deviations ``y`` (N, 2) [rad] and applied ``u`` (N,) [-]."""
        y = np.asarray(y, float)
        u = np.asarray(u, float).reshape(-1)
        s = self.initial(y[0], 0.0) if s0 is None else np.asarray(s0, float).copy()
        out = np.empty((y.shape[0], 8))
        for k in range(y.shape[0]):
            out[k] = self.H @ s + self.Dy @ y[k]
            s = self.F @ s + self.Gy @ y[k] + self.Gu * u[k]
        return out


class PaperEstimator:
    """The paper's reconstruction of the state from phi and gamma (its Eqs. 16).

    The rates come from a first-order filtered derivative ``s / (tau_f s + 1)`` of the
    measured attitude (its discrete gain makes a ramp's rate exact); lambda1, lambda2 from
    the lags ``tau_phi lambda1' + lambda1 = C_phi phi + C_gamma gamma`` and ``tau_gamma
    lambda2' + lambda2 = D_phi phi + D_gamma gamma`` run on the measured attitude; zeta1,
    zeta2 from ``tau_l zeta1' + zeta1 = C_B dC_mu`` and ``tau_n zeta2' + zeta2 = D_B dC_mu``
    run on the applied increment. All are discretised exactly for inputs held over a sample
    (zero-order hold), because the controller holds its inputs.

    Parameters
    ----------
    rate_hz : float
        Controller sample rate [Hz].
    tau_f : float
        Time constant of the filtered derivative [s] (0 gives the plain backward difference).

    Attributes
    ----------
    result_ : EstimatorMatrices
        The last estimator, set by :meth:`fit`.
    """

    def __init__(self, rate_hz: float = 200.0, tau_f: float = TAU_F) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be > 0")
        if not tau_f >= 0:
            raise ValueError("tau_f must be >= 0")
        self.rate_hz = float(rate_hz)
        self.tau_f = float(tau_f)

    def to_dict(self) -> dict[str, Any]:
        """The estimator's kind and settings."""
        return {"kind": "paper", "rate_hz": self.rate_hz, "tau_f": self.tau_f}

    def fit(self, params: ModelParams, blowing: LinearBlowing) -> EstimatorMatrices:
        """Discrete estimator for the model's lags and gains.

        Parameters
        ----------
        params : ModelParams
            tau_phi, tau_gamma, tau_l, tau_n [s].
        blowing : LinearBlowing
            C_phi, C_gamma, D_phi, D_gamma [N m/rad], C_B, D_B [N m].
        """
        dt = 1.0 / self.rate_hz
        F = np.zeros((6, 6))
        Gy = np.zeros((6, 2))
        Gu = np.zeros(6)
        H = np.zeros((8, 6))
        Dy = np.zeros((8, 2))
        # the gain (1 - a)/dt instead of 1/tau_f leaves a ramp's rate unbiased
        a = math.exp(-dt / self.tau_f) if self.tau_f > 0 else 0.0
        g = (1.0 - a) / dt
        for i in range(2):
            F[i, i] = a
            Gy[i, i] = 1.0 - a
            H[i, i] = -g
            Dy[i, i] = g
            Dy[2 + i, i] = 1.0
        b = blowing
        e1 = math.exp(-dt / params.tau_phi)
        e2 = math.exp(-dt / params.tau_gamma)
        F[2, 2], Gy[2] = e1, (1.0 - e1) * np.array([b.C_phi, b.C_gamma])
        F[3, 3], Gy[3] = e2, (1.0 - e2) * np.array([b.D_phi, b.D_gamma])
        el = math.exp(-dt / params.tau_l)
        en = math.exp(-dt / params.tau_n)
        F[4, 4], Gu[4] = el, (1.0 - el) * b.C_B
        F[5, 5], Gu[5] = en, (1.0 - en) * b.D_B
        for i in range(4):
            H[4 + i, 2 + i] = 1.0
        self.result_ = EstimatorMatrices(F=F, Gy=Gy, Gu=Gu, H=H, Dy=Dy, dt=dt)
        return self.result_


# ------------------------------------------------------------------------ the stepper


@njit(cache=True)
def _blow(u, c0, cmax):
    """Paper Eq. 13 with the blowing limit: signed C_mu for the increment u."""
    s = 1.0 if u >= 0.0 else -1.0
    c = s * (c0 + abs(u)) if c0 > 0.0 else u
    if c > cmax:
        c = cmax
    elif c < -cmax:
        c = -cmax
    return c


@njit(cache=True)
def _applied(c, c0):
    """The increment that the command c realises (the estimator's input)."""
    if c0 <= 0.0:
        return c
    s = 1.0 if c >= 0.0 else -1.0
    return s * (abs(c) - c0)


@njit(cache=True)
def _controller_sample(x, s, kc, noise, y_E, est, K, c0, cmax, ctrl, xhat, hist):
    """Controller sample kc: fills xhat[kc], ctrl[kc] = (u, u_applied, C_mu) and hist[kc];
    returns the next estimator state. ``est`` = (H, Dy, F, Gy, Gu)."""
    KH, KDy, F, Gy, Gu = est
    y1 = x[0] - y_E[0] + noise[kc, 0]
    y2 = x[1] - y_E[1] + noise[kc, 1]
    for i in range(8):
        v = KDy[i, 0] * y1 + KDy[i, 1] * y2
        for j in range(6):
            v += KH[i, j] * s[j]
        xhat[kc, i] = v
    u = 0.0
    for i in range(8):
        u -= K[i] * xhat[kc, i]
    c = _blow(u, c0, cmax)
    ua = _applied(c, c0)
    ctrl[kc, 0] = u
    ctrl[kc, 1] = ua
    ctrl[kc, 2] = c
    hist[kc] = c
    sn = np.empty(6)
    for i in range(6):
        v = Gy[i, 0] * y1 + Gy[i, 1] * y2 + Gu[i] * ua
        for j in range(6):
            v += F[i, j] * s[j]
        sn[i] = v
    return sn


@njit(cache=True)
def _held(hist, tq, t0, dt_c, eps):
    """The held command in effect at tq (0 before the first sample)."""
    idx = int(math.floor((tq - t0) / dt_c + eps))
    return hist[idx] if idx >= 0 else 0.0


@njit(cache=True)
def _stage(plant, x, c, m, g_del, gdd_del, use_delay, k, aux):
    """One evaluation of the model's right-hand side into k; ``plant`` = the packed model."""
    th, pax, gax, cax, coef, k0, eff = plant
    _k.rhs(th, pax, gax, cax, coef, k0, eff, x, c, m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
           g_del, gdd_del, use_delay, k, aux)


@njit(cache=True)
def _rk4_rest(plant, x, m, out, n, tn, h, t0, g0, cm, c4, tau_c, use_delay, g_del, gdd_del, k1, ws):
    """Stages 2 to 4 of the RK4 step from row n and the update of x in place.

    ``ws`` = (k2, k3, k4, xs, aux) is the scratch of the step.
    """
    k2, k3, k4, xs, aux = ws
    hh = 0.5 * h
    if use_delay:
        g_del = _k.history_at(out, 1, g0, t0, h, tn + hh - tau_c, n)
        gdd_del = _k.history_at(out, 5, 0.0, t0, h, tn + hh - tau_c, n)
    for i in range(_k.N_STATE):
        xs[i] = x[i] + hh * k1[i]
    _stage(plant, xs, cm, m, g_del, gdd_del, use_delay, k2, aux)
    for i in range(_k.N_STATE):
        xs[i] = x[i] + hh * k2[i]
    _stage(plant, xs, cm, m, g_del, gdd_del, use_delay, k3, aux)
    if use_delay:
        g_del = _k.history_at(out, 1, g0, t0, h, tn + h - tau_c, n)
        gdd_del = _k.history_at(out, 5, 0.0, t0, h, tn + h - tau_c, n)
    for i in range(_k.N_STATE):
        xs[i] = x[i] + h * k3[i]
    _stage(plant, xs, c4, m, g_del, gdd_del, use_delay, k4, aux)
    h6 = h / 6.0
    for i in range(_k.N_STATE):
        x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True)
def _closed_loop_into(plant, t0, h, n_sub, x0, est, K, s0, y_E, c0, cmax, noise, out, cmu_fine, ctrl, xhat):
    """RK4 with a sampled controller; fills out (N, 12), cmu_fine (N,), ctrl, xhat.

    Controller sample k (k < n_ctrl = noise.shape[0]) is at fine index k * n_sub. Returns
    the stop index (-1: none).
    """
    th = plant[0]
    eff = plant[6]
    n_t = out.shape[0]
    dt_c = h * n_sub
    x = x0.copy()
    s = s0.copy()
    k1 = np.empty(_k.N_STATE)
    ws = (np.empty(_k.N_STATE), np.empty(_k.N_STATE), np.empty(_k.N_STATE), np.empty(_k.N_STATE), np.empty(4))
    hist = np.zeros(noise.shape[0])
    t_d = eff[_k.E_T_D]
    tau_c = eff[_k.E_TAU_C]
    use_delay = tau_c > 0.0
    m = _k.MODE_FREE
    stop = -1
    if _k.at_stop(x, th[_k.P_PHI_LIMIT], th[_k.P_GAMMA_LIMIT]):
        m = _k.MODE_STOPPED
        stop = 0
    g_del = 0.0
    gdd_del = 0.0
    kc = 0
    for n in range(n_t):
        tn = t0 + n * h
        if n % n_sub == 0 and n // n_sub < noise.shape[0]:
            kc = n // n_sub
            s = _controller_sample(x, s, kc, noise, y_E, est, K, c0, cmax, ctrl, xhat, hist)
        cmu_fine[n] = hist[kc]
        c1 = _held(hist, tn - t_d, t0, dt_c, 1e-9) if t_d > 0.0 else hist[kc]
        if use_delay:
            g_del = _k.history_at(out, 1, x0[1], t0, h, tn - tau_c, n - 1)
            gdd_del = _k.history_at(out, 5, 0.0, t0, h, tn - tau_c, n - 1)
        _stage(plant, x, c1, m, g_del, gdd_del, use_delay, k1, ws[4])
        for i in range(4):
            out[n, i] = x[i]
        _k.store_row(out, n, x, ws[4])
        if n == n_t - 1:
            break
        if t_d > 0.0:
            cm = _held(hist, tn + 0.5 * h - t_d, t0, dt_c, 1e-9)
            c4 = _held(hist, tn + h - t_d, t0, dt_c, -1e-9)
        else:
            cm = c1
            c4 = c1
        _rk4_rest(plant, x, m, out, n, tn, h, t0, x0[1], cm, c4, tau_c, use_delay, g_del, gdd_del, k1, ws)
        if m == _k.MODE_FREE and _k.at_stop(x, th[_k.P_PHI_LIMIT], th[_k.P_GAMMA_LIMIT]):
            m = _k.MODE_STOPPED
            stop = n + 1
    return stop


# ------------------------------------------------------------------------ the run


@dataclass(frozen=True, eq=False)
class ClosedLoopRun:
    """What :func:`simulate_closed_loop` computed.

    Attributes
    ----------
    trajectory : Trajectory
        Fine-grid history (``cmu`` is the command in effect) [SI].
    t_ctrl : ndarray
        Controller sample times [s].
    u : ndarray
        dC_mu = -K x_hat before the limit [-].
    u_applied : ndarray
        The increment the limited command realises [-].
    cmu : ndarray
        Signed C_mu commanded [-].
    x_hat : ndarray
        (n, 8) estimates, LIN_STATE_NAMES order, deviations from the equilibrium.
    stop_index : int
        Fine index of reaching a mechanical stop (-1: none).
    """

    trajectory: Trajectory
    t_ctrl: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    cmu: np.ndarray
    x_hat: np.ndarray
    stop_index: int


def controller_noise(n_ctrl: int, noise_deg: float, seed: int) -> np.ndarray:
    """(n_ctrl, 2) normal attitude noise the controller reads [rad] (zeros if noise_deg is 0)."""
    if not noise_deg > 0:
        return np.zeros((n_ctrl, 2))
    return np.random.default_rng(seed).normal(0.0, noise_deg * DEG, (n_ctrl, 2))


def simulate_closed_loop(
    params: ModelParams,
    tables: StaticTables,
    est: EstimatorMatrices,
    K: Any,
    release: tuple[float, float],
    equilibrium: tuple[float, float],
    *,
    rate_hz: float,
    n_sub: int,
    C_mu0: float,
    cmu_max: float,
    noise: np.ndarray,
    effects: Effects | None = None,
    t0: float = 0.0,
) -> ClosedLoopRun:
    """Release from ``release`` = (phi0, gamma0) [rad] at rest, no blowing before, controller on at t0.

    Parameters
    ----------
    params, tables : ModelParams, StaticTables
        The plant (nonlinear model) [SI].
    est : EstimatorMatrices
        The controller's estimator (sample period ``1 / rate_hz``).
    K : array_like
        (8,) gain, LIN_STATE_NAMES order.
    release : (float, float)
        Release attitude [rad].
    equilibrium : (float, float)
        Attitude (phi_E, gamma_E) the controller regulates to [rad].
    rate_hz : float
        Controller sample rate [Hz].
    n_sub : int
        RK4 steps per controller sample.
    C_mu0, cmu_max : float
        Blowing bias of Eq. 13 and blowing limit [-].
    noise : ndarray
        (n_ctrl, 2) attitude noise the controller reads [rad]; its length sets the number
        of controller samples.
    effects : Effects, optional
        Unmodelled effects of the plant.
    t0 : float
        Release time [s].
    """
    noise = np.ascontiguousarray(noise, dtype=np.float64)
    n_ctrl = noise.shape[0]
    h = 1.0 / (rate_hz * n_sub)
    n_t = n_ctrl * n_sub + 1
    phi0, gamma0 = release
    x0 = np.concatenate([initial_state(params, tables, phi0, gamma0), [0.0, 0.0]])
    s0 = est.initial(np.array([phi0 - equilibrium[0], gamma0 - equilibrium[1]]), 0.0)
    out = np.empty((n_t, _k.N_OUT))
    cmu_fine = np.empty(n_t)
    ctrl = np.zeros((n_ctrl, 3))
    xhat = np.zeros((n_ctrl, 8))
    pk = tables.packed()
    eff = NO_EFFECTS_ARRAY if effects is None else effects.kernel_array()
    plant = (pack_params(params), pk.phi, pk.gamma, pk.cmu, pk.coef, pk.k0, eff)
    mats = tuple(np.ascontiguousarray(a) for a in (est.H, est.Dy, est.F, est.Gy, est.Gu))
    stop = _closed_loop_into(plant, float(t0), h, int(n_sub), x0, mats, np.asarray(K, float).reshape(8), s0,
                             np.array(equilibrium, float), float(C_mu0), float(cmu_max), noise, out, cmu_fine,
                             ctrl, xhat)
    t = t0 + np.arange(n_t) * h
    return ClosedLoopRun(trajectory=Trajectory.from_out(t, cmu_fine, out, stop),
                         t_ctrl=t0 + np.arange(n_ctrl) / rate_hz, u=ctrl[:, 0].copy(),
                         u_applied=ctrl[:, 1].copy(), cmu=ctrl[:, 2].copy(), x_hat=xhat, stop_index=int(stop))
