"""Commands on a campaign's runs: inspect, static, fit-step, fit-free, report, demo."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, List, Optional

import typer

from ftbsysid.cli import app
from ftbsysid.cli.common import (EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, _block, _campaign, _connected, _finish,
                                 _guard, _progress, _run, _staged, _step_runs)
from ftbsysid.cli.inputs import check_counts, load_static, parse_outputs, read_lags


@app.command()
def inspect(
    path: Path = typer.Argument(..., help="An ftb-daq run file, or a folder of them (a campaign)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON document instead of text."),
) -> None:
    """Per run: kind, duration, rates, clock offsets and drift, holds or events, warnings."""

    def go() -> int:
        from ftbsysid.ingest import format_inspect_doc, inspect_path

        doc = inspect_path(path)
        if as_json:
            from ftbsysid.util import safe_json_text

            typer.echo(safe_json_text(json.dumps(doc, indent=2, ensure_ascii=False)))
        else:
            typer.echo(format_inspect_doc(doc))
        return EXIT_BAD_INPUT if doc.get("bad") and not doc.get("runs") else EXIT_OK

    raise typer.Exit(_run(go))


@app.command()
def static(
    campaign: Optional[Path] = typer.Argument(None, help="Campaign folder (default: the current folder)."),
    out: Optional[Path] = typer.Option(None, "-o", "--out", help="Write the static database (HDF5)."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the result as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Static database: hold means, tables over phi, gamma and C_mu, derivatives, C_B and D_B."""

    def go() -> int:
        from ftbsysid.fits.result import Provenance, write_json
        from ftbsysid.fits.static import build_static_database

        _guard([out, json_out], [campaign or Path.cwd()])
        camp = _campaign(campaign)
        db = build_static_database(camp)
        res = db.to_result(Provenance.collect([r.meta.path for r in camp.static]), runs=camp.free)
        if not quiet:
            typer.echo(_block(db.report(), camp.runs))
        if out is not None:
            db.save_hdf5(out)
            if not quiet:
                typer.echo(f"wrote {out}")
        if json_out is not None:
            write_json(json_out, res)
        return _derivatives_status(db)

    raise typer.Exit(_run(go))


def _derivatives_status(db: Any) -> int:
    """EXIT_FAILED, with one line naming them and why, when a derivative could be computed
    neither by the regression nor from the GP tables (the holds do not span an axis);
    the database and its document are written all the same."""
    import math

    d = db.derivatives
    names = [k for k in ("C_phi", "C_gamma", "D_phi", "D_gamma")
             if not any(math.isfinite(float(d.get(src, {}).get(k, {}).get("value", math.nan)))
                        for src in ("regression", "gp"))]
    if not names:
        return EXIT_OK
    why = next((w for w in db.warnings if "do not span" in w), "too few holds near the equilibrium")
    typer.echo(f"error: static: no value for {', '.join(names)}: {why}", err=True)
    return EXIT_FAILED


