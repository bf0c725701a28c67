"""The state a design starts from: the current estimate, its runs' information, the
noise of a new hold and the step runs' share.

:func:`design_state` takes a campaign, its static database, a free-fit document (or
result) and optionally the step fit, and simulates every free run at the estimate
with the fit's own problem (:mod:`.information`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.design.information import (
    MODE_STEP,
    BadDesignInput,
    Information,
    RunInfo,
    Setting,
    coloured_covariance,
    run_information,
    summed_information,
)
from ftbsysid.fits.free import base_params_from_run, prepare_free_runs, select_modes
from ftbsysid.model import StaticTables, kernel
from ftbsysid.model.params import PACKED_NAMES

#: Longest free motion of a simulated new run when the campaign's runs are shorter [s].
NEW_RUN_S = 4.0
#: The blowing lags a step run informs, and the table channel each lags.
LAGS = {"tau_l": 0, "tau_n": 1}


@dataclass(frozen=True)
class StepState:
    """What the campaign's step runs tell about the blowing lags.

    Attributes
    ----------
    value, sigma : dict
        tau_l, tau_n and their sigma now [s].
    signal : dict
        Sum over the step runs of the squared step of the lagged moment [N^2 m^2]: the
        information of a lag grows in proportion (same record, same noise).
    """

    value: Mapping[str, float]
    sigma: Mapping[str, float]
    signal: Mapping[str, float]

    def after(self, extra: Mapping[str, float]) -> dict[str, float]:
        """Sigma of each lag with step runs of squared steps ``extra`` added [s]."""
        out = {}
        for n, s in self.sigma.items():
            base = self.signal.get(n, 0.0)
            gain = 1.0 + extra.get(n, 0.0) / base if base > 0 else 1.0
            out[n] = s / math.sqrt(gain)
        return out


@dataclass(frozen=True)
class DesignState:
    """The current estimate and its information.

    Attributes
    ----------
    setting : Setting
    runs : tuple of RunInfo
        The campaign's free runs.
    info : Information
        Their summed information (white) with the coloured inflation.
    sigma_now : ndarray
        Predicted sigma of theta now (coloured) [SI].
    reported : dict
        The fit document's own stderr per parameter [SI].
    values : dict
        The estimate per parameter [SI].
    hold_sigma : tuple of float
        Noise of a hold mean of ``hold_ref_s`` in M_phi and M_gamma, without the
        nugget [N m].
    nugget : tuple of float
        Model-error variance every hold carries [N^2 m^2].
    hold_ref_s : float
        Duration of the campaign's holds [s].
    holds : ndarray
        (n, 3) phi [rad], gamma [rad], C_mu of the campaign's holds.
    steps : StepState or None
    levels : tuple of float
        Blowing levels the tables represent with surfaces [-].
    """

    setting: Setting
    runs: tuple[RunInfo, ...]
    info: Information
    sigma_now: np.ndarray
    reported: Mapping[str, float]
    values: Mapping[str, float]
    hold_sigma: tuple[float, float]
    nugget: tuple[float, float]
    hold_ref_s: float
    holds: np.ndarray
    steps: StepState | None
    levels: tuple[float, ...]

    def hold_noise(self, seconds: float) -> np.ndarray:
        """Sigma of a hold mean of ``seconds`` in M_phi and M_gamma [N m]."""
        f = self.hold_ref_s / max(seconds, 1e-3)
        return np.sqrt(np.array(self.hold_sigma) ** 2 * f + np.array(self.nugget))


def fit_document(fit: Any) -> dict[str, Any]:
    """The ``ftbsysid.fit/1`` document of a free fit (a result object or the document)."""
    if hasattr(fit, "result") and hasattr(fit.result, "to_dict"):
        return fit.result.to_dict()
    if hasattr(fit, "to_dict"):
        return fit.to_dict()
    if isinstance(fit, Mapping):
        return dict(fit)
    raise BadDesignInput(f"--fit: expected a free-fit document, got {type(fit).__name__}")


def _estimate(doc: Mapping[str, Any], run: Any) -> tuple[tuple[str, ...], np.ndarray, dict, dict]:
    """Names varied, packed theta, values and stderr from a free-fit document."""
    if doc.get("kind") != "free":
        raise BadDesignInput(f"--fit: expected a free-fit document (kind 'free'), got kind {doc.get('kind')!r}")
    pars = doc.get("parameters", {})
    values = {n: float(p["value"]) for n, p in pars.items() if n in PACKED_NAMES}
    names = tuple(n for n in doc.get("correlation", {}).get("names", []) if n in values) or \
        tuple(n for n, p in pars.items() if n in values and not p.get("fixed"))
    params = base_params_from_run(run, **values)
    theta = np.array([getattr(params, n) for n in PACKED_NAMES], float)
    stderr = {n: float(pars[n]["stderr"]) for n in names if pars[n].get("stderr") is not None}
    return names, theta, {n: values[n] for n in names}, stderr


def _levels(db: Any) -> tuple[float, ...]:
    """Blowing levels with surfaces (0 first)."""
    cm = np.asarray(db.tables.cmu, float)
    surf = getattr(db, "surfaces", {}) or {}
    return (0.0,) + tuple(float(cm[k]) for k in sorted(surf) if abs(cm[k]) > 0)


def _hold_noise(db: Any, camp: Any) -> tuple[tuple[float, float], tuple[float, float], float, np.ndarray]:
    """Noise of the campaign's hold means (median), the nugget, hold duration, holds."""
    sig, nug = [], []
    for c in ("M_phi", "M_gamma"):
        gp = (getattr(db, "gp0", {}) or {}).get(c)
        if gp is None:
            sig.append(1e-4)
            nug.append(0.0)
            continue
        sig.append(float(np.sqrt(np.median(np.asarray(gp.noise, float)))))
        nug.append(float(gp.hyper.nugget))
    dur, pts = [], []
    for r in camp.static:
        for h in r.meta.holds:
            dur.append(h.t_end - h.t_start)
            pts.append((h.phi_set, h.gamma_set, h.cmu_right - h.cmu_left))
    return (sig[0], sig[1]), (nug[0], nug[1]), float(np.median(dur)) if dur else 1.0, np.array(pts).reshape(-1, 3)


