"""Sections of the HTML report, each built by one function from a result object.

A report is a list of :class:`Section`; a section is a title and a list of blocks
(:class:`Text`, :class:`Items`, :class:`Table`, :class:`Figure`). Blocks hold plain
text only: the template escapes every string, so nothing from a file (run ids, notes,
paths) can become markup. A new part of the toolkit adds its section by writing one
more builder that returns a :class:`Section` and passing it to
:func:`ftbsysid.reports.html.render_sections` (or ``extra_sections=`` of the report
functions) - no template change needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.fits.result import FitResult, paper_value
from ftbsysid.model.params import UNITS
from ftbsysid.reports import figures
from ftbsysid.reports.data import display, free_histories, residual_acf, sigma_note


# ---------------------------------------------------------------------------------------
# blocks
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Text:
    """A paragraph. ``cls``: ``""``, ``"verdict"``, ``"verdict no"``, ``"warn"``, ``"note"``."""

    text: str
    cls: str = ""
    kind: str = field(default="text", init=False)


@dataclass(frozen=True)
class Items:
    """A bulleted list."""

    items: tuple[str, ...]
    cls: str = "warn"
    kind: str = field(default="items", init=False)


@dataclass(frozen=True)
class Table:
    """A table of strings; the first ``left`` columns and those in ``text`` are
    left-aligned (names, notes), the others right-aligned (numbers)."""

    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    caption: str = ""
    left: int = 1
    text: tuple[int, ...] = ()
    kind: str = field(default="table", init=False)


@dataclass(frozen=True)
class Figure:
    """An inline PNG (base64) with its alternative text and caption; ``name`` is a stable
    identifier (``data-figure`` in the page)."""

    name: str
    png: str
    alt: str
    caption: str
    kind: str = field(default="figure", init=False)


@dataclass(frozen=True)
class Section:
    """One ``<section>`` of the report."""

    id: str
    title: str
    blocks: tuple[Any, ...]


# ---------------------------------------------------------------------------------------
# formatting
# ---------------------------------------------------------------------------------------
def _g(x: Any, nd: int = 4) -> str:
    if x is None:
        return "-"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f"{v:.{nd}g}" if math.isfinite(v) else "-"


def _f(x: Any, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


# ---------------------------------------------------------------------------------------
# builders
# ---------------------------------------------------------------------------------------
def summary_section(fitted: Sequence[str], verdict: str | None, verdict_ok: bool | None,
                    warnings: Sequence[str], lines: Sequence[str] = ()) -> Section:
    """What was fitted, the verdict, the warnings."""
    blocks: list[Any] = [Text("Fitted: " + "; ".join(fitted) + "." if fitted else "Nothing was fitted.")]
    blocks += [Text(s) for s in lines]
    if verdict is not None:
        blocks.append(Text(verdict, "verdict" if verdict_ok else "verdict no"))
    if warnings:
        blocks.append(Items(tuple(dict.fromkeys(warnings))))
    else:
        blocks.append(Text("No warnings.", "note"))
    return Section("summary", "Summary", tuple(blocks))


def parameter_table(result: FitResult, names: Sequence[str] | None = None, paper: str = "Table 1") -> Table:
    """Parameters with the Cramer-Rao sigma (coloured-residual corrected), the white
    bound, the bootstrap sigma when one ran, units, the paper's value, and a note where
    the two sigmas disagree."""
    items = [(n, result.parameters[n]) for n in (names if names is not None else result.parameters)
             if n in result.parameters]
    has_boot = any(e.stderr_bootstrap is not None for _, e in items)
    has_white = any(e.stderr_white is not None for _, e in items)
    cols = ["parameter", "value", "sigma Cramer-Rao", "%"]
    cols += ["sigma white"] if has_white else []
    cols += ["sigma bootstrap"] if has_boot else []
    cols += ["unit", f"paper ({paper})", "note"]
    rows = []
    for n, e in items:
        rel = e.relative
        row = [n, _g(e.value), "fixed" if e.fixed else _g(e.stderr),
               "-" if rel is None or e.fixed else f"{100 * rel:.1f}"]
        if has_white:
            row.append(_g(e.stderr_white))
        if has_boot:
            row.append(_g(e.stderr_bootstrap))
        notes = [s for s in (e.note, sigma_note(e)) if s]
        row += [e.unit or UNITS.get(n, ""), _g(paper_value(n)), "; ".join(notes)]
        rows.append(tuple(row))
    cap = ("sigma Cramer-Rao: the bound with the coloured-residual (Morelli-Klein) correction, the primary "
           "sigma; sigma white: the uncorrected bound")
    cap += "; sigma bootstrap: refits on runs drawn with replacement." if has_boot else "; no bootstrap was run."
    return Table(tuple(cols), tuple(rows), cap, text=(len(cols) - 3, len(cols) - 1))


def correlation_section(result: FitResult, title: str, id: str, max_params: int = 24) -> Section | None:
    """The correlation matrix of a fit as a heat map (None when the fit has none)."""
    if result.correlation is None or not result.correlation_names:
        return None
    names = list(result.correlation_names)
    C = np.asarray(result.correlation, float)
    if len(names) > max_params:
        names, C = names[:max_params], C[:max_params, :max_params]
    blocks: list[Any] = [Figure(f"correlation-{id}", figures.correlation_figure(names, C, title),
                                f"correlation matrix heat map: {title}",
                                "Correlation coefficients of the estimates (from the Cramer-Rao covariance). "
                                "|r| near 1: the data cannot tell the two parameters apart (the pairs above "
                                "0.9 are named in the summary).")]
    return Section(f"correlation-{id}", f"Correlation: {title}", tuple(blocks))


def static_section(db: Any) -> Section:
    """Static derivatives, blowing gains and the static curves (paper Figs. 5 to 8, Table 2)."""
    res = db.result
    blocks: list[Any] = [parameter_table(res, paper="Table 2")]
    try:
        blocks.append(Figure("static", figures.static_figure(db), "static moments against phi, gamma and C_mu",
                             "Static roll and gamma moments through the origin: hold means with +-2 standard "
                             "errors and the tables (GP mean) - against phi at each blowing level swept in phi, "
                             "against gamma and against C_mu where such holds exist."))
    except (KeyError, IndexError, ValueError) as e:  # a database without holds near gamma = 0
        blocks.append(Text(f"static curves not drawn: {e}", "note"))
    return Section("static", "Static derivatives and blowing gains", tuple(blocks))


def step_section(step: Any, runs: Sequence[Any]) -> Section:
    """Blowing lags: joint estimates, per-run table, step responses (paper Fig. 10)."""
    from ftbsysid.fits.step import CHANNEL_LAG, fitted_curves

    r = step.result
    names = [n for n in r.parameters if n.startswith(("tau_", "T_d"))]
    blocks: list[Any] = [parameter_table(r, names)]
    ex = r.extra
    chans = list(ex.get("settings", {}).get("channels", [])) or ["M_phi", "M_gamma"]
    cols = ["run", "step at [s]", "C_mu before -> after"]
    for c in chans:
        lg = CHANNEL_LAG.get(c, "?")
        cols += [f"tau_{lg} alone [ms]", f"rms / noise ({c})"]
    rows = []
    for row in ex.get("per_run", []):
        cells = [str(row["run_id"]), _f(row.get("t_step"), 3), f"{row['cmu_before']:+.4g} -> {row['cmu_after']:+.4g}"]
        for c in chans:
            sub = row.get(c, {})
            tau = (sub.get("tau") or {})
            v, s = tau.get("value"), tau.get("stderr")
            cells.append("-" if v is None else f"{1e3 * v:.2f}" + ("" if s is None else f" +- {1e3 * s:.2f}"))
            n = sub.get("noise")
            cells.append(_g(sub.get("rms_joint", sub.get("rms")) / n if n else None, 3))
        rows.append(tuple(cells))
    blocks.append(Table(tuple(cols), tuple(rows), "Each run fitted alone, and the joint fit's residual rms over "
                                                  "the pre-step noise (about 1 when the lag explains the step)."))
    curves = []
    by_id = {run.run_id: run for run in runs}
    for rid in step.run_ids:
        if rid in by_id:
            try:
                curves.append((rid, fitted_curves(step, by_id[rid])))
            except (KeyError, ValueError):
                continue
    if curves:
        taus = {n: r.parameters[n].value for n in names}
        png = figures.step_figure(curves, chans, CHANNEL_LAG, taus)
        blocks.append(Figure("step", png, "step responses: moment increments and fitted lag",
                             "Moment increments after each step in blowing (relative to the pre-step mean, "
                             "fitted baseline removed) and the joint fit's first-order lag K lag_tau(u)."))
    else:
        blocks.append(Text("step responses not drawn: the step runs were not given to the report", "note"))
    spread = ex.get("spread", {})
    if spread:
        blocks.append(Items(tuple(
            f"{n}: per-run std {1e3 * e['std']:.2f} ms" + (f", chi2 {e['chi2']:.1f} / {e['dof']} dof "
                                                          f"(p = {e['p_value']:.2g})" if "chi2" in e else "")
            for n, e in spread.items()), ""))
    return Section("step", "Blowing lags (step runs)", tuple(blocks))


def free_parameters_section(free: Any) -> Section:
    """Free-motion parameters and the fit's status."""
    r = free.result
    fit_names = list(r.correlation_names) + [n for n in r.parameters if n not in r.correlation_names]
    status = r.fit.status + (" (converged)" if r.fit.converged else " (NOT converged)")
    rms = ", ".join(f"{k} {v:.3g}" for k, v in r.fit.rms.items())
    return Section("free", "Free-motion parameters (output error, all free runs)", (
        parameter_table(r, fit_names),
        Text(f"Fit: {status}; {r.fit.n_runs} run(s), {r.fit.n_data} data; residual rms [SI] {rms}."),
    ))


