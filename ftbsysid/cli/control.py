"""The ``control`` command: an LQR controller from a fit."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ftbsysid.cli import app
from ftbsysid.cli.common import (EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, _block, _campaign, _guard, _one_line, _run,
                                 _write_json)
from ftbsysid.cli.inputs import check_counts, check_text_file, load_static


@app.command()
def control(
    fit: Path = typer.Argument(..., help="Fit document: a fit's --json, the identify results.json, "
                                         "or a parameter file by hand in the same schema (e.g. the paper's Tables 1 and 2)."),
    weights: Optional[str] = typer.Option(None, "--weights", help="LQR weights 'name=value,...' on phi_d, gamma_d, "
                                                                  "phi, gamma [1/unit^2] and dC_mu (default: phi 20 deg, gamma 5 deg, dC_mu 0.02)."),
    static_db: Optional[Path] = typer.Option(None, "--static", help="Static database (ftbsysid static -o) for the nonlinear prediction."),
    release: str = typer.Option("38,14", "--release", help="Release attitude phi,gamma [deg]."),
    duration: float = typer.Option(5.0, "--duration", help="Predicted time after release [s]."),
    rate: float = typer.Option(200.0, "--rate", help="Controller sample rate [Hz]."),
    cmu_max: float = typer.Option(0.08, "--cmu-max", help="Blowing limit |C_mu|."),
    draws: int = typer.Option(500, "--draws", help="Monte Carlo draws over the fit's covariance (0: none)."),
    nonlinear_draws: int = typer.Option(20, "--nonlinear-draws", help="Of those, run on the nonlinear model."),
    seed: int = typer.Option(0, "--seed"),
    runs: Optional[Path] = typer.Option(None, "--runs", help="Campaign folder: compare the prediction with its closed_loop runs."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write A, B, K, eigenvalues and the predictions as JSON."),
    report_out: Optional[Path] = typer.Option(None, "--report", help="Write an HTML report with the time histories."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """LQR controller from a fit: linearisation, gain, margins, nonlinear closed-loop prediction, robustness."""

    def go() -> int:
        import math

        from numpy.linalg import LinAlgError

        from ftbsysid.control.closed_loop import ClosedLoopSettings
        from ftbsysid.control.design import design_controller
        from ftbsysid.control.lqr import BadWeights, LQRWeights
        from ftbsysid.control.plant import BadFitFile, load_plant
        from ftbsysid.control.robustness import Robustness

        try:
            check_counts(("--draws", draws, 0), ("--nonlinear-draws", nonlinear_draws, 0), ("--seed", seed, 0))
            _guard([json_out, report_out], [runs], [fit, static_db])
            check_text_file(fit, "fit document")
            try:
                rel = tuple(math.radians(float(x)) for x in release.split(","))
            except ValueError:
                rel = ()
            if len(rel) != 2:
                raise BadWeights(f"--release: expected 'phi,gamma' in deg, got {release!r}")
            w = LQRWeights.parse(weights) if weights else None
            try:
                settings = ClosedLoopSettings(rate_hz=rate, duration=duration, cmu_max=cmu_max, seed=seed)
            except ValueError as e:
                raise BadWeights(f"settings: {e}") from None
            tables = None
            if static_db is not None:
                tables = load_static(static_db).tables
            plant = load_plant(fit, tables=tables)
            cl_runs = list(_campaign(runs).closed_loop) if runs is not None else []
            if runs is not None and not cl_runs:
                raise BadFitFile(str(runs), "(campaign)", "no closed_loop runs")
            rob = Robustness(draws, seed, nonlinear_draws) if draws > 0 else None
        except (BadFitFile, BadWeights) as e:
            typer.echo(f"error: {_one_line(str(e))}", err=True)
            return EXIT_BAD_INPUT
        try:
            design = design_controller(plant, w, settings, rel, rob, cl_runs)
        except (LinAlgError, ValueError) as e:
            typer.echo(f"error: design failed: {_one_line(str(e))}", err=True)
            return EXIT_FAILED
        if not quiet:
            typer.echo(_block(design.report(), cl_runs))
        if json_out is not None:
            _write_json(json_out, design.to_dict())
            if not quiet:
                typer.echo(f"wrote {json_out}")
        if report_out is not None:
            from ftbsysid.reports.control import write_control_report

            write_control_report(report_out, design)
            if not quiet:
                typer.echo(f"report: {report_out}")
        return EXIT_OK if design.gains["lqr"].sampled_stable else EXIT_FAILED

    raise typer.Exit(_run(go))
