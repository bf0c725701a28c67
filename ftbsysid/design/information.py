"""Fisher information of the free fit's dynamic parameters, now and with added runs.

The unknowns are those of the free fit (:mod:`ftbsysid.fits.free`): the varied global
parameters theta, the static table's modes z (prior N(0, I): the table's posterior
from its holds, over the region the runs visit) and per run its initial conditions and
suspension-clock offset. Each free run, simulated at the current estimate, gives its
whitened sensitivities G (the fit's own compiled sensitivities and weights), hence its
information ``G^T G`` over (theta, z, its own nuisances), and with its residuals'
autocovariance the coloured-residual sandwich (when the fit document does not give its
own coloured over white ratio). A hold measures
the table at its attitude, a linear function of z with the noise of a hold mean, so it
adds a rank-two term to the information of z. Runs add: the predicted covariance
after adding runs is the inverse of the summed information, marginal on theta.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np

from ftbsysid.fits.free import OutputErrorProblem, REGION_FRACTION, REGION_MAX_MODES, FreeRunData
from ftbsysid.model import kernel
from ftbsysid.model.effects import NO_EFFECTS_ARRAY
from ftbsysid.model.params import PACKED_NAMES
from ftbsysid.uncertainty.colored import ar_autocovariance, information_inverse, toeplitz_sandwich

#: Free runs whose sensitivities are computed in one compiled problem (memory: samples
#: x outputs x modes per batch).
BATCH_RUNS = 4
#: A simulated candidate run ends this far short of either stop [rad], as the fit's free
#: segment ends before the stop.
STOP_MARGIN = np.radians(1.0)
#: Shortest simulated candidate run [samples].
MIN_SAMPLES = 100
#: Step of the table modes' central differences [prior sigma]: small, because the
#: information is the local derivative (a prior sigma moves a divergent run's path far
#: outside the linear range).
MODE_STEP = 0.01


class BadDesignInput(ValueError):
    """A design input that cannot be used (an unknown parameter, a budget, an effect)."""


@dataclass(frozen=True)
class RunInfo:
    """Information of one free run over (theta, z, its own nuisances).

    Attributes
    ----------
    run_id : str
    M : ndarray
        (n_u + n_n, n_u + n_n) white information (whitened ``G^T G`` plus the clock prior).
    B : ndarray
        Same shape: the coloured-residual sandwich's middle term.
    n_n : int
        Its own nuisance parameters (the last ``n_n`` rows).
    phi, gamma : ndarray
        The simulated path [rad] (for the report).
    cmu : float
        Its blowing [-].
    """

    run_id: str
    M: np.ndarray
    B: np.ndarray
    n_n: int
    phi: np.ndarray
    gamma: np.ndarray
    cmu: float

    def reduced(self) -> np.ndarray:
        """Its white information on (theta, z) with its nuisances marginalised (Schur complement)."""
        n = self.M.shape[0] - self.n_n
        A, Bm, D = self.M[:n, :n], self.M[:n, n:], self.M[n:, n:]
        return A - Bm @ np.linalg.solve(D + 1e-12 * np.eye(self.n_n) * max(np.trace(D), 1.0), Bm.T)


@dataclass(frozen=True)
class Setting:
    """What the free runs are simulated with: the estimate, the tables, the modes.

    Attributes
    ----------
    names : tuple of str
        The varied global parameters, in the order of theta.
    theta : ndarray
        Packed model parameters (``PACKED_NAMES`` order) at the estimate [SI].
    tables : StaticTables
        Tables the runs fly on.
    modes : tuple
        Table modes (``TableMode``) [N m].
    outputs : tuple of str
        Fitted channels.
    sigma : ndarray
        Output noise of a new run [SI].
    clock_sigma : float
        Prior sigma of a new run's clock offset [s].
    dt : float
        Sample interval [s].
    duration : float
        Longest free motion of a new run [s].
    mode_packed : tuple
        The modes as packed tables (``PackedTables``), to evaluate them at a hold.
    """

    names: tuple[str, ...]
    theta: np.ndarray
    tables: Any
    modes: tuple[Any, ...]
    outputs: tuple[str, ...]
    sigma: np.ndarray
    clock_sigma: float
    dt: float
    duration: float
    mode_packed: tuple[Any, ...] = ()

    @property
    def vary(self) -> list[int]:
        """Indices of the varied parameters in the packed vector."""
        return [PACKED_NAMES.index(n) for n in self.names]

    @property
    def n_u(self) -> int:
        """Number of (theta, z) unknowns."""
        return len(self.names) + len(self.modes)

    def problem(self, data: list[FreeRunData], modes: Sequence[Any] | None = None,
                eff: np.ndarray = NO_EFFECTS_ARRAY) -> OutputErrorProblem:
        """The free fit's problem over ``data`` (no mode fitted, clock offsets on)."""
        return OutputErrorProblem(data, self.tables, self.theta, self.vary, self.outputs,
                                  self.modes if modes is None else modes, 0, eff, True)


