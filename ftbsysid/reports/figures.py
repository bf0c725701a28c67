"""The report's figures: matplotlib, drawn off screen, returned as base64 PNG.

``matplotlib.figure.Figure`` is used directly (not pyplot): no backend is switched and
no global figure state is left behind in a notebook. Every axis has its unit.
"""

from __future__ import annotations

import base64
import io
import math
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.reports.data import ResidualACF, RunHistory, display

_DPI = 100


def figure(w: float, h: float) -> Any:
    """An empty matplotlib figure of w x h [in] at the reports' resolution, laid out by matplotlib."""
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=_DPI, layout="constrained")


def png(fig: Any) -> str:
    """The figure as base64 PNG text."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "viridis"]
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


def _level_cmu(db: Any, cmu_set: float) -> float:
    """The table's C_mu of a set level (the measured mean of its holds)."""
    for lv in getattr(db, "levels", ()) or ():
        if abs(float(lv.get("cmu_set", np.nan)) - cmu_set) < 1e-6:
            return float(lv["cmu"])
    return cmu_set


def static_figure(db: Any) -> str:
    """Static moments with +-2 SE error bars and the tables (paper Figs. 5 to 8): against
    phi at gamma = 0 for each blowing level swept in phi, against gamma at phi = 0 without
    blowing, against C_mu at phi = gamma = 0; a row only where the holds exist."""
    h = db.holds
    tb = db.tables
    tol = math.radians(0.5)
    pset = np.asarray(h["phi_set"], float)
    gset = np.asarray(h["gamma_set"], float)
    cset = np.asarray(h["cmu_set"], float)
    rows: list[tuple[str, Any]] = []
    at_g0 = np.abs(gset) < tol
    # the levels swept in phi (most distinct attitudes first), at most five: readable
    swept = {c: np.unique(np.round(pset[at_g0 & np.isclose(cset, c, atol=1e-6)], 4)).size
             for c in set(np.round(cset[at_g0], 6))}
    levels = sorted(sorted((c for c, n in swept.items() if n >= 4), key=lambda c: (-swept[c], abs(c)))[:5])
    if levels:
        rows.append(("phi", levels))
    at_p0 = (np.abs(pset) < tol) & np.isclose(cset, 0.0, atol=1e-6)
    if np.unique(np.round(gset[at_p0], 4)).size >= 3:
        rows.append(("gamma", [0.0]))
    at_00 = (np.abs(pset) < tol) & (np.abs(gset) < tol)
    if np.unique(np.round(cset[at_00], 6)).size >= 3:
        rows.append(("cmu", None))
    if not rows:
        raise ValueError("no holds along phi, gamma or C_mu through the origin")
    fig = figure(10, 3.2 * len(rows) + 0.5)
    axes = fig.subplots(len(rows), 2, squeeze=False)
    for (axis, lev), ax_row in zip(rows, axes):
        for k, (ax, ch) in enumerate(zip(ax_row, ("M_phi", "M_gamma"))):
            if axis == "phi":
                x = np.linspace(tb.phi[0], tb.phi[-1], 200)
                cols = _colors(len(lev))
                for c, lv in zip(cols, lev):
                    sel = at_g0 & np.isclose(cset, lv, atol=1e-6)
                    z = h[sel]
                    ax.errorbar(np.degrees(z["phi"]), z[ch], yerr=2 * z[f"{ch}_se"], fmt="o", ms=3, color=c,
                                label=f"C_mu = {lv:+g}")
                    ax.plot(np.degrees(x), tb.evaluate(x, 0.0, _level_cmu(db, lv))[k], "-", color=c, lw=1.1)
                ax.set_xlabel("phi [deg]")
                ax.set_title(f"{ch} against phi, gamma = 0", fontsize=9)
            elif axis == "gamma":
                x = np.linspace(tb.gamma[0], tb.gamma[-1], 200)
                z = h[at_p0]
                ax.errorbar(np.degrees(z["gamma"]), z[ch], yerr=2 * z[f"{ch}_se"], fmt="o", ms=3, label="holds")
                ax.plot(np.degrees(x), tb.evaluate(0.0, x, 0.0)[k], "-", lw=1.1, label="table")
                ax.set_xlabel("gamma [deg]")
                ax.set_title(f"{ch} against gamma, phi = 0, no blowing", fontsize=9)
            else:
                x = np.linspace(tb.cmu[0], tb.cmu[-1], 400)
                z = h[at_00]
                ax.errorbar(z["cmu"], z[ch], yerr=2 * z[f"{ch}_se"], fmt="o", ms=3, label="holds")
                ax.plot(x, tb.evaluate(0.0, 0.0, x)[k], "-", lw=1.1, label="table")
                ax.set_xlabel("C_mu (signed, + starboard) [-]")
                ax.set_title(f"{ch} against C_mu, phi = gamma = 0", fontsize=9)
            ax.set_ylabel(f"{ch} [N m]")
            ax.grid(alpha=0.3)
        ax_row[0].legend(fontsize=7)
    fig.suptitle("Static moments: hold means +-2 SE (points) and tables (lines), cf. paper Figs. 5 to 8",
                 fontsize=10)
    return png(fig)


