"""The residuals a gap refit minimises, and their Jacobian.

The same compiled simulator as the free fit (``OutputErrorProblem`` for the free runs,
the locked mode for step runs) with the effect's magnitude fields as extra parameters
next to the dynamic parameters and each free run's initial conditions.

Parameter vector ``x = [globals (vary), effect magnitudes, 4 initial conditions per
free run, one clock offset per free run]``. Residuals are normalised by each run's own
noise floor, so the cost is a chi-square in units of that noise; the clock offsets'
Gaussian prior and an optional anchor on the globals and effect fields append rows.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Mapping, Sequence

import numpy as np

from ftbsysid.fits.free import OutputErrorProblem
from ftbsysid.gap.data import FREE_COLUMNS, GapData
from ftbsysid.model import StaticTables
from ftbsysid.model.effects import EFFECTS, SENSOR_FIELDS, Effects, apply_sensor_effects
from ftbsysid.model.params import PACKED_NAMES
from ftbsysid.model.sensitivity import (SENS_EFFECT_FIELDS, dead_time_inert, effect_vary_code,
                                       sensitivities_supported)
from ftbsysid.model.simulate import LockedInputs, locked_inputs, simulate_locked_many

__all__ = ["FAST_JAC", "GapProblem", "effect_fields"]

#: The optimiser hands its residual to the Jacobian, and an effect field's step-run
#: column found exactly 0 once is not simulated again (False: both are simulated every
#: time; the same numbers, benchmarks/bench_refit.py compares the two).
FAST_JAC = True


def effect_fields(name: str | None) -> tuple[str, ...]:
    """The fitted fields of effect ``name`` (its magnitude fields; shapes stay at their
    defaults)."""
    return () if name is None else tuple(EFFECTS[name].magnitude_fields)


_I_GDD = FREE_COLUMNS.index("gamma_dd")


def _sensed(eff: Effects, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n, 4) outputs of one run as the sensors report them (potentiometer lag on phi and
    gamma, accelerometer scale on gamma_dd; the balance moment is untouched)."""
    out = np.array(y, float, copy=True)
    out[:, 0], out[:, 1], out[:, _I_GDD] = apply_sensor_effects(eff, t, y[:, 0], y[:, 1], y[:, _I_GDD])
    return out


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
        self._locked: list[LockedInputs] | None = None  # the step runs' inputs (step_predictions)
        # every free run blows at a constant C_mu: a dead time changes nothing in them
        self._steady = bool(self.nf) and dead_time_inert(self.prob.c_cat, self.prob.offsets)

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
                out[m] = p.shift_outputs(out[m], shifts)
        return out

    def free_residual(self, th, eff, ic, shifts=None) -> np.ndarray:
        p = self.prob
        return (p.y - self.free_outputs(th, eff, ic, shifts=shifts)[0]) * p.w

    def step_predictions(self, th: np.ndarray, eff: Effects) -> list[np.ndarray]:
        """Per step run, the model's (N, 2) moment increments after the best gain and
        offset per channel over the compared window."""
        if self._locked is None:
            # a step run's prescribed attitude, rates and initial lags do not depend on
            # the parameters: prepared once for the refit's every residual
            self._locked = [locked_inputs(self.tables, s.t, s.phi, s.gamma, s.cmu) for s in self.data.step]
        out = []
        for s, tr in zip(self.data.step, simulate_locked_many(th, self.tables, self._locked, effects=eff)):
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
        """Jacobian of :meth:`residual` at ``x``: the free runs' columns exact
        (:meth:`_exact_free_columns`) unless an effect with a history is on, the rest
        forward differences with steps ``steps``; ``r0`` is ``residual(x)`` when the
        caller has it (the optimiser always does): its free and step parts are not
        simulated again."""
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
        filled = self._exact_free_columns(J, th, eff, ic, s, steps) if self.nf else None
        exact = filled is not None
        if self.nf and self.n_g and not exact:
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
            if self.nf and f not in (filled or ()):
                J[:nfree, j] = (self.free_residual(thp, effp, icp, s).ravel() - r_free) / steps[j]
            if self.data.step and not (FAST_JAC and f in self._step_inert):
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
            for r in range(self.nf if not exact else 0):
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
                dy = p.time_derivative(y0)
                for r in range(self.nf):
                    a, b = p.offsets[r], p.offsets[r + 1]
                    Jr = np.zeros((self.prob.y.shape[0], p.no))
                    Jr[a:b, p.shift_cols] = -dy[a:b] * p.w[a:b][:, p.shift_cols]
                    J[:nfree, self.i_s + r] = Jr.ravel()
                    J[nfree + r_step.size + r, self.i_s + r] = 1.0 / p.s_prior[r]
        return J

    def _exact_free_columns(self, J: np.ndarray, th: np.ndarray, eff: Effects, ic: np.ndarray,
                            s: np.ndarray, steps: np.ndarray) -> frozenset[str] | None:
        """Fill the free runs' columns of the globals, the effect fields and the initial
        conditions from the compiled forward sensitivities (exact derivatives of the same
        RK4 map on the sample grid, one pass instead of a simulation per column) when
        the model has no effect with a history on (the sensitivities do not model
        delays; a blowing dead time on free runs of constant blowing changes nothing,
        :func:`~ftbsysid.model.sensitivity.dead_time_inert`, and its column is zero):
        returns the effect fields filled (all but a history effect's field, differenced
        by the caller), or None and nothing filled.
        The sensors' lag and scale act on the outputs after the simulation: linear in
        them, they act on the derivatives as on the outputs, and their own columns are
        differences of the sensed outputs of the one simulation."""
        p = self.prob
        ek = (replace(eff, T_d=0.0) if self._steady else eff).kernel_array()
        if not sensitivities_supported(ek):
            return None
        inert = ("T_d",) if self._steady else ()
        p.eff = ek
        sens_fields = [k for k, f in enumerate(self.efields) if f in SENS_EFFECT_FIELDS]
        codes = np.array(list(self.vary) + [effect_vary_code(self.efields[k]) for k in sens_fields], np.int64)
        out, so = p.sens_pass(th, self.pk, p.x0s(ic, np.zeros(0)), kmax=1, vary=codes)
        n_v = codes.size
        self._sensor_columns(J, out, eff, s, steps)
        if eff.on_sensors:
            for r in range(self.nf):
                a, b = p.offsets[r], p.offsets[r + 1]
                for j in range(so.shape[2]):
                    so[a:b, :, j] = _sensed(eff, p.t_cat[a:b], so[a:b, :, j])
        if self.n_s and np.any(s):
            # the clock offsets are linear in the outputs: the same on their derivatives
            for j in range(so.shape[2]):
                so[:, :, j] = p.shift_outputs(so[:, :, j], s)
        n, nfree = p.y.shape[0], p.y.size
        for j in range(self.n_g):
            J[:nfree, j] = -(so[:, :, j] * p.w).ravel()
        for q, k in enumerate(sens_fields):
            J[:nfree, self.n_g + k] = -(so[:, :, self.n_g + q] * p.w).ravel()
        for r in range(self.nf):
            a, b = p.offsets[r], p.offsets[r + 1]
            for k in range(4):
                col = np.zeros((n, p.no))
                col[a:b] = -so[a:b, :, n_v + k] * p.w[a:b]
                J[:nfree, self.n_g + self.n_e + 4 * r + k] = col.ravel()
        return frozenset(f for f in self.efields if f in SENS_EFFECT_FIELDS or f in SENSOR_FIELDS or f in inert)

    def _sensor_columns(self, J: np.ndarray, out: np.ndarray, eff: Effects, s: np.ndarray,
                        steps: np.ndarray) -> None:
        """The free runs' columns of the sensor fields (lag, accelerometer scale):
        forward differences of the sensed outputs ``out`` of one simulation."""
        p = self.prob
        for k, f in enumerate(self.efields):
            if f not in SENSOR_FIELDS:
                continue
            j = self.n_g + k
            effp = replace(eff, **{f: getattr(eff, f) + steps[j]})
            d = np.empty_like(out)
            for r in range(self.nf):
                a, b = p.offsets[r], p.offsets[r + 1]
                d[a:b] = (_sensed(effp, p.t_cat[a:b], out[a:b]) - _sensed(eff, p.t_cat[a:b], out[a:b])) / steps[j]
            if self.n_s and np.any(s):
                d = p.shift_outputs(d, s)
            J[:p.y.size, j] = -(d * p.w).ravel()
