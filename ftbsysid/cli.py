"""Command line: parse, call the Python API, print. Errors become exit codes only here.

Exit codes: 0 ok; 1 a fit or computation failed; 2 bad input or usage; 130 interrupted.
Heavy modules are imported inside the commands so that ``ftbsysid --help`` starts fast.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any, Callable, List, Optional, TypeVar

import typer

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

app = typer.Typer(
    name="ftbsysid",
    help="System identification for forebody-tangential-blowing roll-yaw wind-tunnel rigs.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
datasets_app = typer.Typer(help="Synthetic campaigns written in the rig's ftb-daq format.", no_args_is_help=True)
app.add_typer(datasets_app, name="datasets")

T = TypeVar("T")


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exception types that mean 'bad input' (exit 2), never shown as a traceback."""
    from ftbsysid.datasets import BadSpec, CampaignExists
    from ftbsysid.fits.free import FreeFitError
    from ftbsysid.fits.static import StaticFitError
    from ftbsysid.fits.step import StepFitError
    from ftbsysid.util import OutputIsInput
    from ftbsysid.gap.bench import BenchError
    from ftbsysid.ingest import BadRunFile

    return (BadRunFile, BadSpec, CampaignExists, FileNotFoundError, NotADirectoryError, PermissionError,
            StepFitError, StaticFitError, FreeFitError, json.JSONDecodeError, OutputIsInput, BadGapInput,
            BenchError)


def _run(fn: Callable[[], T]) -> T:
    """Call ``fn``; turn domain errors into one line on stderr and an exit code."""
    try:
        with warnings.catch_warnings():
            # ingest warnings are part of each run's meta and printed with it
            from ftbsysid.ingest import IngestWarning

            warnings.simplefilter("ignore", IngestWarning)
            return fn()
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    except typer.Exit:
        raise
    except Exception as e:  # noqa: BLE001 - classified below
        if isinstance(e, _user_errors()):
            typer.echo(f"error: {_one_line(str(e))}", err=True)
            raise typer.Exit(EXIT_BAD_INPUT)
        raise


def _connected(ex: Any, workers: int, scheduler: Optional[str]) -> bool:
    """Start the executor's workers (or reach its Dask scheduler); False, with a one-line
    error, when it cannot. A serial executor needs nothing."""
    if ex.serial:
        return True
    try:
        ex.start()
    except (OSError, ValueError, ImportError) as e:
        where = f"--scheduler {scheduler}: cannot reach the Dask scheduler" if scheduler else \
            f"--workers {workers}: cannot start local workers"
        typer.echo(f"error: {where} ({_one_line(str(e))})", err=True)
        return False
    return True


def _one_line(s: str) -> str:
    """Text on one line, made terminal-safe."""
    return _one_line_block(" ".join(s.split()))


def _write_json(path: Path, doc: Any) -> None:
    from ftbsysid.util import atomic_write_text

    atomic_write_text(path, json.dumps(doc, indent=2, ensure_ascii=False, allow_nan=False) + "\n")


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


def _campaign(path: Optional[Path]):
    """Load a campaign folder (the current folder when none is given)."""
    from ftbsysid.ingest import BadRunFile, load_campaign

    folder = path or Path.cwd()
    if not folder.is_dir():
        raise BadRunFile(str(folder), "(folder)", "not a campaign folder")
    camp = load_campaign(folder)
    for f, why in camp.bad:
        typer.echo(f"skipped: {_one_line(why)}", err=True)
    return camp


def _guard(outputs: List[Optional[Path]], camp: Any = None, files: Any = ()) -> None:
    """Refuse an output that is one of the inputs (a run file, --static, --blowing) or a folder."""
    from ftbsysid.util import check_outputs

    ins = [Path(p) for p in files if p is not None]
    if camp is not None:
        ins += [Path(r.meta.path) for r in camp.runs] + [Path(f) for f, _ in camp.bad]
    check_outputs(outputs, ins)


