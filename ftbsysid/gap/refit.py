"""Output-error refit of the base model, with or without one unmodelled effect.

The same compiled simulator as the free fit (``simulate_many_raw`` for the free runs,
the locked mode for step runs) with the effect's magnitude fields as extra parameters
next to the dynamic parameters and each free run's initial conditions. A refit starts
from the base fit (warm start) and needs few iterations.

Parameter vector ``x = [globals (vary), effect magnitudes, 4 initial conditions per
free run, one clock offset per free run]``. Residuals are normalised by each run's own
noise floor, so the cost is a chi-square in units of that noise.

The clock offsets are the free fit's nuisance (``FreeFit(clock_offsets=True)``): the
suspension computer's channel (gamma) is aligned to the acquisition clock only to a
fraction of a sample, and a per-run time offset ``s_r`` of it, with the alignment's own
uncertainty as a Gaussian prior (``FreeRunData.clock_sigma``, a prior residual
``s_r / clock_sigma_r`` appended to the data residuals), keeps that misalignment out of
the base model's gap; without it a candidate with a free parameter (a residual gravity,
a lag) soaks up the excess and is "found" in data that have no effect.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.fits.free import NUISANCE_SCALE, PARAM_SCALE, OutputErrorProblem, default_parameters
from ftbsysid.gap.data import FREE_COLUMNS, GapData
from ftbsysid.model import ModelParams, StaticTables
from ftbsysid.model.effects import EFFECTS, Effects, apply_sensor_effects
from ftbsysid.model.params import FREE_FIT_NAMES, PACKED_NAMES, pack_params
from ftbsysid.model.simulate import simulate_locked

_IC_STEPS = np.array([1e-5, 1e-5, 1e-4, 1e-4])

#: Bounds of the fitted effect fields: wider than the realistic ranges of the registry
#: (a diagnosis must be able to find a larger effect than expected), physical signs kept.
_EFFECT_BOUNDS: dict[str, tuple[float, float]] = {
    "coulomb_roll": (0.0, 0.05), "coulomb_gamma": (0.0, 0.2), "tubing_k_roll": (0.0, 1.0),
    "dI_A": (-0.02, 0.02), "dk_G": (-0.5, 0.5), "tau_c": (0.0, 0.03), "T_d": (0.0, 0.08),
    "blowing_wn": (5.0, 2000.0), "dC_pd_dcmu": (-0.5, 0.5), "dD_gd_dcmu": (-2.0, 2.0),
    "hysteresis_phi": (-0.9, 5.0), "hysteresis_gamma": (-0.9, 5.0), "bend_phi": (-10.0, 10.0),
    "bend_gamma": (-20.0, 20.0), "sensor_lag": (0.0, 0.03), "accel_scale": (-0.5, 0.5),
}


def effect_fields(name: str | None) -> tuple[str, ...]:
    """The fitted fields of effect ``name`` (its magnitude fields; shapes stay at their
    defaults)."""
    return () if name is None else tuple(EFFECTS[name].magnitude_fields)


#: Fraction of the free runs' samples that must lie beyond a table's edge (by more than
#: 1 deg) for a bend there to be fitted (:func:`unfitted_fields`).
MIN_BEYOND = 0.02


def beyond_tables(data: GapData, tables: StaticTables) -> tuple[float, float]:
    """Fractions of the free runs' samples beyond the static tables' phi and gamma range
    (by more than 1 deg), where only an extrapolation of the tables says what the static
    moments are."""
    free = data.free
    if not free:
        return 0.0, 0.0
    phis = np.concatenate([d.eq.get("phi", d.y[:, 0]) for d in free])
    gams = np.concatenate([d.eq.get("gamma", d.y[:, 1]) for d in free])
    m = np.radians(1.0)
    out_phi = (phis < tables.phi[0] - m) | (phis > tables.phi[-1] + m)
    out_gam = (gams < tables.gamma[0] - m) | (gams > tables.gamma[-1] + m)
    return float(np.mean(out_phi)), float(np.mean(out_gam))


def unfitted_fields(effect: str | None, data: GapData, tables: StaticTables) -> tuple[str, ...]:
    """Magnitude fields of ``effect`` that no run of ``data`` informs: held at 0 in its
    refit (a fitted field with no data would keep its start, or wander, and act on a
    withheld run that does go there). Today: the bend beyond the tables' phi or gamma
    range, where fewer than :data:`MIN_BEYOND` of the samples lie beyond it."""
    if effect != "static_extrapolation":
        return ()
    f_phi, f_gam = beyond_tables(data, tables)
    return tuple(f for f, frac in (("bend_phi", f_phi), ("bend_gamma", f_gam)) if frac < MIN_BEYOND)


def effect_starts(name: str) -> tuple[dict[str, float], ...]:
    """Starting points of a full candidate fit: near zero and at the typical value."""
    typ = dict(EFFECTS[name].typical)
    if name == "blowing_second_order":
        return ({"blowing_wn": 2.0 * typ["blowing_wn"]}, {"blowing_wn": 0.5 * typ["blowing_wn"]})
    return ({k: 0.1 * v for k, v in typ.items()}, {k: float(v) for k, v in typ.items()})


def effect_start(name: str) -> dict[str, float]:
    """Starting values of an effect's fields: a small fraction of the typical value
    (off the boundary, where a one-sided derivative would be needed), the typical
    value for a second-order blowing response (whose "off" is wn -> infinity)."""
    typ = dict(EFFECTS[name].typical)
    if name == "blowing_second_order":
        return {"blowing_wn": 2.0 * typ["blowing_wn"]}
    return {k: 0.1 * v for k, v in typ.items()}


def scan_grid(name: str, n: int = 9) -> list[dict[str, float]]:
    """Magnitudes of effect ``name`` at which :func:`scan_start` evaluates the cost.

    Per magnitude field, ``n`` values over twice the registry's realistic range (the
    data may hold a larger effect than expected), clipped to the fitted bounds; 0 (the
    base) included. For a second-order blowing response the grid is uniform in its time
    scale ``1/wn`` (its "off" is wn -> infinity). Two-field effects get the product of
    two ``n - 2``-point grids.
    """
    spec = EFFECTS[name]
    axes: list[tuple[str, np.ndarray]] = []
    k = n if len(spec.ranges) == 1 else max(n - 2, 3)
    for f, lo, hi in spec.ranges:
        b_lo, b_hi = _EFFECT_BOUNDS.get(f, (-np.inf, np.inf))
        if f == "blowing_wn":
            ts = np.linspace(0.0, 2.0 / lo, k + 1)[1:]
            vals = np.clip(1.0 / ts, b_lo, b_hi)
        else:
            a = 2.0 * lo if lo < 0 else lo
            vals = np.clip(np.union1d(np.linspace(a, 2.0 * hi, k), [0.0]), b_lo, b_hi)
        axes.append((f, np.unique(vals)))
    grids = np.meshgrid(*[v for _f, v in axes], indexing="ij")
    return [{f: float(g.flat[i]) for (f, _v), g in zip(axes, grids)} for i in range(grids[0].size)]


def scan_start(data: GapData, tables: StaticTables, theta: np.ndarray, name: str,
               ics: Mapping[str, Any] | None = None, shifts: Mapping[str, float] | None = None,
               horizon: float = 0.4, n: int = 9, fixed: Mapping[str, float] | None = None
               ) -> tuple[dict[str, float], float]:
    """The grid point of :func:`scan_grid` with the lowest cost, the model held at ``theta``.

    A local refit from a small start can end in a wrong basin when the effect is large
    (a Coulomb torque of 4 typical values, a long hysteresis): the cost in the effect's
    magnitude is not convex once the motion changes. A coarse scan over the realistic
    range, on the first ``horizon`` of each free run (where the initial conditions,
    held at ``ics``, still describe the motion) and on the step runs, picks the basin;
    the refit then starts there. Each point costs one simulation of the runs. ``fixed``:
    fields of other effects held in the model (the second round).

    Returns
    -------
    start : dict
        Effect field -> value at the lowest cost.
    chi2 : float
        That cost [noise units squared].
    """
    head = data.head(horizon) if horizon < 1.0 else data
    best, best_c = None, np.inf
    x = []
    for d in head.free:
        x += list(np.asarray((ics or {}).get(d.run_id, d.x0), float))
    grid = scan_grid(name, n)
    prob = GapProblem(head, tables, theta, None, (), effect_values={**dict(fixed or {}), **grid[0]})
    xs = np.asarray(x + [float((shifts or {}).get(d.run_id, 0.0)) for d in head.free][: prob.n_s], float)
    for pt in grid:
        prob.evalues0 = {**dict(fixed or {}), **pt}
        r = prob.residual(xs)
        c = float(r @ r)
        if np.isfinite(c) and c < best_c:
            best, best_c = pt, c
    return dict(best or effect_start(name)), float(best_c)


_I_GDD = FREE_COLUMNS.index("gamma_dd")


def _sensed(eff: Effects, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n, 4) outputs of one run as the sensors report them (potentiometer lag on phi and
    gamma, accelerometer scale on gamma_dd; the balance moment is untouched)."""
    out = np.array(y, float, copy=True)
    out[:, 0], out[:, 1], out[:, _I_GDD] = apply_sensor_effects(eff, t, y[:, 0], y[:, 1], y[:, _I_GDD])
    return out


