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
    from ftbsysid.ingest import BadRunFile

    return (BadRunFile, BadSpec, CampaignExists, FileNotFoundError, NotADirectoryError, PermissionError)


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


@app.command()
def demo(
    outdir: Path = typer.Option(Path("ftbsysid-demo"), "--outdir", help="Folder for the demo campaign."),
    seed: int = typer.Option(1, "--seed"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Make the built-in synthetic campaign and inspect it."""

    def go() -> None:
        from ftbsysid.datasets import make_campaign
        from ftbsysid.ingest import format_inspect_doc, inspect_path

        campaign = outdir / "campaign"
        if not (campaign / "truth.json").exists():
            with _progress(quiet, "simulating the demo campaign") as tick:
                make_campaign(campaign, seed=seed, progress=tick)
        doc = inspect_path(campaign)
        text = format_inspect_doc(doc)
        from ftbsysid._util import atomic_write_text

        atomic_write_text(outdir / "inspect.txt", text + "\n")
        typer.echo(text)
        typer.echo(f"\ncampaign: {campaign}\ninspection: {outdir / 'inspect.txt'}")

    _run(go)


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
