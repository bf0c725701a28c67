"""The output-error problem of the free fit: residuals and sensitivities over all runs.

The unknown vector x holds the varied global parameters, four initial conditions per
run (phi0, gamma0, phi_d0, gamma_d0), the fitted table-mode coefficients z and, with
clock offsets, one time offset per run of the suspension channels. Every residual
evaluation is one compiled call simulating all runs, because the per-call overhead
would otherwise dominate.

Without dynamic effects (the normal case) the model is RK4 with steps of up to
``KMAX`` sample intervals where the input is constant (outputs in between by cubic
Hermite interpolation), and the Jacobian of the globals, of the table modes and of
every run's initial conditions comes from the forward sensitivities integrated in the
same compiled pass (:func:`ftbsysid.model.sensitivity.simulate_sens_raw`: exact
derivatives of the discrete solution; a mode is linear in its coefficient, so its
column is a variational equation forced by the mode's moments). With effects (gap
diagnosis) the model is RK4 on the sample grid and the Jacobian finite differences in
batches, the table modes by linear combination of the packed table coefficients (the
Hermite coefficients are linear in the node values).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from ftbsysid.fits.free.data import OUTPUT_COLUMNS, SUSPENSION_OUTPUTS, FreeRunData
from ftbsysid.model import StaticTables, kernel
from ftbsysid.model.sensitivity import dynamic_effects_off, simulate_sens_raw
from ftbsysid.model.simulate import simulate_many_raw, simulate_raw
from ftbsysid.model.tables import PackedTables, cmu_levels_read

#: Nuisance parameters per run: phi0, gamma0, phi_d0, gamma_d0.
N_NUISANCE = 4
#: Typical magnitudes of the nuisance parameters [rad, rad, rad/s, rad/s]: the
#: optimiser's scaling.
NUISANCE_SCALE = (0.01, 0.01, 0.05, 0.05)
#: Finite-difference steps of the nuisance parameters [rad, rad, rad/s, rad/s].
NUISANCE_STEPS = (1e-5, 1e-5, 1e-4, 1e-4)
#: Typical magnitudes of the global parameters [SI]: the optimiser's scaling and, times
#: 1e-4, their finite-difference steps (a parameter's own value when it is larger).
PARAM_SCALE = {"C_pd": 1e-3, "C_gd": 1e-3, "D_pd": 1e-3, "D_gd": 1e-3, "C_pdd": 1e-5, "D_gdd": 1e-4,
               "tau_phi": 0.01, "tau_gamma": 0.01, "tau_l": 0.01, "tau_n": 0.01, "C_F": 1e-3, "D_F": 1e-3,
               "I_Mx": 1e-4, "I_My": 1e-3, "I_Mz": 1e-3, "I_Mxz": 1e-4, "I_A": 1e-3, "k_G": 0.1, "k_T": 0.1}


def mode_arrays(m: Any) -> tuple[np.ndarray, np.ndarray]:
    """(M_phi, M_gamma) node arrays of a table mode: a mode object or a pair of arrays."""
    if hasattr(m, "M_phi"):
        return np.asarray(m.M_phi, float), np.asarray(m.M_gamma, float)
    a, b = m
    return np.asarray(a, float), np.asarray(b, float)


#: Longest RK4 step of the free fit's model in sample intervals (without dynamic
#: effects; ``OutputErrorProblem.step_intervals``). Inside a step the outputs are the cubic
#: Hermite interpolant of the step's end states and slopes; where the input changes
#: or a stop is crossed the step is one interval, as in ``simulate``. Eight intervals
#: keep the model error far below the noise of phi and gamma at 1 kHz, which
#: tests/model/test_simulate.py checks against RK4 at a quarter of the sample interval.
KMAX = 8


def run_levels(tables: StaticTables, data: Sequence[FreeRunData], eff: np.ndarray) -> np.ndarray:
    """The cmu levels of ``tables`` (indices) that simulations of the runs ``data`` read:
    those around each run's range of blowing (its samples and the blowing its lags start
    steady on), and the no-blowing level; all of them when a second-order blowing
    response (which can overshoot the commanded range) is in the model ``eff``."""
    if eff[kernel.E_BLOW_WN] > 0.0:
        return np.arange(tables.cmu.size, dtype=np.int64)
    ranges = [(min(float(np.min(d.cmu)), float(d.cmu0)), max(float(np.max(d.cmu)), float(d.cmu0)))
              for d in data if np.size(d.cmu)]
    return cmu_levels_read(tables.cmu, ranges)


class OutputErrorProblem:
    """Residuals and sensitivities of the output-error problem over all runs.

    Parameters
    ----------
    data : list of FreeRunData
        The fitted runs.
    tables : StaticTables
        Static tables the model flies on.
    theta : ndarray
        Packed model parameters (``PACKED_NAMES`` order) [SI]; the varied ones are
        replaced by x.
    vary : list of int
        Indices into ``theta`` of the varied global parameters.
    outputs : sequence of str
        Fitted channels (keys of ``OUTPUT_COLUMNS``).
    modes : sequence
        Table modes (objects with ``M_phi``/``M_gamma`` or pairs of node arrays) [N m].
    n_z : int
        How many of them (the first ones) are fitted.
    eff : ndarray
        Kernel array of the unmodelled effects in the model.
    clock_offsets : bool
        Fit a time offset per run of the suspension channels.
    mode_coef : sequence of ndarray, optional
        The modes' packed node data on the cmu levels ``levels`` (``StaticTables.packed().coef``
        of each mode's ``cmu_slices(levels)``) when known (another problem on the same modes,
        or a linear combination of known ones): packing is the costly part of setting a
        problem up.
    levels : ndarray, optional
        The cmu levels of ``tables`` (indices) the problem's packed tables hold; default
        those the runs read (:func:`run_levels`). Given with ``mode_coef`` (they are on these
        levels); must cover the runs.
    """

    def __init__(self, data: list[FreeRunData], tables: StaticTables, theta: np.ndarray,
                 vary: list[int], outputs: Sequence[str], modes: Sequence[Any], n_z: int,
                 eff: np.ndarray, clock_offsets: bool = False,
                 mode_coef: Sequence[np.ndarray] | None = None, levels: np.ndarray | None = None) -> None:
        self.data = data
        self.tables = tables
        self.theta0 = theta.copy()
        self.vary = vary
        self.cols = [OUTPUT_COLUMNS[k] for k in outputs]
        self.no = len(self.cols)
        # the simulations read only the cmu levels around the runs' blowing: the packed
        # tables and modes hold those alone (the same numbers, a fraction of the memory)
        self.levels = run_levels(tables, data, eff) if levels is None else np.asarray(levels, np.int64)
        pk = tables.cmu_slices(self.levels).packed()
        self.pk = pk
        self._coef0: np.ndarray | None = None  # copied only when a table mode is fitted
        self.modes = [StaticTables(tables.phi, tables.gamma, tables.cmu, *mode_arrays(m)) for m in modes]
        if mode_coef is None or len(mode_coef) != len(self.modes):
            mode_coef = [m.cmu_slices(self.levels).packed().coef for m in self.modes]
        # packed once: every Jacobian needs the modes, and packing is the costly part
        self.mode_coef = [np.asarray(c, float) for c in mode_coef]
        self.mode_packed = [PackedTables(pk.phi, pk.gamma, pk.cmu, c, pk.k0) for c in self.mode_coef]
        self._cmu0 = np.array([d.cmu0 for d in data], float)
        self._stack_key: tuple[int, ...] | None = None
        self._stack = np.zeros(0)
        self.n_z = n_z  # fitted modes (the first n_z)
        self._eff = eff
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
        self.n_x = self.n_g + N_NUISANCE * self.n_runs + n_z + self.n_s
        self.nfev = 0
        self.nsens = 0  # simulations with forward sensitivities
        self._vary = np.asarray(vary, np.int64)
        self._cols = np.asarray(self.cols, np.int64)
        #: longest RK4 step of the fit's model, in sample intervals (see ``step_intervals``)
        self.kmax = KMAX
        self._h = max((float(d.t[1] - d.t[0]) for d in data if len(d.t) > 1), default=1e-3)

    @property
    def eff(self) -> np.ndarray:
        """Kernel array of the unmodelled effects in the model."""
        return self._eff

    @eff.setter
    def eff(self, value: np.ndarray) -> None:
        # a second-order blowing response can read levels beyond the runs' blowing
        self._eff = value
        if value[kernel.E_BLOW_WN] > 0.0 and self.levels.size < self.tables.cmu.size:
            self.levels = np.arange(self.tables.cmu.size, dtype=np.int64)
            self.pk = self.tables.packed()
            self._coef0 = None
            self.mode_coef = [m.packed().coef for m in self.modes]
            self.mode_packed = [PackedTables(self.pk.phi, self.pk.gamma, self.pk.cmu, c, self.pk.k0)
                                for c in self.mode_coef]
            self._stack_key = None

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
        return self.n_g + N_NUISANCE * self.n_runs

    @property
    def i_s(self) -> int:
        """Index of the first clock offset in x."""
        return self.i_z + self.n_z

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(packed parameters, (n_runs, 4) initial conditions, fitted z) of x."""
        th = self.theta0.copy()
        th[self.vary] = x[: self.n_g]
        ic = x[self.n_g: self.i_z].reshape(self.n_runs, N_NUISANCE)
        z = x[self.i_z: self.i_s]
        return th, ic, z

    def clock_shifts(self, x: np.ndarray) -> np.ndarray:
        """Per-run time offsets of the suspension channels [s] (empty when not fitted)."""
        return x[self.i_s: self.i_s + self.n_s]

    def time_derivative(self, y: np.ndarray) -> np.ndarray:
        """d/dt of the shifted output columns, run by run (central differences)."""
        out = np.zeros((y.shape[0], len(self.shift_cols)))
        for r in range(self.n_runs):
            a, b = self.offsets[r], self.offsets[r + 1]
            dt = float(self.data[r].t[1] - self.data[r].t[0])
            out[a:b] = np.gradient(y[a:b][:, self.shift_cols], dt, axis=0)
        return out

    def shift_outputs(self, y: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Outputs seen through a clock offset s_r of run r: y(t + s_r) ~ y + s_r dy/dt
        (s is a fraction of a sample, where the first-order shift is exact enough)."""
        if not self.n_s or not np.any(s):
            return y
        y = y.copy()
        dy = self.time_derivative(y)
        per_sample = np.repeat(s, np.diff(self.offsets))
        y[:, self.shift_cols] += per_sample[:, None] * dy
        return y

    def packed(self, z: np.ndarray) -> PackedTables:
        """The packed table moved by the fitted modes' coefficients z."""
        if z.size == 0 or not np.any(z):
            return self.pk
        coef = self.coef0.copy()
        for k in np.flatnonzero(z):
            coef += z[k] * self.mode_coef[k]
        return PackedTables(self.pk.phi, self.pk.gamma, self.pk.cmu, coef, self.pk.k0)

    def mode_step(self, pk: PackedTables, x0s: np.ndarray, ic: np.ndarray, k: int,
                   dz: float) -> tuple[PackedTables, np.ndarray]:
        """``pk`` and ``x0s`` (those of some z) with mode k moved by dz more: the packed
        coefficients and the steady lags are linear in z, so one mode's share is added
        (O(1) in the number of modes, where ``packed``/``x0s`` of the new z are O(n))."""
        m = self.mode_packed[k]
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
                mk = self.mode_packed[k]
                a0, b0, fa, fb = kernel.eval_table(mk.phi, mk.gamma, mk.cmu, mk.coef, mk.k0, float(phi0),
                                                    float(gam0), float(c0))
                m1, m2 = m1 + zk * a0, m2 + zk * b0
                f1, f2 = f1 + zk * fa, f2 + zk * fb
        x0 = np.zeros(10)
        x0[:8] = [phi0, gam0, ic_r[2], ic_r[3], float(m1), float(m2), float(f1), float(f2)]
        return x0

    def x0s(self, ic: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(n_runs, 10) initial states of all runs (``x0_run``)."""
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
        """(N_r, no) outputs of run r alone, RK4 on the sample grid."""
        a, b = self.offsets[r], self.offsets[r + 1]
        out = np.empty((b - a, kernel.N_OUT))
        simulate_raw(theta, pk, self.t_cat[a:b], self.c_cat[a:b], np.ascontiguousarray(x0), self.eff, out)
        self.nfev += 1
        return out[:, self.cols]

    def analytic(self) -> bool:
        """Whether the model has no dynamic effect on, so that its Jacobian comes from
        the forward sensitivities and its RK4 may take long steps (``step_intervals``)."""
        return dynamic_effects_off(self.eff)

    def step_intervals(self, th: np.ndarray) -> int:
        """RK4 step of the fit's model in sample intervals for parameters ``th``: at most
        ``kmax``, at most half the shortest |lag| and a quarter of the inverse of the
        fastest damping rate (|C_pd - C_F| / (I_Mx - C_pdd), |D_gd - D_F| / (min(I_My,
        I_Mz) - D_gdd)); 1 with dynamic effects (their delays and histories live on the
        sample grid). Model error of these steps against the fine-step model: see
        ``KMAX``."""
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

    def sens_pass(self, th: np.ndarray, pk: PackedTables, x0s: np.ndarray, sens: bool = True,
                   kmax: int | None = None, modes: Sequence[int] = (),
                   vary: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One compiled pass over all runs, with the problem's effects: outputs (N_total,
        no) and, with ``sens``, their derivatives (N_total, no, n_v + len(modes) + 4) by
        the globals (or the ``vary`` codes given: globals and effect fields), the
        coefficients of the table modes ``modes`` and each run's own initial conditions
        (:func:`ftbsysid.model.sensitivity.simulate_sens_raw`); without ``sens`` only the
        modes' columns (none by default)."""
        n = self.t_cat.size
        out = np.empty((n, kernel.N_OUT))
        vary = (self._vary if vary is None else np.asarray(vary, np.int64)) if sens else self._vary[:0]
        mc = self._mode_stack(modes) if len(modes) else None
        sout = np.empty((n, self.no, vary.size + len(modes) + (N_NUISANCE if sens else 0)))
        stops = np.empty(self.n_runs, np.int64)
        simulate_sens_raw(th, pk, self.t_cat, self.c_cat, self.offsets, np.ascontiguousarray(x0s), vary,
                          self._cols, out, sout, stops, kmax=self.step_intervals(th) if kmax is None else kmax,
                          initial_conditions=sens, mode_coef=mc, cmu0=self._cmu0, effects=self.eff)
        if sens or len(modes):
            self.nsens += 1
        else:
            self.nfev += 1
        return out[:, self.cols], sout

    def _mode_stack(self, modes: Sequence[int]) -> np.ndarray:
        """The packed node data of ``modes`` stacked for the kernel (the last stack kept:
        every Jacobian asks for the same fitted modes)."""
        key = tuple(int(k) for k in modes)
        if self._stack_key != key:
            self._stack = np.stack([self.mode_coef[k] for k in key])
            self._stack_key = key
        return self._stack

    def _model(self, th: np.ndarray, pk: PackedTables, x0s: np.ndarray) -> np.ndarray:
        """The fit's model outputs (N_total, no): RK4 on the sample grid, or, without
        dynamic effects and with ``kmax`` > 1, RK4 steps of up to ``kmax`` samples with
        the outputs interpolated in between (``simulate_sens_raw``)."""
        if self.step_intervals(th) > 1:
            return self.sens_pass(th, pk, x0s, sens=False)[0]
        return self.simulate(th[None, :], pk, x0s)[0]

    def outputs(self, x: np.ndarray) -> np.ndarray:
        """(N_total, no) model outputs at x, clock shifts applied."""
        th, ic, z = self.split(x)
        return self.shift_outputs(self._model(th, self.packed(z), self.x0s(ic, z)), self.clock_shifts(x))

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

    def sensitivities(self, x: np.ndarray, steps: np.ndarray, central: bool = False,
                      out: np.ndarray | None = None) -> np.ndarray:
        """d(model output)/dx, unweighted, (N_total, no, n_x) (into ``out``, zeros of
        that shape, when given).

        Without dynamic effects: the globals, table modes and initial conditions from the
        forward sensitivities of one compiled pass (``steps`` and ``central`` do not
        matter). With effects: all by finite differences (central with ``central``), the
        globals in one batched call and the initial conditions run by run.

        The clock shift of the outputs is a fraction of a sample, so its effect on the
        other sensitivities is second order and left out.
        """
        th, ic, z = self.split(x)
        pk = self.packed(z)
        x0s = self.x0s(ic, z)
        S = np.zeros((self.t_cat.size, self.no, self.n_x)) if out is None else out
        if self.analytic():
            base = self._forward_sensitivities(S, th, pk, x0s)
        else:
            base = self._difference_sensitivities(S, th, pk, x0s, ic, z, steps, central)
        if self.n_s:
            if base is None:
                base = self.simulate(th[None, :], pk, x0s)[0]
            dy = self.time_derivative(base)
            for r in range(self.n_runs):
                a, b = self.offsets[r], self.offsets[r + 1]
                S[a:b, self.shift_cols, self.i_s + r] = dy[a:b]
        return S

    def _forward_sensitivities(self, S: np.ndarray, th: np.ndarray, pk: PackedTables,
                               x0s: np.ndarray) -> np.ndarray:
        """Fill S from one forward-sensitivity pass (exact derivatives of the discrete
        solution: no step, no difference error); returns the model outputs."""
        base, so = self.sens_pass(th, pk, x0s, modes=range(self.n_z))
        n_gz = self.n_g + self.n_z
        S[:, :, : self.n_g] = so[:, :, : self.n_g]
        S[:, :, self.i_z: self.i_s] = so[:, :, self.n_g: n_gz]
        for r in range(self.n_runs):
            a, b = self.offsets[r], self.offsets[r + 1]
            j = self.n_g + N_NUISANCE * r
            S[a:b, :, j: j + N_NUISANCE] = so[a:b, :, n_gz:]
        return base

    def _difference_sensitivities(self, S: np.ndarray, th: np.ndarray, pk: PackedTables, x0s: np.ndarray,
                                  ic: np.ndarray, z: np.ndarray, steps: np.ndarray,
                                  central: bool) -> np.ndarray | None:
        """Fill S by finite differences; returns the model outputs when they were
        computed on the way (None otherwise)."""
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
            for k in range(N_NUISANCE):
                j = self.n_g + N_NUISANCE * r + k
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
        return base

    def mode_sensitivities(self, x: np.ndarray, k_modes: Sequence[int], step: float = 1.0) -> np.ndarray:
        """d(output)/dz_k for table modes k that are not fitted (central differences of
        +-``step`` prior sigma: a secant over the prior's range, what the rotation's
        threshold and the first-order propagation are calibrated on, where the exact
        derivative of ``sens_pass(modes=...)`` sees only the local slope),
        (N_total, no, len(k_modes))."""
        th, ic, z = self.split(x)
        pk = self.packed(z)
        x0s = self.x0s(ic, z)
        S = np.zeros((self.t_cat.size, self.no, len(k_modes)))
        for i, k in enumerate(k_modes):
            ys = [self._model(th, *self.mode_step(pk, x0s, ic, k, sgn * step)) for sgn in (1.0, -1.0)]
            S[:, :, i] = (ys[0] - ys[1]) / (2 * step)
        return S

    def jac(self, x: np.ndarray, steps: np.ndarray, central: bool = True) -> np.ndarray:
        """Jacobian of ``residual``: central differences by default, because the valley
        of these fits is narrow (correlations above 0.99) and forward-difference errors
        stall the optimiser short of the minimum."""
        n_data = self.t_cat.size * self.no
        # one buffer for the data rows and the prior rows: the Jacobian is large and
        # every copy of it costs as much as a simulation
        J = np.zeros((n_data + self.n_z + self.n_s, self.n_x))
        S = J[:n_data].reshape(self.t_cat.size, self.no, self.n_x)
        self.sensitivities(x, steps, central=central, out=S)
        S *= -self.w[:, :, None]
        J[n_data + np.arange(self.n_z), self.i_z + np.arange(self.n_z)] = 1.0
        J[n_data + self.n_z + np.arange(self.n_s), self.i_s + np.arange(self.n_s)] = 1.0 / self.s_prior
        return J

    def per_run(self, arr: np.ndarray) -> list[np.ndarray]:
        """``arr`` (rows over all runs' samples) cut into one block per run."""
        return [arr[self.offsets[r]: self.offsets[r + 1]] for r in range(self.n_runs)]