def free_motion_section(free: Any, runs: Sequence[Any], tables: Any = None, effects: Any = None) -> Section:
    """Measured against simulated (paper Fig. 11), residuals with the noise band, and the
    residual autocorrelation with its white-noise bounds."""
    outputs, hist = free_histories(free, runs, tables, effects)
    blocks: list[Any] = [
        Figure("free-motion", figures.free_figure(outputs, hist), "free motion measured and simulated",
               "Free runs from release to just before the stop, simulated from the fitted initial conditions."),
        Figure("residuals", figures.residual_figure(outputs, hist), "free motion residuals with noise band",
               "Residuals (measured - simulated) of every fitted output. Grey: +-2 sigma of the noise floor "
               "measured while the model was locked before release; residuals far outside it are model error."),
    ]
    cols = ["run"] + [f"{display(k)[0]}: rms [{display(k)[1]}]" for k in outputs] + \
           [f"{display(k)[0]}: rms / noise" for k in outputs]
    rows = []
    for h in hist:
        rr = np.sqrt(np.mean(h.residual ** 2, axis=0))
        rows.append(tuple([h.run_id] + [_g(display(k)[2] * rr[i], 3) for i, k in enumerate(outputs)]
                          + [_g(rr[i] / h.sigma[i], 3) if h.sigma[i] > 0 else "-" for i in range(len(outputs))]))
    blocks.append(Table(tuple(cols), tuple(rows), "Residual rms per run, and over the noise floor (1 = as good "
                                                  "as the sensors)."))
    dt = float(np.median(np.diff(hist[0].t)))
    acf = residual_acf([h.residual for h in hist], dt)
    blocks.append(Figure("autocorrelation", figures.acf_figure(outputs, acf, [h.run_id for h in hist]),
                         "residual autocorrelation with confidence bounds",
                         f"Normalised autocorrelation of the residuals up to {1e3 * acf.lags[-1]:.0f} ms, pooled over "
                         f"the runs (N = {sum(acf.n_samples)}) and per run. White residuals stay inside "
                         "+-1.96/sqrt(N) at 95 % of the lags; coloured ones are why the Cramer-Rao sigma is "
                         "corrected (Morelli-Klein)."))
    blocks.append(Text("Lags outside the 95 % band (pooled): " + ", ".join(
        f"{display(k)[0]} {100 * acf.outside[i]:.0f} %" for i, k in enumerate(outputs))
        + " (about 5 % for white residuals)."))
    return Section("free-motion", "Free motion: measured, simulated, residuals", tuple(blocks))