def _effect_scale(f: str, name: str) -> float:
    typ = dict(EFFECTS[name].typical)
    return max(abs(typ.get(f, 1.0)), 1e-6)


@dataclass(frozen=True)
class RefitResult:
    """One refit.

    Attributes
    ----------
    effect : str or None
    theta : ndarray
        Packed model parameters (all of ``PACKED_NAMES``).
    values : dict
        Fitted effect fields [their units].
    ics : dict
        run_id -> (4,) initial conditions of the free runs.
    chi2 : float
        Sum of squared normalised residuals.
    n : int
        Number of residuals.
    n_params : int
        Fitted parameters (globals + effect + initial conditions).
    cov_effect : ndarray
        White-noise covariance of the effect fields (unscaled by colour).
    cov_model : ndarray
        White-noise covariance of the fitted globals and effect fields, in the order of
        ``model_names`` (the initial conditions marginalised).
    converged : bool
    nfev : int
    shifts : dict
        run_id -> fitted clock offset of the suspension channel (gamma) [s].
    floored : bool
        The effect's refit ended above the base and was replaced by the base (magnitudes
        0): the candidate is the base model.
    fixed : dict
        Fields of effects held in the model, not fitted (the second round of the
        diagnosis: the first round's winner) [their units].
    unfitted : tuple of str
        Fields of ``effect`` held at 0 because no run of the fit informs them
        (:func:`unfitted_fields`); their rows of ``cov_effect`` are NaN.
    """

    effect: str | None
    theta: np.ndarray
    values: Mapping[str, float]
    ics: Mapping[str, np.ndarray]
    chi2: float
    n: int
    n_params: int
    cov_effect: np.ndarray
    converged: bool
    nfev: int
    shifts: Mapping[str, float] = field(default_factory=dict)
    floored: bool = False
    fixed: Mapping[str, float] = field(default_factory=dict)
    cov_model: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    model_names: tuple[str, ...] = ()
    unfitted: tuple[str, ...] = ()

    @property
    def fitted(self) -> tuple[str, ...]:
        """The effect's fields this fit estimated (its magnitude fields less ``unfitted``)."""
        return tuple(f for f in effect_fields(self.effect) if f not in self.unfitted)

    def anchor(self, inflate: float, colour: float = 1.0) -> dict[str, tuple[float, float]]:
        """A prior at this fit for refits of a part of its runs: name -> (value, inflate
        x its standard error, scaled by the residuals' colour) over the fitted globals and
        effect fields (see ``GapSettings.fold_anchor``)."""
        if not (inflate > 0) or not np.isfinite(inflate) or self.cov_model.shape[0] != len(self.model_names):
            return {}
        vals = {**{n: float(self.theta[PACKED_NAMES.index(n)]) for n in self.model_names if n in PACKED_NAMES},
                **{k: float(v) for k, v in self.values.items()}}
        sd = np.sqrt(np.clip(np.diag(self.cov_model), 0.0, None) * max(colour, 1.0))
        return {n: (vals[n], inflate * float(s)) for n, s in zip(self.model_names, sd)
                if n in vals and np.isfinite(s) and s > 0}

    def effects(self) -> Effects:
        vals = {**dict(self.fixed), **dict(self.values)}
        return Effects(**vals) if vals else Effects()


