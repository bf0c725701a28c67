"""The fit of one group of step runs: starting values, lmfit parameters, the model,
the minimisation with the gains and baselines solved linearly, and the Cramer-Rao sigmas.

:class:`GroupFitting` is a mixin of :class:`~ftbsysid.fits.step.StepFit`: it reads the
estimator's settings (``delay``, ``channels``, ``params``, ``max_delay``, ``method``).
"""

from __future__ import annotations

import math
import re
from types import SimpleNamespace
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.fits.step.common import CHANNEL_LAG, N_TAU_GRID, TAU_MIN
from ftbsysid.fits.step.data import StepData
from ftbsysid.fits.step.lag import delayed_lag, first_order_lag
from ftbsysid.uncertainty.colored import correlation, cramer_rao


class GroupFitting:
    """Fitting steps of :class:`~ftbsysid.fits.step.StepFit` (a mixin)."""

    delay: bool
    channels: tuple[str, ...]
    params: Any
    max_delay: float
    method: str

    def _lags(self) -> list[tuple[str, str]]:
        return [(CHANNEL_LAG[c], c) for c in self.channels]

    # ---------------------------------------------------------------- parameters
    def _initial(self, sd: StepData, lag: str, ch: str) -> tuple[float, float, float, float]:
        """Grid search: (tau, T_d, K, b) minimising the squared residual in the window."""
        w = sd.win
        y = sd.y[ch][w]
        span = float(sd.t[w[-1]] - sd.t_step)
        taus = np.geomspace(max(TAU_MIN, 0.3 * sd.h), max(0.5 * span, 10 * sd.h), N_TAU_GRID)
        delays = [0.0]
        if self.delay:
            delays = [0.0] + list(np.geomspace(sd.h, max(min(self.max_delay, 0.25 * span), 2 * sd.h), 5))
        best = (math.inf, taus[0], 0.0, 0.0, 0.0)
        yc = y - y.mean()
        syy = float(np.dot(yc, yc))
        base = {tau: first_order_lag(sd.u, sd.h, tau) for tau in taus}
        for T_d in delays:
            for tau in taus:
                g = delayed_lag(sd.u, sd.h, tau, T_d - sd.timing_shift, base[tau])[w]
                gc = g - g.mean()
                den = float(np.dot(gc, gc))
                if den <= 0:
                    continue
                num = float(np.dot(gc, yc))
                sse = syy - num * num / den
                if sse < best[0]:
                    K = num / den
                    best = (sse, float(tau), float(T_d), K, float(y.mean() - K * g.mean()))
        return best[1], best[2], best[3], best[4]

    def _make_params(self, data: Sequence[StepData], init: Mapping[str, float]) -> Any:
        """The lmfit parameters of a group (lags, dead times, per-run gains and baselines),
        with the ``params=`` overrides applied."""
        import lmfit

        p = lmfit.Parameters()
        span = max(float(sd.t[sd.win[-1]] - sd.t_step) for sd in data)
        for lag, ch in self._lags():
            p.add(f"tau_{lag}", value=init[f"tau_{lag}"], min=TAU_MIN, max=max(10 * span, 1.0))
            if self.delay:
                p.add(f"T_d_{lag}", value=min(max(init.get(f"T_d_{lag}", 0.0), 0.0), self.max_delay),
                      min=0.0, max=self.max_delay)
            for sd in data:
                p.add(f"K_{lag}_{sd.key}", value=init[f"K_{lag}_{sd.key}"])
                p.add(f"b_{lag}_{sd.key}", value=init[f"b_{lag}_{sd.key}"])
        self._apply_overrides(p, [sd.key for sd in data])
        return p

    def _apply_overrides(self, p: Any, keys: list[str]) -> None:
        """Apply the ``params=`` hook to the lmfit parameters ``p`` of runs ``keys``."""
        ov = self.params
        if ov is None:
            return
        if callable(ov):
            try:
                ov(p, keys)
            except TypeError:
                ov(p)
            return
        for name, spec in ov.items():
            if name not in p:
                continue  # e.g. a per-run name in another run's fit, or T_d without delay
            par = p[name]
            if isinstance(spec, Mapping):
                for attr in ("min", "max"):
                    if attr in spec:
                        setattr(par, attr, float(spec[attr]))
                if "value" in spec:
                    par.value = float(spec["value"])
                if "vary" in spec:
                    par.vary = bool(spec["vary"])
                if "expr" in spec:
                    par.expr = spec["expr"]
            else:
                par.value = float(spec)
                par.vary = False

    # ---------------------------------------------------------------- model
    def _predict(self, data: Sequence[StepData], pv: dict[str, float],
                 solve: frozenset[str] = frozenset()) -> list[np.ndarray]:
        """Per run: (N_win, no) model increments of the fitted channels.

        Gains and baselines named in ``solve`` are not taken from ``pv`` but solved by
        linear least squares at the given lags (variable projection) and written to ``pv``.
        """
        out = []
        for sd in data:
            cols = []
            for lag, ch in self._lags():
                T_d = pv.get(f"T_d_{lag}", 0.0) if self.delay else 0.0
                g = sd.drive(pv[f"tau_{lag}"], T_d)[sd.win]
                kn, bn = f"K_{lag}_{sd.key}", f"b_{lag}_{sd.key}"
                if kn in solve or bn in solve:
                    y = sd.y[ch][sd.win]
                    if kn in solve and bn in solve:
                        gm, ym = float(g.mean()), float(y.mean())
                        gc = g - gm
                        den = float(np.dot(gc, gc))
                        K = float(np.dot(gc, y - ym)) / den if den > 0 else 0.0
                        pv[kn], pv[bn] = K, ym - K * gm
                    elif kn in solve:
                        den = float(np.dot(g, g))
                        pv[kn] = float(np.dot(g, y - pv[bn])) / den if den > 0 else 0.0
                    else:
                        pv[bn] = float(np.mean(y - pv[kn] * g))
                cols.append(pv[kn] * g + pv[bn])
            out.append(np.column_stack(cols))
        return out

    def _observed(self, sd: StepData) -> np.ndarray:
        """(N_win, no) measured increments of the fitted channels."""
        return np.column_stack([sd.y[ch][sd.win] for _, ch in self._lags()])

    def _scales(self, sd: StepData) -> np.ndarray:
        """Residual weight per fitted channel: 1 / pre-step noise."""
        return np.array([1.0 / sd.noise[ch] if sd.noise[ch] > 0 else 1.0 for _, ch in self._lags()])

    @staticmethod
    def _projectable(params: Any) -> frozenset[str]:
        """Free, unbounded, untied gains and baselines no expression refers to."""
        exprs = " ".join(par.expr for par in params.values() if par.expr)
        used = set(re.findall(r"[A-Za-z_]\w*", exprs))
        return frozenset(
            n for n, par in params.items()
            if n.startswith(("K_", "b_")) and par.vary and not par.expr and n not in used
            and not np.isfinite(par.min) and not np.isfinite(par.max)
        )

    def _fit_group(self, data: Sequence[StepData], init: Mapping[str, float]) -> dict[str, Any]:
        import lmfit

        params = self._make_params(data, init)
        obs = [self._observed(sd) for sd in data]
        scl = [self._scales(sd) for sd in data]
        solve = self._projectable(params)
        work = params.copy()
        for n in solve:
            work[n].vary = False

        def resid(p: Any) -> np.ndarray:
            pv = p.valuesdict()
            pred = self._predict(data, pv, solve)
            return np.concatenate([((o - m) * s).ravel() for o, m, s in zip(obs, pred, scl)])

        if any(par.vary and not par.expr for par in work.values()):
            kws = {}
            if self.method == "least_squares":
                kws = dict(x_scale="jac", xtol=1e-10, ftol=1e-10, gtol=1e-10)
            mres = lmfit.minimize(resid, work, method=self.method, **kws)
            best = mres.params
        else:  # nothing nonlinear left to fit: the linear solution is the fit
            r0 = resid(work)
            mres = SimpleNamespace(success=True, message="linear least squares", nfev=1,
                                   residual=r0, params=work)
            best = work
        pv = best.valuesdict()
        pred = self._predict(data, pv, solve)  # writes the solved gains and baselines
        for n in solve:
            best[n].set(value=pv[n], vary=True)
        best.update_constraints()
        pv = best.valuesdict()
        pred = self._predict(data, pv)
        res = [o - m for o, m in zip(obs, pred)]
        free = [n for n, par in best.items() if par.vary and not par.expr]
        sens = self._sensitivities(data, best, free)
        if free:
            cov, cov_w = self._covariance(sens, res, scl, len(free))
            se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
            se_w = np.sqrt(np.clip(np.diag(cov_w), 0.0, None))
            corr = correlation(cov)
        else:
            se = se_w = np.zeros(0)
            cov = corr = np.zeros((0, 0))
        return dict(params=best, pv=pv, free=free, stderr=dict(zip(free, se)),
                    stderr_white=dict(zip(free, se_w)), cov=cov, corr=corr, resid=res, pred=pred,
                    obs=obs, mres=mres, scales=scl)

    def _covariance(self, sens: Sequence[np.ndarray], res: Sequence[np.ndarray],
                    scl: Sequence[np.ndarray], p: int) -> tuple[np.ndarray, np.ndarray]:
        """Coloured and white Cramer-Rao covariances (``cramer_rao``), channel by channel
        when no parameter acts on two channels (then the information matrix is block
        diagonal and the per-channel sandwiches give its diagonal blocks exactly; the
        cross-channel blocks, from cross-correlated residuals only, are left at zero)."""
        no = len(self.channels)
        S_w = [S * s[None, :, None] for S, s in zip(sens, scl)]
        r_w = [r * s[None, :] for r, s in zip(res, scl)]
        acts = np.zeros((no, p), bool)
        for S in S_w:
            acts |= np.any(S != 0.0, axis=0)
        groups = [np.flatnonzero(acts[c]) for c in range(no)]
        if no == 1 or np.any(acts.sum(axis=0) > 1):
            cr = cramer_rao(S_w, r_w, np.ones(no))
            return cr.cov, cr.cov_white
        cov = np.zeros((p, p))
        cov_w = np.zeros((p, p))
        for c, idx in enumerate(groups):
            if idx.size == 0:
                continue
            cr = cramer_rao([S[:, c:c + 1, :][:, :, idx] for S in S_w], [r[:, c:c + 1] for r in r_w],
                            np.ones(1))
            cov[np.ix_(idx, idx)] = cr.cov
            cov_w[np.ix_(idx, idx)] = cr.cov_white
        return cov, cov_w

    def _sensitivities(self, data: Sequence[StepData], best: Any,
                       free: list[str]) -> list[np.ndarray]:
        """Per run (N_win, no, p): d model / d parameter (central differences; through
        the lmfit constraint expressions)."""
        base = best.copy()
        tied = any(par.expr for par in base.values())
        pv0 = base.valuesdict()
        sens = [np.zeros((sd.win.size, len(self.channels), len(free))) for sd in data]
        for j, name in enumerate(free):
            v = float(base[name].value)
            if name.startswith("K_") or name.startswith("b_"):  # linear: any step is exact
                step = 1e-3 * max(abs(v), 1e-6)
            elif name.startswith("tau_"):
                step = 1e-4 * max(abs(v), 1e-3)
            else:  # dead time
                step = 1e-4 * max(abs(v), data[0].h)
            preds = []
            for sgn in (+1.0, -1.0):
                if tied:
                    p = base.copy()
                    p[name].set(value=v + sgn * step, min=-np.inf, max=np.inf)
                    p.update_constraints()
                    pv = p.valuesdict()
                else:
                    pv = dict(pv0)
                    pv[name] = v + sgn * step
                preds.append(self._predict(data, pv))
            for i in range(len(data)):
                sens[i][:, :, j] = (preds[0][i] - preds[1][i]) / (2 * step)
        return sens
