"""The gap commands: ``gap`` (diagnose one campaign) and ``gap-bench`` (the blind bench)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, List, Optional

import typer

from ftbsysid.cli import app
from ftbsysid.cli.common import (EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, BadGapInput, _block, _campaign, _connected,
                                 _guard, _progress, _run, _write_json)
from ftbsysid.cli.inputs import check_counts, read_fit_document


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
    screen: bool = typer.Option(True, "--screen/--no-screen", help="Refit only the candidates whose held-out gain, "
                                "predicted by a linearised step from the base fit, could matter (--no-screen: all)."),
    workers: int = typer.Option(1, "--workers", help="Local worker processes for the candidates' refits."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Sim-to-real gap: where the fitted model misses the data, which unmodelled effect explains it."""

    def go() -> int:
        from ftbsysid.gap import GapDiagnosis, GapSettings
        from ftbsysid.gap.data import GapDataError
        from ftbsysid.parallel import Executor

        check_counts(("--folds", folds, 2), ("--workers", workers, 1))
        _guard([json_out, report_out, augmented], [campaign or Path.cwd()], [fit])
        base = read_fit_document(fit, "fit document (--fit)") if fit is not None else None
        camp = _campaign(campaign)
        names = tuple(c.strip() for c in candidates.split(",") if c.strip()) if candidates else None
        try:
            settings = GapSettings(candidates=names, n_folds=folds, screen=screen)
        except ValueError as e:
            raise BadGapInput(f"--candidates: {e}") from None
        with Executor(workers, None, progress=False, label="gap") as ex, _progress(quiet, "gap diagnosis") as tick:
            if not _connected(ex, workers, None):
                return EXIT_BAD_INPUT
            try:
                res = GapDiagnosis(settings).fit(camp, base=base, holdout=holdout or None, executor=ex,
                                                 progress=lambda m: tick(0, 0, m))
            except GapDataError as e:
                # what the campaign or the options lack; numerical errors stay errors
                raise BadGapInput(str(e)) from None
        if not quiet:
            typer.echo(_block(res.report(), camp.runs))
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


@app.command("gap-bench")
def gap_bench(
    effects: str | None = typer.Option(None, "--effects", help="Comma-separated effects to inject one at a time "
                                          "(default: every effect the bench can inject; none: only the null case)."),
    seeds: int = typer.Option(3, "--seeds", help="Campaigns (seeds K..K+N-1) per effect and for the null case."),
    first_seed: int = typer.Option(0, "--first-seed", metavar="K", help="The first seed (a long bench split by seed: "
                                   "--seeds 2 --first-seed 1 makes seeds 1 and 2 of a --seeds 3 bench)."),
    base: str = typer.Option("identify", "--base", help="Base model given to the diagnosis: identify (the toolkit's "
                             "own identification of each campaign) or truth (the generator's, without the effect)."),
    family: str | None = typer.Option(None, "--family", help="Family of the campaigns' static truths: default or "
                                      "stress (shapes drawn from each campaign's seed)."),
    plan_preset: str | None = typer.Option(None, "--plan-preset", metavar="NAME", help="The campaigns' run plan: a "
                                           "preset (default, tunnel-day, free-only) instead of the bench's short "
                                           "plan; the effect-specific additions apply on top."),
    visibility: str | None = typer.Option(None, "--visibility", metavar="LO:HI", help="Size each single-effect "
                                          "campaign's effect to a visibility (signature rms over the noise) drawn "
                                          "log-uniform in [LO, HI] from its seed, instead of a magnitude within "
                                          "the registry's range."),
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
    options = dict(effects=effects, seeds=seeds, first_seed=first_seed, base=base, family=family,
                   plan_preset=plan_preset, visibility=visibility, pairs=pairs, pair=pair, pair_seeds=pair_seeds,
                   null=null, second_round=second_round, workers=workers, scheduler=scheduler, json_out=json_out,
                   out=out, resume=resume, quiet=quiet)
    raise typer.Exit(_run(lambda: _gap_bench(**options)))


def bench_options(effects: str | None, seeds: int, pairs: bool, pair: list[str] | None,
                  visibility: str | None) -> dict[str, Any]:
    """The ``run_bench`` arguments that ``gap-bench`` parses from its option text."""
    from ftbsysid.gap.bench import BenchError, parse_visibility

    if seeds < 1:
        raise BenchError(f"--seeds must be >= 1, got {seeds}")
    names = [e.strip() for e in effects.split(",") if e.strip()] if effects else None
    pair_list: Any = pairs
    if pair:
        pair_list = [tuple(x.strip() for x in p.split("+")) for p in pair]
    return {"effects": names, "pairs": pair_list,
            "visibility": parse_visibility(visibility) if visibility is not None else None}


def _gap_bench(*, effects: str | None, seeds: int, first_seed: int, base: str, family: str | None,
               plan_preset: str | None, visibility: str | None, pairs: bool, pair: list[str] | None,
               pair_seeds: int | None, null: bool, second_round: bool, workers: int, scheduler: str | None,
               json_out: Path | None, out: Path | None, resume: list[Path] | None, quiet: bool) -> int:
    """The work of ``gap-bench``: run the bench, print its lines as campaigns finish, save the JSON."""
    from ftbsysid.gap.bench import BenchResult, prepare_out, read_bench, run_bench
    from ftbsysid.parallel import Executor

    check_counts(("--first-seed", first_seed, 0), ("--pair-seeds", pair_seeds if pair_seeds is not None else 1, 1))
    _guard([json_out], files=list(resume or []))
    earlier: list[BenchResult] = [read_bench(p) for p in resume or []]
    parsed = bench_options(effects, seeds, pairs, pair, visibility)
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

        res = run_bench(parsed["effects"], seeds, base=base, pairs=parsed["pairs"], null=null, out=out,
                        executor=ex, pair_seeds=pair_seeds, chunk=2 * max(1, workers), progress=progress,
                        second_round=second_round, resume=earlier, first_seed=first_seed, family=family,
                        plan_preset=plan_preset, visibility=parsed["visibility"])
    if not quiet:
        typer.echo(res.report())
    if json_out is not None:
        _write_json(json_out, res.to_dict())
    return EXIT_OK if res.summary()["passed"] else EXIT_FAILED
