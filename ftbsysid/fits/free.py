"""Free-motion fit: output-error least squares of the damping derivatives and lags.

Paper Section V: C_pd, C_gd, C_pdd, D_pd, D_gd, D_gdd, tau_phi and tau_gamma are fitted
to the phi and gamma histories of all free runs at once, from release to just before
the stop, with the static tables and the blowing lags identified beforehand. The
initial attitude and rates of each run are nuisance parameters.

Shape (scikit-learn's habit): settings in ``FreeFit(...)``, data in ``.fit(...)``,
results in the returned :class:`FreeFitResult` and on the estimator as ``result_``.

Numerics. Every residual evaluation is one compiled call simulating all runs. Without
dynamic effects (the normal case) the model is RK4 with steps of up to ``_KMAX`` sample
intervals where the input is constant (``OutputErrorProblem.step_intervals``; outputs in between by
cubic Hermite interpolation, a model error below 1e-4 of the noise) and the Jacobian of
the global parameters and of every run's initial conditions comes from the forward
sensitivities integrated in the same compiled pass
(:func:`ftbsysid.model.simulate.simulate_sens_raw`: exact derivatives of the discrete
solution). With effects (gap diagnosis) the model is RK4 on the sample grid
(:func:`ftbsysid.model.simulate_many_raw`) and the Jacobian finite differences in
batches: all perturbed parameter vectors of the global parameters in one call, the
initial conditions run by run (they touch only their own run). The table modes are
differenced in both cases, by linear combination of the packed table coefficients (the
Hermite coefficients are linear in the node values). MINPACK's Levenberg-Marquardt
(scipy) does the rest.

Uncertainty. Sigma = Cramer-Rao bound with Morelli and Klein's coloured-residual
correction (:mod:`ftbsysid.uncertainty.colored`). The static table is uncertain too (the
GP posterior of the static database): by default its modes over the region the free runs
visit (nearly complete: all but 1e-6 of the variance) are rotated onto the directions
these runs inform (``_informed_rotation``); those are fitted jointly with a N(0, 1) prior
each, so their uncertainty is part of the bound, and the others, which move the outputs
little, are propagated to first order (d theta / d z = -(S^T W S)^-1 S^T W dy/dz), as
all modes are with ``refine_static=False``. A bootstrap over runs is a second opinion.
Measured on synthetic campaigns through the whole measurement chain
(tests/uncertainty): with the true tables 62 to 80 % of 50 realisations within 1 sigma
for every parameter; with tables from sparse holds 67 % within 1 sigma and 89 % within 2,
pooled over 8 realisations (largest deviation 4.2 sigma).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.fits.result import (
    Estimate,
    FitInfo,
    FitResult,
    Provenance,
    correlation_warnings,
)
from ftbsysid.fits.step import first_order_lag
from ftbsysid.model import ModelParams, StaticTables, kernel
from ftbsysid.model.params import FREE_FIT_NAMES, PACKED_NAMES, UNITS
from ftbsysid.model.simulate import (
    sensitivities_supported,
    simulate_many_raw,
    simulate_raw,
    simulate_sens_raw,
)
from ftbsysid.model.tables import PackedTables
from ftbsysid.uncertainty.colored import correlation, cramer_rao

#: Output channels a free fit can use, and their column in the simulator output.
OUTPUT_COLUMNS = {"phi": 0, "gamma": 1, "gamma_dd": 5, "M_phi": 10, "M_gamma": 11}
_NX = 4  # nuisance parameters per run: phi0, gamma0, phi_d0, gamma_d0
NUISANCE_SCALE = (0.01, 0.01, 0.05, 0.05)
_EQ_COLUMNS = ("phi", "gamma", "phi_d", "gamma_d", "phi_dd", "gamma_dd", "M_phi", "M_gamma")
#: Outputs logged by the suspension computer, whose clock is aligned to the acquisition
#: clock through the sync line only to a fraction of a sample: a per-run time offset of
#: these channels is a nuisance parameter of the fit (``FreeFit(clock_offsets=True)``).
SUSPENSION_OUTPUTS = ("gamma", "gamma_dd")
#: Prior sigma of that offset [s] when the run has no clock alignment to tell it
#: (half a millisecond: a loose bound for sync lines sampled at 1 kHz or faster).
CLOCK_OFFSET_PRIOR_S = 5e-4


def clock_offset_sigma(run: Any, t_acq: float, computer: str = "suspension") -> float:
    """Uncertainty of a computer's aligned time base at acquisition time ``t_acq`` [s].

    From the sync-line fit (:meth:`ftbsysid.ingest.clocks.ClockAlignment.stderr_at`):
    the residual rms of the matched transitions over their number, plus the drift's
    share away from their centre. On 36 synthetic runs the actual error at the free
    segments' middle had a spread of 0.063 ms for a median predicted 0.053 ms (before
    the drift share). ``CLOCK_OFFSET_PRIOR_S`` when the run carries no alignment.
    """
    c = getattr(getattr(run, "meta", None), "clocks", {}).get(computer)
    if c is None:
        return CLOCK_OFFSET_PRIOR_S
    se = c.stderr_at(t_acq)
    if not math.isfinite(se) or se <= 0:
        return CLOCK_OFFSET_PRIOR_S
    return float(max(se, 1e-7))


class FreeFitError(ValueError):
    """The free runs cannot be fitted (no free segment, too short, ...)."""


# ---------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FreeRunData:
    """One free run, ready for the fitter.

    Attributes
    ----------
    run_id, path : str
    t0 : float
        Acquisition time of the first fitted sample (the release) [s].
    t : ndarray
        Uniform grid from 0 [s].
    y : ndarray
        (N, no) measured outputs [SI].
    cmu : ndarray
        (N,) blowing command [-].
    x0 : ndarray
        (4,) first guess of phi0, gamma0, phi_d0, gamma_d0 [rad, rad/s].
    sigma : ndarray
        (no,) noise of each output from the locked segment before release [SI].
    t_stop : float or None
        Measured time of the stop after release [s], None if the run did not stop.
    eq : mapping
        Measured channels for the equation-error start (may be empty).
    clock_sigma : float
        Uncertainty of the suspension computer's time base against the acquisition
        clock over this run [s] (:func:`clock_offset_sigma`): the prior sigma of the
        run's clock-offset nuisance parameter.
    cmu_pre : float or None
        Blowing command held while the model was locked before release [-]: the lags
        start steady at it. None: ``cmu[0]`` (a free run's blowing is constant; a
        closed-loop run's controller switches on at release, from no blowing).
    """

    run_id: str
    path: str
    t0: float
    t: np.ndarray
    y: np.ndarray
    cmu: np.ndarray
    x0: np.ndarray
    sigma: np.ndarray
    t_stop: float | None
    eq: Mapping[str, np.ndarray] = field(default_factory=dict)
    clock_sigma: float = CLOCK_OFFSET_PRIOR_S
    cmu_pre: float | None = None

    @property
    def cmu0(self) -> float:
        """Blowing the lags are steady at when the run starts [-] (see ``cmu_pre``)."""
        return float(self.cmu[0] if self.cmu_pre is None else self.cmu_pre)

    def head(self, fraction: float) -> "FreeRunData":
        """The first ``fraction`` of the run (at least 100 samples)."""
        n = max(100, int(round(fraction * self.t.size)))
        if n >= self.t.size:
            return self
        return replace(self, t=self.t[:n], y=self.y[:n], cmu=self.cmu[:n],
                       eq={k: v[:n] for k, v in self.eq.items()})


def _noise(x: np.ndarray) -> float:
    """Noise level of a channel: std of the locked record, or from second differences."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size < 20:
        return float("nan")
    d2 = np.diff(x, 2)
    # white noise: var(d2) = 6 var(x); median absolute deviation for robustness
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def prepare_free_runs(runs: Sequence[Any], outputs: Sequence[str] = ("phi", "gamma"),
                      maskable: Sequence[str] = ()) -> list[FreeRunData]:
    """Free segments of ``runs`` (``kind`` free or closed_loop) as :class:`FreeRunData`.

    Masked (NaN) samples of an output are an error, except in the ``maskable`` outputs,
    where they stay NaN (the caller gives them no weight)."""
    out = []
    for run in runs:
        if run.kind not in ("free", "closed_loop"):
            raise FreeFitError(f"{run.meta.path}: run {run.run_id} is a {run.kind} run, not a free run")
        try:
            seg = run.free_segment()
        except KeyError as e:
            raise FreeFitError(f"{run.meta.path}: {e.args[0]}") from None
        if len(seg) < 50:
            raise FreeFitError(f"{run.meta.path}: free segment of run {run.run_id} too short ({len(seg)} samples)")
        t = seg["t"].to_numpy()
        dt = float(np.median(np.diff(t)))
        # The simulation runs on a uniform grid: a gap (dropped samples) would shift the
        # measured time history against the model's.
        jump = np.flatnonzero(np.diff(t) > 1.5 * dt)
        if jump.size:
            raise FreeFitError(f"{run.meta.path}: run {run.run_id}: {jump.size} gap(s) in time in the free "
                               f"segment (first after t={t[jump[0]]:.4f} s); the free fit needs uniform sampling")
        y = np.column_stack([seg[k].to_numpy(float) for k in outputs])
        strict = [i for i, k in enumerate(outputs) if k not in maskable]
        bad = ~np.all(np.isfinite(y[:, strict]), axis=1)
        if bad.any():
            raise FreeFitError(f"{run.meta.path}: run {run.run_id}: {int(bad.sum())} masked (NaN) samples of "
                               f"{', '.join(outputs)} in the free segment (first at t={t[bad][0]:.4f} s; "
                               "clipped or missing data, see the run's warnings); the free fit needs them all")
        try:
            locked = run.segment("locked")
        except KeyError:
            locked = seg.iloc[:0]
        sig = []
        for k in outputs:
            s = _noise(locked[k].to_numpy()) if len(locked) >= 50 else float("nan")
            if not math.isfinite(s) or s <= 0:
                s = _noise(seg[k].to_numpy())
            sig.append(max(s, 1e-12))
        pre = locked.iloc[-200:] if len(locked) else seg.iloc[:5]
        x0 = np.array([pre["phi"].mean(), pre["gamma"].mean(), 0.0, 0.0])
        # the blowing before release sets the lags' start: a closed-loop run's controller
        # switches on at release (its first command is not what the lags were steady at)
        c_pre = pre["cmu_command"].to_numpy(float)
        c_pre = c_pre[np.isfinite(c_pre)]
        cmu_pre = float(np.median(c_pre[-50:])) if len(locked) and c_pre.size else None
        t_stop = run.meta.event("stop")
        eq = {k: seg[k].to_numpy(float) for k in _EQ_COLUMNS if k in seg}
        out.append(FreeRunData(
            run_id=run.run_id, path=str(run.meta.path), t0=float(t[0]),
            t=np.arange(t.size) * dt, y=y, cmu=np.ascontiguousarray(seg["cmu_command"].to_numpy(float)),
            x0=x0, sigma=np.array(sig), t_stop=None if t_stop is None else float(t_stop - t[0]), eq=eq,
            clock_sigma=clock_offset_sigma(run, 0.5 * float(t[0] + t[-1])), cmu_pre=cmu_pre,
        ))
    return out


def base_params_from_run(run: Any, **overrides: float) -> ModelParams:
    """Model parameters with the rig constants of a run's ``/rig`` group."""
    rig = run.meta.rig
    names = {
        "I_Mx": "I_Mx_kgm2", "I_My": "I_My_kgm2", "I_Mz": "I_Mz_kgm2", "I_Mxz": "I_Mxz_kgm2",
        "I_A": "I_A_kgm2", "k_G": "k_G_Nm", "k_T": "k_T_Nm", "C_F": "C_F_Nms", "D_F": "D_F_Nms",
        "phi_limit": "phi_limit", "gamma_limit": "gamma_limit",
    }
    vals = {k: float(rig[v]) for k, v in names.items() if v in rig and rig[v] is not None}
    vals.update(overrides)
    return ModelParams().replace(**vals)


def default_parameters(base: ModelParams, names: Sequence[str] = FREE_FIT_NAMES):
    """lmfit Parameters of a free fit: generic starting values (not the paper's), bounds
    that keep the model physical, everything else fixed at ``base``.

    The apparent-mass terms must leave the effective inertias positive:
    C_pdd < I_Mx and D_gdd < min(I_My, I_Mz).
    """
    import lmfit

    p = lmfit.Parameters()
    start = {"C_pd": 0.0, "C_gd": 0.0, "C_pdd": 0.0, "D_pd": 0.0, "D_gd": 0.0, "D_gdd": 0.0,
             "tau_phi": 0.03, "tau_gamma": 0.03}
    for n in PACKED_NAMES:
        v = float(getattr(base, n))
        p.add(n, value=start.get(n, v) if n in names else v, vary=n in names)
    p["tau_phi"].set(min=1e-3, max=1.0)
    p["tau_gamma"].set(min=1e-3, max=1.0)
    p["tau_l"].set(min=1e-3, max=1.0)
    p["tau_n"].set(min=1e-3, max=1.0)
    p["C_pdd"].set(max=0.9 * base.I_Mx)
    p["D_gdd"].set(max=0.9 * min(base.I_My, base.I_Mz))
    return p


# ---------------------------------------------------------------------------------------
# the problem: residuals and Jacobian
# ---------------------------------------------------------------------------------------
def _mode_arrays(m: Any) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(m, "M_phi"):
        return np.asarray(m.M_phi, float), np.asarray(m.M_gamma, float)
    a, b = m
    return np.asarray(a, float), np.asarray(b, float)


#: Longest RK4 step of the free fit's model in sample intervals (without dynamic
#: effects; ``OutputErrorProblem.step_intervals``). Inside a step the outputs are the cubic
#: Hermite interpolant of the step's end states and slopes; where the input changes
#: or a stop is crossed the step is one interval, as in ``simulate``. Measured against
#: RK4 at a quarter of the sample interval on the benchmark campaign (1 kHz,
#: benchmarks/fit_free_vs_reference.py, tests/model/test_simulate.py): at 8 intervals
#: the largest error in phi and gamma is 2e-5 of the noise sigma at the truth, 5e-3
#: with C_pdd = 0.9 I_Mx (the step rule then takes 3 intervals: 7e-5).
_KMAX = 8


class OutputErrorProblem:
    """Residuals and sensitivities of the output-error problem over all runs."""

    def __init__(self, data: list[FreeRunData], tables: StaticTables, theta: np.ndarray,
                 vary: list[int], outputs: Sequence[str], modes: Sequence[Any], n_z: int,
                 eff: np.ndarray, clock_offsets: bool = False):
        self.data = data
        self.tables = tables
        self.theta0 = theta.copy()
        self.vary = vary
        self.cols = [OUTPUT_COLUMNS[k] for k in outputs]
        self.no = len(self.cols)
        pk = tables.packed()
        self.pk = pk
        self._coef0: np.ndarray | None = None  # copied only when a table mode is fitted
        self.modes = [StaticTables(tables.phi, tables.gamma, tables.cmu, *_mode_arrays(m)) for m in modes]
        self.mode_coef = [np.array(m.packed().coef) for m in self.modes]
        self.n_z = n_z  # fitted modes (the first n_z)
        self.eff = eff
        self.t_cat = np.ascontiguousarray(np.concatenate([d.t for d in data]))
        self.c_cat = np.ascontiguousarray(np.concatenate([d.cmu for d in data]))
        self.offsets = np.zeros(len(data) + 1, np.int64)
        self.offsets[1:] = np.cumsum([d.t.size for d in data])
        self.y = np.concatenate([d.y for d in data])
        self.w = np.concatenate([np.broadcast_to(1.0 / d.sigma, d.y.shape) for d in data])
        self.n_g = len(vary)
        self.n_runs = len(data)
        # columns (of the fitted outputs) that a suspension-clock offset shifts
        self.shift_cols = [i for i, k in enumerate(outputs) if k in SUSPENSION_OUTPUTS] if clock_offsets else []
        self.n_s = self.n_runs if self.shift_cols else 0
        self.s_prior = np.array([d.clock_sigma for d in data], float) if self.n_s else np.zeros(0)
        self.n_x = self.n_g + _NX * self.n_runs + n_z + self.n_s
        self.nfev = 0
        self.nsens = 0  # simulations with forward sensitivities
        self._vary = np.asarray(vary, np.int64)
        self._cols = np.asarray(self.cols, np.int64)
        #: longest RK4 step of the fit's model, in sample intervals (see ``step_intervals``)
        self.kmax = _KMAX
        self._h = max((float(d.t[1] - d.t[0]) for d in data if len(d.t) > 1), default=1e-3)

    @property
    def coef0(self) -> np.ndarray:
        """A copy of the packed table coefficients (true tables can be large: made on
        first use)."""
        if self._coef0 is None:
            self._coef0 = np.array(self.pk.coef)
        return self._coef0

    # -- x = [global (vary), nuisance per run (4), z (n_z), clock offset per run (n_s)] --
    @property
    def i_z(self) -> int:
        """Index of the first table-mode coefficient in x."""
        return self.n_g + _NX * self.n_runs

    @property
    def i_s(self) -> int:
        """Index of the first clock offset in x."""
        return self.i_z + self.n_z

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        th = self.theta0.copy()
        th[self.vary] = x[: self.n_g]
        ic = x[self.n_g: self.i_z].reshape(self.n_runs, _NX)
        z = x[self.i_z: self.i_s]
        return th, ic, z

    def clock_shifts(self, x: np.ndarray) -> np.ndarray:
        """Per-run time offsets of the suspension channels [s] (empty when not fitted)."""
        return x[self.i_s: self.i_s + self.n_s]

    def _time_derivative(self, y: np.ndarray) -> np.ndarray:
        """d/dt of the shifted output columns, run by run (central differences)."""
        out = np.zeros((y.shape[0], len(self.shift_cols)))
        for r in range(self.n_runs):
            a, b = self.offsets[r], self.offsets[r + 1]
            dt = float(self.data[r].t[1] - self.data[r].t[0])
            out[a:b] = np.gradient(y[a:b][:, self.shift_cols], dt, axis=0)
        return out

    def _shift(self, y: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Outputs seen through a clock offset s_r of run r: y(t + s_r) ~ y + s_r dy/dt
        (s is a fraction of a sample, where the first-order shift is exact enough)."""
        if not self.n_s or not np.any(s):
            return y
        y = y.copy()
        dy = self._time_derivative(y)
        per_sample = np.repeat(s, np.diff(self.offsets))
        y[:, self.shift_cols] += per_sample[:, None] * dy
        return y

    def packed(self, z: np.ndarray) -> PackedTables:
        if z.size == 0 or not np.any(z):
            return self.pk
        coef = self.coef0.copy()
        for k, zk in enumerate(z):
            coef += zk * self.mode_coef[k]
        return PackedTables(self.pk.phi, self.pk.gamma, self.pk.cmu, coef, self.pk.k0)

    def _mode_step(self, pk: PackedTables, x0s: np.ndarray, ic: np.ndarray, k: int,
                   dz: float) -> tuple[PackedTables, np.ndarray]:
        """``pk`` and ``x0s`` (those of some z) with mode k moved by dz more: the packed
        coefficients and the steady lags are linear in z, so one mode's share is added
        (O(1) in the number of modes, where ``packed``/``x0s`` of the new z are O(n))."""
        m = self.modes[k].packed()
        x0 = x0s.copy()
        for r in range(self.n_runs):
            a0, b0, fa, fb = kernel.eval_table(m.phi, m.gamma, m.cmu, m.coef, m.k0, float(ic[r, 0]),
                                                float(ic[r, 1]), self.data[r].cmu0)
            x0[r, 4:8] += dz * np.array([a0, b0, fa, fb])
        return PackedTables(pk.phi, pk.gamma, pk.cmu, pk.coef + dz * self.mode_coef[k], pk.k0), x0

    def x0_run(self, r: int, ic_r: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Initial state of run r: attitude and rates from ic_r, lags steady at the
        release attitude (the model was locked there), on the table moved by z."""
        d = self.data[r]
        phi0, gam0, c0 = ic_r[0], ic_r[1], d.cmu0
        # M_AS and F of the table in one compiled call (the values tables.M_AS and
        # tables.F give: the same interpolant)
        pk = self.pk
        m1, m2, f1, f2 = kernel.eval_table(pk.phi, pk.gamma, pk.cmu, pk.coef, pk.k0, float(phi0), float(gam0),
                                            float(c0))
        for k, zk in enumerate(z):
            if zk:
                # a mode moves the total moment: its cmu = 0 part feeds lambda, the rest zeta
                mk = self.modes[k].packed()
                a0, b0, fa, fb = kernel.eval_table(mk.phi, mk.gamma, mk.cmu, mk.coef, mk.k0, float(phi0),
                                                    float(gam0), float(c0))
                m1, m2 = m1 + zk * a0, m2 + zk * b0
                f1, f2 = f1 + zk * fa, f2 + zk * fb
        x0 = np.zeros(10)
        x0[:8] = [phi0, gam0, ic_r[2], ic_r[3], float(m1), float(m2), float(f1), float(f2)]
        return x0

    def x0s(self, ic: np.ndarray, z: np.ndarray) -> np.ndarray:
        return np.vstack([self.x0_run(r, ic[r], z) for r in range(self.n_runs)])

    def simulate(self, thetas: np.ndarray, pk: PackedTables, x0s: np.ndarray) -> np.ndarray:
        """(m, N_total, no) outputs for m parameter vectors."""
        m = thetas.shape[0]
        out = np.empty((m, self.t_cat.size, kernel.N_OUT))
        stops = np.empty((m, self.n_runs), np.int64)
        simulate_many_raw(np.ascontiguousarray(thetas), pk, self.t_cat, self.c_cat, self.offsets,
                          np.ascontiguousarray(x0s), self.eff, out, stops)
        self.nfev += m
        return out[:, :, self.cols]

    def simulate_run(self, r: int, theta: np.ndarray, pk: PackedTables, x0: np.ndarray) -> np.ndarray:
        a, b = self.offsets[r], self.offsets[r + 1]
        out = np.empty((b - a, kernel.N_OUT))
        simulate_raw(theta, pk, self.t_cat[a:b], self.c_cat[a:b], np.ascontiguousarray(x0), self.eff, out)
        self.nfev += 1
        return out[:, self.cols]

    def analytic(self) -> bool:
        """Whether the Jacobian comes from the forward sensitivities (no dynamic effect
        in the model) rather than from finite differences."""
        return sensitivities_supported(self.eff)

    def step_intervals(self, th: np.ndarray) -> int:
        """RK4 step of the fit's model in sample intervals for parameters ``th``: at most
        ``kmax``, at most half the shortest |lag| and a quarter of the inverse of the
        fastest damping rate (|C_pd - C_F| / (I_Mx - C_pdd), |D_gd - D_F| / (min(I_My,
        I_Mz) - D_gdd)); 1 with dynamic effects (their delays and histories live on the
        sample grid). Model error of these steps against the fine-step model: see
        ``_KMAX``."""
        if self.kmax <= 1 or not self.analytic():
            return 1
        K = kernel
        # |tau|: the unbounded Levenberg-Marquardt may try a negative lag (a growing mode
        # of the same rate)
        tau = min(abs(th[K.P_TAU_PHI]), abs(th[K.P_TAU_GAMMA]), abs(th[K.P_TAU_L]), abs(th[K.P_TAU_N]))
        a = th[K.P_I_MX] - th[K.P_C_PDD]
        c = min(th[K.P_I_MY], th[K.P_I_MZ]) - th[K.P_D_GDD]
        if not (tau > 0 and a > 0 and c > 0):
            return 1
        rate = max(abs(th[K.P_C_PD] - th[K.P_C_F]) / a, abs(th[K.P_D_GD] - th[K.P_D_F]) / c, 1e-12)
        hmax = min(0.5 * tau, 0.25 / rate)
        return int(max(1, min(self.kmax, math.floor(hmax / self._h + 1e-9))))

    def _sens_pass(self, th: np.ndarray, pk: PackedTables, x0s: np.ndarray, sens: bool = True,
                   kmax: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One compiled pass over all runs: outputs (N_total, no) and, with ``sens``, their
        derivatives (N_total, no, n_g + 4) by the globals and each run's own initial
        conditions (:func:`ftbsysid.model.simulate.simulate_sens_raw`)."""
        n = self.t_cat.size
        out = np.empty((n, kernel.N_OUT))
        vary = self._vary if sens else self._vary[:0]
        sout = np.empty((n, self.no, vary.size + (_NX if sens else 0)))
        stops = np.empty(self.n_runs, np.int64)
        simulate_sens_raw(th, pk, self.t_cat, self.c_cat, self.offsets, np.ascontiguousarray(x0s), vary,
                          self._cols, out, sout, stops, kmax=self.step_intervals(th) if kmax is None else kmax,
                          initial_conditions=sens)
        if sens:
            self.nsens += 1
        else:
            self.nfev += 1
        return out[:, self.cols], sout

    def _model(self, th: np.ndarray, pk: PackedTables, x0s: np.ndarray) -> np.ndarray:
        """The fit's model outputs (N_total, no): RK4 on the sample grid, or, without
        dynamic effects and with ``kmax`` > 1, RK4 steps of up to ``kmax`` samples with
        the outputs interpolated in between (``simulate_sens_raw``)."""
        if self.step_intervals(th) > 1:
            return self._sens_pass(th, pk, x0s, sens=False)[0]
        return self.simulate(th[None, :], pk, x0s)[0]

    def outputs(self, x: np.ndarray) -> np.ndarray:
        th, ic, z = self.split(x)
        return self._shift(self._model(th, self.packed(z), self.x0s(ic, z)), self.clock_shifts(x))

    def prior_residuals(self, x: np.ndarray) -> np.ndarray:
        """Prior residuals: z ~ N(0, 1), clock offset of run r ~ N(0, clock_sigma_r^2)."""
        return np.concatenate([x[self.i_z: self.i_s], self.clock_shifts(x) / self.s_prior])

    def prior_information(self) -> np.ndarray:
        """Information matrix of those priors, (n_x, n_x)."""
        P = np.zeros((self.n_x, self.n_x))
        iz = np.arange(self.i_z, self.i_s)
        P[iz, iz] = 1.0
        i_s = np.arange(self.i_s, self.i_s + self.n_s)
        P[i_s, i_s] = 1.0 / self.s_prior ** 2
        return P

    def residual(self, x: np.ndarray) -> np.ndarray:
        """Weighted residuals (y - model) / sigma, then the prior residuals."""
        r = ((self.y - self.outputs(x)) * self.w).ravel()
        return np.concatenate([r, self.prior_residuals(x)]) if self.n_z or self.n_s else r

    def sensitivities(self, x: np.ndarray, steps: np.ndarray, central: bool = False) -> np.ndarray:
        """d(model output)/dx, unweighted, (N_total, no, n_x).

        Without dynamic effects: the globals and initial conditions from the forward
        sensitivities of one compiled pass (``steps`` and ``central`` do not matter for
        them), the table modes by forward differences. With effects: all by finite
        differences (central with ``central``), the globals in one batched call and the
        initial conditions run by run."""
        th, ic, z = self.split(x)
        pk = self.packed(z)
        x0s = self.x0s(ic, z)
        S = np.zeros((self.t_cat.size, self.no, self.n_x))
        # (the clock shift of the outputs is a fraction of a sample: its effect on the
        # other sensitivities is second order and left out)
        if self.analytic():
            # forward sensitivities: globals and initial conditions in one pass (exact
            # derivatives of the discrete solution: no step, no difference error)
            base, so = self._sens_pass(th, pk, x0s)
            S[:, :, : self.n_g] = so[:, :, : self.n_g]
            for r in range(self.n_runs):
                a, b = self.offsets[r], self.offsets[r + 1]
                j = self.n_g + _NX * r
                S[a:b, :, j: j + _NX] = so[a:b, :, self.n_g:]
            for k in range(self.n_z):
                j = self.i_z + k
                S[:, :, j] = (self._model(th, *self._mode_step(pk, x0s, ic, k, steps[j])) - base) / steps[j]
            if self.n_s:
                dy = self._time_derivative(base)
                for r in range(self.n_runs):
                    a, b = self.offsets[r], self.offsets[r + 1]
                    S[a:b, self.shift_cols, self.i_s + r] = dy[a:b]
            return S
        signs = (1.0, -1.0) if central else (1.0,)
        base = None if central else self.simulate(th[None, :], pk, x0s)[0]
        # global parameters: one batched call
        if self.n_g:
            outs = []
            for sgn in signs:
                thetas = np.repeat(th[None, :], self.n_g, axis=0)
                for j, idx in enumerate(self.vary):
                    thetas[j, idx] += sgn * steps[j]
                outs.append(self.simulate(thetas, pk, x0s))
            for j in range(self.n_g):
                if central:
                    S[:, :, j] = (outs[0][j] - outs[1][j]) / (2 * steps[j])
                else:
                    S[:, :, j] = (outs[0][j] - base) / steps[j]
        # nuisance parameters: run by run (each touches only its own run)
        for r in range(self.n_runs):
            a, b = self.offsets[r], self.offsets[r + 1]
            for k in range(_NX):
                j = self.n_g + _NX * r + k
                ys = []
                for sgn in signs:
                    icp = ic[r].copy()
                    icp[k] += sgn * steps[j]
                    ys.append(self.simulate_run(r, th, pk, self.x0_run(r, icp, z)))
                S[a:b, :, j] = (ys[0] - ys[1]) / (2 * steps[j]) if central else (ys[0] - base[a:b]) / steps[j]
        # table modes: perturbed packed coefficients; the outputs are close to linear in
        # the table, so one-sided differences suffice and halve the cost of many modes
        if self.n_z and base is None:
            base = self.simulate(th[None, :], pk, x0s)[0]
        for k in range(self.n_z):
            j = self.i_z + k
            zp = z.copy()
            zp[k] += steps[j]
            S[:, :, j] = (self.simulate(th[None, :], self.packed(zp), self.x0s(ic, zp))[0] - base) / steps[j]
        if self.n_s:
            if base is None:
                base = self.simulate(th[None, :], pk, x0s)[0]
            dy = self._time_derivative(base)
            for r in range(self.n_runs):
                a, b = self.offsets[r], self.offsets[r + 1]
                S[a:b, self.shift_cols, self.i_s + r] = dy[a:b]
        return S

    def mode_sensitivities(self, x: np.ndarray, k_modes: Sequence[int], step: float = 1.0) -> np.ndarray:
        """d(output)/dz_k for table modes k that are not fitted (central differences of
        +-1 prior sigma), (N_total, no, len(k_modes))."""
        th, ic, z = self.split(x)
        S = np.zeros((self.t_cat.size, self.no, len(k_modes)))
        pk = self.packed(z)
        x0s = self.x0s(ic, z)
        for i, k in enumerate(k_modes):
            ys = [self._model(th, *self._mode_step(pk, x0s, ic, k, sgn * step)) for sgn in (1.0, -1.0)]
            S[:, :, i] = (ys[0] - ys[1]) / (2 * step)
        return S

    def jac(self, x: np.ndarray, steps: np.ndarray, central: bool = True) -> np.ndarray:
        # central differences: the valley of these fits is narrow (correlations above
        # 0.99) and forward-difference errors stall the optimiser short of the minimum
        S = self.sensitivities(x, steps, central=central)
        J = -(S * self.w[:, :, None]).reshape(-1, self.n_x)
        if self.n_z or self.n_s:
            Jp = np.zeros((self.n_z + self.n_s, self.n_x))
            Jp[np.arange(self.n_z), self.i_z + np.arange(self.n_z)] = 1.0
            Jp[self.n_z + np.arange(self.n_s), self.i_s + np.arange(self.n_s)] = 1.0 / self.s_prior
            J = np.vstack([J, Jp])
        return J

    def per_run(self, arr: np.ndarray) -> list[np.ndarray]:
        return [arr[self.offsets[r]: self.offsets[r + 1]] for r in range(self.n_runs)]


# ---------------------------------------------------------------------------------------
# the estimator
# ---------------------------------------------------------------------------------------
#: Typical magnitudes: finite-difference steps and the optimiser's scaling.
PARAM_SCALE = {"C_pd": 1e-3, "C_gd": 1e-3, "D_pd": 1e-3, "D_gd": 1e-3, "C_pdd": 1e-5, "D_gdd": 1e-4,
          "tau_phi": 0.01, "tau_gamma": 0.01, "tau_l": 0.01, "tau_n": 0.01, "C_F": 1e-3, "D_F": 1e-3,
          "I_Mx": 1e-4, "I_My": 1e-3, "I_Mz": 1e-3, "I_Mxz": 1e-4, "I_A": 1e-3, "k_G": 0.1, "k_T": 0.1}


@dataclass(frozen=True)
class FreeFitResult:
    """What :meth:`FreeFit.fit` found.

    Attributes
    ----------
    result : FitResult
        The documented result (kind ``"free"``): parameters with stderr (Cramer-Rao,
        coloured-residual corrected, plus the propagated table uncertainty),
        ``stderr_white`` and ``stderr_bootstrap``, correlation, fit status, divergence.
    params : ModelParams
        All model parameters with the fitted ones in place.
    names : tuple of str
        The fitted global parameters, in the order of ``cov``.
    cov : ndarray
        Their covariance (total) [SI^2].
    cov_parts : dict
        ``"crb"`` (coloured), ``"white"``, ``"tables"`` (propagated) covariances.
    initial_conditions : dict
        run_id -> (phi0, gamma0, phi_d0, gamma_d0) [rad, rad/s].
    z : ndarray
        Fitted table-mode coefficients (empty unless ``refine_static``).
    tables : StaticTables
        The static tables the fit ended with (refined by z): simulate with these.
    """

    result: FitResult
    params: ModelParams
    names: tuple[str, ...]
    cov: np.ndarray
    cov_parts: Mapping[str, np.ndarray]
    initial_conditions: Mapping[str, tuple[float, float, float, float]]
    z: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tables: StaticTables | None = None

    def to_dict(self) -> dict[str, Any]:
        return self.result.to_dict()

    def report(self) -> str:
        return self.result.report()

    def _repr_html_(self) -> str:
        return self.result._repr_html_()

    @property
    def stderr(self) -> dict[str, float]:
        return {n: float(math.sqrt(max(self.cov[i, i], 0.0))) for i, n in enumerate(self.names)}


def _apply_user_params(p: Any, user: Any) -> None:
    """Merge the caller's settings: lmfit Parameters, or a mapping name -> value or
    {"value", "vary", "min", "max"}."""
    if user is None:
        return
    items = user.items() if hasattr(user, "items") else []
    for name, spec in items:
        if name not in p:
            raise KeyError(f"unknown model parameter {name!r}")
        if hasattr(spec, "value") and hasattr(spec, "vary"):  # lmfit.Parameter
            p[name].set(value=spec.value, vary=spec.vary, min=spec.min, max=spec.max)
        elif isinstance(spec, Mapping):
            p[name].set(**{k: spec[k] for k in ("value", "vary", "min", "max") if k in spec})
        else:
            p[name].set(value=float(spec))


def blowing_lags(blowing: Any) -> dict[str, float]:
    """tau_l and tau_n from a step-fit result, a fit document, or a mapping."""
    if blowing is None:
        return {}
    if hasattr(blowing, "to_fit_result"):
        blowing = blowing.to_fit_result()
    if isinstance(blowing, FitResult):
        return {k: blowing.parameters[k].value for k in ("tau_l", "tau_n") if k in blowing.parameters}
    if isinstance(blowing, Mapping):
        src = blowing.get("parameters", blowing)
        out = {}
        for k in ("tau_l", "tau_n"):
            if k in src:
                v = src[k]
                out[k] = float(v["value"] if isinstance(v, Mapping) else v)
        return out
    raise TypeError(f"cannot read blowing lags from {type(blowing).__name__}")


class FreeFit:
    """Output-error fit of the free-motion parameters.

    Parameters
    ----------
    params : lmfit.Parameters or mapping, optional
        Overrides of starting values, bounds and which parameters vary (any model.md
        name; by default the eight of ``FREE_FIT_NAMES`` vary from generic starting
        values and the rig constants are fixed at the file's values).
    outputs : sequence of str
        Fitted outputs: ``phi`` and ``gamma`` (default), optionally also ``gamma_dd``,
        ``M_phi``, ``M_gamma``, each weighted by its noise measured before release.
    refine_static : bool
        Fit the static table jointly with the dynamic parameters (default): the
        no-blowing table's posterior from the static holds, decomposed into modes over
        the nodes the free runs visit (``StaticDatabase.region_modes``), enters with its
        N(0, 1) prior, so the free runs correct the table where they see it and the
        bound carries what they cannot tell apart. With ``False`` the table is held and
        its uncertainty only propagated to first order, which for divergent motion is
        far outside its linear range (sigmas of hundreds of percent, estimates off).
    n_refine : int, optional
        How many modes to refine (the leading ones). Default: with region modes the
        ``REFINE_PER_CHANNEL`` leading ones of each channel, the rest of them (down to
        ``1 - REGION_FRACTION`` of the region's variance) propagated; otherwise all.
    propagate_tables : bool
        Add the first-order effect of the table uncertainty (all modes not refined) to
        the parameter covariance.
    bootstrap : int
        Number of bootstrap resamples over runs (0: none).
    seed : int
        Seed of the bootstrap.
    executor : callable, optional
        ``map``-like callable ``f(fn, iterable)`` the bootstrap refits run through, e.g.
        :class:`ftbsysid.parallel.Executor` (local processes or a Dask cluster); default
        the builtin ``map``. The resamples are drawn here, so the result does not
        depend on it.
    max_nfev : int
        Iteration limit of the optimiser (Jacobian evaluations).
    effects : Effects, optional
        Unmodelled effects to include in the model (gap diagnosis).
    start : {"equation_error", "generic"}
        Starting values: from an equation-error regression on the balance moments
        (default), or generic ones (zero damping, 30 ms lags); ``params`` overrides both.
    horizons : sequence of float
        Fractions of each run fitted in turn (the last is always the whole run).
    divergence : bool
        Run the divergence check (:mod:`ftbsysid.fits.divergence`) on the result.
    starts : int
        Number of starting points (the first from ``start``, the second generic, the
        rest random about the first); the lowest minimum wins, and a second minimum that
        fits about as well but lies far away is reported as a warning.
    clock_offsets : bool
        Fit a time offset per run between the suspension computer's channels (gamma,
        gamma_dd) and the acquisition clock (default). The sync line aligns the clocks
        to about 0.06 ms (one sigma, synthetic campaigns); the roll-coupling derivatives C_pd and C_gd are precise enough
        that such an offset moves them by one to two sigma, so it is estimated, with
        the alignment's own uncertainty as prior (:func:`clock_offset_sigma`), and its
        uncertainty enters theirs. The values are in ``extra["per_run"]``
        (``clock_offset_s``, ``clock_offset_stderr_s``).
    """

    def __init__(self, params: Any = None, *, outputs: Sequence[str] = ("phi", "gamma"),
                 refine_static: bool = True, n_refine: int | None = None, propagate_tables: bool = True,
                 bootstrap: int = 0, seed: int = 0, max_nfev: int = 100, effects: Any = None,
                 start: str = "equation_error", horizons: Sequence[float] = (0.5, 1.0),
                 divergence: bool = True, starts: int = 2, executor: Any = None, clock_offsets: bool = True):
        unknown = set(outputs) - set(OUTPUT_COLUMNS)
        if unknown:
            raise ValueError(f"unknown output(s) {sorted(unknown)}; choose from {sorted(OUTPUT_COLUMNS)}")
        self.params = params
        self.outputs = tuple(outputs)
        self.refine_static = refine_static
        self.n_refine = n_refine
        self.propagate_tables = propagate_tables
        self.bootstrap = bootstrap
        self.executor = executor
        self.seed = seed
        self.max_nfev = max_nfev
        self.effects = effects
        if start not in ("equation_error", "generic"):
            raise ValueError("start must be 'equation_error' or 'generic'")
        self.start = start
        self.divergence = divergence
        self.clock_offsets = bool(clock_offsets)
        self.starts = max(1, int(starts))
        self.horizons = tuple(horizons) if horizons and horizons[-1] >= 1.0 else (*tuple(horizons or ()), 1.0)

    # -- main entry ------------------------------------------------------------------
    def fit(self, runs: Any, static: Any, blowing: Any = None, base: ModelParams | None = None,
            provenance: Provenance | None = None) -> FreeFitResult:
        """Fit all free runs at once.

        Parameters
        ----------
        runs : Campaign or sequence of Run
            Free runs (a Campaign's ``free`` runs are taken).
        static : StaticDatabase or StaticTables
            Static tables; a database also brings the table-uncertainty modes.
        blowing : step-fit result, fit document or mapping, optional
            tau_l, tau_n (they matter only for runs with blowing).
        base : ModelParams, optional
            Fixed parameters; default: the rig constants of the first run.
        """

        runs = list(runs.free) if hasattr(runs, "free") else list(runs)
        if not runs:
            raise FreeFitError("no free runs to fit")
        tables = static.tables if hasattr(static, "tables") else static
        data = prepare_free_runs(runs, self.outputs)
        no_blowing = all(np.all(np.abs(d.cmu) < 1e-6) for d in data)
        n_lead = None
        if self.refine_static and no_blowing and hasattr(static, "region_modes"):
            # modes over the nodes these runs visit, nearly complete there: the leading
            # ones are refined, the tail only propagated (see REFINE_PER_CHANNEL)
            modes, n_lead = _lead_and_tail(static.region_modes(
                np.concatenate([d.eq.get("phi", d.y[:, 0]) for d in data]),
                np.concatenate([d.eq.get("gamma", d.y[:, 1]) for d in data]),
                frac=REGION_FRACTION, max_modes=REGION_MAX_MODES), REFINE_PER_CHANNEL)
        else:
            modes = _relevant_modes(getattr(static, "modes", ()) or (), data)
        base = base or base_params_from_run(runs[0], **blowing_lags(blowing))
        P = default_parameters(base)
        start = equation_error_start(data, tables, base) if self.start == "equation_error" else None
        if start:
            for n, v in start.items():
                if P[n].vary:
                    P[n].set(value=float(np.clip(v, P[n].min, P[n].max)))
        _apply_user_params(P, self.params)
        theta = np.array([P[n].value for n in PACKED_NAMES], float)
        vary = [i for i, n in enumerate(PACKED_NAMES) if P[n].vary]
        names = tuple(PACKED_NAMES[i] for i in vary)
        n_def = len(modes) if n_lead is None else n_lead
        n_z = (n_def if self.n_refine is None else min(self.n_refine, len(modes))) if self.refine_static else 0
        eff = _effects_array(self.effects)
        prob = OutputErrorProblem(data, tables, theta, vary, self.outputs, modes, n_z, eff, self.clock_offsets)
        n_s = prob.n_s

        lo = [P[n].min for n in names] + [-np.inf] * (_NX * len(data)) + [-np.inf] * (n_z + n_s)
        hi = [P[n].max for n in names] + [np.inf] * (_NX * len(data)) + [np.inf] * (n_z + n_s)
        x0 = np.concatenate([[P[n].value for n in names], np.concatenate([d.x0 for d in data]),
                             np.zeros(n_z + n_s)])
        scale = np.concatenate([[max(abs(P[n].value), PARAM_SCALE.get(n, 1e-3)) for n in names],
                                np.tile(NUISANCE_SCALE, len(data)), np.ones(n_z), np.full(n_s, 1e-4)])
        steps = np.concatenate([1e-4 * scale[: len(names)], np.tile([1e-5, 1e-5, 1e-4, 1e-4], len(data)),
                                np.full(n_z, 1e-2), np.full(n_s, 1e-6)])
        x0 = np.clip(x0, np.asarray(lo, float) + 1e-12 * scale, np.asarray(hi, float) - 1e-12 * scale)
        # Divergent motion makes the output-error cost multimodal: fit the first part of
        # each run first (where the model cannot yet run away), then the whole of it; with
        # several starts, keep the lowest minimum and remember the others.
        nfev = 0
        heads = {frac: prob if frac >= 1.0 else OutputErrorProblem([d.head(frac) for d in data], tables, theta, vary,
                                                         self.outputs, modes, n_z, eff, self.clock_offsets)
                 for frac in self.horizons}
        found = []
        for xs in self._starts(x0, names, P, scale, lo, hi):
            for frac in self.horizons:
                sol = _solve(heads[frac], xs, steps, lo, hi, scale, self.max_nfev)
                xs = sol.x
                nfev += int(sol.njev or 0)
            found.append(sol)
        found.sort(key=lambda r: r.cost)
        sol = found[0]
        x = sol.x
        lis_info: dict[str, Any] = {}
        if n_lead is not None and self.n_refine is None and len(modes) > n_z:
            # refine the table directions these runs inform, not the largest ones
            rot = _informed_rotation(prob, x, modes)
            if rot is not None:
                modes, n_z, x_rot, lis_info = rot
                # each direction scaled by its rough posterior sigma (1 / its singular
                # value): the informed ones are pinned thousands of times below their prior
                z_scale = 1.0 / np.maximum(1.0, np.asarray(lis_info["singular_values"][:n_z], float))
                prob = OutputErrorProblem(data, tables, theta, vary, self.outputs, modes, n_z, eff, self.clock_offsets)
                k_g = len(names) + _NX * len(data)
                lo = lo[:k_g] + [-np.inf] * (n_z + n_s)
                hi = hi[:k_g] + [np.inf] * (n_z + n_s)
                scale = np.concatenate([scale[:k_g], z_scale, np.full(n_s, 1e-4)])
                steps = np.concatenate([steps[:k_g], 1e-2 * z_scale, np.full(n_s, 1e-6)])
                # a warm start (7 iterations on the seed where unit scales took 290 and
                # did not converge); a relative cost change of LIS_FTOL is far below a
                # tenth of a unit of chi-square, so LM need not crawl on past it
                sol = _solve(prob, x_rot, steps, lo, hi, scale, 2 * self.max_nfev, ftol=LIS_FTOL)
                nfev += int(sol.njev or 0)
                lis_info["refit_iterations"] = int(sol.njev or 0)
                found[0] = sol
                x = sol.x
        warns: list[str] = []
        converged = bool(sol.status > 0)
        if not converged:
            warns.append(f"the optimiser stopped without converging ({sol.message})")
        at_bound = [n for j, n in enumerate(names) if np.isfinite(lo[j]) and abs(x[j] - lo[j]) < 1e-6 * scale[j]
                    or np.isfinite(hi[j]) and abs(x[j] - hi[j]) < 1e-6 * scale[j]]
        if at_bound:
            warns.append("parameter(s) at a bound: " + ", ".join(at_bound) + " (sigma not meaningful)")

        # -- uncertainty: coloured Cramer-Rao over all x, then the globals' block
        S = prob.sensitivities(x, steps, central=True)
        model_y = prob.outputs(x)
        resid = (prob.y - model_y)
        w = prob.w
        sens_w = [s * wr[:, :, None] for s, wr in zip(prob.per_run(S), prob.per_run(w))]
        res_w = [r * wr for r, wr in zip(prob.per_run(resid), prob.per_run(w))]
        prior = prob.prior_information()
        crb = cramer_rao(sens_w, res_w, np.ones(prob.no), prior_information=prior if n_z or n_s else None)
        g = np.arange(len(names))
        cov_crb = crb.cov[np.ix_(g, g)]
        cov_white = crb.cov_white[np.ix_(g, g)]
        cov_tab = np.zeros_like(cov_crb)
        A_glob = np.zeros((len(names), 0))
        k_prop = list(range(n_z, len(modes))) if self.propagate_tables else []
        if k_prop:
            Sz = prob.mode_sensitivities(x, k_prop)
            Sw = (S * w[:, :, None]).reshape(-1, prob.n_x)
            Szw = (Sz * w[:, :, None]).reshape(-1, len(k_prop))
            M = Sw.T @ Sw + prior
            A = np.linalg.lstsq(M, Sw.T @ Szw, rcond=None)[0]  # d x / d z
            cov_tab = (A @ A.T)[np.ix_(g, g)]
            A_glob = A[g, :]
        cov = cov_crb + cov_tab
        sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))

        # -- bootstrap over runs: a second opinion on the data part
        boot_sd = None
        if self.bootstrap and len(data) >= 2:
            boot_sd, nfail = self._bootstrap(prob, x, lo, hi, scale, steps, len(names))
            if nfail:
                warns.append(f"{nfail} of {self.bootstrap} bootstrap refits did not converge")
            crb_sd = np.sqrt(np.clip(np.diag(cov_crb), 0, None))
            dis = [n for j, n in enumerate(names)
                   if boot_sd[j] > 0 and crb_sd[j] > 0 and not (0.5 < boot_sd[j] / crb_sd[j] < 2.0)]
            if dis:
                warns.append("bootstrap over runs and Cramer-Rao sigma disagree by more than a factor 2 for: "
                             + ", ".join(dis) + (f" (only {len(data)} runs: the bootstrap is coarse)" if len(data) < 8 else ""))

        for other in found[1:]:
            # another minimum about as good (likelihood ratio below 2 sigma) but far away:
            # the data cannot choose between them
            far = [n for j, n in enumerate(names) if sig[j] > 0 and abs(other.x[j] - x[j]) > 3 * sig[j]]
            if other.status > 0 and other.cost - sol.cost < 2.0 and far:
                warns.append(f"a second minimum fits about as well (cost +{other.cost - sol.cost:.2f}) with "
                             "different " + ", ".join(far) + ": the data cannot choose between them")
                break
        tab_dom = [n for j, n in enumerate(names) if cov_tab[j, j] > 9.0 * max(cov_crb[j, j], 1e-300)]
        if tab_dom:
            warns.append("the uncertainty of the static tables dominates the sigma of " + ", ".join(tab_dom)
                         + " (more static holds along the free runs' path would shrink it)")
        corr = correlation(cov)
        warns += correlation_warnings(names, corr, 0.9)
        poor = [f"{n} (+-{100 * sig[j] / abs(x[j]):.0f} %)" for j, n in enumerate(names)
                if x[j] != 0 and sig[j] > 0.5 * abs(x[j])]
        if poor:
            warns.append("poorly determined by these data: " + ", ".join(poor))
        infl = crb.inflation[: len(names)]
        if np.nanmax(infl) > 1.5:
            warns.append(f"residuals are coloured: sigma inflated up to {np.nanmax(infl):.1f}x over the white bound")

        theta_hat = theta.copy()
        theta_hat[vary] = x[: len(names)]
        fitted = ModelParams(**{n: float(v) for n, v in zip(PACKED_NAMES, theta_hat)})
        ic = x[len(names): len(names) + _NX * len(data)].reshape(len(data), _NX)
        z = x[prob.i_z: prob.i_s]
        shifts = prob.clock_shifts(x)
        shift_sd = np.sqrt(np.clip(np.diag(crb.cov)[prob.i_s: prob.i_s + n_s], 0.0, None))
        big = [f"{d.run_id} ({1e3 * shifts[r]:+.2f} ms)" for r, d in enumerate(data)
               if n_s and abs(shifts[r]) > 0.5 * float(d.t[1] - d.t[0]) and abs(shifts[r]) > 3 * shift_sd[r]]
        if big:
            warns.append("the suspension channels (gamma, gamma_dd) lag or lead the acquisition clock by more "
                         "than half a sample in " + ", ".join(big) + ": check the sync-line alignment")

        params: dict[str, Estimate] = {}
        for j, n in enumerate(names):
            params[n] = Estimate(value=float(x[j]), stderr=float(sig[j]), unit=UNITS.get(n, ""),
                                 stderr_white=float(math.sqrt(max(cov_white[j, j], 0.0))),
                                 stderr_bootstrap=None if boot_sd is None else float(boot_sd[j]))
        for n in ("tau_l", "tau_n", "C_F", "D_F"):
            if n not in params:
                params[n] = Estimate(value=float(getattr(fitted, n)), unit=UNITS.get(n, ""), fixed=True)
        rms = {k: float(np.sqrt(np.mean(resid[:, i] ** 2))) for i, k in enumerate(self.outputs)}
        noise = {f"{k}_noise": float(np.sqrt(np.mean(np.concatenate([d.sigma[i:i + 1] ** 2 for d in data]))))
                 for i, k in enumerate(self.outputs)}
        extra = {
            "outputs": list(self.outputs),
            "noise": noise,
            "lag_cutoff": list(crb.max_lag),
            "sigma_parts": {n: {"crb": float(math.sqrt(max(cov_crb[j, j], 0))),
                                "white": float(math.sqrt(max(cov_white[j, j], 0))),
                                "tables": float(math.sqrt(max(cov_tab[j, j], 0)))} for j, n in enumerate(names)},
            "per_run": [
                {"run_id": d.run_id, "file": d.path, "t_release": d.t0, "n_samples": int(d.t.size),
                 "phi0": float(ic[r, 0]), "gamma0": float(ic[r, 1]), "phi_d0": float(ic[r, 2]),
                 "gamma_d0": float(ic[r, 3]),
                 "clock_offset_s": float(shifts[r]) if n_s else None,
                 "clock_offset_stderr_s": float(shift_sd[r]) if n_s else None,
                 "rms": {k: float(np.sqrt(np.mean(rr[:, i] ** 2))) for i, k in enumerate(self.outputs)}}
                for r, (d, rr) in enumerate(zip(data, prob.per_run(resid)))
            ],
            "table_modes": {"refined": int(n_z), "propagated": len(k_prop), "z": z.tolist(), **lis_info},
        }
        prov = provenance or Provenance.collect([d.path for d in data], seed=self.seed)
        res = FitResult(
            kind="free", parameters=params, correlation_names=names, correlation=corr,
            fit=FitInfo(cost=float(sol.cost), rms=rms, iterations=nfev, converged=converged,
                        status="ok" if converged else "not converged", warnings=tuple(warns),
                        n_data=int(resid.size), n_runs=len(data)),
            extra=extra, provenance=prov,
        )
        # the table the fit ended with: the static one moved by the refined modes
        fit_tables = tables
        if n_z:
            dphi = sum(z[k] * prob.modes[k].M_phi for k in range(n_z))
            dgam = sum(z[k] * prob.modes[k].M_gamma for k in range(n_z))
            fit_tables = StaticTables(tables.phi, tables.gamma, tables.cmu, tables.M_phi + dphi, tables.M_gamma + dgam)
        if self.divergence:
            from ftbsysid.fits.divergence import divergence_check

            deriv = getattr(static, "derivatives", None) or {}
            ssig = {k: v.get("sigma") for k, v in (deriv.get("regression") or {}).items()}
            eq = getattr(static, "equilibrium", None)
            eq = (eq["phi"], eq["gamma"]) if eq else None
            dirs = []
            if k_prop and eq is not None:
                for i, k in enumerate(k_prop):
                    gr = prob.modes[k].gradient(eq[0], eq[1])
                    dirs.append((A_glob[:, i], [gr[0, 0], gr[0, 1], gr[1, 0], gr[1, 1]]))
            use_cov = cov_crb if dirs else cov
            if n_z:
                # the refined table has its own equilibrium; the eigenvalue's sigma comes
                # from the joint covariance of (theta, z): each z moves the slopes there
                from ftbsysid.model.linearise import find_equilibrium

                try:
                    eq = find_equilibrium(fit_tables)
                except ValueError:
                    eq = None
                if eq is not None:
                    idx = np.concatenate([g, np.arange(prob.i_z, prob.i_s)])
                    Cj = crb.cov[np.ix_(idx, idx)]
                    w_, V_ = np.linalg.eigh(0.5 * (Cj + Cj.T))
                    Lj = V_ * np.sqrt(np.clip(w_, 0.0, None))
                    grads = np.array([prob.modes[k].gradient(eq[0], eq[1]).reshape(4) for k in range(n_z)])
                    dirs = [(Lj[: len(names), i], grads.T @ Lj[len(names):, i]) for i in range(Lj.shape[1])]
                    use_cov = np.zeros_like(cov_crb)
            div = divergence_check(
                fitted, fit_tables, cov=use_cov, names=names, static_sigma=ssig, runs=data,
                initial_conditions={d.run_id: ic[r] for r, d in enumerate(data)},
                equilibrium=eq, table_directions=dirs,
            )
            if not converged:
                div["summary"] = "(the fit did not converge) " + div["summary"]
            res = replace(res, divergence=div)
        self.result_ = FreeFitResult(
            result=res, params=fitted, names=names, cov=cov,
            cov_parts={"crb": cov_crb, "white": cov_white, "tables": cov_tab},
            initial_conditions={d.run_id: tuple(float(v) for v in ic[r]) for r, d in enumerate(data)},
            z=z, tables=fit_tables,
        )
        return self.result_

    def _starts(self, x0: np.ndarray, names: Sequence[str], P: Any, scale: np.ndarray, lo, hi):
        """Starting points: the given one, then generic values for the parameters the caller
        did not set (zero damping, 30 ms lags), then random draws about the first."""
        yield x0
        if self.starts < 2:
            return
        user = set(self.params or ())
        generic = x0.copy()
        for j, n in enumerate(names):
            if n not in user:
                generic[j] = 0.03 if n.startswith("tau_") else 0.0
        yield np.clip(generic, np.asarray(lo, float) + 1e-12 * scale, np.asarray(hi, float) - 1e-12 * scale)
        rng = np.random.default_rng(self.seed)
        for _ in range(self.starts - 2):
            xr = x0.copy()
            xr[: len(names)] += 0.5 * scale[: len(names)] * rng.standard_normal(len(names))
            yield np.clip(xr, np.asarray(lo, float) + 1e-12 * scale, np.asarray(hi, float) - 1e-12 * scale)

    def _bootstrap(self, prob: OutputErrorProblem, x: np.ndarray, lo, hi, scale, steps, n_g: int):
        """Refit on runs drawn with replacement; returns the std of the global parameters.

        The resamples are drawn here, in order, and the refits (independent, each
        deterministic) go through ``self.executor`` (default: the builtin ``map``), so
        serial and parallel runs give the same draws."""
        rng = np.random.default_rng(self.seed)
        n = prob.n_runs
        # the refits need the fitted channels only: leave the balance channels behind
        # (less to send to worker processes)
        light = [replace(d, eq={}) for d in prob.data]
        tasks = []
        for _ in range(self.bootstrap):
            idx = rng.integers(0, n, n)
            ic = x[n_g: n_g + _NX * n].reshape(n, _NX)[idx].ravel()
            # z as fitted; each run keeps its own clock offset
            xb = np.concatenate([x[:n_g], ic, x[prob.i_z: prob.i_s], prob.clock_shifts(x)[idx]])
            nuis_lo = [-np.inf] * (_NX * n)
            lo_b = list(lo[:n_g]) + nuis_lo + list(lo[n_g + _NX * n:])
            hi_b = list(hi[:n_g]) + [np.inf] * (_NX * n) + list(hi[n_g + _NX * n:])
            sc = np.concatenate([scale[:n_g], np.tile(NUISANCE_SCALE, n), scale[n_g + _NX * n:]])
            st = np.concatenate([steps[:n_g], np.tile([1e-5, 1e-5, 1e-4, 1e-4], n), steps[n_g + _NX * n:]])
            tasks.append((idx, xb, lo_b, hi_b, sc, st))
        # what every refit shares is one object, so a parallel map sends it to each
        # worker once (true tables can be 100 MB) instead of with every task
        shared = (light, prob.tables, prob.theta0, prob.vary, self.outputs, prob.modes, prob.n_z, prob.eff,
                  n_g, bool(prob.n_s))
        results = list((self.executor or map)(_bootstrap_refit, itertools.repeat(shared, len(tasks)), tasks))
        draws = [r for r, ok in results if r is not None]
        nfail = sum(not ok for _, ok in results)
        D = np.array(draws)
        return (D.std(axis=0, ddof=1) if len(D) > 1 else np.full(n_g, np.nan)), nfail


def _bootstrap_refit(shared: tuple, task: tuple) -> tuple[np.ndarray | None, bool]:
    """One bootstrap refit (module level, so worker processes can run it): returns the
    global parameters (None if the refit raised) and whether it converged."""
    from scipy.optimize import least_squares

    runs, tables, theta0, vary, outputs, modes, n_z, eff, n_g, clock = shared
    idx, xb, lo_b, hi_b, sc, st = task
    bp = OutputErrorProblem([runs[i] for i in idx], tables, theta0, vary, outputs, modes, n_z, eff, clock)
    try:
        s = least_squares(bp.residual, xb, jac=lambda v: bp.jac(v, st), bounds=(lo_b, hi_b), x_scale=sc,
                          method="trf", max_nfev=30, ftol=1e-8, xtol=1e-8)
    except (ValueError, np.linalg.LinAlgError):
        return None, False
    return s.x[:n_g], bool(s.status > 0)


#: Region modes kept per channel and the share of the region's (correlation) variance
#: they must carry. The free fit is so sensitive to the table that the last thousandth
#: of its variance, dropped, left the sigmas of C_pd and tau_phi 3 to 6 times too small
#: when the table's error was drawn from its own posterior (issue 3's notes).
REGION_FRACTION = 1.0 - 1e-6
REGION_MAX_MODES = 150
#: Leading region modes refined per channel; the others are propagated to first order,
#: which is accurate for them because each moves the outputs little.
REFINE_PER_CHANNEL = 30


#: A table direction is refined when a change of one prior sigma along it moves the
#: whitened outputs by more than this (its data information exceeds ``LIS_THRESHOLD**2``
#: times the prior's); at most ``LIS_MAX_REFINED`` directions.
LIS_THRESHOLD = 0.3
LIS_MAX_REFINED = 80
#: Relative cost change at which the refit in the rotated coordinates stops.
LIS_FTOL = 1e-9


def _informed_rotation(prob: "OutputErrorProblem", x: np.ndarray, modes: Sequence[Any]):
    """Rotate the table modes onto the directions the free runs inform.

    The modes' coefficients have the prior N(0, I), which any orthogonal rotation keeps.
    With J the whitened output sensitivity to every mode at ``x`` and J = U S V^T, the
    directions V[:, j] with large S_j are those the data pin down (the likelihood-
    informed subspace of Cui et al., 2014): they are refined; the others move the
    outputs so little that their first-order propagation is accurate. Refining modes
    by their prior variance instead, and dropping the rest, left the sigmas 3 to 6
    times too small (the dropped thousandth of the variance moved C_pd by 5 sigma).

    Returns ``(rotated modes, n refined, x in the rotated coordinates, info)``, or None.
    """
    K = len(modes)
    Sz = prob.mode_sensitivities(x, range(K))
    J = (Sz * prob.w[:, :, None]).reshape(-1, K)
    if not np.all(np.isfinite(J)):
        return None
    _, sv, Vt = np.linalg.svd(J, full_matrices=False)
    r = int(min(np.sum(sv > LIS_THRESHOLD), LIS_MAX_REFINED))
    arrays = [_mode_arrays(m) for m in modes]
    Mp = np.stack([a for a, _ in arrays])
    Mg = np.stack([b for _, b in arrays])
    rotated = tuple((np.tensordot(v, Mp, 1), np.tensordot(v, Mg, 1)) for v in Vt)
    z_old = np.zeros(K)
    z_old[: prob.n_z] = x[prob.i_z: prob.i_z + prob.n_z]
    zeta = Vt @ z_old
    x_rot = np.concatenate([x[: prob.i_z], zeta[:r], x[prob.i_s:]])
    info = {"informed_directions": r, "singular_values": [float(v) for v in sv[: max(r, 10)]],
            "largest_propagated": float(sv[r]) if r < sv.size else 0.0}
    return rotated, r, x_rot, info


def _lead_and_tail(modes: Sequence[Any], per_channel: int) -> tuple[tuple[Any, ...], int]:
    """Reorder region modes: the ``per_channel`` leading ones of each channel first.

    Returns the reordered modes and how many lead."""
    lead: list[Any] = []
    tail: list[Any] = []
    count: dict[str, int] = {}
    for m in modes:  # region_modes gives each channel's modes largest first
        c = getattr(m, "channel", "")
        count[c] = count.get(c, 0) + 1
        (lead if count[c] <= per_channel else tail).append(m)
    return tuple(lead + tail), len(lead)


def _relevant_modes(modes: Sequence[Any], data: Sequence[FreeRunData]) -> tuple[Any, ...]:
    """The table modes that act on these runs: those of the no-blowing surface (they move
    every level) and those of the blowing levels the runs use, largest first."""
    used = {round(float(c), 6) for d in data for c in np.unique(d.cmu)}
    out = []
    for m in modes:
        level = getattr(m, "level", 0.0)
        if level == 0.0 or any(abs(level - u) < 1e-4 for u in used):
            out.append(m)
    return tuple(sorted(out, key=lambda m: -float(getattr(m, "variance", 0.0))))


def _solve(prob: OutputErrorProblem, x0: np.ndarray, steps: np.ndarray, lo, hi, scale: np.ndarray, max_nfev: int,
           ftol: float = 1e-12):
    """Levenberg-Marquardt (MINPACK), which follows the narrow valleys of these fits far
    better than the trust-region reflective method; the bounds (positive lags, positive
    effective inertias) are rarely active, and when LM ends outside them the bounded
    trust-region method takes over from the clipped point."""
    from scipy.optimize import least_squares

    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    sol = least_squares(prob.residual, x0, jac=lambda v: prob.jac(v, steps), method="lm", x_scale=scale,
                        max_nfev=max_nfev, ftol=ftol, xtol=1e-12, gtol=1e-12)
    if np.all(sol.x > lo) and np.all(sol.x < hi):
        return sol
    xc = np.clip(sol.x, lo + 1e-9 * scale, hi - 1e-9 * scale)
    return least_squares(prob.residual, xc, jac=lambda v: prob.jac(v, steps), bounds=(lo, hi), x_scale=scale,
                         method="trf", max_nfev=max_nfev, ftol=ftol, xtol=1e-12, gtol=1e-12)


def _effects_array(effects: Any) -> np.ndarray:
    from ftbsysid.model.effects import NO_EFFECTS_ARRAY

    return NO_EFFECTS_ARRAY if effects is None else effects.kernel_array()


# ---------------------------------------------------------------------------------------
# starting values: equation error on the balance moments
# ---------------------------------------------------------------------------------------
def equation_error_start(data: Sequence[FreeRunData], tables: StaticTables, base: ModelParams,
                         taus: np.ndarray | None = None) -> dict[str, float] | None:
    """Starting values by equation error (paper Eq. 8) on the measured balance moments.

    For each lag tau on a grid, the lagged static moment lambda = lag_tau(M^AS(phi,
    gamma)) is computed from the measured attitude; then M_phi^A - lambda1 - zeta1 is
    regressed on (phi_d, gamma_d, phi_dd) and M_gamma^A - lambda2 - zeta2 on (phi_d,
    gamma_d, gamma_dd); the tau with the smallest residual wins. Output-error fits of
    divergent motion are multimodal: this puts the start in the right basin. Returns
    None when the runs lack the balance channels.
    """
    need = set(_EQ_COLUMNS)
    if not data or any(not need <= set(d.eq) for d in data):
        return None
    taus = np.geomspace(0.003, 0.3, 40) if taus is None else taus
    cat = {k: np.concatenate([d.eq[k] for d in data]) for k in _EQ_COLUMNS}
    if not all(np.all(np.isfinite(v)) for v in cat.values()):
        return None
    out: dict[str, float] = {}
    for ch, (Mcol, regs, names, tname, zname) in {
        0: ("M_phi", ("phi_d", "gamma_d", "phi_dd"), ("C_pd", "C_gd", "C_pdd"), "tau_phi", "tau_l"),
        1: ("M_gamma", ("phi_d", "gamma_d", "gamma_dd"), ("D_pd", "D_gd", "D_gdd"), "tau_gamma", "tau_n"),
    }.items():
        best = None
        X = np.column_stack([cat[k] for k in regs])
        # the static moments and the lagged blowing increments do not depend on tau
        pre = []
        for d in data:
            dt = float(d.t[1] - d.t[0])
            mas = np.asarray(tables.M_AS(d.eq["phi"], d.eq["gamma"])[ch], float)
            f = np.asarray(tables.F(d.eq["phi"], d.eq["gamma"], d.cmu)[ch], float)
            pre.append((dt, mas, first_order_lag(f, dt, getattr(base, zname))))
        for tau in taus:
            lam = [first_order_lag(mas, dt, tau) + zeta for dt, mas, zeta in pre]
            yv = cat[Mcol] - np.concatenate(lam)
            coef, *_ = np.linalg.lstsq(X, yv, rcond=None)
            rss = float(np.sum((yv - X @ coef) ** 2))
            if best is None or rss < best[0]:
                best = (rss, tau, coef)
        _, tau, coef = best
        out[tname] = float(tau)
        out.update({n: float(v) for n, v in zip(names, coef)})
    # keep the effective inertias positive whatever the regression said
    out["C_pdd"] = min(out["C_pdd"], 0.5 * base.I_Mx)
    out["D_gdd"] = min(out["D_gdd"], 0.5 * min(base.I_My, base.I_Mz))
    return out
