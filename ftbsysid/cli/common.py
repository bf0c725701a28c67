"""What every command shares: errors mapped to exit codes, output guards, progress, campaign loading.

Exit codes: 0 ok; 1 a fit or computation failed; 2 bad input or usage; 130 interrupted.
Heavy modules are imported inside the functions so that ``ftbsysid --help`` starts fast.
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


def _staged(quiet: bool, label: str, fn: Callable[[], T]) -> T:
    """``fn()`` under a progress display (a spinner: the fits do not report steps)."""
    with _progress(quiet, label) as tick:
        tick(0, 0, "running")
        return fn()


def _progress(quiet: bool, label: str) -> Any:
    """The progress display of a command: none with --quiet or when stderr is not a terminal."""
    from ftbsysid.progress import Progress

    return Progress(label, show=False if quiet else None)



class BadGapInput(ValueError):
    """A bad option or input of the gap command (exit 2)."""
