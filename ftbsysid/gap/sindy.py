"""A hint of the missing term's form: sparse regression of the residual (SINDy-style).

When no candidate explains the gap, the residual of the free runs is described by a few
terms of a library of functions of the measured states and the input. The target is the
*acceleration* the model misses: for an output-error residual ``e = y - y_model`` that
grows slowly, ``e''`` is the unmodelled generalised acceleration (the model's and the
measured trajectories share the state to first order), smoothed by a Savitzky-Golay
second derivative. Regression: sequentially thresholded least squares (Brunton, Proctor
and Kutz 2016) on standardised library columns; a term survives when its standardised
coefficient is at least ``threshold`` times the largest.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
from scipy.signal import savgol_filter

from ftbsysid.gap.data import GapData

DEG = math.pi / 180.0


def _library(phi, gamma, phi_d, gamma_d, cmu) -> dict[str, np.ndarray]:
    return {
        "1": np.ones_like(phi),
        "phi": phi, "gamma": gamma, "phi_d": phi_d, "gamma_d": gamma_d,
        "sign(phi_d)": np.tanh(phi_d / 0.02), "sign(gamma_d)": np.tanh(gamma_d / 0.02),
        "phi*|phi|": phi * np.abs(phi), "gamma*|gamma|": gamma * np.abs(gamma),
        # no sin(gamma): within the stops it is gamma - gamma^3/6, collinear with gamma
        "phi^3": phi ** 3, "gamma^3": gamma ** 3,
        "(|phi|-40deg)+*sign(phi)": np.clip(np.abs(phi) - 40 * DEG, 0, None) * np.sign(phi),
        "cmu": cmu, "|cmu|*phi_d": np.abs(cmu) * phi_d, "|cmu|*gamma_d": np.abs(cmu) * gamma_d,
        "phi_d*|phi_d|": phi_d * np.abs(phi_d), "gamma_d*|gamma_d|": gamma_d * np.abs(gamma_d),
    }


def sparse_hint(data: GapData, residuals: Mapping[str, np.ndarray], *, threshold: float = 0.1,
                window_s: float = 0.041, max_terms: int = 4) -> dict[str, Any]:
    """Sparse description of the missing acceleration in phi and in gamma.

    Parameters
    ----------
    data : GapData
    residuals : mapping
        run_id -> normalised residuals (multiplied back by the noise here).
    threshold : float
        Relative size below which a standardised coefficient is dropped [-].
    window_s : float
        Savitzky-Golay window of the second derivative [s].

    Returns
    -------
    dict
        Per channel (``phi``, ``gamma``): ``terms`` (name -> coefficient [rad/s^2 per
        unit of the term]), ``r2`` (fraction of the target's variance explained) and
        ``equation`` (one line).
    """
    if not data.free:
        return {}
    feats: dict[str, list[np.ndarray]] = {}
    targets: list[list[np.ndarray]] = [[], []]
    for d in data.free:
        e = residuals[d.run_id] * d.sigma
        dt = float(d.t[1] - d.t[0])
        w = max(7, int(round(window_s / dt)) | 1)
        if e.shape[0] <= w + 2:
            continue
        eq = d.eq
        phi = eq.get("phi", d.y[:, 0])
        gam = eq.get("gamma", d.y[:, 1])
        lib = _library(phi, gam, eq.get("phi_d", np.gradient(phi, dt)), eq.get("gamma_d", np.gradient(gam, dt)), d.cmu)
        for k, v in lib.items():
            feats.setdefault(k, []).append(v)
        for c in range(2):
            targets[c].append(savgol_filter(e[:, c], w, 3, deriv=2, delta=dt))
    if not targets[0]:
        return {}
    names = list(feats)
    X = np.column_stack([np.concatenate(feats[k]) for k in names])
    out: dict[str, Any] = {}
    for c, ch in enumerate(("phi", "gamma")):
        y = np.concatenate(targets[c])
        sd = X.std(axis=0)
        sd[0] = 1.0
        keep = sd > 1e-12
        Xs = X[:, keep] / sd[keep]
        nm = [n for n, k in zip(names, keep) if k]
        active = np.ones(len(nm), bool)
        coef = np.zeros(len(nm))
        for _ in range(10):
            coef = np.zeros(len(nm))
            if not active.any():
                break
            coef[active] = np.linalg.lstsq(Xs[:, active], y, rcond=None)[0]
            big = np.abs(coef) >= threshold * np.max(np.abs(coef))
            big[0] = True  # the constant stays: it soaks up the derivative's offset
            if active.sum() > max_terms + 1:
                order = np.argsort(-np.abs(coef) * (np.arange(len(nm)) > 0))
                top = np.zeros(len(nm), bool)
                top[order[:max_terms]] = True
                top[0] = True
                big &= top
            if np.array_equal(big, active):
                break
            active = big
        pred = Xs @ coef
        ss = float(np.sum((y - y.mean()) ** 2))
        r2 = 1.0 - float(np.sum((y - pred) ** 2)) / ss if ss > 0 else 0.0
        sdk = sd[keep]
        terms = {n: float(coef[i] / sdk[i]) for i, n in enumerate(nm) if active[i] and coef[i] != 0 and n != "1"}
        eqn = " + ".join(f"{v:+.3g}*{n}" for n, v in sorted(terms.items(), key=lambda kv: -abs(kv[1] * X[:, names.index(kv[0])].std())))
        out[ch] = {"terms": terms, "r2": r2, "equation": f"missing {ch}_dd ~ {eqn}" if eqn else "no term"}
    return out