def divergence_section(div: Mapping[str, Any] | None) -> Section | None:
    """The divergence check of the free fit."""
    if not div:
        return None
    rows = tuple((str(r.get("run_id")), _f(r.get("t_stop_measured")), _f(r.get("t_stop_predicted")),
                  _f(r.get("growth_rate_measured")), _f(r.get("growth_rate_predicted")))
                 for r in div.get("per_run", []))
    return Section("divergence", "Divergence check", (
        Text(str(div.get("summary", "")), "verdict" if div.get("predicted") else "verdict no"),
        Table(("run", "time to stop, measured [s]", "predicted [s]", "growth rate measured [1/s]",
               "predicted [1/s]"), rows),
    ))


def data_quality_section(runs: Sequence[Any], bad: Sequence[tuple[Any, str]] = ()) -> Section:
    """Per run: kind, duration, clock alignment residual, events, tare, notes."""
    rows = []
    for r in runs:
        c = r.meta.clocks
        clock = " / ".join(f"{c[k].residual_rms_s * 1e3:.2f}" for k in ("suspension", "blowing") if k in c)
        rows.append((str(r.run_id), str(r.kind), f"{r.duration:.2f}", clock or "-",
                     ", ".join(f"{e.label} ({e.source})" for e in r.meta.events) or "-",
                     str(r.meta.tare), str(r.meta.operator_notes or ""),
                     "; ".join(r.meta.warnings) if r.meta.warnings else ""))
    blocks: list[Any] = [Table(("run", "kind", "duration [s]", "clock residual rms (susp. / blow.) [ms]",
                                "events", "tare", "notes", "warnings"), tuple(rows), left=2, text=(4, 5, 6, 7))]
    if bad:
        blocks += [Text("Refused files:"), Items(tuple(why for _, why in bad))]
    return Section("data-quality", "Data quality", tuple(blocks))


