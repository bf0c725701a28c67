"""What every command shares: errors mapped to exit codes, output guards, progress, campaign loading.

Exit codes: 0 ok; 1 a fit or computation failed; 2 bad input or usage; 130 interrupted.
Heavy modules are imported inside the functions so that ``ftbsysid --help`` starts fast.
"""

from __future__ import annotations

import glob
import json
import os
import re
import warnings
from pathlib import Path
from typing import Any, Callable, Iterable, List, Optional, TypeVar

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
    from ftbsysid.util import BadInputFile, BadOutput
    from ftbsysid.gap.bench import BenchError
    from ftbsysid.ingest import BadRunFile
    from ftbsysid.cli.inputs import BadOption

    return (BadRunFile, BadSpec, CampaignExists, FileNotFoundError, NotADirectoryError, PermissionError,
            StepFitError, StaticFitError, FreeFitError, json.JSONDecodeError, BadOutput, BadGapInput,
            BenchError, BadInputFile, BadOption)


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


#: A numpy scalar's repr (``np.float64(0.5)``, ``np.uint8(255)``): a message shows the number.
_NP_REPR = re.compile(r"\bnp\.(?:float|int|uint|bool|complex|str|bytes)_?\d*\(([^()]*)\)")
_NP_BOOL = re.compile(r"\bnp\.(True|False)_")


def _one_line(s: str) -> str:
    """Text on one line, made terminal-safe, numbers without their numpy type."""
    return _one_line_block(_NP_BOOL.sub(r"\1", _NP_REPR.sub(r"\1", " ".join(s.split()))))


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


def _guard(outputs: List[Optional[Path]], dirs: Iterable[Optional[Path]] = (), files: Iterable[Any] = ()) -> None:
    """Refuse, before any work, an output that cannot or must not be written: one of the
    inputs (the run files of the campaign folders ``dirs``, the ``files``), an HDF5 run log
    or another file this toolkit did not write, a folder, a path under a file, a folder
    that cannot be written (:func:`ftbsysid.util.check_outputs`)."""
    from ftbsysid.util import check_outputs

    ins = [Path(p) for p in files if p is not None]
    for d in dirs:
        if d is not None and Path(d).is_dir():
            ins += [Path(f) for pat in ("*.h5", "*.hdf5") for f in glob.glob(os.path.join(d, pat))]
    check_outputs(outputs, ins)


def _step_runs(paths: List[Path]):
    """Step runs from files and/or campaign folders; a run given twice (same content or
    same run_id) is skipped after the first, with a ``skipped:`` line."""
    from ftbsysid.ingest import Duplicates, load

    runs, dup = [], Duplicates()
    for p in paths or [Path.cwd()]:
        found = list(_campaign(p).step) if p.is_dir() else [load(p)]
        for r in found:
            why = dup.same_content(r.meta.path) or dup.same_run_id(r.meta.path, r.meta.run_id)
            if why is None:
                runs.append(r)
            else:
                typer.echo(f"skipped: {_one_line(why)}", err=True)
    return runs


def _block(text: str, runs: Iterable[Any] = ()) -> str:
    """A text report made terminal-safe: the file text it quotes (run ids, notes, file
    names) with every unprintable character escaped, newlines and tabs included, so that
    it cannot split a table row; the rest keeps its lines."""
    from ftbsysid.util import safe_field

    for r in runs:
        m = r.meta
        for s in {m.run_id, m.operator_notes, os.path.basename(m.path), m.path}:
            if s and not s.isprintable():
                text = text.replace(s, safe_field(s))
    return _one_line_block(text)


def _finish(result: Any, json_out: Optional[Path], quiet: bool, report_out: Optional[Path] = None,
            render: Optional[Callable[[Any], str]] = None, runs: Iterable[Any] = ()) -> int:
    """Print the result (the file text of ``runs`` escaped), write its JSON and
    (``render(result)``) its HTML report."""
    from ftbsysid.fits.result import write_json

    if not quiet:
        typer.echo(_block(result.report(), runs))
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
