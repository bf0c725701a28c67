"""The ``design`` command: which runs to add to a campaign (experiment design)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer

from ftbsysid.cli import app
from ftbsysid.cli.common import EXIT_OK, _campaign, _guard, _progress, _run, _staged, _write_json
from ftbsysid.cli.inputs import BadOption, load_static, read_fit_document, read_lags


@app.command("design")
def design(
    campaign: Optional[Path] = typer.Argument(None, help="Campaign folder (default: the current folder)."),
    fit: Optional[Path] = typer.Option(None, "--fit", help="Free-fit document (fit-free --json) of the campaign: the current estimate (default: fit the campaign)."),
    static_db: Optional[Path] = typer.Option(None, "--static", help="Static database (HDF5) from 'ftbsysid static -o' (default: build it)."),
    blowing: Optional[Path] = typer.Option(None, "--blowing", help="Step-fit document (fit-step --json): the blowing lags and their sigma (default: fit the campaign's step runs)."),
    target: Optional[str] = typer.Option(None, "--target", help="Relative sigma targets NAME=REL,... (e.g. D_pd=0.3,tau_gamma=0.5): minimise the worst predicted/target ratio. Default: D-optimal."),
    discriminate: Optional[str] = typer.Option(None, "--discriminate", help="Two effect names A,B (ftbsysid.model.effects.EFFECTS): choose the free runs that tell them apart."),
    gap: Optional[Path] = typer.Option(None, "--gap", help="Gap document (gap --json): the fitted magnitudes of the effects of --discriminate."),
    budget_min: float = typer.Option(60.0, "--budget-min", help="Tunnel time to spend [min]."),
    coarse: bool = typer.Option(False, "--coarse", help="A coarser candidate grid (faster)."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the plan (ftbsysid.design/1) as JSON."),
    report_out: Optional[Path] = typer.Option(None, "--report", help="Also write a self-contained HTML report."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Plan the runs to add within a tunnel-time budget: predicted sigma now and after, one line of why per run."""

    def go() -> int:
        from ftbsysid.design import BadDesignInput, design_experiment
        from ftbsysid.util import read_json_object, BadInputFile

        _guard([json_out, report_out], [campaign or Path.cwd()], [fit, static_db, blowing, gap])
        fit_doc = read_fit_document(fit, "free-fit document (--fit)") if fit is not None else None
        lags = read_lags(blowing) if blowing is not None else None
        gap_doc = read_json_object(gap, "gap document (--gap)", BadInputFile) if gap is not None else None
        db = load_static(static_db) if static_db is not None else None
        try:
            _check_early(target, discriminate, budget_min, fit_doc)
            camp = _campaign(campaign)
            db, lags, free = _identified(camp, db, lags, fit_doc, quiet)
            with _progress(quiet, "design") as tick:
                res = design_experiment(camp, db, free, lags, targets=target, discriminate=discriminate,
                                        budget_min=budget_min, gap=gap_doc, coarse=coarse, progress=tick)
        except BadDesignInput as e:
            raise BadOption(str(e)) from None
        if not quiet:
            typer.echo(res.report())
        if json_out is not None:
            _write_json(json_out, res.to_dict())
            if not quiet:
                typer.echo(f"wrote {json_out}")
        if report_out is not None:
            from ftbsysid.reports.design import render_design_report
            from ftbsysid.reports.html import write_html

            write_html(report_out, render_design_report(res))
            if not quiet:
                typer.echo(f"report: {report_out}")
        return EXIT_OK

    raise typer.Exit(_run(go))


def _check_early(target: Optional[str], discriminate: Optional[str], budget_min: float,
                 fit_doc: Optional[dict]) -> None:
    """The options that need no campaign, checked before any work."""
    from ftbsysid.design import check_options

    names = None
    if fit_doc is not None:
        names = list(fit_doc.get("correlation", {}).get("names", [])) or None
    check_options(target, discriminate, budget_min, names)


def _identified(camp: Any, db: Any, lags: Any, fit_doc: Optional[dict], quiet: bool) -> tuple[Any, Any, Any]:
    """The static database, the step fit and the free fit of the campaign (those not given made here)."""
    from ftbsysid.fits.free import FreeFit
    from ftbsysid.fits.static import build_static_database
    from ftbsysid.fits.step import StepFit

    if db is None:
        db = _staged(quiet, "static database", lambda: build_static_database(camp))
    if lags is None and camp.step:
        lags = _staged(quiet, "step fit", lambda: StepFit().fit(camp.step))
    free = fit_doc if fit_doc is not None else \
        _staged(quiet, "free-motion fit", lambda: FreeFit().fit(camp, db, blowing=lags))
    return db, lags, free
