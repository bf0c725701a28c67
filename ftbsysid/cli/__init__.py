"""Command line: parse, call the Python API, print. Errors become exit codes only here.

Exit codes: 0 ok; 1 a fit or computation failed; 2 bad input or usage; 130 interrupted.
Heavy modules are imported inside the commands so that ``ftbsysid --help`` starts fast.
One module per group of commands (:mod:`.fits`, :mod:`.datasets`, :mod:`.gap`,
:mod:`.control`); what they share is in :mod:`.common`.
"""

from __future__ import annotations

from typing import List, Optional

import typer

from ftbsysid.cli.common import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, BadGapInput

app = typer.Typer(
    name="ftbsysid",
    help="System identification for forebody-tangential-blowing roll-yaw wind-tunnel rigs.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
datasets_app = typer.Typer(help="Synthetic campaigns written in the rig's ftb-daq format.", no_args_is_help=True)
app.add_typer(datasets_app, name="datasets")


# the command modules register their commands on ``app`` (in this order: the order of --help)
from ftbsysid.cli import fits, datasets, gap, control, design  # noqa: E402,F401,I001

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_INTERRUPTED", "EXIT_OK", "BadGapInput", "app", "datasets_app",
           "main"]


def main(argv: Optional[List[str]] = None) -> None:
    """Console-script entry point: the command with BLAS on one thread (see
    :data:`ftbsysid.util.BLAS_THREADS_VARIABLE`), in its workers too."""
    from ftbsysid.util import blas_limited, limit_worker_blas

    limit_worker_blas()
    with blas_limited():
        app(args=argv, prog_name="ftbsysid")