def correlation_figure(names: Sequence[str], corr: np.ndarray, title: str) -> str:
    """Heat map of a correlation matrix, coefficients written in the cells."""
    n = len(names)
    size = min(8.0, max(4.5, 0.55 * n + 2.0))
    fig = figure(size + 1.2, size)
    ax = fig.subplots()
    im = ax.imshow(np.asarray(corr, float), cmap="RdBu_r", vmin=-1.0, vmax=1.0)
    ax.set_xticks(range(n), labels=list(names), rotation=60, ha="right", fontsize=8 if n > 10 else 9)
    ax.set_yticks(range(n), labels=list(names), fontsize=8 if n > 10 else 9)
    if n <= 16:
        for i in range(n):
            for j in range(n):
                r = float(corr[i, j])
                ax.text(j, i, f"{r:+.2f}", ha="center", va="center", fontsize=7 if n > 10 else 8,
                        color="white" if abs(r) > 0.6 else "black")
    cb = fig.colorbar(im, ax=ax, shrink=0.8)
    cb.set_label("correlation coefficient r [-]")
    ax.set_title(title, fontsize=10)
    return png(fig)


def step_figure(curves: Sequence[tuple[str, Mapping[str, Any]]], channels: Sequence[str],
                lag_of: Mapping[str, str], taus: Mapping[str, float]) -> str:
    """Moment increments after each blowing step, measured and the fitted first-order lag
    (paper Fig. 10); time from the step, zoomed on the transient (ten lags)."""
    fig = figure(10, 4.2)
    axes = np.atleast_1d(fig.subplots(1, len(channels), squeeze=False)[0])
    cols = _colors(len(curves))
    for ax, ch in zip(axes, channels):
        lag = lag_of.get(ch, "")
        tau = taus.get(f"tau_{lag}")
        t_end = max(0.3, 10.0 * tau) if tau else None
        for c, (rid, cv) in zip(cols, curves):
            if ch not in cv:
                continue
            t = np.asarray(cv["t"]) - cv["t_step"]
            keep = t <= t_end if t_end else slice(None)
            ax.plot(1e3 * t[keep], np.asarray(cv[ch])[keep], "-", color=c, lw=0.7, alpha=0.45,
                    label=f"{rid} measured")
            ax.plot(1e3 * t[keep], np.asarray(cv[f"{ch}_fit"])[keep], "-", color="k", lw=2.6)
            ax.plot(1e3 * t[keep], np.asarray(cv[f"{ch}_fit"])[keep], "--", color=c, lw=1.4)
        ax.set_title(f"{ch}: tau_{lag} = {1e3 * tau:.1f} ms (joint)" if tau is not None else ch, fontsize=10)
        ax.set_xlabel("time after the step [ms]")
        ax.set_ylabel(f"increment of {ch} [N m]")
        ax.grid(alpha=0.3)
    if len(curves) <= 6:
        axes[0].legend(fontsize=7)
    fig.suptitle("Blowing steps: moment increments, measured (thin, one colour per run) and the fitted "
                 "first-order lag (dashed on black), cf. paper Fig. 10", fontsize=10)
    return png(fig)