@app.command("fit-step")
def fit_step(
    paths: List[Path] = typer.Argument(None, help="Step run files or campaign folders (default: the current folder)."),
    delay: bool = typer.Option(False, "--delay", help="Also fit a dead time per channel."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the result as JSON."),
    report_out: Optional[Path] = typer.Option(None, "--report", help="Also write a self-contained HTML report."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Blowing lags tau_l, tau_n (and gains, dead time) from step runs, jointly and per run."""

    def go() -> int:
        from ftbsysid.fits.step import StepFit

        given = paths or [Path.cwd()]
        _guard([json_out, report_out], [p for p in given if p.is_dir()], [p for p in given if not p.is_dir()])
        runs = _step_runs(paths or [])
        if not runs:
            from ftbsysid.ingest import BadRunFile

            raise BadRunFile(str(paths[0] if paths else Path.cwd()), "@kind", "no step runs found")
        from ftbsysid.reports.html import render_step_report

        res = _staged(quiet, "step fit", lambda: StepFit(delay=delay).fit(runs))
        return _finish(res, json_out, quiet, report_out, lambda r: render_step_report(r, runs), runs)

    raise typer.Exit(_run(go))


@app.command("fit-free")
def fit_free(
    campaign: Optional[Path] = typer.Argument(None, help="Campaign folder (default: the current folder)."),
    static_db: Optional[Path] = typer.Option(None, "--static", help="Static database (HDF5) from 'ftbsysid static -o'."),
    blowing: Optional[Path] = typer.Option(None, "--blowing", help="Fit JSON with tau_l, tau_n (default: fit the campaign's step runs)."),
    refine_static: bool = typer.Option(True, "--refine-static/--no-refine-static",
                                       help="Refine the static table jointly (prior from the holds)."),
    bootstrap: int = typer.Option(0, "--bootstrap", help="Bootstrap resamples over runs (0: none)."),
    workers: int = typer.Option(1, "--workers", help="Local worker processes for the bootstrap (Dask with the dask extra, else a process pool)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="ADDRESS",
                                            help="Run the bootstrap on a Dask cluster, e.g. tcp://host:8786."),
    starts: int = typer.Option(2, "--starts", help="Starting points of the optimiser (>1 also checks for a second minimum)."),
    outputs: str = typer.Option("phi,gamma", "--outputs", help="Fitted outputs: phi,gamma[,gamma_dd,M_phi,M_gamma]."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the result as JSON."),
    report_out: Optional[Path] = typer.Option(None, "--report", help="Also write a self-contained HTML report."),
    seed: int = typer.Option(0, "--seed"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Output-error fit of C_pd ... D_gdd, tau_phi, tau_gamma to all free runs, with the divergence check."""

    def go() -> int:
        from ftbsysid.fits.free import OUTPUT_COLUMNS, FreeFit
        from ftbsysid.fits.static import build_static_database
        from ftbsysid.fits.step import StepFit
        from ftbsysid.parallel import Executor
        from ftbsysid.reports.html import render_free_report

        check_counts(("--starts", starts, 1), ("--bootstrap", bootstrap, 0), ("--workers", workers, 1),
                     ("--seed", seed, 0))
        names = parse_outputs(outputs, list(OUTPUT_COLUMNS))
        _guard([json_out, report_out], [campaign or Path.cwd()], [static_db, blowing])
        given_lags = read_lags(blowing) if blowing is not None else None
        given_db = load_static(static_db) if static_db is not None else None
        camp = _campaign(campaign)
        db = given_db if given_db is not None else \
            _staged(quiet, "static database", lambda: build_static_database(camp))
        if given_lags is not None:
            lags: Any = given_lags
        elif camp.step:
            lags = _staged(quiet, "step fit", lambda: StepFit().fit(camp.step))
        else:
            lags = None
            typer.echo("warning: no step runs and no --blowing file: tau_l, tau_n at their defaults", err=True)
        with Executor(workers, scheduler, progress=False if quiet else None, label="bootstrap") as ex:
            if bootstrap and not _connected(ex, workers, scheduler):
                return EXIT_BAD_INPUT
            est = FreeFit(outputs=names, refine_static=refine_static,
                          bootstrap=bootstrap, seed=seed, starts=starts, executor=ex)
            # the bootstrap shows its own bar (one live display at a time)
            res = _staged(quiet or bool(bootstrap), "free-motion fit", lambda: est.fit(camp, db, blowing=lags))
            step = lags if hasattr(lags, "run_ids") else None
            return _finish(res, json_out, quiet, report_out, lambda r: render_free_report(r, camp, db, step=step),
                           camp.runs)

    raise typer.Exit(_run(go))


def _pipeline(campaign_dir: Path, out_html: Path, json_out: Optional[Path], quiet: bool, title: str) -> int:
    """Identify a campaign and write the HTML report: the work of ``report`` and ``demo``."""
    from ftbsysid.fits.pipeline import identify
    from ftbsysid.fits.result import write_json
    from ftbsysid.reports.html import write_report

    _guard([out_html, json_out], [campaign_dir])
    camp = _campaign(campaign_dir)
    with _progress(quiet, "identifying") as tick:
        ident = identify(camp, progress=lambda what: tick(0, 0, what))
    if not quiet:
        for part in (ident.static, ident.step, ident.free):
            if part is not None:
                typer.echo(_block(part.report(), camp.runs) + "\n")
    if json_out is not None:
        write_json(json_out, ident.to_dict())
    with _progress(quiet, "report") as tick:
        write_report(out_html, ident, camp, title=title, progress=lambda what: tick(0, 0, what))
    typer.echo(f"report: {out_html}")
    return EXIT_OK if ident.free is None or ident.free.result.fit.converged else EXIT_FAILED


@app.command()
def report(
    campaign: Optional[Path] = typer.Argument(None, help="Campaign folder (default: the current folder)."),
    out: Path = typer.Option(Path("report.html"), "-o", "--out", help="HTML report to write."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Also write every result as one JSON document."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """The whole pipeline (static, fit-step, fit-free, divergence) and a self-contained HTML report."""
    raise typer.Exit(_run(lambda: _pipeline(campaign or Path.cwd(), out, json_out, quiet,
                                            (campaign or Path.cwd()).name)))


@app.command()
def demo(
    outdir: Path = typer.Option(Path("ftbsysid-demo"), "--outdir", help="Folder for the demo campaign and its report."),
    seed: int = typer.Option(1, "--seed"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Make the built-in synthetic campaign, identify it, and write the HTML report."""

    def go() -> int:
        from ftbsysid.datasets import make_campaign

        check_counts(("--seed", seed, 0))
        campaign = outdir / "campaign"
        _guard([outdir / "report.html", outdir / "results.json"], [campaign])
        if not (campaign / "truth.json").exists():
            with _progress(quiet, "simulating the demo campaign") as tick:
                make_campaign(campaign, seed=seed, progress=tick)
            if not quiet:
                typer.echo(f"campaign: {campaign}")
        return _pipeline(campaign, outdir / "report.html", outdir / "results.json", quiet, "demo campaign")

    raise typer.Exit(_run(go))