def lag_step(tables: StaticTables, phi: float, gamma: float, before: float, after: float) -> tuple[float, float]:
    """Step of the lagged blowing moments (M_phi, M_gamma) [N m] at an attitude [rad]."""
    pk = tables.packed()
    a = kernel.eval_table(pk.phi, pk.gamma, pk.cmu, pk.coef, pk.k0, float(phi), float(gamma), float(before))
    b = kernel.eval_table(pk.phi, pk.gamma, pk.cmu, pk.coef, pk.k0, float(phi), float(gamma), float(after))
    return float(b[2] - a[2]), float(b[3] - a[3])


def _step_state(step: Any, camp: Any, tables: StaticTables) -> StepState | None:
    """The lags' sigma now and the step signal of the campaign's step runs."""
    if step is None:
        return None
    doc = fit_document(step)
    pars = doc.get("parameters", {})
    if not all(n in pars and pars[n].get("stderr") for n in LAGS):
        return None
    signal = {n: 0.0 for n in LAGS}
    for r in camp.step:
        h = r.meta.holds[0]
        c = r.data["cmu_command"].to_numpy(float)
        c = c[np.isfinite(c)]
        if c.size < 2:
            continue
        dm = lag_step(tables, h.phi_set, h.gamma_set, float(np.median(c[:20])), float(np.median(c[-20:])))
        for n, i in LAGS.items():
            signal[n] += dm[i] ** 2
    return StepState({n: float(pars[n]["value"]) for n in LAGS}, {n: float(pars[n]["stderr"]) for n in LAGS}, signal)