def free_figure(outputs: Sequence[str], hist: Sequence[RunHistory]) -> str:
    """Measured (solid) and simulated (dashed) free motion, one panel per output (Fig. 11)."""
    fig = figure(10, 2.6 * len(outputs) + 0.6)
    axes = fig.subplots(len(outputs), 1, sharex=True, squeeze=False)[:, 0]
    cols = _colors(len(hist))
    for c, h in zip(cols, hist):
        for k, ax in enumerate(axes):
            lab, unit, f = display(outputs[k])
            ax.plot(h.t, f * h.measured[:, k], "-", color=c, lw=1.6, alpha=0.55,
                    label=f"{h.run_id} measured" if k == 0 else None)
            ax.plot(h.t, f * h.simulated[:, k], "--", color=c, lw=1.0,
                    label=f"{h.run_id} simulated" if k == 0 else None)
    for k, ax in enumerate(axes):
        lab, unit, _ = display(outputs[k])
        ax.set_ylabel(f"{lab} [{unit}]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time after release [s]")
    if len(hist) <= 6:
        axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle("Free motion: measured (solid) and simulated with the fitted model (dashed), cf. paper Fig. 11",
                 fontsize=10)
    return png(fig)


def residual_figure(outputs: Sequence[str], hist: Sequence[RunHistory]) -> str:
    """Residuals (measured - simulated) per output with the +-2 sigma band of the noise floor."""
    fig = figure(10, 2.3 * len(outputs) + 0.6)
    axes = fig.subplots(len(outputs), 1, sharex=True, squeeze=False)[:, 0]
    cols = _colors(len(hist))
    tmax = max(float(h.t[-1]) for h in hist)
    for k, ax in enumerate(axes):
        lab, unit, f = display(outputs[k])
        # one band per run would be unreadable: the rms of the runs' noise floors
        s = f * float(np.sqrt(np.mean([h.sigma[k] ** 2 for h in hist])))
        ax.fill_between([0.0, tmax], -2 * s, 2 * s, color="0.75", alpha=0.6, lw=0,
                        label=f"noise floor +-2 sigma ({2 * s:.3g} {unit})")
        for c, h in zip(cols, hist):
            ratio = float(np.sqrt(np.mean(h.residual[:, k] ** 2))) / h.sigma[k] if h.sigma[k] > 0 else math.nan
            ax.plot(h.t, f * h.residual[:, k], "-", color=c, lw=0.9, label=f"{h.run_id} (rms {ratio:.3g}x noise)")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"{lab} residual [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=min(4, len(hist) + 1), loc="upper left")
    axes[-1].set_xlabel("time after release [s]")
    fig.suptitle("Free motion residuals (measured - simulated) and the noise band", fontsize=10)
    return png(fig)


def acf_figure(outputs: Sequence[str], acf: ResidualACF, run_ids: Sequence[str]) -> str:
    """Residual autocorrelation per output: pooled (thick), per run (thin), 95 % white band."""
    fig = figure(10, 2.3 * len(outputs) + 0.6)
    axes = fig.subplots(len(outputs), 1, sharex=True, squeeze=False)[:, 0]
    cols = _colors(len(acf.per_run))
    lag_ms = 1e3 * acf.lags
    rb = float(np.median([acf.run_bound(i) for i in range(len(acf.per_run))]))
    for k, ax in enumerate(axes):
        lab, _, _ = display(outputs[k])
        for c, rid, r in zip(cols, run_ids, acf.per_run):
            ax.plot(lag_ms, r[:, k], "-", color=c, lw=0.7, alpha=0.6, label=rid)
        ax.plot(lag_ms, acf.pooled[:, k], "-", color="k", lw=1.8, label="all runs")
        ax.fill_between(lag_ms, -acf.bound, acf.bound, color="tab:green", alpha=0.3, lw=0,
                        label=f"95 % band, white (+-1.96/sqrt(N) = {acf.bound:.3f})")
        ax.axhline(rb, color="tab:green", ls=":", lw=1.0)
        ax.axhline(-rb, color="tab:green", ls=":", lw=1.0, label=f"one run's band (+-{rb:.3f})")
        ax.set_ylabel(f"{lab} autocorrelation [-]")
        ax.set_ylim(-1.05, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="lower left")
    axes[-1].set_xlabel("lag [ms]")
    fig.suptitle("Residual autocorrelation (white residuals stay inside the band)", fontsize=10)
    return png(fig)
