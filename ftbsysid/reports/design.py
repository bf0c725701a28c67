"""HTML report of an experiment design (display only: reads a :class:`DesignResult`).

The free paths over the phi-gamma plane with the campaign's holds, the static table's
sigma there as a shaded map (now and after the plan), the proposed holds and releases
on it, and the sigma of each parameter now and after.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ftbsysid.reports.sections import Figure, Items, Section, Table, Text

if TYPE_CHECKING:
    from ftbsysid.design.result import DesignResult


def _g(x: float | None, nd: int = 3) -> str:
    return f"{x:.{nd}g}" if x is not None and math.isfinite(x) else "-"


def plane_figure(res: DesignResult) -> str:
    """phi-gamma plane: the table's sigma (M_phi, M_gamma; now, after), free paths, holds, the plan."""
    from ftbsysid.reports.figures import figure, png

    ts = res.table_sigma
    fig = figure(11.0, 8.0)
    ax = fig.subplots(2, 2, sharex=True, sharey=True)
    for i, ch in enumerate(("M_phi", "M_gamma")):
        both = [np.asarray(ts.get(w, {}).get(ch, np.zeros((0, 0))), float) for w in ("now", "after")]
        # the 95th percentile: the stops' few nodes would otherwise wash out the region's shades
        vmax = max((float(np.nanpercentile(b, 95)) for b in both if b.size and np.isfinite(b).any()), default=1.0)
        for j, (when, arr) in enumerate(zip(("now", "after the plan"), both)):
            a = ax[i, j]
            if arr.size:
                m = a.pcolormesh(ts["phi"], ts["gamma"], arr.T * 1e3, shading="nearest", cmap="Greys",
                                 vmin=0.0, vmax=max(vmax, 1e-12) * 1e3)
                fig.colorbar(m, ax=a, label=f"sigma of {ch} [mN m]")
            _overlay(a, res, planned=(j == 1))
            a.set_title(f"{ch} table, {when}")
            a.set_xlabel("phi [deg]")
            a.set_ylabel("gamma [deg]")
    ax[0, 0].legend(loc="lower left", fontsize=7)
    return png(fig)


def _overlay(a: Any, res: DesignResult, planned: bool) -> None:
    """Free paths, holds and (with ``planned``) the plan's runs on one axis."""
    for k, (phi, gamma, cmu) in enumerate(res.paths):
        a.plot(np.degrees(phi), np.degrees(gamma), color="tab:blue" if abs(cmu) < 1e-6 else "tab:orange", lw=0.9,
               label=("free runs (blue: unblown, orange: blown)" if k == 0 else None))
    h = np.asarray(res.holds, float).reshape(-1, 3)
    if h.size:
        a.plot(np.degrees(h[:, 0]), np.degrees(h[:, 1]), "k.", ms=3, label="holds")
    if not planned:
        return
    for k, (phi, gamma, _) in enumerate(res.planned_paths):
        a.plot(np.degrees(phi), np.degrees(gamma), color="tab:red", lw=1.2, ls="--",
               label=("planned free runs" if k == 0 else None))
        a.plot(np.degrees(phi[0]), np.degrees(gamma[0]), "r^", ms=6)
    ph = [c.candidate for c in res.choices if c.candidate.kind == "hold"]
    if ph:
        a.plot([c.phi_deg for c in ph], [c.gamma_deg for c in ph], "rs", mfc="none", ms=7, label="planned holds")
    a.legend(loc="lower left", fontsize=7)


def design_sections(res: DesignResult) -> list[Section]:
    """The report's sections: sigma now/after, the runs with why, the plane."""
    rows = []
    for n in res.now:
        v = res.values.get(n)
        rows.append((n, _g(v, 4), _g(res.now[n]), _g(res.after[n]), _g(res.after[n] / res.now[n] if res.now[n] else None),
                     _g(res.table_now.get(n)), _g(res.table_after.get(n)),
                     _g(res.targets[n]) if n in res.targets else "-",
                     _g(res.after[n] / abs(v) if v else None)))
    head = Text(f"{len(res.choices)} runs, {res.cost_min:.1f} of {res.budget_min:g} tunnel minutes"
                + (f"; they tell {res.discriminate[0]} from {res.discriminate[1]}" if res.discriminate else "")
                + ". Sigma now is the free fit's own; after is it times the design's predicted ratio.")
    secs = [Section("sigma", "Predicted sigma now and after", (head, Table(
        ("parameter", "estimate", "sigma now", "after", "after / now", "table share now", "after", "target (rel.)",
         "relative after"), tuple(rows),
        "Table share: the part of sigma that comes from the static table's uncertainty (sqrt of the variance "
        "it adds).")))]
    runs = tuple((f"{c.cost_min:.2f}", c.why) for c in res.choices)
    secs.append(Section("runs", "Proposed runs", (Table(("minutes", "run and why"), runs, left=0, text=(1,)),)
                        if runs else (Items(("no run improves the objective within the budget",), "note"),)))
    if res.table_sigma:
        secs.append(Section("plane", "Free paths, holds and the table's uncertainty", (Figure(
            "design-plane", plane_figure(res), "phi-gamma plane with the table sigma",
            "Shaded: sigma of the static table at no blowing over the region the runs visit (white: no mode "
            "there); blue/orange lines: the campaign's free paths; dots: its holds; red: the plan."),)))
    return secs


def render_design_report(res: DesignResult, title: str = "experiment design") -> str:
    """The HTML text of the design report (one self-contained page)."""
    from ftbsysid.reports.html import render_sections

    return render_sections(title, design_sections(res), f"ftbsysid.design/1, budget {res.budget_min:g} min")
