"""HTML report of a control design (display only: reads a :class:`ControlDesign`).

Sections of :mod:`ftbsysid.reports.sections`, rendered by the report's one template: the
linear model's eigenvalues, each gain with margins and closed-loop eigenvalues, the
nonlinear closed-loop time histories (paper Fig. 13), robustness and run comparisons.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ftbsysid.reports.sections import Figure, Items, Section, Table, Text

if TYPE_CHECKING:
    from ftbsysid.control.design import ControlDesign


def _g(x: float | None, nd: int = 4) -> str:
    return f"{x:.{nd}g}" if x is not None and math.isfinite(x) else "-"


def _ev(e: complex) -> str:
    return f"{e.real:+.4g}" + (f" {'+-' if e.imag else ''}{abs(e.imag):.4g}j" if abs(e.imag) > 1e-9 else "")


def closed_loop_figure(design: ControlDesign) -> str:
    """phi, gamma and C_mu against time for each gain (paper Fig. 13)."""
    from ftbsysid.reports.figures import figure, png

    fig = figure(9.0, 6.5)
    ax = fig.subplots(3, 1, sharex=True)
    for label, g in design.gains.items():
        tr = g.prediction.trajectory
        t = tr.t - tr.t[0]
        ax[0].plot(t, np.degrees(tr.phi), label=f"{label} K")
        ax[1].plot(t, np.degrees(tr.gamma), label=f"{label} K")
        ax[2].plot(g.prediction.t_ctrl - g.prediction.t_ctrl[0], g.prediction.cmu, lw=0.8, label=f"{label} K")
    ax[0].set_ylabel("phi [deg]")
    ax[1].set_ylabel("gamma [deg]")
    ax[2].set_ylabel("C_mu (+ right) [-]")
    ax[2].set_xlabel("time after release [s]")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(loc="upper right")
    return png(fig)


def control_sections(design: ControlDesign) -> list[Section]:
    """The report's sections for one design: linear model, gains, robustness, runs, warnings."""
    p = design.plant
    secs = []
    unst = [e for e in design.eig_open if e.real > 0]
    blocks: list[Any] = [
        Text(f"Linearised at phi_E = {math.degrees(p.phi_E):.2f} deg, gamma_E = {math.degrees(p.gamma_E):.2f} deg, "
             f"C_mu0 = {p.blowing.C_mu0:g}, C_B = {p.blowing.C_B:.4g} N m, D_B = {p.blowing.D_B:.4g} N m "
             f"(describing functions at amplitude {p.amplitude:g})."),
        Text(("Open loop unstable: " + ", ".join(_ev(e) for e in unst) + " 1/s") if unst else "Open loop stable.",
             "verdict no" if unst else "verdict"),
        Table(("", *[f"x{j + 1}" for j in range(8)]),
              tuple((r, *[_g(v) for v in row]) for r, row in zip(
                  ("phi_d", "gamma_d", "phi", "gamma", "lambda1", "lambda2", "zeta1", "zeta2", "B"),
                  [*design.A, design.B])),
              "A (rows and columns in the state order phi_d, gamma_d, phi, gamma, lambda1, lambda2, zeta1, "
              "zeta2) and the input column B (last row)."),
    ]
    if p.warnings:
        blocks.append(Items(tuple(p.warnings)))
    secs.append(Section("linear", "Linearised model", tuple(blocks)))
    rows = []
    for label, g in design.gains.items():
        m, pr = g.lqr.margins, g.prediction
        rows.append((label, _ev(g.lqr.eig_closed[0]), _ev(g.sampled_eigenvalues[0]),
                     f"{_g(m.gain_low, 3)} .. {_g(m.gain_high, 3)}", _g(m.phase_margin_deg, 3),
                     _g(1e3 * m.delay_margin, 3), _g(pr.settling_time, 3), f"{pr.mean_cmu:+.4f}",
                     _g(pr.mean_abs_cmu, 3), _g(pr.peak_cmu, 3)))
    gain_rows = tuple((label, *[f"{k:.5g}" for k in g.lqr.K]) for label, g in design.gains.items())
    secs.append(Section("gains", "Gains and closed loop", (
        Table(("gain", "phi_d", "gamma_d", "phi", "gamma", "lambda1", "lambda2", "zeta1", "zeta2"), gain_rows,
              "dC_mu = -K x; the paper's K is its Eq. 22."),
        Table(("gain", "slowest closed-loop [1/s]", "sampled with estimator [1/s]", "gain margin", "phase margin [deg]",
               "delay margin [ms]", "settling [s]", "mean C_mu", "mean |C_mu|", "peak |C_mu|"), tuple(rows),
              "Nonlinear prediction from the release; the paper reports mean C_mu below 0.005 and a peak of 0.062."),
        Figure("closed-loop", closed_loop_figure(design), "closed-loop time histories",
               f"Release from phi = {math.degrees(design.release[0]):.0f} deg, gamma = "
               f"{math.degrees(design.release[1]):.0f} deg (paper Fig. 13); blowing C_mu = sign(dC_mu)(C_mu0 + |dC_mu|), "
               f"limit {design.settings.cmu_max:g}, controller at {design.settings.rate_hz:g} Hz. "
               f"Tables: {design.tables_note}."),
    )))
    rob = [(label, g.robustness) for label, g in design.gains.items() if g.robustness is not None and g.robustness.n_valid]
    if rob:
        secs.append(Section("robustness", "Robustness over the fit's uncertainty", (
            Table(("gain", "draws (valid)", "stable [%]", "95 % interval [%]", "nonlinear stable [%]"),
                  tuple((k, f"{r.n_draws} ({r.n_valid})", f"{100 * r.fraction_stable:.1f}",
                         f"{100 * r.ci95[0]:.1f} .. {100 * r.ci95[1]:.1f}",
                         f"{100 * r.fraction_stable_nonlinear:.0f} of {r.n_nonlinear}" if r.n_nonlinear else "-")
                        for k, r in rob),
                  "Parameters drawn from the fit's normal distribution: " + ", ".join(rob[0][1].varied) + "."),
        )))
    runs = [c for g in design.gains.values() for c in g.runs]
    if runs:
        secs.append(Section("runs", "Prediction against measured closed_loop runs", (
            Table(("run", "rms phi [deg]", "rms gamma [deg]", "largest |phi| [deg]", "peak C_mu measured",
                   "predicted", "settled measured / predicted"),
                  tuple((c.run_id, _g(c.rms_phi_deg, 3), _g(c.rms_gamma_deg, 3), _g(c.max_phi_deg, 3),
                         _g(c.peak_cmu[0], 3), _g(c.peak_cmu[1], 3), f"{c.settled[0]} / {c.settled[1]}") for c in runs)),
        )))
    if design.warnings:
        secs.append(Section("warnings", "Warnings", (Items(tuple(design.warnings)),)))
    return secs


def write_control_report(path: str | Path, design: ControlDesign, title: str = "control design") -> Path:
    """Render the report of ``design`` and write it to ``path`` atomically (a reader never sees half a file)."""
    from ftbsysid.reports.html import render_sections, write_html

    return write_html(path, render_sections(title, control_sections(design), design.plant.source))
