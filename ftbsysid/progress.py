"""One progress display for the command line and the parallel map.

A :class:`Progress` draws a rich bar on stderr (stdout carries the results and may be piped)
while it is shown, and nothing otherwise; by default it is shown only when stderr is a
terminal, so that logs and test captures stay clean.

>>> with Progress("fitting", show=False) as bar:
...     bar(0, 0, "static")          # a spinner with a note (no known total)
...     bar.advance()                # one more step done
"""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["Progress"]


class Progress:
    """A rich progress bar on stderr, or nothing.

    Parameters
    ----------
    label : str
        Description shown on the bar.
    total : int, optional
        Number of steps when known (the bar then shows a fraction); None: a spinner.
    show : bool, optional
        Draw the bar; default: when stderr is a terminal.

    Notes
    -----
    Use as a context manager; the value of the ``with`` is the object itself, which is
    callable as ``bar(i, n, what)`` (the ``progress=`` callbacks of the toolkit) and has
    :meth:`advance` for one finished step. A bar with ``total == 0`` is never drawn (there is
    nothing to count).
    """

    def __init__(self, label: str, *, total: int | None = None, show: bool | None = None) -> None:
        self.label = label
        self.total = total
        shown = sys.stderr.isatty() if show is None else bool(show)
        self.enabled = shown and total != 0
        self._bar: Any = None
        self._task: Any = None

    def __enter__(self) -> "Progress":
        if self.enabled:
            from rich.console import Console
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(console=Console(stderr=True), transient=True)
            self._bar.__enter__()
            self._task = self._bar.add_task(self.label, total=self.total)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)
            self._bar = None

    def __call__(self, i: int, n: int, what: str) -> None:
        """Show step ``i`` of ``n`` and what is being done."""
        if self._bar is not None:
            self._bar.update(self._task, completed=i, total=n, description=f"{self.label}: {what}")

    def advance(self, steps: int = 1) -> None:
        """Count ``steps`` more steps as done."""
        if self._bar is not None:
            self._bar.advance(self._task, steps)