class GapProblem:
    """Residuals of the model (base + optional effect) on a set of runs."""

    def __init__(self, data: GapData, tables: StaticTables, theta: np.ndarray, effect: str | None,
                 vary: Sequence[str], effect_values: Mapping[str, float] | None = None,
                 clock_offsets: bool = True, anchor: Mapping[str, tuple[float, float]] | None = None,
                 efields: Sequence[str] | None = None):
        self.data = data
        self.tables = tables
        self.theta0 = np.array(theta, float)
        self.effect = effect
        # the fitted fields (default: all the effect's magnitude fields)
        self.efields = tuple(efields) if efields is not None else effect_fields(effect)
        self.evalues0 = dict(effect_values or {})
        self.vary_names = tuple(vary)
        self.vary = [PACKED_NAMES.index(n) for n in self.vary_names]
        self.nf = len(data.free)
        self.prob = (OutputErrorProblem(list(data.free), tables, self.theta0, self.vary, FREE_COLUMNS, [], 0,
                              Effects().kernel_array(), clock_offsets=clock_offsets) if self.nf else None)
        if self.nf:
            # masked samples (a clipped accelerometer: gap_data) carry no weight
            bad = ~np.isfinite(self.prob.y)
            if bad.any():
                self.prob.y = np.where(bad, 0.0, self.prob.y)
                self.prob.w = np.where(bad, 0.0, self.prob.w)
        self.pk = tables.packed()
        self.n_g = len(self.vary)
        self.n_e = len(self.efields)
        self.n_s = self.prob.n_s if self.nf else 0
        self.i_s = self.n_g + self.n_e + 4 * self.nf
        self.n_x = self.i_s + self.n_s
        # anchor rows (x_j - mu_j) / s_j on globals and effect fields (see refit's anchor)
        names = self.vary_names + self.efields
        a = {n: v for n, v in (anchor or {}).items() if n in names and np.isfinite(v[1]) and v[1] > 0}
        self.i_a = np.array([names.index(n) for n in a], int)
        self.a_mu = np.array([float(v[0]) for v in a.values()])
        self.a_sig = np.array([float(v[1]) for v in a.values()])
        self._step_inert: set[str] = set()  # effect fields whose step column is exactly 0 (jac)

    # -- x <-> pieces ----------------------------------------------------------------
    def split(self, x: np.ndarray) -> tuple[np.ndarray, Effects, np.ndarray]:
        th = self.theta0.copy()
        th[self.vary] = x[: self.n_g]
        vals = dict(self.evalues0)
        vals.update({f: float(v) for f, v in zip(self.efields, x[self.n_g: self.n_g + self.n_e])})
        eff = Effects(**vals) if vals else Effects()
        ic = x[self.n_g + self.n_e: self.i_s].reshape(self.nf, 4)
        return th, eff, ic

    def shifts(self, x: np.ndarray) -> np.ndarray:
        """Per free run, the clock offset of the suspension channel [s] (empty if not fitted)."""
        return x[self.i_s: self.i_s + self.n_s]

    def prior_residuals(self, x: np.ndarray) -> np.ndarray:
        """Clock offset of run r over its prior sigma (``FreeRunData.clock_sigma``)."""
        return self.shifts(x) / self.prob.s_prior if self.n_s else np.zeros(0)

    # -- model outputs -----------------------------------------------------------------
    def free_outputs(self, th: np.ndarray, eff: Effects, ic: np.ndarray, thetas: np.ndarray | None = None,
                     shifts: np.ndarray | None = None) -> np.ndarray:
        """(m, N_total, 4) predicted phi, gamma, M_gamma, gamma_dd (sensor effects applied, then the clock
        offsets ``shifts`` [s] of the suspension channel)."""
        p = self.prob
        p.eff = eff.kernel_array()
        ths = th[None, :] if thetas is None else thetas
        out = p.simulate(np.ascontiguousarray(ths), self.pk, p.x0s(ic, np.zeros(0)))
        if eff.on_sensors:
            for r in range(self.nf):
                a, b = p.offsets[r], p.offsets[r + 1]
                for m in range(out.shape[0]):
                    out[m, a:b] = _sensed(eff, p.t_cat[a:b], out[m, a:b])
        if shifts is not None and self.n_s and np.any(shifts):
            for m in range(out.shape[0]):
                out[m] = p._shift(out[m], shifts)
        return out

    def free_residual(self, th, eff, ic, shifts=None) -> np.ndarray:
        p = self.prob
        return (p.y - self.free_outputs(th, eff, ic, shifts=shifts)[0]) * p.w

    def step_predictions(self, th: np.ndarray, eff: Effects) -> list[np.ndarray]:
        """Per step run, the model's (N, 2) moment increments after the best gain and
        offset per channel over the compared window."""
        out = []
        for s in self.data.step:
            tr = simulate_locked(th, self.tables, s.t, s.phi, s.gamma, s.cmu, effects=eff)
            m = np.column_stack([tr.M_phi_A, tr.M_gamma_A])
            m = m - m[: max(1, int(np.searchsorted(s.t, s.t_step)) - 2)].mean(axis=0)
            pred = np.empty_like(m)
            for c in range(2):
                A = np.column_stack([m[s.win, c], np.ones(s.win.size)])
                coef, *_ = np.linalg.lstsq(A, s.y[s.win, c], rcond=None)
                pred[:, c] = coef[0] * m[:, c] + coef[1]
            out.append(pred)
        return out

    def step_residual(self, th, eff) -> np.ndarray:
        if not self.data.step:
            return np.zeros((0, 2))
        preds = self.step_predictions(th, eff)
        return np.concatenate([(s.y[s.win] - p[s.win]) / s.sigma for s, p in zip(self.data.step, preds)])

    def residual(self, x: np.ndarray) -> np.ndarray:
        th, eff, ic = self.split(x)
        s = self.shifts(x)
        parts = []
        if self.nf:
            parts.append(self.free_residual(th, eff, ic, s).ravel())
        if self.data.step:
            parts.append(self.step_residual(th, eff).ravel())
        if self.n_s:
            parts.append(self.prior_residuals(x))
        if self.i_a.size:
            parts.append(self.anchor_residuals(x))
        return np.concatenate(parts) if parts else np.zeros(0)

    def anchor_residuals(self, x: np.ndarray) -> np.ndarray:
        return (x[self.i_a] - self.a_mu) / self.a_sig

    @property
    def n_data(self) -> int:
        """Number of data residuals (without the prior rows)."""
        return (self.prob.y.size if self.nf else 0) + self.n_step_rows

    @property
    def n_step_rows(self) -> int:
        """Number of step-run residuals (2 channels over each compared window)."""
        return sum(2 * st.win.size for st in self.data.step)

    # -- Jacobian: only the parts a parameter touches are recomputed -------------------
    def jac(self, x: np.ndarray, steps: np.ndarray, r0: np.ndarray | None = None) -> np.ndarray:
        """Forward-difference Jacobian of :meth:`residual` at ``x`` (steps ``steps``);
        ``r0`` is ``residual(x)`` when the caller has it (the optimiser always does):
        its free and step parts are not simulated again."""
        th, eff, ic = self.split(x)
        s = self.shifts(x)
        nfree = self.prob.y.size if self.nf else 0
        if r0 is not None:
            r_free, r_step = r0[:nfree], r0[nfree:nfree + self.n_step_rows]
        else:
            r_free = self.free_residual(th, eff, ic, s).ravel() if self.nf else np.zeros(0)
            r_step = self.step_residual(th, eff).ravel()
        J = np.zeros((nfree + r_step.size + self.n_s + self.i_a.size, self.n_x))
        J[nfree + r_step.size + self.n_s + np.arange(self.i_a.size), self.i_a] = 1.0 / self.a_sig
        if self.nf and self.n_g:
            thetas = np.repeat(th[None, :], self.n_g, axis=0)
            for j, idx in enumerate(self.vary):
                thetas[j, idx] += steps[j]
            outs = self.free_outputs(th, eff, ic, thetas, shifts=s)
            for j in range(self.n_g):
                rj = ((self.prob.y - outs[j]) * self.prob.w).ravel()
                J[:nfree, j] = (rj - r_free) / steps[j]
        for j, name in enumerate(self.vary_names):
            if self.data.step and name in ("tau_l", "tau_n"):
                thp = th.copy()
                thp[self.vary[j]] += steps[j]
                J[nfree:nfree + r_step.size, j] = (self.step_residual(thp, eff).ravel() - r_step) / steps[j]
        for k, f in enumerate(self.efields):
            j = self.n_g + k
            xp = x.copy()
            xp[j] += steps[j]
            thp, effp, icp = self.split(xp)
            if self.nf:
                J[:nfree, j] = (self.free_residual(thp, effp, icp, s).ravel() - r_free) / steps[j]
            if self.data.step and not (_FAST_JAC and f in self._step_inert):
                rp = self.step_residual(thp, effp).ravel()
                if np.array_equal(rp, r_step):
                    # the field does not enter a locked run at all (friction, cancellation,
                    # sensors: the attitude is held): its step column stays 0, and is not
                    # simulated again
                    self._step_inert.add(f)
                J[nfree:nfree + r_step.size, j] = (rp - r_step) / steps[j]
        if self.nf:
            p = self.prob
            pk = self.pk
            p.eff = eff.kernel_array()
            for r in range(self.nf):
                a, b = p.offsets[r], p.offsets[r + 1]
                ra = r_free.reshape(-1, p.no)[a:b]
                for k in range(4):
                    j = self.n_g + self.n_e + 4 * r + k
                    icp = ic[r].copy()
                    icp[k] += steps[j]
                    yr = p.simulate_run(r, th, pk, p.x0_run(r, icp, np.zeros(0)))
                    if eff.on_sensors:
                        yr = _sensed(eff, p.t_cat[a:b], yr)
                    if self.n_s and s[r] != 0.0:
                        dt = float(p.data[r].t[1] - p.data[r].t[0])
                        yr = yr.copy()
                        yr[:, p.shift_cols] += s[r] * np.gradient(yr[:, p.shift_cols], dt, axis=0)
                    rr = (p.y[a:b] - yr) * p.w[a:b]
                    Jr = np.zeros((self.prob.y.shape[0], p.no))
                    Jr[a:b] = (rr - ra) / steps[j]
                    J[:nfree, j] = Jr.ravel()
            if self.n_s:
                # the shift moves the output by s dy/dt (a fraction of a sample: linear)
                y0 = self.free_outputs(th, eff, ic)[0]
                dy = p._time_derivative(y0)
                for r in range(self.nf):
                    a, b = p.offsets[r], p.offsets[r + 1]
                    Jr = np.zeros((self.prob.y.shape[0], p.no))
                    Jr[a:b, p.shift_cols] = -dy[a:b] * p.w[a:b][:, p.shift_cols]
                    J[:nfree, self.i_s + r] = Jr.ravel()
                    J[nfree + r_step.size + r, self.i_s + r] = 1.0 / p.s_prior[r]
        return J