def _step_runs(paths: List[Path]):
    """Step runs from files and/or campaign folders."""
    from ftbsysid.ingest import load

    runs = []
    for p in paths or [Path.cwd()]:
        runs += list(_campaign(p).step) if p.is_dir() else [load(p)]
    return runs


def _finish(result: Any, json_out: Optional[Path], quiet: bool, report_out: Optional[Path] = None,
            render: Optional[Callable[[Any], str]] = None) -> int:
    """Print the result, write its JSON and (``render(result)``) its HTML report."""
    from ftbsysid.fits.result import write_json

    if not quiet:
        typer.echo(_one_line_block(result.report()))
    if json_out is not None:
        write_json(json_out, result.to_dict())
        if not quiet:
            typer.echo(f"wrote {json_out}")
    if report_out is not None and render is not None:
        from ftbsysid.reports.html import write_html

        with _progress(quiet, "report") as tick:
            tick(0, 0, "figures")
            write_html(report_out, render(result))
        if not quiet:
            typer.echo(f"report: {report_out}")
    fit = result.to_dict()["fit"]
    return EXIT_OK if fit.get("converged", True) else EXIT_FAILED


def _one_line_block(text: str) -> str:
    """Text from files or results made terminal-safe (control characters escaped)."""
    from ftbsysid.util import safe_text

    return safe_text(text)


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

        camp = _campaign(campaign)
        _guard([out, json_out], camp)
        db = build_static_database(camp)
        res = db.to_result(Provenance.collect([r.meta.path for r in camp.static]), runs=camp.free)
        if not quiet:
            typer.echo(_one_line_block(db.report()))
        if out is not None:
            db.save_hdf5(out)
            if not quiet:
                typer.echo(f"wrote {out}")
        if json_out is not None:
            write_json(json_out, res)
        return EXIT_OK

    raise typer.Exit(_run(go))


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

        runs = _step_runs(paths or [])
        _guard([json_out, report_out], files=[r.meta.path for r in runs])
        if not runs:
            from ftbsysid.ingest import BadRunFile

            raise BadRunFile(str(paths[0] if paths else Path.cwd()), "@kind", "no step runs found")
        from ftbsysid.reports.html import render_step_report

        res = _staged(quiet, "step fit", lambda: StepFit(delay=delay).fit(runs))
        return _finish(res, json_out, quiet, report_out, lambda r: render_step_report(r, runs))

    raise typer.Exit(_run(go))