def make_setting(camp: Any, db: Any, fit: Any, extra_paths: Sequence[Any] = (),
                 with_modes: bool = True, tables: StaticTables | None = None) -> tuple[Setting, list, dict]:
    """The simulation setting of a fit: estimate, tables, modes over the runs' region
    (and that of ``extra_paths``: FreeRunData of candidate runs; none without
    ``with_modes``), noise.

    Returns
    -------
    setting, data, doc
    """
    doc = fit_document(fit)
    runs = list(camp.free)
    if not runs:
        raise BadDesignInput("the campaign has no free runs: nothing to design from")
    outputs = tuple(doc.get("extra", {}).get("outputs", ("phi", "gamma")))
    data = prepare_free_runs(runs, outputs)
    names, theta, _, _ = _estimate(doc, runs[0])
    tables = tables or getattr(fit, "tables", None) or db.tables
    modes = select_modes(db, list(data) + list(extra_paths), True)[0] if with_modes else ()
    packed = tuple(StaticTables(tables.phi, tables.gamma, tables.cmu, m.M_phi, m.M_gamma).packed() for m in modes)
    dt = float(data[0].t[1] - data[0].t[0])
    sigma = np.mean([d.sigma for d in data], axis=0)
    dur = max(NEW_RUN_S, max(d.t[-1] for d in data))
    setting = Setting(names, theta, tables, tuple(modes), outputs, sigma,
                      float(np.median([d.clock_sigma for d in data])), dt, float(dur), packed)
    return setting, data, doc


#: Gauss-Newton passes that anchor the table to a fit document's paths, and the relative
#: cost change that ends them early.
ANCHOR_ITERATIONS = 6
ANCHOR_RTOL = 1e-3


def anchor_tables(setting: Setting, data: Sequence[Any], ics: np.ndarray,
                  shifts: np.ndarray) -> tuple[Setting, np.ndarray, np.ndarray]:
    """The table moved along its modes (prior N(0, 1)), and the runs' initial conditions
    and clock offsets, so that the simulated runs follow the measured ones at the
    estimate, as the fit's refined table does (a fit document holds the estimate but not
    its refined table, and divergent runs leave the unrefined one's paths by far).

    Gauss-Newton on (z, initial conditions, offsets) with theta held, the step halved
    while the penalised cost grows.
    """
    K, ng = len(setting.modes), len(setting.names)
    if not K:
        return setting, ics, shifts
    z = np.zeros(K)
    base = setting.tables

    def cost_of(st: Setting, ic: np.ndarray, sh: np.ndarray, zz: np.ndarray) -> tuple[float, Any, np.ndarray]:
        prob = st.problem(list(data))
        x = np.concatenate([st.theta[st.vary], ic.ravel(), sh])
        r = ((prob.y - prob.outputs(x)) * prob.w).ravel()
        return float(r @ r + zz @ zz), prob, x

    def moved(zz: np.ndarray) -> Setting:
        dphi = sum(zz[k] * m.M_phi for k, m in enumerate(setting.modes))
        dgam = sum(zz[k] * m.M_gamma for k, m in enumerate(setting.modes))
        return replace(setting, tables=StaticTables(base.phi, base.gamma, base.cmu, base.M_phi + dphi,
                                                    base.M_gamma + dgam))

    st = setting
    f, prob, x = cost_of(st, ics, shifts, z)
    for _ in range(ANCHOR_ITERATIONS):
        S = prob.sensitivities(x, np.full(prob.n_x, 1e-6))
        Sz = prob.mode_sensitivities(x, range(K), step=MODE_STEP)
        J = np.concatenate([Sz, S[:, :, ng:]], axis=2) * prob.w[:, :, None]
        J = J.reshape(-1, J.shape[2])
        r = ((prob.y - prob.outputs(x)) * prob.w).ravel()
        A = J.T @ J
        A[:K, :K] += np.eye(K)
        g = J.T @ r
        g[:K] -= z
        d = np.linalg.solve(A + 1e-9 * np.trace(A) / A.shape[0] * np.eye(A.shape[0]), g)
        for lam in (1.0, 0.5, 0.25, 0.125):
            zt = z + lam * d[:K]
            ict = ics + lam * d[K:K + ics.size].reshape(ics.shape)
            sht = shifts + lam * d[K + ics.size:]
            stt = moved(zt)
            ft, pt, xt = cost_of(stt, ict, sht, zt)
            if ft < f:
                break
        else:
            break
        done = (f - ft) < ANCHOR_RTOL * f
        z, ics, shifts, st, f, prob, x = zt, ict, sht, stt, ft, pt, xt
        if done:
            break
    packed = tuple(StaticTables(st.tables.phi, st.tables.gamma, st.tables.cmu, m.M_phi, m.M_gamma).packed()
                   for m in st.modes)
    return replace(st, mode_packed=packed), ics, shifts


