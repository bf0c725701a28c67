"""Closed-loop prediction on the nonlinear model: sampled controller, relay-like blowing.

The controller of the rig is digital: at each sample it reads phi and gamma, updates the
paper's estimator (:mod:`ftbsysid.control.estimator`), computes ``dC_mu = -K x_hat`` and
commands the blowing of paper Eq. 13, ``C_mu = sign(dC_mu) (C_mu0 + |dC_mu|)`` limited to
``|C_mu| <= cmu_max``; the command is held until the next sample. The plant is the
nonlinear model with its static tables, so the blowing acts through the tables' own
(relay-like) characteristic F(C_mu), not through the describing-function gains the design
used.

Why a separate stepper: the model's simulator takes the whole input history up front; here
the input is computed from the state while integrating. :func:`_closed_loop_into` is the
RK4 loop of ``ftbsysid.model.kernel.simulate_into`` with the controller inside, calling
the same compiled right-hand side (``kernel.rhs``), delay histories (``history_at``) and
stop logic, so the physics is not forked. Between two controller samples the model is
integrated with ``n_sub`` RK4 steps at the held command (a blowing dead time ``T_d`` of
the effects is applied to the held sequence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numba import njit
from scipy.linalg import expm

from ftbsysid._util import jsonable
from ftbsysid.model import kernel as _k
from ftbsysid.model.effects import NO_EFFECTS_ARRAY, Effects
from ftbsysid.model.params import LinearBlowing, ModelParams, pack_params
from ftbsysid.model.simulate import Trajectory, initial_state
from ftbsysid.model.tables import StaticTables

from .estimator import EstimatorMatrices, PaperEstimator

DEG = math.pi / 180.0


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
def _closed_loop_into(th, pax, gax, cax, coef, k0, eff, t0, h, n_sub, x0, KH, KDy, F, Gy, Gu,
                      s0, y_E, c0, cmax, noise, out, cmu_fine, ctrl, xhat):
    """RK4 with a sampled controller; fills out (N, 12), cmu_fine (N,), ctrl, xhat.

    Controller sample k (k < n_ctrl = noise.shape[0]) is at fine index k * n_sub; ctrl[k]
    = (u, u_applied, C_mu); xhat[k] the estimate (8). Returns the stop index (-1: none).
    """
    n_t = out.shape[0]
    n_ctrl = noise.shape[0]
    dt_c = h * n_sub
    x = np.empty(_k.N_STATE)
    for i in range(_k.N_STATE):
        x[i] = x0[i]
    s = s0.copy()
    k1 = np.empty(_k.N_STATE)
    k2 = np.empty(_k.N_STATE)
    k3 = np.empty(_k.N_STATE)
    k4 = np.empty(_k.N_STATE)
    xs = np.empty(_k.N_STATE)
    aux = np.empty(4)
    hist = np.zeros(n_ctrl)
    t_d = eff[_k.E_T_D]
    tau_c = eff[_k.E_TAU_C]
    use_delay = tau_c > 0.0
    g0 = x0[1]
    plim = th[_k.P_PHI_LIMIT]
    glim = th[_k.P_GAMMA_LIMIT]
    m = _k.MODE_FREE
    stop = -1
    if _k.at_stop(x, plim, glim):
        m = _k.MODE_STOPPED
        stop = 0
    g_del = 0.0
    gdd_del = 0.0
    kc = 0
    for n in range(n_t):
        tn = t0 + n * h
        # ---- the controller samples
        if n % n_sub == 0 and n // n_sub < n_ctrl:
            kc = n // n_sub
            y1 = x[0] - y_E[0] + noise[kc, 0]
            y2 = x[1] - y_E[1] + noise[kc, 1]
            for i in range(8):
                v = KDy[i, 0] * y1 + KDy[i, 1] * y2
                for j in range(6):
                    v += KH[i, j] * s[j]
                xhat[kc, i] = v
            u = 0.0
            for i in range(8):
                u -= Gu[6 + i] * xhat[kc, i]  # Gu[6:] holds K (see the wrapper)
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
            s = sn
        cmu_fine[n] = hist[kc]
        # ---- stage 1 at t_n
        if t_d > 0.0:
            idx = int(math.floor((tn - t_d - t0) / dt_c + 1e-9))
            c1 = hist[idx] if idx >= 0 else 0.0
        else:
            c1 = hist[kc]
        if use_delay:
            g_del = _k.history_at(out, 1, g0, t0, h, tn - tau_c, n - 1)
            gdd_del = _k.history_at(out, 5, 0.0, t0, h, tn - tau_c, n - 1)
        _k.rhs(th, pax, gax, cax, coef, k0, eff, x, c1, m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
               g_del, gdd_del, use_delay, k1, aux)
        for i in range(4):
            out[n, i] = x[i]
        _k.store_row(out, n, x, aux)
        if n == n_t - 1:
            break
        hh = 0.5 * h
        if t_d > 0.0:
            idx = int(math.floor((tn + hh - t_d - t0) / dt_c + 1e-9))
            cm = hist[idx] if idx >= 0 else 0.0
            idx = int(math.floor((tn + h - t_d - t0) / dt_c - 1e-9))
            c4 = hist[idx] if idx >= 0 else 0.0
        else:
            cm = c1
            c4 = c1
        if use_delay:
            g_del = _k.history_at(out, 1, g0, t0, h, tn + hh - tau_c, n)
            gdd_del = _k.history_at(out, 5, 0.0, t0, h, tn + hh - tau_c, n)
        for i in range(_k.N_STATE):
            xs[i] = x[i] + hh * k1[i]
        _k.rhs(th, pax, gax, cax, coef, k0, eff, xs, cm, m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
               g_del, gdd_del, use_delay, k2, aux)
        for i in range(_k.N_STATE):
            xs[i] = x[i] + hh * k2[i]
        _k.rhs(th, pax, gax, cax, coef, k0, eff, xs, cm, m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
               g_del, gdd_del, use_delay, k3, aux)
        if use_delay:
            g_del = _k.history_at(out, 1, g0, t0, h, tn + h - tau_c, n)
            gdd_del = _k.history_at(out, 5, 0.0, t0, h, tn + h - tau_c, n)
        for i in range(_k.N_STATE):
            xs[i] = x[i] + h * k3[i]
        _k.rhs(th, pax, gax, cax, coef, k0, eff, xs, c4, m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
               g_del, gdd_del, use_delay, k4, aux)
        h6 = h / 6.0
        for i in range(_k.N_STATE):
            x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if m == _k.MODE_FREE and _k.at_stop(x, plim, glim):
            m = _k.MODE_STOPPED
            stop = n + 1
    return stop


# ------------------------------------------------------------------------ settings


@dataclass(frozen=True)
class ClosedLoopSettings:
    """How the closed loop is run and judged.

    Attributes
    ----------
    rate_hz : float
        Controller sample rate [Hz].
    n_sub : int
        RK4 steps per controller sample.
    duration : float
        Simulated time after release [s].
    cmu_max : float
        Blowing limit |C_mu| [-].
    C_mu0 : float or None
        Blowing bias of Eq. 13 [-]; None: the plant's (Table 2) C_mu0.
    tau_f : float
        Time constant of the estimator's filtered derivative [s].
    noise_deg : float
        Standard deviation of the attitude the controller reads (0: none) [deg].
    seed : int
        Seed of that noise.
    settle_phi_deg, settle_gamma_deg : float
        Settled once |phi - phi_E| and |gamma - gamma_E| stay below these [deg].
    figure_rate_hz : float
        Sample rate of the time histories in ``to_dict`` [Hz].
    """

    rate_hz: float = 200.0
    n_sub: int = 10
    duration: float = 5.0
    cmu_max: float = 0.08
    C_mu0: float | None = None
    tau_f: float = 0.01
    noise_deg: float = 0.0
    seed: int = 0
    settle_phi_deg: float = 2.0
    settle_gamma_deg: float = 1.0
    figure_rate_hz: float = 50.0

    def __post_init__(self) -> None:
        for n in ("rate_hz", "duration", "cmu_max", "figure_rate_hz", "settle_phi_deg", "settle_gamma_deg"):
            if not getattr(self, n) > 0:
                raise ValueError(f"{n} must be > 0")
        if int(self.n_sub) < 1:
            raise ValueError("n_sub must be >= 1")
        if self.C_mu0 is not None and not 0 <= self.C_mu0 < self.cmu_max:
            raise ValueError("C_mu0 must be in [0, cmu_max)")

    def to_dict(self) -> dict[str, Any]:
        return jsonable(dict(vars(self)))


# ------------------------------------------------------------------------ results


@dataclass(frozen=True, eq=False)
class ClosedLoopPrediction:
    """A closed-loop run of the nonlinear model.

    Attributes
    ----------
    label : str
        Which gain.
    trajectory : Trajectory
        Fine-grid history (``cmu`` is the command in effect).
    t_ctrl : ndarray
        Controller sample times [s].
    u : ndarray
        dC_mu = -K x_hat before the limit [-].
    cmu : ndarray
        Signed C_mu commanded [-].
    x_hat : ndarray
        (n, 8) estimates, LIN_STATE_NAMES order, deviations from the equilibrium.
    phi_E, gamma_E : float
        Equilibrium regulated to [rad].
    settings : ClosedLoopSettings
    C_mu0 : float
        Bias used [-].
    settling_time : float
        From release to the time after which the attitude stays within the tolerances [s]
        (NaN: never).
    mean_cmu, mean_abs_cmu, peak_cmu : float
        Signed mean (the net asymmetric blowing), mean of |C_mu| (the air used) and
        largest |C_mu| [-].
    mean_slot : (float, float)
        Mean C_mu of the right and of the left slot (zero while the other blows) [-].
    stop_time : float
        Time of reaching a mechanical stop [s] (NaN: none).
    saturated_fraction : float
        Fraction of samples at the blowing limit.
    """

    label: str
    trajectory: Trajectory
    t_ctrl: np.ndarray
    u: np.ndarray
    cmu: np.ndarray
    x_hat: np.ndarray
    phi_E: float
    gamma_E: float
    settings: ClosedLoopSettings
    C_mu0: float
    settling_time: float
    mean_cmu: float
    mean_abs_cmu: float
    peak_cmu: float
    mean_slot: tuple[float, float]
    stop_time: float
    saturated_fraction: float

    @property
    def stable(self) -> bool:
        """Settled without reaching a stop."""
        return bool(math.isfinite(self.settling_time) and not math.isfinite(self.stop_time))

    def residual_oscillation(self) -> tuple[float, float, float]:
        """RMS of phi - phi_E and gamma - gamma_E over the last fifth of the run [rad] and
        the rate of side switches of the blowing there [1/s] (the relay's limit cycle)."""
        tr = self.trajectory
        n = tr.t.size
        sl = slice(n - max(2, n // 5), n)
        c = self.cmu[self.cmu.size - max(2, self.cmu.size // 5):]
        span = max(c.size / self.settings.rate_hz, 1e-12)
        return (float(np.sqrt(np.mean((tr.phi[sl] - self.phi_E) ** 2))),
                float(np.sqrt(np.mean((tr.gamma[sl] - self.gamma_E) ** 2))),
                float(np.count_nonzero(np.diff(np.sign(c))) / span))

    def summary(self) -> dict[str, Any]:
        tr = self.trajectory
        osc = self.residual_oscillation()
        return jsonable({
            "residual_rms_deg": [math.degrees(osc[0]), math.degrees(osc[1])], "switch_rate_hz": osc[2],
            "label": self.label, "stable": self.stable, "settling_time_s": self.settling_time,
            "mean_cmu": self.mean_cmu, "mean_abs_cmu": self.mean_abs_cmu, "peak_cmu": self.peak_cmu,
            "mean_cmu_right": self.mean_slot[0], "mean_cmu_left": self.mean_slot[1],
            "stop_time_s": self.stop_time, "saturated_fraction": self.saturated_fraction,
            "release_deg": [math.degrees(tr.phi[0]), math.degrees(tr.gamma[0])],
            "final_deg": [math.degrees(tr.phi[-1]), math.degrees(tr.gamma[-1])],
            "C_mu0": self.C_mu0,
        })

    def to_dict(self) -> dict[str, Any]:
        """Summary and the time histories downsampled to ``settings.figure_rate_hz``."""
        tr = self.trajectory
        step = max(1, int(round(1.0 / (self.settings.figure_rate_hz * (tr.t[1] - tr.t[0])))))
        sl = slice(None, None, step)
        d = self.summary()
        d["figures"] = jsonable({
            "t": tr.t[sl] - tr.t[0], "phi_deg": np.degrees(tr.phi[sl]), "gamma_deg": np.degrees(tr.gamma[sl]),
            "phi_d_deg_s": np.degrees(tr.phi_d[sl]), "gamma_d_deg_s": np.degrees(tr.gamma_d[sl]),
            "cmu": tr.cmu[sl],
            "units": {"t": "s", "phi_deg": "deg", "gamma_deg": "deg", "phi_d_deg_s": "deg/s",
                      "gamma_d_deg_s": "deg/s", "cmu": "1"},
        })
        return d


def settling_time(t: np.ndarray, dphi: np.ndarray, dgamma: np.ndarray, tol_phi: float,
                  tol_gamma: float) -> float:
    """Time from t[0] after which |dphi| < tol_phi and |dgamma| < tol_gamma for good.

    NaN if the last sample is outside the band [s].
    """
    out = (np.abs(dphi) >= tol_phi) | (np.abs(dgamma) >= tol_gamma)
    if out[-1]:
        return float("nan")
    idx = np.flatnonzero(out)
    return 0.0 if idx.size == 0 else float(t[idx[-1] + 1] - t[0])


class ClosedLoopPredictor:
    """Closed loop of a gain K with the paper's estimator on the nonlinear model.

    Parameters
    ----------
    settings : ClosedLoopSettings, optional
    """

    def __init__(self, settings: ClosedLoopSettings | None = None) -> None:
        self.settings = settings or ClosedLoopSettings()

    def estimator(self, params: ModelParams, blowing: Any) -> EstimatorMatrices:
        s = self.settings
        return PaperEstimator(s.rate_hz, s.tau_f).fit(params, blowing)

    def predict(
        self,
        params: ModelParams,
        tables: StaticTables,
        design_params: ModelParams,
        blowing: Any,
        K: Any,
        phi0: float,
        gamma0: float,
        phi_E: float,
        gamma_E: float,
        *,
        label: str = "lqr",
        effects: Effects | None = None,
        t0: float = 0.0,
        noise: np.ndarray | None = None,
    ) -> ClosedLoopPrediction:
        """Release from (phi0, gamma0) at rest, no blowing before, controller on at t0.

        Parameters
        ----------
        params, tables : ModelParams, StaticTables
            The plant (nonlinear model) [SI].
        design_params, blowing : ModelParams, LinearBlowing
            The model the estimator is built from (the controller's knowledge).
        K : array_like
            (8,) gain, LIN_STATE_NAMES order.
        phi0, gamma0 : float
            Release attitude [rad].
        phi_E, gamma_E : float
            Attitude the controller regulates to (its equilibrium) [rad].
        effects : Effects, optional
            Unmodelled effects of the plant.
        t0 : float
            Release time [s].
        noise : ndarray, optional
            (n_ctrl, 2) attitude noise the controller reads [rad]; default from
            ``settings.noise_deg`` and ``settings.seed``.
        """
        s = self.settings
        est = self.estimator(design_params, blowing)
        c0 = float(blowing.C_mu0 if s.C_mu0 is None else s.C_mu0)
        n_ctrl = int(round(s.duration * s.rate_hz))
        n_sub = int(s.n_sub)
        h = 1.0 / (s.rate_hz * n_sub)
        if noise is None:
            rng = np.random.default_rng(s.seed)
            noise = rng.normal(0.0, s.noise_deg * DEG, (n_ctrl, 2)) if s.noise_deg > 0 else np.zeros((n_ctrl, 2))
        noise = np.ascontiguousarray(noise, dtype=np.float64)
        if noise.shape != (n_ctrl, 2):
            raise ValueError(f"noise must have shape ({n_ctrl}, 2)")
        K = np.asarray(K, float).reshape(8)
        n_t = n_ctrl * n_sub + 1
        x0 = np.concatenate([initial_state(params, tables, phi0, gamma0), [0.0, 0.0]])
        y0 = np.array([phi0 - phi_E, gamma0 - gamma_E])
        s0 = est.initial(y0, 0.0)
        out = np.empty((n_t, _k.N_OUT))
        cmu_fine = np.empty(n_t)
        ctrl = np.zeros((n_ctrl, 3))
        xhat = np.zeros((n_ctrl, 8))
        Gu = np.concatenate([est.Gu, K])  # K rides along in Gu[6:] (one fewer argument)
        pk = tables.packed()
        eff = NO_EFFECTS_ARRAY if effects is None else effects.kernel_array()
        stop = _closed_loop_into(pack_params(params), pk.phi, pk.gamma, pk.cmu, pk.coef, pk.k0, eff,
                                 float(t0), h, n_sub, x0, np.ascontiguousarray(est.H),
                                 np.ascontiguousarray(est.Dy), np.ascontiguousarray(est.F),
                                 np.ascontiguousarray(est.Gy), Gu, s0, np.array([phi_E, gamma_E]),
                                 c0, float(s.cmu_max), noise, out, cmu_fine, ctrl, xhat)
        t = t0 + np.arange(n_t) * h
        tr = Trajectory.from_out(t, cmu_fine, out, stop)
        t_ctrl = t0 + np.arange(n_ctrl) / s.rate_hz
        cm = ctrl[:, 2]
        st = settling_time(t, tr.phi - phi_E, tr.gamma - gamma_E, s.settle_phi_deg * DEG, s.settle_gamma_deg * DEG)
        stop_t = float(t[stop] - t0) if stop >= 0 else float("nan")
        return ClosedLoopPrediction(
            label=label, trajectory=tr, t_ctrl=t_ctrl, u=ctrl[:, 0].copy(), cmu=cm.copy(), x_hat=xhat,
            phi_E=phi_E, gamma_E=gamma_E, settings=s, C_mu0=c0,
            settling_time=float("nan") if stop >= 0 else st,
            mean_cmu=float(np.mean(cm)), mean_abs_cmu=float(np.mean(np.abs(cm))),
            peak_cmu=float(np.max(np.abs(cm))),
            mean_slot=(float(np.mean(np.maximum(cm, 0.0))), float(np.mean(np.maximum(-cm, 0.0)))),
            stop_time=stop_t,
            saturated_fraction=float(np.mean(np.abs(cm) >= s.cmu_max * (1 - 1e-12))),
        )


# ------------------------------------------------------------------ linear sampled loop


def discretise(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of x' = A x + B u (exact matrix exponential)."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = np.asarray(B, float).reshape(-1)
    E = expm(M * dt)
    return E[:n, :n], E[:n, n]


def sampled_loop(A: np.ndarray, B: np.ndarray, K: Any, est: EstimatorMatrices) -> np.ndarray:
    """Transition matrix (14, 14) of plant, estimator and gain as one sampled system.

    State [x (8, deviations), s (6)]; ``u[k] = -K x_hat[k]``, x_hat from phi, gamma
    measured at t_k. Stable when all eigenvalues lie inside the unit circle.
    """
    K = np.asarray(K, float).reshape(8)
    Ad, Bd = discretise(np.asarray(A, float), B, est.dt)
    C = np.zeros((2, 8))
    C[0, 2] = C[1, 3] = 1.0
    kx = -(K @ est.Dy @ C)      # u = kx . x + ks . s
    ks = -(K @ est.H)
    T = np.zeros((14, 14))
    T[:8, :8] = Ad + np.outer(Bd, kx)
    T[:8, 8:] = np.outer(Bd, ks)
    T[8:, :8] = est.Gy @ C + np.outer(est.Gu, kx)
    T[8:, 8:] = est.F + np.outer(est.Gu, ks)
    return T


def sampled_eigenvalues(A: np.ndarray, B: np.ndarray, K: Any, est: EstimatorMatrices) -> np.ndarray:
    """Continuous-equivalent eigenvalues log(z)/dt of :func:`sampled_loop` [1/s]."""
    z = np.linalg.eigvals(sampled_loop(A, B, K, est))
    with np.errstate(divide="ignore"):
        lam = np.log(z.astype(complex)) / est.dt
    return lam[np.lexsort((lam.imag, -lam.real))]


# ------------------------------------------------------------------ runs


@dataclass(frozen=True)
class RunComparison:
    """Closed-loop prediction against one measured closed_loop run.

    Attributes
    ----------
    run_id : str
    release_deg : (float, float)
        Measured attitude at release [deg].
    rms_phi_deg, rms_gamma_deg : float
        RMS of predicted minus measured attitude over the common time [deg].
    max_phi_deg, max_gamma_deg : float
        Largest measured excursion from the equilibrium [deg] (the scale of the rms).
    mean_abs_cmu, peak_cmu : (float, float)
        Measured and predicted [-].
    settled : (bool, bool)
        Measured and predicted.
    """

    run_id: str
    release_deg: tuple[float, float]
    rms_phi_deg: float
    rms_gamma_deg: float
    max_phi_deg: float
    max_gamma_deg: float
    mean_abs_cmu: tuple[float, float]
    peak_cmu: tuple[float, float]
    settled: tuple[bool, bool]

    def to_dict(self) -> dict[str, Any]:
        return jsonable(dict(vars(self)))


def compare_runs(predictor: ClosedLoopPredictor, params: ModelParams, tables: StaticTables,
                 blowing: Any, K: Any, phi_E: float, gamma_E: float, runs: Sequence[Any],
                 effects: Effects | None = None) -> list[RunComparison]:
    """Predict each measured closed_loop run from its release attitude and compare.

    The prediction uses the given gain and the settings' controller; it is meaningful
    when the run was flown with the same controller.

    Parameters
    ----------
    runs : sequence of ftbsysid.ingest.Run
        ``closed_loop`` runs (a ``release`` event; columns t, phi, gamma, cmu_command).
    """
    s = predictor.settings
    res = []
    for run in runs:
        d = run.data
        ev = _events(getattr(run.meta, "events", ()))
        t_rel = next((tt for lab, tt in ev if lab == "release"), float(d["t"].iloc[0]))
        t_stop = next((tt for lab, tt in ev if lab == "stop"), math.inf)
        after = d[d["t"] >= t_rel]
        if len(after) < 10:
            continue
        phi0, gam0 = float(after["phi"].iloc[0]), float(after["gamma"].iloc[0])
        pred = predictor.predict(params, tables, params, blowing, K, phi0, gam0, phi_E, gamma_E,
                                 effects=effects, t0=float(after["t"].iloc[0]))
        tr = pred.trajectory
        tm = after["t"].to_numpy()
        keep = (tm <= tr.t[-1]) & (tm <= t_stop)
        tm = tm[keep]
        pm = after["phi"].to_numpy()[keep]
        gm = after["gamma"].to_numpy()[keep]
        pp = np.interp(tm, tr.t, tr.phi)
        gp = np.interp(tm, tr.t, tr.gamma)
        cm = after["cmu_command"].to_numpy()[keep] if "cmu_command" in after else np.full(tm.size, np.nan)
        st_m = settling_time(tm, pm - phi_E, gm - gamma_E, s.settle_phi_deg * DEG, s.settle_gamma_deg * DEG)
        res.append(RunComparison(
            run_id=str(run.meta.run_id), release_deg=(math.degrees(phi0), math.degrees(gam0)),
            rms_phi_deg=math.degrees(float(np.sqrt(np.mean((pp - pm) ** 2)))),
            rms_gamma_deg=math.degrees(float(np.sqrt(np.mean((gp - gm) ** 2)))),
            max_phi_deg=math.degrees(float(np.max(np.abs(pm - phi_E)))),
            max_gamma_deg=math.degrees(float(np.max(np.abs(gm - gamma_E)))),
            mean_abs_cmu=(float(np.nanmean(np.abs(cm))), pred.mean_abs_cmu),
            peak_cmu=(float(np.nanmax(np.abs(cm))), pred.peak_cmu),
            settled=(bool(math.isfinite(st_m)), pred.stable),
        ))
    return res


def _events(ev: Any) -> list[tuple[str, float]]:
    """(label, t) pairs from a run's events (``Event`` objects or (label, t) pairs)."""
    out = []
    for e in ev or ():
        if hasattr(e, "label"):
            out.append((str(e.label), float(e.t)))
        else:
            out.append((str(e[0]), float(e[1])))
    return out


# ------------------------------------------------------------------ synthetic campaigns


def truth_controller(spec: Any, tables: StaticTables) -> dict[str, Any]:
    """The controller the synthetic rig flies: designed on the truth (a perfect model).

    ``spec.plan.closed_loop_gain``: ``"lqr"`` (default :class:`~ftbsysid.control.lqr.
    LQRWeights` on the truth's linearisation at ``closed_loop_cmu0``, amplitude 0.01) or
    ``"paper"`` (Eq. 22). Returns a JSON-safe description (it goes into truth.json).
    """
    from ftbsysid.model import linearise

    from .lqr import LQR, PAPER_K

    plan = spec.plan
    gain = str(plan.closed_loop_gain)
    if gain not in ("lqr", "paper"):
        raise ValueError(f"plan.closed_loop_gain: expected 'lqr' or 'paper', got {gain!r}")
    lm = linearise(spec.model, tables, C_mu0=float(plan.closed_loop_cmu0), amplitude=0.01)
    K = LQR().fit(lm.A, lm.B).K if gain == "lqr" else PAPER_K
    return jsonable({
        "gain": gain, "K": K, "blowing": lm.blowing.to_dict(), "phi_E": float(lm.x_E[2]),
        "gamma_E": float(lm.x_E[3]), "rate_hz": float(plan.closed_loop_rate_hz),
        "C_mu0": float(plan.closed_loop_cmu0), "cmu_max": float(plan.closed_loop_cmu_max),
        "tau_f": ClosedLoopSettings().tau_f, "noise_deg": float(spec.sensors.noise_pot_deg),
    })


def synthetic_closed_loop(spec: Any, tables: StaticTables, effects: Effects | None, t: np.ndarray,
                          phi0: float, gamma0: float, seed: int) -> tuple[Trajectory, dict[str, Any]]:
    """A closed_loop run of the synthetic rig on the generator's fine grid ``t``.

    The controller reads the attitude with the potentiometer noise of ``spec.sensors``
    (drawn from ``seed``). Returns the trajectory on ``t`` (``cmu``: the command) and the
    controller description.
    """
    ctl = truth_controller(spec, tables)
    h = float(t[1] - t[0])
    rate = ctl["rate_hz"]
    n_sub = max(1, int(round(1.0 / (rate * h))))
    n_ctrl = int(math.ceil((t[-1] - t[0]) * rate)) + 1
    st = ClosedLoopSettings(rate_hz=rate, n_sub=n_sub, duration=n_ctrl / rate, cmu_max=ctl["cmu_max"],
                            C_mu0=ctl["C_mu0"], tau_f=ctl["tau_f"], noise_deg=ctl["noise_deg"], seed=int(seed))
    pred = ClosedLoopPredictor(st).predict(
        spec.model, tables, spec.model, LinearBlowing(**ctl["blowing"]), np.asarray(ctl["K"]), phi0, gamma0,
        ctl["phi_E"], ctl["gamma_E"], label=ctl["gain"], effects=effects, t0=float(t[0]))
    tr = pred.trajectory
    if tr.t.size >= t.size and abs(tr.t[1] - tr.t[0] - h) <= 1e-9 * h:
        cols = {n: getattr(tr, n)[: t.size] for n in (
            "phi", "gamma", "phi_d", "gamma_d", "phi_dd", "gamma_dd", "lambda1", "lambda2", "zeta1",
            "zeta2", "M_phi_A", "M_gamma_A", "cmu")}
        stop = tr.stop_index if tr.stop_index < t.size else -1
    else:  # controller rate not a divisor of the fine rate: resample
        cols = {n: np.interp(t, tr.t, getattr(tr, n)) for n in (
            "phi", "gamma", "phi_d", "gamma_d", "phi_dd", "gamma_dd", "lambda1", "lambda2", "zeta1",
            "zeta2", "M_phi_A", "M_gamma_A")}
        k = np.clip(np.floor((t - t[0]) * rate + 1e-9).astype(int), 0, pred.cmu.size - 1)
        cols["cmu"] = pred.cmu[k]
        stop = int(np.searchsorted(t, tr.t[tr.stop_index])) if tr.stop_index >= 0 else -1
        stop = stop if stop < t.size else -1
    return Trajectory(t=np.asarray(t, float), stop_index=int(stop), **cols), ctl
