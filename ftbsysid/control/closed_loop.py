"""Closed-loop prediction of a gain on the nonlinear model, and the linear sampled loop.

:class:`ClosedLoopPredictor` flies the rig's digital controller (the paper's estimator, the
gain, the relay-like blowing of Eq. 13 and its limit; :mod:`ftbsysid.model.closed_loop`)
on the nonlinear model and judges the run (settling, blowing used, stops);
:func:`sampled_loop` is the same loop linearised, plant, estimator and gain as one discrete
system; :func:`compare_runs` predicts measured closed_loop runs from their release.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from scipy.linalg import expm

from ftbsysid.util import jsonable
from ftbsysid.model.closed_loop import (
    DEG,
    TAU_F,
    ClosedLoopRun,
    EstimatorMatrices,
    PaperEstimator,
    controller_noise,
    simulate_closed_loop,
)
from ftbsysid.model.effects import Effects
from ftbsysid.model.params import ModelParams
from ftbsysid.model.simulate import Trajectory
from ftbsysid.model.tables import StaticTables

from .result import ControlResult, fmt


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
    tau_f: float = TAU_F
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
        """Every setting by name, JSON-safe."""
        return jsonable(dict(vars(self)))


# ------------------------------------------------------------------------ results


@dataclass(frozen=True, eq=False)
class ClosedLoopPrediction(ControlResult):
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

    @property
    def title(self) -> str:
        return f"closed loop of the {self.label} gain on the nonlinear model"

    def rows(self) -> list[tuple[str, str]]:
        osc = self.residual_oscillation()
        return [("stable (settled, no stop)", "yes" if self.stable else "no"),
                ("settling time [s]", fmt(self.settling_time)), ("stop time [s]", fmt(self.stop_time)),
                ("mean C_mu [-]", fmt(self.mean_cmu)), ("mean |C_mu| [-]", fmt(self.mean_abs_cmu)),
                ("peak |C_mu| [-]", fmt(self.peak_cmu)),
                ("mean C_mu right, left [-]", f"{fmt(self.mean_slot[0])}, {fmt(self.mean_slot[1])}"),
                ("saturated fraction [-]", fmt(self.saturated_fraction)),
                ("residual rms phi, gamma [deg]", f"{fmt(math.degrees(osc[0]))}, {fmt(math.degrees(osc[1]))}"),
                ("side switches [1/s]", fmt(osc[2]))]

    def summary(self) -> dict[str, Any]:
        """The judged quantities, JSON-safe (``to_dict`` without the time histories)."""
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
        """The paper's estimator at the settings' rate and tau_f for the model ``params, blowing``."""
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
        n_ctrl = int(round(s.duration * s.rate_hz))
        noise = controller_noise(n_ctrl, s.noise_deg, s.seed) if noise is None else np.asarray(noise, float)
        if noise.shape != (n_ctrl, 2):
            raise ValueError(f"noise must have shape ({n_ctrl}, 2)")
        c0 = float(blowing.C_mu0 if s.C_mu0 is None else s.C_mu0)
        run = simulate_closed_loop(params, tables, self.estimator(design_params, blowing), K, (phi0, gamma0),
                                   (phi_E, gamma_E), rate_hz=s.rate_hz, n_sub=int(s.n_sub), C_mu0=c0,
                                   cmu_max=s.cmu_max, noise=noise, effects=effects, t0=t0)
        return self._judge(run, label, phi_E, gamma_E, c0, float(t0))

    def _judge(self, run: ClosedLoopRun, label: str, phi_E: float, gamma_E: float, c0: float,
               t0: float) -> ClosedLoopPrediction:
        """Settling, blowing used and stops of a closed-loop run."""
        s = self.settings
        tr, cm, stop = run.trajectory, run.cmu, run.stop_index
        st = settling_time(tr.t, tr.phi - phi_E, tr.gamma - gamma_E, s.settle_phi_deg * DEG, s.settle_gamma_deg * DEG)
        return ClosedLoopPrediction(
            label=label, trajectory=tr, t_ctrl=run.t_ctrl, u=run.u, cmu=cm, x_hat=run.x_hat,
            phi_E=phi_E, gamma_E=gamma_E, settings=s, C_mu0=c0,
            settling_time=float("nan") if stop >= 0 else st,
            mean_cmu=float(np.mean(cm)), mean_abs_cmu=float(np.mean(np.abs(cm))),
            peak_cmu=float(np.max(np.abs(cm))),
            mean_slot=(float(np.mean(np.maximum(cm, 0.0))), float(np.mean(np.maximum(-cm, 0.0)))),
            stop_time=float(tr.t[stop] - t0) if stop >= 0 else float("nan"),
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
class RunComparison(ControlResult):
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

    @property
    def title(self) -> str:
        return f"closed-loop prediction against run {self.run_id}"

    def rows(self) -> list[tuple[str, str]]:
        return [("release phi, gamma [deg]", f"{fmt(self.release_deg[0])}, {fmt(self.release_deg[1])}"),
                ("rms phi, gamma [deg]", f"{fmt(self.rms_phi_deg)}, {fmt(self.rms_gamma_deg)}"),
                ("largest |phi|, |gamma| measured [deg]", f"{fmt(self.max_phi_deg)}, {fmt(self.max_gamma_deg)}"),
                ("mean |C_mu| measured, predicted [-]", f"{fmt(self.mean_abs_cmu[0])}, {fmt(self.mean_abs_cmu[1])}"),
                ("peak |C_mu| measured, predicted [-]", f"{fmt(self.peak_cmu[0])}, {fmt(self.peak_cmu[1])}"),
                ("settled measured, predicted", f"{self.settled[0]}, {self.settled[1]}")]

    def to_dict(self) -> dict[str, Any]:
        """Every field by name, JSON-safe."""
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