@app.command("fit-free")
def fit_free(
    campaign: Optional[Path] = typer.Argument(None, help="Campaign folder (default: the current folder)."),
    static_db: Optional[Path] = typer.Option(None, "--static", help="Static database (HDF5) from 'ftbsysid static -o'."),
    blowing: Optional[Path] = typer.Option(None, "--blowing", help="Fit JSON with tau_l, tau_n (default: fit the campaign's step runs)."),
    refine_static: bool = typer.Option(True, "--refine-static/--no-refine-static",
                                       help="Refine the static table jointly (prior from the holds)."),
    bootstrap: int = typer.Option(0, "--bootstrap", help="Bootstrap resamples over runs (0: none)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Local worker processes for the bootstrap (Dask with the dask extra, else a process pool)."),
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
        from ftbsysid.fits.free import FreeFit
        from ftbsysid.fits.static import build_static_database, load_static_database
        from ftbsysid.fits.step import StepFit
        from ftbsysid.parallel import Executor
        from ftbsysid.reports.html import render_free_report

        camp = _campaign(campaign)
        _guard([json_out, report_out], camp, [static_db, blowing])
        db = load_static_database(static_db) if static_db else \
            _staged(quiet, "static database", lambda: build_static_database(camp))
        if blowing is not None:
            lags: Any = json.loads(blowing.read_text(encoding="utf-8"))
        elif camp.step:
            lags = _staged(quiet, "step fit", lambda: StepFit().fit(camp.step))
        else:
            lags = None
            typer.echo("warning: no step runs and no --blowing file: tau_l, tau_n at their defaults", err=True)
        with Executor(workers, scheduler, progress=False if quiet else None, label="bootstrap") as ex:
            if bootstrap and not _connected(ex, workers, scheduler):
                return EXIT_BAD_INPUT
            est = FreeFit(outputs=[o.strip() for o in outputs.split(",") if o.strip()], refine_static=refine_static,
                          bootstrap=bootstrap, seed=seed, starts=starts, executor=ex)
            # the bootstrap shows its own bar (one live display at a time)
            res = _staged(quiet or bool(bootstrap), "free-motion fit", lambda: est.fit(camp, db, blowing=lags))
            step = lags if hasattr(lags, "run_ids") else None
            return _finish(res, json_out, quiet, report_out, lambda r: render_free_report(r, camp, db, step=step))

    raise typer.Exit(_run(go))


@datasets_app.command("make")
def datasets_make(
    outdir: Path = typer.Argument(..., help="Folder to write the campaign into."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random draw."),
    params: Optional[Path] = typer.Option(None, "--params", help="JSON file overriding the truth and the plan."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a campaign already in OUTDIR."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress output."),
    effects: Optional[str] = typer.Option(None, "--effects", help="Unmodelled effects in the truth: NAME[=VALUE],... An effect of the registry (ftbsysid.model.effects.EFFECTS, e.g. blowing_dead_time, coulomb_friction_roll) at its typical value, VALUE replacing its magnitude; or an Effects field, e.g. T_d=0.01."),
    family: Optional[str] = typer.Option(None, "--family", help="Family of static truths: default (polynomials with one kink) or stress (saturating, asymmetric, coupled shapes and attitude-dependent blowing, drawn from the seed)."),
    plan_preset: Optional[str] = typer.Option(None, "--plan-preset", help="Run plan to start from: default, tunnel-day (sweeps on the axes, a sparse unblown off-axis grid, six free runs to the gamma stop, one blowing) or free-only."),
    visibility: Optional[float] = typer.Option(None, "--visibility", help="Size the one effect of --effects so that its signature is this many times the noise (rms, in the channel where it acts most)."),
) -> None:
    """Write a synthetic campaign (wind_off, static, step and free runs) and its truth."""

    def go() -> None:
        from ftbsysid.datasets import CampaignSpec, make_campaign
        from ftbsysid.datasets.visibility import with_effects

        spec = (CampaignSpec.from_file(params) if params else CampaignSpec()).chosen(family=family, plan_preset=plan_preset)
        spec, extra = with_effects(spec, seed, effects, visibility)
        with _progress(quiet, "simulating runs") as tick:
            info = make_campaign(outdir, seed=seed, spec=spec, overwrite=overwrite, progress=tick, truth_extra=extra)
        v = extra.get("visibility")
        typer.echo((f"{v['effect']}: {v['magnitude']} (visibility {v['visibility']:.3g} in {v['channel']})\n" if v else "")
                   + f"wrote {len(info.files)} runs to {info.folder} (truth: {info.truth_path.name})")

    _run(go)


def _pipeline(campaign_dir: Path, out_html: Path, json_out: Optional[Path], quiet: bool, title: str) -> int:
    """Identify a campaign and write the HTML report: the work of ``report`` and ``demo``."""
    from ftbsysid.fits.pipeline import identify
    from ftbsysid.fits.result import write_json
    from ftbsysid.reports.html import write_report

    camp = _campaign(campaign_dir)
    _guard([out_html, json_out], camp)
    with _progress(quiet, "identifying") as tick:
        ident = identify(camp, progress=lambda what: tick(0, 0, what))
    if not quiet:
        for part in (ident.static, ident.step, ident.free):
            if part is not None:
                typer.echo(_one_line_block(part.report()) + "\n")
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

        campaign = outdir / "campaign"
        if not (campaign / "truth.json").exists():
            with _progress(quiet, "simulating the demo campaign") as tick:
                make_campaign(campaign, seed=seed, progress=tick)
            if not quiet:
                typer.echo(f"campaign: {campaign}")
        return _pipeline(campaign, outdir / "report.html", outdir / "results.json", quiet, "demo campaign")

    raise typer.Exit(_run(go))


@app.command()
def gap(
    campaign: Optional[Path] = typer.Argument(None, help="Campaign folder (default: the current folder)."),
    fit: Optional[Path] = typer.Option(None, "--fit", help="Fit document (fit-free --json) of the base model; default: identify here."),
    holdout: Optional[List[str]] = typer.Option(None, "--holdout", help="Run id withheld from the refits (repeatable); default: folds by run."),
    candidates: Optional[str] = typer.Option(None, "--candidates", help="Comma-separated effect names to try (default: all)."),
    folds: int = typer.Option(2, "--folds", help="Folds of the cross-validation by run."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write findings, candidates and verdict as JSON."),
    report_out: Optional[Path] = typer.Option(None, "--report", help="Write a small HTML page with the before/after figure."),
    augmented: Optional[Path] = typer.Option(None, "--augmented", help="Write the winner's model as a fit document."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Sim-to-real gap: where the fitted model misses the data, which unmodelled effect explains it."""

    def go() -> int:
        from ftbsysid.gap import GapDiagnosis, GapSettings
        from ftbsysid.gap.data import GapDataError

        camp = _campaign(campaign)
        _guard([json_out, report_out, augmented], camp, [fit])
        base = None
        if fit is not None:
            try:
                base = json.loads(fit.read_text(encoding="utf-8"))
            except FileNotFoundError:
                raise FileNotFoundError(f"{fit}: no such fit document") from None
            if not isinstance(base, dict) or not isinstance(base.get("parameters", base), dict):
                raise BadGapInput(f"{fit}: not a fit document (no 'parameters' object)")
        names = tuple(c.strip() for c in candidates.split(",") if c.strip()) if candidates else None
        try:
            settings = GapSettings(candidates=names, n_folds=folds)
        except ValueError as e:
            raise BadGapInput(f"--candidates: {e}") from None
        with _progress(quiet, "gap diagnosis") as tick:
            try:
                res = GapDiagnosis(settings).fit(camp, base=base, holdout=holdout or None,
                                                 progress=lambda m: tick(0, 0, m))
            except GapDataError as e:
                # what the campaign or the options lack; numerical errors stay errors
                raise BadGapInput(str(e)) from None
        if not quiet:
            typer.echo(_one_line_block(res.report()))
        if json_out is not None:
            _write_json(json_out, res.to_dict())
        if augmented is not None and res.augmented is not None:
            _write_json(augmented, res.augmented)
        if report_out is not None:
            from ftbsysid.reports.html import render_gap_report, write_html

            write_html(report_out, render_gap_report(res, camp))
            if not quiet:
                typer.echo(f"report: {report_out}")
        return EXIT_OK

    raise typer.Exit(_run(go))


class BadGapInput(ValueError):
    """A bad option or input of the gap command (exit 2)."""


@app.command("gap-bench")
def gap_bench(
    effects: str | None = typer.Option(None, "--effects", help="Comma-separated effects to inject one at a time "
                                          "(default: every effect the bench can inject; none: only the null case)."),
    seeds: int = typer.Option(3, "--seeds", help="Campaigns (seeds K..K+N-1) per effect and for the null case."),
    first_seed: int = typer.Option(0, "--first-seed", metavar="K", help="The first seed (a long bench split by seed: "
                                   "--seeds 2 --first-seed 1 makes seeds 1 and 2 of a --seeds 3 bench)."),
    base: str = typer.Option("truth", "--base", help="Base model given to the diagnosis: truth (the generator's, "
                             "without the effect) or identify (the toolkit's own identification)."),
    pairs: bool = typer.Option(False, "--pairs", help="Also the two-effect campaigns (both effects must be ranked)."),
    pair: list[str] | None = typer.Option(None, "--pair", metavar="A+B", help="A two-effect campaign (repeatable; implies --pairs)."),
    pair_seeds: int | None = typer.Option(None, "--pair-seeds", help="Seeds of the two-effect campaigns (default --seeds)."),
    null: bool = typer.Option(True, "--null/--no-null", help="Include the null campaigns (no effect)."),
    second_round: bool = typer.Option(True, "--second-round/--no-second-round",
                                      help="The diagnosis's second round (adds 'also'; off halves the time)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Campaigns run at once on local worker processes."),
    scheduler: str | None = typer.Option(None, "--scheduler", metavar="ADDRESS", help="Run the campaigns on a Dask cluster."),
    json_out: Path | None = typer.Option(None, "--json", help="Write the cases, confusion matrix and summary as JSON."),
    out: Path | None = typer.Option(None, "--out", help="Folder for the campaigns (kept); default: a temporary folder."),
    resume: list[Path] | None = typer.Option(None, "--resume", help="An earlier bench's --json (e.g. one cut short; "
                                             "repeatable): its diagnosed campaigns are kept, only the others run "
                                             "(same settings)."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Blind bench of the gap diagnosis: inject effects at random realistic magnitudes, diagnose, score."""

    def go() -> int:
        from ftbsysid.gap.bench import BenchError, BenchResult, prepare_out, read_bench, run_bench
        from ftbsysid.parallel import Executor

        _guard([json_out], files=list(resume or []))
        earlier: list[BenchResult] = [read_bench(p) for p in resume or []]
        if seeds < 1:
            raise BenchError(f"--seeds must be >= 1, got {seeds}")
        names = [e.strip() for e in effects.split(",") if e.strip()] if effects else None
        pair_list: Any = pairs
        if pair:
            pair_list = [tuple(x.strip() for x in p.split("+")) for p in pair]
        if out is not None:
            prepare_out(out)
        with Executor(workers, scheduler, progress=False if quiet else None, label="gap bench") as ex:
            if not _connected(ex, workers, scheduler):
                return EXIT_BAD_INPUT
            shown = [0]

            def progress(part: Any) -> None:
                # each finished chunk: its campaigns' lines, and the JSON so far
                if not quiet:
                    for c in part.cases[shown[0]:]:
                        typer.echo("\n".join(part.case_lines(c)))
                shown[0] = len(part.cases)
                if json_out is not None:
                    _write_json(json_out, part.to_dict())

            res = run_bench(names, seeds, base=base, pairs=pair_list, null=null, out=out, executor=ex,
                            pair_seeds=pair_seeds, chunk=2 * max(1, workers), progress=progress,
                            second_round=second_round, resume=earlier, first_seed=first_seed)
        if not quiet:
            typer.echo(res.report())
        if json_out is not None:
            _write_json(json_out, res.to_dict())
        return EXIT_OK if res.summary()["passed"] else EXIT_FAILED

    raise typer.Exit(_run(go))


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
            _guard([json_out, report_out], files=[fit, static_db])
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
                from ftbsysid.fits.static import load_static_database

                tables = load_static_database(static_db).tables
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
            typer.echo(_one_line_block(design.report()))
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

def _staged(quiet: bool, label: str, fn: Callable[[], T]) -> T:
    """``fn()`` under a progress display (a spinner: the fits do not report steps)."""
    with _progress(quiet, label) as tick:
        tick(0, 0, "running")
        return fn()


def _progress(quiet: bool, label: str) -> Any:
    """The progress display of a command: none with --quiet or when stderr is not a terminal."""
    from ftbsysid.progress import Progress

    return Progress(label, show=False if quiet else None)


def main(argv: Optional[List[str]] = None) -> None:
    """Console-script entry point."""
    app(args=argv, prog_name="ftbsysid")


if __name__ == "__main__":  # pragma: no cover
    main()