def candidate_run(setting: Setting, run_id: str, phi0: float, gamma0: float, cmu: float,
                  eff: np.ndarray = NO_EFFECTS_ARRAY) -> tuple[FreeRunData, np.ndarray]:
    """A free run released at (phi0, gamma0) [rad] with blowing ``cmu``, simulated at the
    estimate up to ``STOP_MARGIN`` short of a stop; returns the run (its outputs as data)
    and its initial conditions."""
    n = int(round(setting.duration / setting.dt))
    d = FreeRunData(run_id=run_id, path=run_id, t0=0.0, t=np.arange(n) * setting.dt,
                    y=np.zeros((n, len(setting.outputs))), cmu=np.full(n, float(cmu)),
                    x0=np.array([phi0, gamma0, 0.0, 0.0]), sigma=setting.sigma, t_stop=None,
                    clock_sigma=setting.clock_sigma, cmu_pre=float(cmu))
    ic = np.array([phi0, gamma0, 0.0, 0.0])
    prob = setting.problem([d], modes=(), eff=eff)
    x = np.concatenate([setting.theta[setting.vary], ic, [0.0]])
    y = prob.outputs(x)
    th = setting.theta
    lim = np.array([th[PACKED_NAMES.index("phi_limit")], th[PACKED_NAMES.index("gamma_limit")]]) - STOP_MARGIN
    ip, ig = setting.outputs.index("phi"), setting.outputs.index("gamma")
    out = (np.abs(y[:, ip]) >= lim[0]) | (np.abs(y[:, ig]) >= lim[1]) | ~np.all(np.isfinite(y), axis=1)
    end = int(np.argmax(out)) if out.any() else n
    end = max(end, MIN_SAMPLES)
    d = replace(d, t=d.t[:end], y=y[:end], cmu=d.cmu[:end])
    return d, ic


def run_information(setting: Setting, data: Sequence[FreeRunData], ics: np.ndarray, shifts: np.ndarray,
                    sandwich: bool = True) -> list[RunInfo]:
    """Information of each run at the estimate (:class:`RunInfo`).

    Parameters
    ----------
    setting : Setting
    data : sequence of FreeRunData
        The runs (measured ones, or candidates from :func:`candidate_run`).
    ics : ndarray
        (n, 4) initial conditions [rad, rad/s].
    shifts : ndarray
        (n,) clock offsets [s].
    sandwich : bool
        Also the coloured-residual sandwich, from each run's own residual at the
        estimate (measured runs); without, ``B`` is the white information (candidates,
        whose prediction carries the measured runs' inflation instead).

    Returns
    -------
    list of RunInfo
    """
    out: list[RunInfo] = []
    ng, K = len(setting.names), len(setting.modes)
    for b in range(0, len(data), BATCH_RUNS):
        batch = list(data[b: b + BATCH_RUNS])
        prob = setting.problem(batch)
        x = np.concatenate([setting.theta[setting.vary], np.asarray(ics[b: b + len(batch)], float).ravel(),
                            np.asarray(shifts[b: b + len(batch)], float)])
        S = prob.sensitivities(x, np.full(prob.n_x, 1e-6))
        Sz = prob.mode_sensitivities(x, range(K), step=MODE_STEP) if K else np.zeros((S.shape[0], prob.no, 0))
        resid = (prob.y - prob.outputs(x)) * prob.w
        for r, d in enumerate(batch):
            a, e = prob.offsets[r], prob.offsets[r + 1]
            j = ng + 4 * r
            cols = [S[a:e, :, :ng], Sz[a:e], S[a:e, :, j:j + 4], S[a:e, :, prob.i_s + r: prob.i_s + r + 1]]
            G = np.concatenate(cols, axis=2) * prob.w[a:e, :, None]
            M = np.einsum("nap,naq->pq", G, G)
            Bm = toeplitz_sandwich(G, ar_autocovariance(resid[a:e])[0]) if sandwich else M.copy()
            prior = 1.0 / d.clock_sigma ** 2
            M[-1, -1] += prior
            if sandwich:
                Bm[-1, -1] += prior
            out.append(RunInfo(d.run_id, M, Bm, 5, d.y[:, setting.outputs.index("phi")].copy(),
                               d.y[:, setting.outputs.index("gamma")].copy(), float(d.cmu0)))
    return out


