"""The one surface of the control results: ``to_dict``, ``to_json``, ``report``, ``_repr_html_``.

Control results have no fitted parameters with a sigma, so they do not inherit
:class:`ftbsysid.fits.result.ResultView`; they share its method names instead, and build
the text report and the notebook table from the same rows, so that the two never disagree.
"""

from __future__ import annotations

import html
import json
import math
from typing import Any

from ftbsysid.util import jsonable


def fmt(x: Any, nd: int = 4) -> str:
    """A number in ``nd`` significant digits; ``inf`` as such, ``-`` for None or NaN."""
    if x is None:
        return "-"
    if isinstance(x, complex):
        return f"{x.real:+.{nd}g} {'+' if x.imag >= 0 else '-'} {abs(x.imag):.{nd}g}j"
    x = float(x)
    return "-" if math.isnan(x) else f"{x:.{nd}g}"


class ControlResult:
    """Mixin: ``to_json``, ``report`` and ``_repr_html_`` from ``to_dict`` and ``rows``.

    A subclass defines ``title`` (a short heading), ``to_dict()`` (JSON-safe content) and
    ``rows()`` (the summary table as (quantity, value text) pairs).
    """

    @property
    def title(self) -> str:
        """The heading of the report (which result, of which gain)."""
        return "control result"

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe content of the result."""
        raise NotImplementedError  # pragma: no cover - every subclass defines it

    def rows(self) -> list[tuple[str, str]]:
        """The summary table: (quantity with its unit, value as text)."""
        raise NotImplementedError  # pragma: no cover - every subclass defines it

    def to_json(self) -> str:
        """``to_dict()`` as JSON text (non-finite numbers as null)."""
        return json.dumps(jsonable(self.to_dict()), indent=2, ensure_ascii=False, allow_nan=False)

    def report(self) -> str:
        """Plain-text report: the title and the summary table."""
        rows = self.rows()
        w = max((len(k) for k, _ in rows), default=0)
        return "\n".join([self.title] + [f"  {k.ljust(w)}  {v}" for k, v in rows])

    def _repr_html_(self) -> str:
        cells = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in self.rows())
        return f"<div><b>{html.escape(self.title)}</b><table>{cells}</table></div>"
