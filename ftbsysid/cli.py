"""Command line: parse, call the Python API, print. Errors become exit codes only here.

Exit codes: 0 ok; 1 a fit or computation failed; 2 bad input or usage; 130 interrupted.
Heavy modules are imported inside the commands so that ``ftbsysid --help`` starts fast.
"""

from __future__ import annotations

import json
import sys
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
    from ftbsysid.ingest import BadRunFile

    return (BadRunFile, BadSpec, CampaignExists, FileNotFoundError, NotADirectoryError, PermissionError,
            StepFitError, StaticFitError, FreeFitError, json.JSONDecodeError)


def _run(fn: Callable[[], T]) -> T:
    """Call ``fn``; turn domain errors into one line on stderr and an exit code."""
    import warnings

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


def _one_line(s: str) -> str:
    from ftbsysid._util import safe_text

    return safe_text(" ".join(s.split()))


def _write_json(path: Path, doc: Any) -> None:
    from ftbsysid._util import atomic_write_text

    atomic_write_text(path, json.dumps(doc, indent=2, ensure_ascii=False, allow_nan=False) + "\n")


# ---------------------------------------------------------------------------------------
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
            typer.echo(json.dumps(doc, indent=2, ensure_ascii=False))
        else:
            typer.echo(format_inspect_doc(doc))
        return EXIT_BAD_INPUT if doc.get("bad") and not doc.get("runs") else EXIT_OK

    code = _run(go)
    raise typer.Exit(code)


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


def _step_runs(paths: List[Path]):
    """Step runs from files and/or campaign folders."""
    from ftbsysid.ingest import load

    runs = []
    for p in paths or [Path.cwd()]:
        if p.is_dir():
            runs += list(_campaign(p).step)
        else:
            runs.append(load(p))
    return runs


def _finish(result: Any, json_out: Optional[Path], quiet: bool) -> int:
    from ftbsysid.fits.result import write_json

    if not quiet:
        typer.echo(_one_line_block(result.report()))
    if json_out is not None:
        write_json(json_out, result.to_dict())
        if not quiet:
            typer.echo(f"wrote {json_out}")
    fit = result.to_dict()["fit"]
    return EXIT_OK if fit.get("converged", True) else EXIT_FAILED


def _one_line_block(text: str) -> str:
    from ftbsysid._util import safe_text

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
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Blowing lags tau_l, tau_n (and gains, dead time) from step runs, jointly and per run."""

    def go() -> int:
        from ftbsysid.fits.step import StepFit

        runs = _step_runs(paths or [])
        if not runs:
            from ftbsysid.ingest import BadRunFile

            raise BadRunFile(str(paths[0] if paths else Path.cwd()), "@kind", "no step runs found")
        return _finish(StepFit(delay=delay).fit(runs), json_out, quiet)

    raise typer.Exit(_run(go))


@app.command("fit-free")
def fit_free(
    campaign: Optional[Path] = typer.Argument(None, help="Campaign folder (default: the current folder)."),
    static_db: Optional[Path] = typer.Option(None, "--static", help="Static database (HDF5) from 'ftbsysid static -o'."),
    blowing: Optional[Path] = typer.Option(None, "--blowing", help="Fit JSON with tau_l, tau_n (default: fit the campaign's step runs)."),
    refine_static: bool = typer.Option(True, "--refine-static/--no-refine-static",
                                       help="Refine the static table jointly (prior from the holds)."),
    bootstrap: int = typer.Option(0, "--bootstrap", help="Bootstrap resamples over runs (0: none)."),
    starts: int = typer.Option(2, "--starts", help="Starting points of the optimiser (>1 also checks for a second minimum)."),
    outputs: str = typer.Option("phi,gamma", "--outputs", help="Fitted outputs: phi,gamma[,gamma_dd,M_phi,M_gamma]."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the result as JSON."),
    seed: int = typer.Option(0, "--seed"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Output-error fit of C_pd ... D_gdd, tau_phi, tau_gamma to all free runs, with the divergence check."""

    def go() -> int:
        from ftbsysid.fits.free import FreeFit
        from ftbsysid.fits.static import build_static_database, load_static_database
        from ftbsysid.fits.step import StepFit

        camp = _campaign(campaign)
        db = load_static_database(static_db) if static_db else build_static_database(camp)
        if blowing is not None:
            lags: Any = json.loads(blowing.read_text(encoding="utf-8"))
        elif camp.step:
            lags = StepFit().fit(camp.step)
        else:
            lags = None
            typer.echo("warning: no step runs and no --blowing file: tau_l, tau_n at their defaults", err=True)
        est = FreeFit(outputs=[o.strip() for o in outputs.split(",") if o.strip()], refine_static=refine_static,
                      bootstrap=bootstrap, seed=seed, starts=starts)
        return _finish(est.fit(camp, db, blowing=lags), json_out, quiet)

    raise typer.Exit(_run(go))


@datasets_app.command("make")
def datasets_make(
    outdir: Path = typer.Argument(..., help="Folder to write the campaign into."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random draw."),
    params: Optional[Path] = typer.Option(None, "--params", help="JSON file overriding the truth and the plan."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a campaign already in OUTDIR."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress output."),
) -> None:
    """Write a synthetic campaign (wind_off, static, step and free runs) and its truth."""

    def go() -> None:
        from ftbsysid.datasets import CampaignSpec, make_campaign

        spec = CampaignSpec.from_file(params) if params else CampaignSpec()
        with _progress(quiet, "simulating runs") as tick:
            info = make_campaign(outdir, seed=seed, spec=spec, overwrite=overwrite, progress=tick)
        typer.echo(f"wrote {len(info.files)} runs to {info.folder} (truth: {info.truth_path.name})")

    _run(go)


def _pipeline(campaign_dir: Path, out_html: Path, json_out: Optional[Path], quiet: bool, title: str) -> int:
    """Identify a campaign and write the HTML report: the work of ``report`` and ``demo``."""
    from ftbsysid.fits.pipeline import identify
    from ftbsysid.fits.result import write_json
    from ftbsysid.reports.html import write_report

    camp = _campaign(campaign_dir)
    with _progress(quiet, "identifying") as tick:
        ident = identify(camp, progress=lambda what: tick(0, 0, what))
    if not quiet:
        for part in (ident.static, ident.step, ident.free):
            if part is not None:
                typer.echo(_one_line_block(part.report()) + "\n")
    if json_out is not None:
        write_json(json_out, ident.to_dict())
    write_report(out_html, ident, camp, title=title)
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


class _progress:
    """A rich progress bar on a terminal; silent with --quiet or when not a terminal."""

    def __init__(self, quiet: bool, label: str) -> None:
        self.enabled = not quiet and sys.stderr.isatty()
        self.label = label
        self._bar: Any = None
        self._task: Any = None

    def __enter__(self) -> Callable[[int, int, str], None]:
        if self.enabled:
            from rich.progress import Progress

            self._bar = Progress(transient=True)
            self._bar.__enter__()
            self._task = self._bar.add_task(self.label, total=None)

        def tick(i: int, n: int, what: str) -> None:
            if self._bar is not None:
                self._bar.update(self._task, completed=i, total=n, description=f"{self.label}: {what}")

        return tick

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)


def main(argv: Optional[List[str]] = None) -> None:
    """Console-script entry point."""
    app(args=argv, prog_name="ftbsysid")


if __name__ == "__main__":  # pragma: no cover
    main()