@dataclass
class _Sol:
    x: np.ndarray
    fun: np.ndarray
    jac: np.ndarray
    status: int
    nfev: int


def _gram(J: np.ndarray, r: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """``J^T J`` and ``J^T r`` of a tall Jacobian without BLAS (einsum's own loops).

    A multi-threaded BLAS on a busy machine spins its threads against the other
    processes: 0.5 s for a 27000 x 36 Gram matrix on two shared cores, against 0.02 s
    for the single-threaded loop (measured), which made the matrix products, not the
    simulator, most of a diagnosis's time."""
    H = np.einsum("ij,ik->jk", J, J)
    g = np.einsum("ij,i->j", J, r) if r is not None else None
    return H, g


#: A refit still lowering its cost by more than ``_EXTEND_REL`` per step when its
#: iteration budget is spent goes on, up to ``_EXTEND`` times the budget: a large effect
#: moves a divergent motion far from the base's, and the path from a small start is long
#: (seen: a residual gravity of 0.05 N m stopped at 0.048 after 20 iterations, chi2 2.6e7
#: for n = 71766; with 60 it converged at 0.04999, chi2 72635). A converged refit costs
#: nothing more.
_EXTEND = 3
_EXTEND_REL = 1e-2


#: The optimiser hands its residual to the Jacobian, and an effect field's step-run
#: column found exactly 0 once is not simulated again (False: both are simulated every
#: time; the same numbers, benchmarks/bench_refit.py compares the two).
_FAST_JAC = True


def _lm(fun, jac, x0, lo, hi, scale, max_iter: int) -> _Sol:
    """Levenberg-Marquardt on the normal equations with the step clipped to the bounds;
    ``jac(x, r)`` is given the residual ``r = fun(x)`` it is evaluated at.

    The problems here have a few tens of parameters and tens of thousands of
    residuals: the normal equations are tiny, so this costs one Jacobian per iteration
    and nothing else (scipy's bounded trust-region method spends more time in the SVD of
    the tall Jacobian than in the simulator)."""
    x = np.clip(np.asarray(x0, float), lo, hi)
    r = fun(x)
    cost = float(r @ r)
    mu = 1e-3
    nfev = 1
    status = 0
    J = jac(x, r)
    rel = np.inf
    for it in range(_EXTEND * max_iter):
        if it >= max_iter and rel < _EXTEND_REL:
            break  # the budget is spent and the path has slowed down: stop short
        Js = J * scale
        H, g = _gram(Js, r)
        d = np.diag(H).copy()
        d[d <= 0] = 1.0
        improved = False
        for _try in range(8):
            try:
                dz = np.linalg.solve(H + mu * np.diag(d), -g)
            except np.linalg.LinAlgError:
                dz = -np.linalg.lstsq(H + mu * np.diag(d), g, rcond=None)[0]
            xn = np.clip(x + dz * scale, lo, hi)
            rn = fun(xn)
            nfev += 1
            cn = float(rn @ rn)
            if np.isfinite(cn) and cn < cost:
                rel = (cost - cn) / max(cost, 1e-300)
                gain = cost - cn
                x, r, cost = xn, rn, cn
                mu = max(mu / 3.0, 1e-9)
                improved = True
                break
            mu *= 4.0
        if not improved:
            status = 2  # no downhill step left: at a minimum (to the model's resolution)
            break
        if rel < 1e-7 or gain < 0.05:
            # converged to what matters here: the residuals are in noise units, so the
            # cost is a chi-square, and a step that lowers it by less than 0.05 moves no
            # score of the diagnosis (its thresholds are tens of units)
            status = 1
            break
        J = jac(x, r)
    return _Sol(x=x, fun=r, jac=J, status=status, nfev=nfev)


def _vary_for(data: GapData) -> tuple[str, ...]:
    names: list[str] = []
    if data.free:
        names += list(FREE_FIT_NAMES)
    if data.step:
        names += ["tau_l", "tau_n"]
    return tuple(names)


def refit(data: GapData, tables: StaticTables, base: ModelParams | np.ndarray, effect: str | None = None,
          ics: Mapping[str, Any] | None = None, start: Mapping[str, float] | None = None,
          max_nfev: int = 20, vary: Sequence[str] | None = None, fix_globals: bool = False,
          horizons: Sequence[float] = (1.0,), shifts: Mapping[str, float] | None = None,
          clock_offsets: bool = True, fixed: Mapping[str, float] | None = None,
          anchor: Mapping[str, tuple[float, float]] | None = None) -> RefitResult:
    """Refit the base model (``effect=None``) or the base model plus ``effect`` to ``data``.

    Parameters
    ----------
    data : GapData
        Runs to fit.
    tables : StaticTables
        Static tables (held).
    base : ModelParams or packed vector
        Starting (warm) parameters; everything not varied is held there.
    effect : str, optional
        Name of the effect (a key of ``EFFECTS``) whose magnitude fields are fitted.
    ics : mapping, optional
        run_id -> starting initial conditions of free runs (default: from the data).
    start : mapping, optional
        Starting values of the effect fields (default :func:`effect_start`).
    max_nfev : int
        Iteration limit.
    vary : sequence of str, optional
        Global parameters fitted (default: the free-fit eight with free runs, tau_l
        and tau_n with step runs).
    fix_globals : bool
        Hold the globals and the effect (only the initial conditions are fitted): the
        held-out evaluation of a model fitted elsewhere.
    shifts : mapping, optional
        run_id -> starting clock offset of the suspension channel [s] (default 0).
    clock_offsets : bool
        Fit the per-run clock offset of the suspension channel (gamma) with its prior
        (see the module doc; default True).
    horizons : sequence of float
        Fractions of each free run fitted in turn (as in the free fit: divergent motion
        makes the output-error cost multimodal, the first part of a run keeps the start
        in the right basin); the last is always the whole run.
    fixed : mapping, optional
        Fields of other effects held in the model at these values [their units].
    anchor : mapping, optional
        name -> (mu, sigma): a Gaussian prior on fitted globals and effect fields [their
        units]. The cross-validation's fold refits are anchored at the full fit (see
        ``GapSettings.fold_anchor``). Its rows are not in the returned ``chi2``.
    """
    horizons = tuple(h for h in horizons if h < 1.0) + (1.0,)
    if len(horizons) > 1 and data.free:
        x_ics = dict(ics or {})
        x_s = dict(shifts or {})
        vals = dict(start or {})
        th = base
        for h in horizons[:-1]:
            r = refit(data.head(h), tables, th, effect, ics=x_ics, start=vals or None, max_nfev=max_nfev, vary=vary,
                      fix_globals=fix_globals, shifts=x_s, clock_offsets=clock_offsets, fixed=fixed,
                      anchor=anchor)
            th, x_ics, vals, x_s = r.theta, dict(r.ics), dict(r.values), dict(r.shifts)
        return refit(data, tables, th, effect, ics=x_ics, start=vals or None, max_nfev=max_nfev, vary=vary,
                     fix_globals=fix_globals, shifts=x_s, clock_offsets=clock_offsets, fixed=fixed,
                     anchor=anchor)
    theta = pack_params(base) if isinstance(base, ModelParams) else np.asarray(base, float)
    vary = () if fix_globals else tuple(vary if vary is not None else _vary_for(data))
    all_fields = effect_fields(effect)
    unfitted = () if fix_globals else unfitted_fields(effect, data, tables)
    efields = tuple(f for f in all_fields if f not in unfitted)
    evals = dict(effect_start(effect) if effect else {})
    evals.update(start or {})
    evals.update({f: 0.0 for f in unfitted})
    # effect fields not fitted: all of them with the globals fixed, else the unfitted ones
    preset = {**dict(fixed or {}), **(evals if fix_globals else {f: 0.0 for f in unfitted})}
    prob = GapProblem(data, tables, theta, None if fix_globals else effect, vary,
                      effect_values=preset or None, clock_offsets=clock_offsets,
                      anchor=None if fix_globals else anchor, efields=() if fix_globals else efields)
    P = default_parameters(ModelParams(**{n: float(v) for n, v in zip(PACKED_NAMES, theta)}))
    lo = [P[n].min for n in vary]
    hi = [P[n].max for n in vary]
    x0 = [float(theta[PACKED_NAMES.index(n)]) for n in vary]
    scale = [max(abs(v), PARAM_SCALE.get(n, 1e-3)) for n, v in zip(vary, x0)]
    steps = [1e-4 * s for s in scale]
    if not fix_globals:
        for f in efields:
            b = _EFFECT_BOUNDS.get(f, (-np.inf, np.inf))
            lo.append(b[0])
            hi.append(b[1])
            x0.append(float(np.clip(evals[f], b[0], b[1])))
            sc = _effect_scale(f, effect)
            scale.append(sc)
            steps.append(1e-3 * sc if f not in ("tau_c", "T_d") else 2e-4)
    for d in data.free:
        v = np.asarray((ics or {}).get(d.run_id, d.x0), float)
        x0 += list(v)
        lo += [-np.inf] * 4
        hi += [np.inf] * 4
        scale += list(NUISANCE_SCALE)
        steps += list(_IC_STEPS)
    for r in range(prob.n_s):
        sp = float(prob.prob.s_prior[r])
        # within 20 prior sigma (the prior holds it far closer): a bound keeps a bad
        # first step from moving the output by more than the linear shift can describe
        x0.append(float(np.clip((shifts or {}).get(data.free[r].run_id, 0.0), -20 * sp, 20 * sp)))
        lo.append(-20 * sp)
        hi.append(20 * sp)
        scale.append(sp)
        steps.append(0.1 * sp)  # unused: the shift's Jacobian column is analytic
    lo, hi, scale, steps = (np.asarray(a, float) for a in (lo, hi, scale, steps))
    x0 = np.clip(np.asarray(x0, float), lo + 1e-9 * scale, hi - 1e-9 * scale)
    # one-sided steps must stay inside the bounds
    steps = np.where(x0 + steps > hi, -steps, steps)
    if prob.n_x == 0:
        r = prob.residual(x0)
        return RefitResult(effect, theta, {f: evals[f] for f in all_fields}, {}, float(r @ r), int(prob.n_data), 0,
                           np.zeros((0, 0)), True, 0, fixed=dict(fixed or {}), unfitted=unfitted)
    sol = _lm(prob.residual, lambda v, r: prob.jac(v, np.where(v + steps > hi, -np.abs(steps), np.abs(steps)),
                                                     r if _FAST_JAC else None),
              x0, lo, hi, scale, max_nfev)
    x = sol.x
    th, eff, ic = prob.split(x)
    sh = prob.shifts(x)
    r = sol.fun[: sol.fun.size - prob.i_a.size]  # the anchor's rows are not data
    nm = prob.n_g + prob.n_e
    cov_m = np.zeros((nm, nm))
    if nm and not fix_globals:
        try:
            cov_m = np.linalg.pinv(_gram(sol.jac)[0])[:nm, :nm]
        except np.linalg.LinAlgError:
            cov_m = np.full((nm, nm), np.nan)
    # the effect's covariance over all its fields, NaN where a field was held at 0
    cov_e = cov_m[prob.n_g:, prob.n_g:]
    if unfitted:
        ix = [all_fields.index(f) for f in efields]
        cov_e = np.full((len(all_fields), len(all_fields)), np.nan)
        cov_e[np.ix_(ix, ix)] = cov_m[prob.n_g:, prob.n_g:]
    values = ({f: float(getattr(eff, f)) for f in all_fields} if not fix_globals
              else {f: float(evals[f]) for f in all_fields})
    return RefitResult(
        effect=effect, theta=th, values=values,
        ics={d.run_id: ic[i].copy() for i, d in enumerate(data.free)},
        chi2=float(r @ r), n=int(prob.n_data), n_params=int(prob.n_x), cov_effect=cov_e,
        converged=bool(sol.status > 0), nfev=int(sol.nfev),
        shifts={d.run_id: float(sh[i]) for i, d in enumerate(data.free) if i < sh.size},
        fixed=dict(fixed or {}), cov_model=cov_m, model_names=tuple(vary) + tuple(efields), unfitted=unfitted,
    )


def residuals_by_run(data: GapData, tables: StaticTables, fit: RefitResult) -> dict[str, np.ndarray]:
    """Normalised residuals (y - model) / sigma of every run under ``fit``: run_id ->
    (N, c) (free: the 4 ``FREE_CHANNELS`` over the whole free segment; step: M_phi, M_gamma over the
    compared window)."""
    prob = GapProblem(data, tables, fit.theta, None, ())
    eff = fit.effects()
    out: dict[str, np.ndarray] = {}
    if data.free:
        ic = np.vstack([fit.ics.get(d.run_id, d.x0) for d in data.free])
        sh = np.array([float(fit.shifts.get(d.run_id, 0.0)) for d in data.free]) if prob.n_s else None
        R = prob.free_residual(fit.theta, eff, ic, sh)
        for r, d in enumerate(data.free):
            out[d.run_id] = R[prob.prob.offsets[r]: prob.prob.offsets[r + 1]]
    if data.step:
        for s, p in zip(data.step, prob.step_predictions(fit.theta, eff)):
            out[s.run_id] = (s.y[s.win] - p[s.win]) / s.sigma
    return out


def predictions_by_run(data: GapData, tables: StaticTables, fit: RefitResult) -> dict[str, np.ndarray]:
    """Model outputs (unnormalised) on every run, same shapes as :func:`residuals_by_run`."""
    res = residuals_by_run(data, tables, fit)
    out = {}
    for d in data.free:
        out[d.run_id] = d.y - res[d.run_id] * d.sigma
    for s in data.step:
        out[s.run_id] = s.y[s.win] - res[s.run_id] * s.sigma
    return out

