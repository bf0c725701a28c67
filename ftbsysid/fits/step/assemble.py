"""From the fits to the result: estimates, per-run table, spread, diagnostics, documents.

:class:`ResultAssembly` is a mixin of :class:`~ftbsysid.fits.step.StepFit`.
"""

from __future__ import annotations

import math
import os
from typing import Any, Mapping, Sequence

import numpy as np
from scipy import stats

from ftbsysid.fits.result import (
    Estimate,
    FitInfo,
    FitResult,
    Provenance,
    correlation_warnings,
    jsonable,
)
from ftbsysid.fits.step.common import SHORT_LAGS, TWIN, UNIT
from ftbsysid.fits.step.data import StepData, normalised_acf
from ftbsysid.fits.step.result import StepFitResult
from ftbsysid.uncertainty.colored import cramer_rao


class ResultAssembly:
    """Result steps of :class:`~ftbsysid.fits.step.StepFit` (a mixin)."""

    delay: bool
    channels: tuple[str, ...]
    window: Any
    timing: Any
    method: str
    rms_ratio_warn: float
    p_warn: float

    def _estimate(self, g: Mapping[str, Any], name: str, unit: str) -> Estimate:
        """Parameter ``name`` of the fit ``g`` with its sigmas, or marked tied or fixed."""
        par = g["params"][name]
        if name in g["stderr"]:
            note = ""
            v = float(par.value)
            tol = 1e-9 * max(1.0, abs(v))
            if np.isfinite(par.min) and v - par.min <= tol:
                note = "at its lower bound: the sigma is that of an interior point"
            elif np.isfinite(par.max) and par.max - v <= tol:
                note = "at its upper bound: the sigma is that of an interior point"
            return Estimate(v, float(g["stderr"][name]), unit,
                            stderr_white=float(g["stderr_white"][name]), note=note)
        if par.expr:
            return Estimate(float(par.value), None, unit, note=f"tied: {par.expr}")
        return Estimate(float(par.value), None, unit, fixed=True)

    def _twin_gain(self, sd: StepData, lag: str, ch: str, pv: Mapping[str, float]
                   ) -> tuple[str, float, float, float] | None:
        """Gain of the twin channel (C_l for M_phi ...) at the fitted lag: linear fit."""
        tw = TWIN[ch]
        if tw not in sd.y:
            return None
        T_d = pv.get(f"T_d_{lag}", 0.0) if self.delay else 0.0
        g = sd.drive(pv[f"tau_{lag}"], T_d)[sd.win]
        y = sd.y[tw][sd.win]
        A = np.column_stack([g, np.ones_like(g)])
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        r = y - A @ coef
        cr = cramer_rao([A[:, None, :]], [r[:, None]], np.ones(1))
        return tw, float(coef[0]), float(cr.stderr[0]), float(cr.stderr_white[0])

    def _diagnostics(self, data: Sequence[StepData], g: Mapping[str, Any],
                     warn: list[str]) -> dict[str, Any]:
        """Residual rms vs noise, short-lag whiteness, common transient misfit, per channel."""
        out: dict[str, Any] = {}
        for j, (lag, ch) in enumerate(self._lags()):
            res = [r[:, j] for r in g["resid"]]
            rms = float(np.sqrt(np.mean(np.concatenate(res) ** 2)))
            noise = float(np.sqrt(np.mean([sd.noise[ch] ** 2 for sd in data])))
            ratio = rms / noise if noise > 0 else math.inf
            # whiteness at short lags, against what the pre-step noise is
            rho_r = np.mean([normalised_acf(r, SHORT_LAGS) for r in res], axis=0)
            rho_n = np.mean([sd.noise_rho[ch] for sd in data], axis=0)
            n_tot = sum(r.size for r in res)
            excess = float(np.max(np.abs(rho_r[1:] - rho_n[1:])))
            white_lim = max(0.1, 5.0 / math.sqrt(n_tot))
            # transient misfit common to the runs: residuals / gain, aligned on the step
            tau = float(g["pv"][f"tau_{lag}"])
            hmax = max(sd.h for sd in data)
            n_win = max(5, int(round(5 * tau / hmax)))
            acc = np.zeros(n_win)
            wsum = 0.0
            n_runs_used = 0
            for sd, r in zip(data, res):
                K = float(g["pv"][f"K_{lag}_{sd.key}"])
                if K == 0 or sd.noise[ch] <= 0:
                    continue
                k0 = int(np.searchsorted(sd.win, sd.i_step))
                seg = r[k0:k0 + n_win] / K
                if seg.size < n_win:
                    continue
                w = (K / sd.noise[ch]) ** 2
                acc += w * seg
                wsum += w
                n_runs_used += 1
            q = z = float("nan")
            if wsum > 0:
                m = acc / wsum  # ensemble mean of the normalised residual
                q = float(np.sum(m ** 2) * wsum) / n_win  # 1 for noise only
                s2 = float(np.sum(rho_n[1:] ** 2))
                z = (q - 1.0) * n_win / math.sqrt(2.0 * n_win * (1.0 + 2.0 * s2))
            out[ch] = dict(rms=rms, noise=noise, rms_ratio=ratio, acf_residual=rho_r.tolist(),
                           acf_noise=rho_n.tolist(), acf_excess=excess, transient_ratio=q,
                           transient_z=z, transient_samples=n_win)
            if ratio > self.rms_ratio_warn:
                warn.append(f"{ch}: residual rms {rms:.3g} is {ratio:.2f} x the pre-step noise "
                            f"{noise:.3g}: the first-order lag does not describe the response "
                            "(or the noise changed after the step)")
            if excess > white_lim:
                warn.append(f"{ch}: residuals are non-white at short lags beyond the pre-step noise "
                            f"(autocorrelation excess {excess:.2f} > {white_lim:.2f}): first order "
                            "may be too simple for this channel")
            if math.isfinite(z) and z > 5.0 and q > 1.3:
                warn.append(f"{ch}: systematic misfit in the first {n_win * hmax * 1e3:.0f} ms after the "
                            f"step, common to the runs (mean residual power {q:.1f} x noise, z = {z:.1f}): "
                            "the transient is not first order (e.g. a faster, higher-order part)")
        return out

    def _lag_estimates(self, g: Mapping[str, Any],
                       lags: Sequence[tuple[str, str]]) -> dict[str, Estimate]:
        """tau (and dead time) of each channel from one fit's values and sigmas."""
        params = {f"tau_{lag}": self._estimate(g, f"tau_{lag}", "s") for lag, _ in lags}
        if self.delay:
            params.update({f"T_d_{lag}": self._estimate(g, f"T_d_{lag}", "s") for lag, _ in lags})
        return params

    def _joint_parameters(self, data: Sequence[StepData], joint: Mapping[str, Any]
                          ) -> tuple[dict[str, Estimate], list[str], np.ndarray | None]:
        """The joint fit's estimates (lags, dead times, per-run gains), the estimated ones
        among them and their correlation matrix."""
        params = self._lag_estimates(joint, self._lags())
        for lag, ch in self._lags():
            for sd in data:
                params[f"K_{lag}_{sd.key}"] = self._estimate(joint, f"K_{lag}_{sd.key}", UNIT[ch])
        shown = [n for n in params if n in joint["free"]]
        idx = [joint["free"].index(n) for n in shown]
        corr = joint["corr"][np.ix_(idx, idx)] if idx else None
        return params, shown, corr

    def _run_channel(self, i: int, j: int, sd: StepData, lag: str, ch: str,
                     joint: Mapping[str, Any], g: Mapping[str, Any] | None) -> dict[str, Any]:
        """One run's row entry for one channel: its own fit (if any) and the joint one."""
        sub: dict[str, Any] = {"channel": ch}
        if g is not None:
            sub["tau"] = self._estimate(g, f"tau_{lag}", "s").to_dict()
            sub["gain"] = self._estimate(g, f"K_{lag}_{sd.key}", UNIT[ch]).to_dict()
            sub["delay"] = (self._estimate(g, f"T_d_{lag}", "s").to_dict() if self.delay else None)
            sub["rms"] = float(np.sqrt(np.mean(g["resid"][0][:, j] ** 2)))
        else:
            sub["rms"] = float(np.sqrt(np.mean(joint["resid"][i][:, j] ** 2)))
        Kj = joint["pv"][f"K_{lag}_{sd.key}"]
        Kse = joint["stderr"].get(f"K_{lag}_{sd.key}")
        sub["gain_joint"] = {"value": Kj, "stderr": Kse, "unit": UNIT[ch]}
        sub["gain_per_cmu"] = {"value": Kj / sd.step_size,
                               "stderr": None if Kse is None else Kse / abs(sd.step_size),
                               "unit": UNIT[ch]}
        sub["rms_joint"] = float(np.sqrt(np.mean(joint["resid"][i][:, j] ** 2)))
        sub["noise"] = sd.noise[ch]
        tw = self._twin_gain(sd, lag, ch, joint["pv"])
        if tw is not None:
            sub["twin"] = {"channel": tw[0], "gain": tw[1], "stderr": tw[2], "stderr_white": tw[3],
                           "gain_per_cmu": tw[1] / sd.step_size, "unit": UNIT[tw[0]]}
        return sub

    def _per_run_rows(self, data: Sequence[StepData], joint: Mapping[str, Any],
                      per: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
        """The ``extra.per_run`` table: one row per run."""
        rows: list[dict[str, Any]] = []
        for i, sd in enumerate(data):
            g = per[i] if per else None
            row: dict[str, Any] = dict(
                run_id=sd.run_id, file=sd.file, t_step=sd.t_step, step_source=sd.step_source,
                cmu_before=sd.cmd_before, cmu_after=sd.cmd_after, timing_shift=sd.timing_shift,
                n_data=int(sd.win.size), converged=bool(g["mres"].success) if g else None,
            )
            for j, (lag, ch) in enumerate(self._lags()):
                row[ch] = self._run_channel(i, j, sd, lag, ch, joint, g)
                row[f"lag_{lag}"] = ch
            rows.append(row)
        return rows

    def _spread(self, data: Sequence[StepData], joint: Mapping[str, Any],
                per: Sequence[Mapping[str, Any]], warn: list[str]) -> dict[str, Any]:
        """Spread of the per-run lags (and dead times) about the joint ones, with a
        chi-square test of their consistency (a warning below ``p_warn``)."""
        spread: dict[str, Any] = {}
        if not per or len(data) <= 1:
            return spread
        lags = self._lags()
        names = [f"tau_{lag}" for lag, _ in lags] + ([f"T_d_{lag}" for lag, _ in lags] if self.delay else [])
        for name in names:
            vals = np.array([g["pv"][name] for g in per])
            sig = np.array([g["stderr"].get(name, np.nan) for g in per])
            jv = float(joint["pv"][name])
            ent: dict[str, Any] = dict(values=vals.tolist(), stderr=sig.tolist(), joint=jv,
                                       std=float(np.std(vals, ddof=1)), mean=float(np.mean(vals)))
            good = np.isfinite(sig) & (sig > 0)
            if good.sum() >= 2 and name in joint["free"]:
                chi2 = float(np.sum(((vals[good] - jv) / sig[good]) ** 2))
                dof = int(good.sum() - 1)
                p = float(stats.chi2.sf(chi2, dof))
                ent.update(chi2=chi2, dof=dof, p_value=p)
                if p < self.p_warn and name.startswith("tau_"):
                    warn.append(f"per-run {name} disagree beyond their sigmas (chi2 = {chi2:.1f} for "
                                f"{dof} dof, p = {p:.2g}; run-to-run std {ent['std']:.3g} s): the runs "
                                "do not share one lag, or the sigmas are too small")
            spread[name] = ent
        return spread

    def _joint_info(self, data: Sequence[StepData], joint: Mapping[str, Any],
                    diag: Mapping[str, Any], warn: list[str]) -> FitInfo:
        """How the joint fit went: residual rms against the noise per channel, chisqr
        (the minimised sum of squares of the noise-weighted residual) and nvarys."""
        mres = joint["mres"]
        rms: dict[str, float] = {}
        for lag, ch in self._lags():
            rms[ch] = diag[ch]["rms"]
            rms[f"{ch}_noise"] = diag[ch]["noise"]
        cost = float(np.sum(mres.residual ** 2)) if mres.residual is not None else None
        return FitInfo(
            cost=cost, rms=rms, iterations=int(mres.nfev), converged=bool(mres.success),
            status="ok" if mres.success else f"not converged: {mres.message}",
            warnings=tuple(warn), n_data=int(sum(sd.win.size for sd in data) * len(self._lags())),
            n_runs=len(data), chisqr=cost, nvarys=len(joint["free"]),
        )

    def _settings(self) -> dict[str, Any]:
        """The settings recorded in the document (``extra.settings``)."""
        return dict(delay=self.delay, channels=list(self.channels),
                    window=list(self.window) if self.window is not None else [-0.1, None],
                    timing=self.timing, method=self.method,
                    model="dM = K lag_tau(u(t - T_d)) + b, u the normalised commanded C_mu")

    def _assemble(self, data: Sequence[StepData], joint: Mapping[str, Any],
                  per: Sequence[Mapping[str, Any]], provenance: Provenance | None) -> StepFitResult:
        """The result: joint estimates and document, per-run table, spread, diagnostics."""
        warn: list[str] = []
        params, shown, corr = self._joint_parameters(data, joint)
        if corr is not None:
            warn += correlation_warnings(shown, corr, 0.95)
        diag = self._diagnostics(data, joint, warn)
        per_rows = self._per_run_rows(data, joint, per)
        spread = self._spread(data, joint, per, warn)
        for i, g in enumerate(per):
            if not g["mres"].success:
                warn.append(f"{data[i].run_id}: per-run fit did not converge ({g['mres'].message})")
        info = self._joint_info(data, joint, diag, warn)
        extra = dict(
            per_run=per_rows, spread=spread, diagnostics=diag,
            baselines={n: joint["pv"][n] for n in joint["pv"] if n.startswith("b_")},
            settings=self._settings(),
        )
        fr = FitResult(kind="step", parameters=params, correlation_names=tuple(shown),
                       correlation=corr, fit=info, extra=jsonable(extra),
                       provenance=provenance if provenance is not None else _provenance(data))
        per_results = tuple(self._per_fit_result(sd, g) for sd, g in zip(data, per)) if per else ()
        return StepFitResult(result=fr, per_run=per_results, run_ids=tuple(sd.run_id for sd in data),
                             options=self.get_params(),
                             _values={"joint": dict(joint["pv"]),
                                      **{sd.run_id: dict(g["pv"]) for sd, g in zip(data, per)}})

    def _per_fit_result(self, sd: StepData, g: Mapping[str, Any]) -> FitResult:
        """The document of one run's own fit (kind ``"step"``)."""
        lags = self._lags()
        params = self._lag_estimates(g, lags)
        for lag, ch in lags:
            params[f"K_{lag}"] = self._estimate(g, f"K_{lag}_{sd.key}", UNIT[ch])
        rms = {ch: float(np.sqrt(np.mean(g["resid"][0][:, j] ** 2))) for j, (lag, ch) in enumerate(lags)}
        for lag, ch in lags:
            rms[f"{ch}_noise"] = sd.noise[ch]
        m = g["mres"]
        cost = float(np.sum(m.residual ** 2))
        info = FitInfo(cost=cost, rms=rms, iterations=int(m.nfev),
                       converged=bool(m.success), status="ok" if m.success else str(m.message),
                       n_data=int(sd.win.size * len(lags)), n_runs=1, chisqr=cost,
                       nvarys=len(g["free"]))
        return FitResult(kind="step", parameters=params, fit=info,
                         extra={"run_id": sd.run_id, "file": sd.file, "t_step": sd.t_step,
                                "step_source": sd.step_source, "cmu_before": sd.cmd_before,
                                "cmu_after": sd.cmd_after})


def _provenance(data: Sequence[StepData]) -> Provenance:
    """Hashes of the runs' files (those still on disk), the version and the command."""
    paths = [sd.path for sd in data if sd.path and os.path.isfile(sd.path)]
    try:
        return Provenance.collect(paths, command="StepFit.fit")
    except OSError:  # pragma: no cover - a file vanished since it was read
        return Provenance(command="StepFit.fit", version=_version())


def _version() -> str:
    try:
        from ftbsysid import __version__

        return str(__version__)
    except Exception:  # pragma: no cover
        return ""
