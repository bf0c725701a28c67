"""Self-contained HTML report of an identification (no network: figures inlined as PNG).

Every string that comes from a file (run ids, operator notes, paths) goes through
jinja2's autoescaping: a note holding ``<script>`` shows as text.
"""

from __future__ import annotations

import base64
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from ftbsysid.fits.result import Provenance, parameter_rows


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _fmt(x: Any, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def _static_figure(db: Any) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = db.holds
    zero = h[np.isclose(h["cmu"].to_numpy(float), 0.0, atol=5e-4) & (np.abs(h["gamma"]) < np.radians(1.0))]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    tb = db.tables
    ph = np.linspace(tb.phi[0], tb.phi[-1], 200)
    for ax, ch in zip(axes, ("M_phi", "M_gamma")):
        ax.errorbar(np.degrees(zero["phi"]), zero[ch], yerr=2 * zero[f"{ch}_se"], fmt="o", ms=3, label="holds (+-2 SE)")
        m = tb.evaluate(ph, 0.0, 0.0)[0 if ch == "M_phi" else 1]
        ax.plot(np.degrees(ph), m, "-", label="table (GP mean)")
        ax.set_xlabel("phi [deg]")
        ax.set_ylabel(f"{ch} [N m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Static moments at gamma = 0 without blowing (cf. paper Fig. 5)")
    return {"png": _png(fig), "alt": "static moments against phi", "caption": "Static roll and gamma moments against phi, C_mu = 0."}


def _free_figure(ident: Any, campaign: Any) -> dict[str, str] | None:
    from ftbsysid.fits.free import prepare_free_runs
    from ftbsysid.model import initial_state, simulate

    if ident.free is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = prepare_free_runs(campaign.free)
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    p, tb = ident.free.params, ident.free.tables or ident.static.tables
    for d in data:
        ic = ident.free.initial_conditions.get(d.run_id, tuple(d.x0))
        x0 = initial_state(p, tb, ic[0], ic[1], ic[2], ic[3], float(d.cmu[0]))
        tr = simulate(p, tb, d.t, d.cmu, x0)
        for k, ax in enumerate(axes):
            (line,) = ax.plot(d.t, np.degrees(d.y[:, k]), lw=1.5, alpha=0.6)
            ax.plot(d.t, np.degrees(tr.phi if k == 0 else tr.gamma), "--", color=line.get_color(), lw=1)
    axes[0].set_ylabel("phi [deg]")
    axes[1].set_ylabel("gamma [deg]")
    axes[1].set_xlabel("time after release [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("Free motion: measured (solid) and simulated with the fitted model (dashed), cf. paper Fig. 11")
    return {"png": _png(fig), "alt": "free motion measured and simulated", "caption": "Free runs from release to just before the stop."}


def render_report(ident: Any, campaign: Any, *, title: str = "campaign", command: str = "") -> str:
    """The HTML text of the report."""
    import jinja2

    from ftbsysid import __version__

    env = jinja2.Environment(loader=jinja2.PackageLoader("ftbsysid", "reports/templates"),
                             autoescape=True, undefined=jinja2.StrictUndefined)
    static_res = ident.static.to_result()
    warnings: list[str] = list(ident.static.warnings)
    free_rows, step_rows, div = [], [], None
    free_status, free_rms = "", ""
    if ident.free is not None:
        fr = ident.free.result
        free_rows = parameter_rows(fr)
        warnings += list(fr.fit.warnings)
        free_status = fr.fit.status + (" (converged)" if fr.fit.converged else " (NOT converged)")
        free_rms = ", ".join(f"{k} {v:.3g}" for k, v in fr.fit.rms.items())
        div = fr.divergence
        if div:
            warnings += list(div.get("warnings", []))
    if ident.step is not None:
        sr = ident.step.to_fit_result()
        step_rows = [r for r in parameter_rows(sr) if r["name"].startswith(("tau_", "T_d"))]
        warnings += list(sr.fit.warnings)
    predicted = bool(div and div.get("predicted"))
    verdict = div["summary"] if div else "no free runs to check"
    figures = [_static_figure(ident.static)]
    ff = _free_figure(ident, campaign)
    if ff:
        figures.append(ff)
    runs = []
    for r in campaign.runs:
        c = r.meta.clocks
        clock = " / ".join(f"{c[k].residual_rms_s * 1e3:.2f}" for k in ("suspension", "blowing") if k in c)
        runs.append({
            "run_id": r.run_id, "kind": r.kind, "duration": f"{r.duration:.2f}", "clock": clock,
            "events": ", ".join(f"{e.label} ({e.source})" for e in r.meta.events) or "-",
            "tare": r.meta.tare, "notes": r.meta.operator_notes or "",
        })
    prov = ident.free.result.provenance if ident.free is not None else Provenance.collect([r.meta.path for r in campaign.runs])
    kinds: dict[str, int] = {}
    for r in campaign.runs:
        kinds[r.kind] = kinds.get(r.kind, 0) + 1
    return env.get_template("summary.html.j2").render(
        title=title, n_runs=len(campaign.runs), kinds=", ".join(f"{n} {k}" for k, n in sorted(kinds.items())),
        version=__version__, created=prov.created_utc, predicted=predicted, verdict=verdict,
        warnings=warnings, free_rows=free_rows, free_status=free_status, free_rms=free_rms,
        step_rows=step_rows, static_rows=parameter_rows(static_res), figures=figures, divergence=div,
        fmt=_fmt, runs=runs, bad=[why for _, why in campaign.bad], command=command or prov.command,
        inputs=[(p, h) for p, h in prov.inputs],
    )


def write_report(path: str | Path, ident: Any, campaign: Any, **kw: Any) -> Path:
    """Render and write the report atomically."""
    from ftbsysid._util import atomic_write_text

    return atomic_write_text(path, render_report(ident, campaign, **kw))