def provenance_section(prov: Any, command: str = "") -> Section:
    """Version, command, input files with SHA-256."""
    return Section("provenance", "Provenance", (
        Text(f"ftbsysid {prov.version}, {prov.created_utc}; command: {command or prov.command}"),
        Table(("input", "SHA-256"), tuple((str(p), str(h)) for p, h in prov.inputs), left=2),
    ))


def gap_section(gap: Any) -> Section:
    """The sim-to-real gap diagnosis (:class:`ftbsysid.gap.GapResult`): verdict, where the
    residual exceeds the noise, the ranked candidates, what cannot be tested here, and
    the held-out residuals before and after the winner."""
    import base64

    from ftbsysid.reports.gap_figures import gap_figures_png

    v = gap.verdict
    effect = str(v.get("effect", ""))
    ok = effect not in ("unexplained",)
    text = f"Verdict: {effect}" + (f" (ties with {', '.join(v['ties'])})" if v.get("ties") else "") + \
        (f". {v['reason']}" if v.get("reason") else "")
    blocks: list[Any] = [Text(text, "verdict" if ok else "verdict no")]
    pars = v.get("parameters") or {}
    if pars:
        blocks.append(Table(("parameter", "value", "+-sigma"),
                            tuple((n, _g(e.get("value")), _g(e.get("stderr"))) for n, e in pars.items()),
                            caption="Fitted parameters of the winning effect [SI]."))
    sig = [f for f in gap.findings if f.significant]
    rows = tuple((f.channel, f.kind, f.region, _f(f.ratio, 2), f"{f.p_value:.1e}", ", ".join(f.runs[:3]))
                 for f in (sig or list(gap.findings))[:10])
    if rows:
        blocks.append(Table(("channel", "kind", "region", "rms/noise", "p", "runs"), rows,
                            caption=f"Where the residual exceeds the noise floor ({len(sig)} significant findings).",
                            left=3, text=(5,)))
    if gap.candidates:
        blocks.append(Table(
            ("rank", "candidate", "held-out gain", "gap closed", "dAIC", "p", "parameters", "explains"),
            tuple((str(c.rank), c.name, _g(c.heldout_gain, 4), f"{100 * c.gap_closed:.0f} %", _g(c.d_aic, 4),
                   f"{c.p_value:.1e}", ", ".join(f"{k} = {_g(e.get('value'))}" for k, e in c.parameters.items()),
                   "yes" if c.qualifies else "")
                  for c in gap.candidates),
            caption="Candidates refitted and scored on runs withheld from the refit (gain in noise units).",
            left=2, text=(6,)))
    if gap.untestable:
        blocks.append(Items(tuple(f"{n}: {why}" for n, why in gap.untestable.items()), "note"))
    if gap.sindy:
        blocks.append(Items(tuple(f"hint ({ch}): {h['equation']} (R^2 {h['r2']:.2f})" for ch, h in gap.sindy.items()),
                            "note"))
    for name, data in gap_figures_png(gap).items():
        blocks.append(Figure(f"gap-{name}", base64.b64encode(data).decode("ascii"),
                             f"gap diagnosis: {name}", "Held-out residuals in noise units, before and after the winner."))
    return Section("gap", "Sim-to-real gap", tuple(blocks))