def hold_columns(setting: Setting, phi: float, gamma: float, cmu: float, sigma: np.ndarray) -> np.ndarray:
    """(n_u, 2) whitened sensitivity of a hold's mean M_phi and M_gamma to (theta, z):
    zero on theta, the modes' values at the hold on z, over the hold's noise ``sigma``
    (2,) [N m]."""
    U = np.zeros((setting.n_u, 2))
    ng = len(setting.names)
    for k, pk in enumerate(setting.mode_packed):
        a0, b0, fa, fb = kernel.eval_table(pk.phi, pk.gamma, pk.cmu, pk.coef, pk.k0, float(phi), float(gamma),
                                           float(cmu))
        U[ng + k] = [(a0 + fa) / sigma[0], (b0 + fb) / sigma[1]]
    return U


@dataclass(frozen=True)
class Information:
    """The summed information of a campaign and what it predicts.

    Attributes
    ----------
    ng : int
        Number of global parameters (the first rows).
    F : ndarray
        (n_u, n_u) white information on (theta, z), nuisances marginalised, with the
        table prior and any hold terms.
    inflation : ndarray
        (ng,) coloured over white sigma of the current campaign per parameter (the
        fit's coloured-residual correction, carried to the prediction).
    """

    ng: int
    F: np.ndarray
    inflation: np.ndarray = field(default_factory=lambda: np.ones(0))

    def covariance(self) -> np.ndarray:
        """Predicted white covariance of (theta, z) [SI^2, -]."""
        return information_inverse(self.F)

    def sigma(self, C: np.ndarray | None = None) -> np.ndarray:
        """Predicted sigma of theta [SI] (coloured-residual inflation applied)."""
        C = self.covariance() if C is None else C
        return self.inflation * np.sqrt(np.clip(np.diag(C)[: self.ng], 0.0, None))

    def table_share(self) -> np.ndarray:
        """The table's share of each sigma [SI]: sqrt(total variance - variance with the
        table known)."""
        g = slice(0, self.ng)
        held = np.diag(information_inverse(self.F[g, g]))
        tot = np.diag(self.covariance())[g]
        return self.inflation * np.sqrt(np.clip(tot - held, 0.0, None))

    def with_run(self, info: RunInfo) -> "Information":
        """This information plus a free run's."""
        return replace(self, F=self.F + info.reduced())

    def with_hold(self, U: np.ndarray) -> "Information":
        """This information plus a hold's (columns from :func:`hold_columns`)."""
        return replace(self, F=self.F + U @ U.T)


def summed_information(ng: int, K: int, runs: Sequence[RunInfo]) -> Information:
    """White information of the runs with the table prior N(0, I) on z."""
    F = np.zeros((ng + K, ng + K))
    F[ng:, ng:] += np.eye(K)
    for r in runs:
        F += r.reduced()
    return Information(ng, F, np.ones(ng))


def coloured_covariance(ng: int, K: int, runs: Sequence[RunInfo]) -> tuple[np.ndarray, np.ndarray]:
    """Coloured (sandwich) and white covariance of theta over all unknowns jointly, as the
    free fit computes its bound: ``M^-1 B M^-1`` with the priors in both."""
    n_u = ng + K
    n = n_u + sum(r.n_n for r in runs)
    M = np.zeros((n, n))
    B = np.zeros((n, n))
    M[ng:n_u, ng:n_u] = np.eye(K)
    B[ng:n_u, ng:n_u] = np.eye(K)
    o = n_u
    for r in runs:
        idx = np.r_[0:n_u, o:o + r.n_n]
        M[np.ix_(idx, idx)] += r.M
        B[np.ix_(idx, idx)] += r.B
        o += r.n_n
    Mi = information_inverse(M)
    cov = Mi @ B @ Mi
    return cov[:ng, :ng], Mi[:ng, :ng]