def _doc_inflation(doc: Mapping[str, Any], names: Sequence[str]) -> np.ndarray | None:
    """Coloured over white sigma per parameter as the fit document reports it (None when
    it does not)."""
    parts = doc.get("extra", {}).get("sigma_parts", {})
    try:
        out = np.array([float(parts[n]["crb"]) / float(parts[n]["white"]) for n in names])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return None
    return out if np.all(np.isfinite(out) & (out > 0)) else None


def start_conditions(doc: Mapping[str, Any], data: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    """Initial conditions (n, 4) [rad, rad/s] and clock offsets (n,) [s] of the runs from a
    fit document (the runs' first guesses where it has none)."""
    per = {p["run_id"]: p for p in doc.get("extra", {}).get("per_run", [])}
    ics = np.array([[per.get(d.run_id, {}).get(k, v) for k, v in zip(("phi0", "gamma0", "phi_d0", "gamma_d0"), d.x0)]
                    for d in data], float)
    shifts = np.array([per.get(d.run_id, {}).get("clock_offset_s") or 0.0 for d in data], float)
    return ics, shifts


def anchored_setting(camp: Any, db: Any, fit: Any) -> tuple[Setting, list, np.ndarray, np.ndarray]:
    """The setting with the table anchored to the fit's paths (:func:`anchor_tables`;
    a result object brings its refined table), its runs, initial conditions and offsets."""
    setting, data, doc = make_setting(camp, db, fit)
    ics, shifts = start_conditions(doc, data)
    if getattr(fit, "tables", None) is None:
        setting, ics, shifts = anchor_tables(setting, data, ics, shifts)
    return setting, data, ics, shifts


def design_state(camp: Any, db: Any, fit: Any, step: Any = None, extra_paths: Sequence[Any] = (),
                 coloured: bool = True, anchored: tuple[Any, ...] | None = None) -> DesignState:
    """The current estimate and the information of the campaign's free runs.

    Parameters
    ----------
    camp : Campaign
        The campaign the fit was made from.
    db : StaticDatabase
        Its static database.
    fit : FreeFitResult or mapping
        The free fit (result or ``ftbsysid.fit/1`` document).
    step : StepFitResult or mapping, optional
        The step fit (the lags' sigma now).
    extra_paths : sequence of FreeRunData
        Candidate runs whose region the table modes must cover too.
    coloured : bool
        Carry the coloured-residual inflation of the campaign's runs to the prediction
        (the fit's sigma does); without, the white bound (for an estimate that is not
        a fit of these runs, whose residuals mean nothing).
    anchored : tuple, optional
        ``anchored_setting(camp, db, fit)`` made already (its table, initial conditions
        and offsets are used; default: made here).

    Returns
    -------
    DesignState
    """
    an = anchored or anchored_setting(camp, db, fit)
    setting, data, doc = make_setting(camp, db, fit, extra_paths, tables=an[0].tables)
    names, _, values, reported = _estimate(doc, camp.free[0])
    ics, shifts = an[2], an[3]
    ng, K = len(names), len(setting.modes)
    infl = _doc_inflation(doc, names) if coloured else None
    runs = run_information(setting, data, ics, shifts, sandwich=coloured and infl is None)
    if coloured and infl is None:
        cov_col, cov_white = coloured_covariance(ng, K, runs)
        infl = np.sqrt(np.clip(np.diag(cov_col), 0, None) / np.where(np.diag(cov_white) > 0, np.diag(cov_white), 1.0))
    infl = np.ones(ng) if infl is None else infl
    info = summed_information(ng, K, runs)
    ok = np.isfinite(infl) & (infl > 0) & coloured
    info = Information(ng, info.F, np.where(ok, infl, 1.0))
    hs, nug, ref, holds = _hold_noise(db, camp)
    return DesignState(setting=setting, runs=tuple(runs), info=info, sigma_now=info.sigma(), reported=reported,
                       values=values, hold_sigma=hs, nugget=nug, hold_ref_s=ref, holds=holds,
                       steps=_step_state(step, camp, setting.tables), levels=_levels(db))
