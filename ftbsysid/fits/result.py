"""Typed, frozen fit results with one documented JSON schema.

Every fit (static database, step fit, free fit, augmented fits of the gap diagnosis)
returns a :class:`FitResult`. Its :meth:`FitResult.to_dict` is the ``--json`` document:

.. code-block:: text

    {
      "schema": "ftbsysid.fit/1",
      "kind": "step" | "free" | "static" | ...,
      "parameters": {name: {"value", "stderr", "unit", ["stderr_bootstrap"], ["stderr_white"], ["stderr_table"],
                            ["fixed"], ["note"]}},
      "correlation": {"names": [...], "matrix": [[...]]},
      "fit": {"cost", "rms": {channel: value}, "iterations", "converged", "status",
              "warnings": [...], "n_data", "n_runs"},
      "divergence": {...} or null,
      "extra": {...},                      # fit-specific tables (per-run fits, static tables)
      "provenance": {"package", "version", "command", "inputs": [{"path", "sha256"}], "seed",
                     "created_utc"}
    }

Parameter names are model.md's (``tau_l``, ``C_pd``, ``D_gdd``, ...). Values are SI;
``unit`` says which. Other tools read these keys: keep them stable.

The text report (:meth:`FitResult.report`) and the notebook view
(:meth:`FitResult._repr_html_`) come from one table builder, :func:`parameter_rows`.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import html
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ftbsysid.util import jsonable, json_float as _f
from ftbsysid.model.params import PAPER_TABLE1, PAPER_TABLE2, UNITS

SCHEMA = "ftbsysid.fit/1"


@dataclass(frozen=True)
class Estimate:
    """One estimated (or fixed) parameter.

    Attributes
    ----------
    value : float
        Estimate, SI [unit].
    stderr : float or None
        One-sigma uncertainty (the primary one: Cramer-Rao with coloured-residual
        correction for output-error fits) [unit].
    unit : str
    stderr_bootstrap : float or None
        Bootstrap over runs, a second opinion [unit].
    stderr_white : float or None
        The uncorrected Cramer-Rao bound (white residuals assumed) [unit].
    stderr_table : float or None
        The static table's share of ``stderr``: the square root of the variance the
        table's uncertainty adds (refined and propagated modes) [unit].
    fixed : bool
        Held at its value, not estimated.
    note : str
        E.g. why a value is poorly determined.
    """

    value: float
    stderr: float | None = None
    unit: str = ""
    stderr_bootstrap: float | None = None
    stderr_white: float | None = None
    fixed: bool = False
    note: str = ""
    stderr_table: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"value": _f(self.value), "stderr": _f(self.stderr), "unit": self.unit}
        if self.stderr_bootstrap is not None:
            d["stderr_bootstrap"] = _f(self.stderr_bootstrap)
        if self.stderr_white is not None:
            d["stderr_white"] = _f(self.stderr_white)
        if self.stderr_table is not None:
            d["stderr_table"] = _f(self.stderr_table)
        if self.fixed:
            d["fixed"] = True
        if self.note:
            d["note"] = self.note
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Estimate":
        def g(k: str) -> float | None:
            v = d.get(k)
            return None if v is None else float(v)

        return cls(
            value=float(d["value"]), stderr=g("stderr"), unit=str(d.get("unit", "")),
            stderr_bootstrap=g("stderr_bootstrap"), stderr_white=g("stderr_white"),
            fixed=bool(d.get("fixed", False)), note=str(d.get("note", "")), stderr_table=g("stderr_table"),
        )

    @property
    def relative(self) -> float | None:
        """stderr / |value| (None when either is missing or the value is 0)."""
        if self.stderr is None or self.value == 0:
            return None
        return abs(self.stderr / self.value)


@dataclass(frozen=True)
class FitInfo:
    """How the fit went.

    Attributes
    ----------
    cost : float or None
        The optimiser's final cost, half the sum of squares of its residual [-].
    rms : mapping
        Channel -> rms of the unweighted residual [SI].
    iterations : int or None
        Iterations (Jacobian evaluations) of the optimiser.
    converged : bool
    status : str
        ``"ok"`` or why not.
    warnings : tuple of str
    n_data : int or None
        Number of fitted data (samples times channels).
    n_runs : int or None
    chisqr : float or None
        Sum of squares of the weighted residual the optimiser minimised [-].
    nvarys : int or None
        Number of varied parameters (every unknown the optimiser moved).
    """

    cost: float | None = None
    rms: Mapping[str, float] = field(default_factory=dict)
    iterations: int | None = None
    converged: bool = True
    status: str = "ok"
    warnings: tuple[str, ...] = ()
    n_data: int | None = None
    n_runs: int | None = None
    chisqr: float | None = None
    nvarys: int | None = None

    # lmfit's statistics, from the weighted residual's sum of squares: the residual is
    # scaled by the noise floor, so chisqr / nfree near 1 means "fits to the noise".
    @property
    def nfree(self) -> int | None:
        """Degrees of freedom left: ``n_data - nvarys``."""
        if self.n_data is None or self.nvarys is None:
            return None
        return int(self.n_data) - int(self.nvarys)

    @property
    def redchi(self) -> float | None:
        """Reduced chi-square ``chisqr / nfree``."""
        if self.chisqr is None or not self.nfree or self.nfree <= 0:
            return None
        return float(self.chisqr) / self.nfree

    def _loglik_term(self) -> float | None:
        """``n ln(chisqr / n)``, the data part of aic and bic (None without data)."""
        n = self.n_data
        if self.chisqr is None or not n or self.chisqr <= 0:
            return None
        return n * math.log(float(self.chisqr) / n)

    @property
    def aic(self) -> float | None:
        """Akaike information criterion, lmfit's form ``n ln(chisqr/n) + 2 nvarys``."""
        t = self._loglik_term()
        return None if t is None or self.nvarys is None else t + 2.0 * self.nvarys

    @property
    def bic(self) -> float | None:
        """Bayesian information criterion, lmfit's form ``n ln(chisqr/n) + ln(n) nvarys``."""
        t = self._loglik_term()
        return None if t is None or self.nvarys is None else t + math.log(self.n_data) * self.nvarys

    def to_dict(self) -> dict[str, Any]:
        return {
            "cost": _f(self.cost), "rms": {k: _f(v) for k, v in self.rms.items()},
            "iterations": self.iterations, "converged": bool(self.converged), "status": self.status,
            "warnings": list(self.warnings), "n_data": self.n_data, "n_runs": self.n_runs,
            "chisqr": _f(self.chisqr), "nvarys": self.nvarys, "nfree": self.nfree,
            "redchi": _f(self.redchi), "aic": _f(self.aic), "bic": _f(self.bic),
        }


@dataclass(frozen=True)
class Provenance:
    """Where a result came from."""

    command: str = ""
    inputs: tuple[tuple[str, str], ...] = ()
    seed: int | None = None
    version: str = ""
    created_utc: str = ""

    @classmethod
    def collect(cls, paths: Iterable[str | Path] = (), seed: int | None = None,
                command: str | None = None) -> "Provenance":
        """Hash the input files and note the version, the command line and the time."""
        from ftbsysid import __version__

        ins = []
        for p in paths:
            p = Path(p)
            h = hashlib.sha256()
            with open(p, "rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
            ins.append((str(p), h.hexdigest()))
        return cls(
            command=command if command is not None else " ".join(sys.argv),
            inputs=tuple(ins), seed=seed, version=__version__,
            created_utc=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "package": "ftbsysid", "version": self.version, "command": self.command,
            "inputs": [{"path": p, "sha256": h} for p, h in self.inputs], "seed": self.seed,
            "created_utc": self.created_utc,
        }


class ResultView:
    """The one surface every estimator's result shows (lmfit's names).

    A result class holds its :class:`FitResult` document as ``result`` and inherits the
    rest: ``parameters``, ``stderr`` (name -> sigma), ``correlation`` (names, matrix),
    ``warnings``, ``chisqr``, ``redchi``, ``aic``, ``bic``, ``nfree``, ``nvarys``,
    ``value(name)``, ``to_dict()``, ``to_json()``, ``report()`` and ``_repr_html_()``.
    Subclasses override ``report``/``_repr_html_`` only to add their own tables, built
    from one row builder each.
    """

    @property
    def document(self) -> "FitResult":
        """The :class:`FitResult` behind this result."""
        return self.result  # type: ignore[attr-defined,no-any-return]

    @property
    def parameters(self) -> Mapping[str, Estimate]:
        """Name -> :class:`Estimate`, in display order."""
        return self.document.parameters

    @property
    def stderr(self) -> dict[str, float | None]:
        """One-sigma uncertainty per parameter [unit]; None where none was computed."""
        return {k: e.stderr for k, e in self.document.parameters.items()}

    @property
    def correlation(self) -> tuple[tuple[str, ...], np.ndarray | None]:
        """(names, matrix) of the estimated parameters' correlation."""
        d = self.document
        return d.correlation_names, d.correlation

    @property
    def warnings(self) -> tuple[str, ...]:
        """What the fit warns about."""
        return self.document.fit.warnings

    @property
    def chisqr(self) -> float | None:
        """Sum of squares of the weighted residual [-]."""
        return self.document.fit.chisqr

    @property
    def redchi(self) -> float | None:
        """Reduced chi-square, ``chisqr / nfree`` [-]."""
        return self.document.fit.redchi

    @property
    def aic(self) -> float | None:
        """Akaike information criterion (lmfit's form) [-]."""
        return self.document.fit.aic

    @property
    def bic(self) -> float | None:
        """Bayesian information criterion (lmfit's form) [-]."""
        return self.document.fit.bic

    @property
    def nfree(self) -> int | None:
        """Degrees of freedom left, ``n_data - nvarys``."""
        return self.document.fit.nfree

    @property
    def nvarys(self) -> int | None:
        """Number of varied parameters."""
        return self.document.fit.nvarys

    def value(self, name: str) -> float:
        """The estimate of one parameter [unit]."""
        return self.document.parameters[name].value

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (:meth:`FitResult.to_dict`)."""
        return self.document.to_dict()

    def to_json(self) -> str:
        """The JSON document as text."""
        return json.dumps(self.to_dict(), indent=2, ensure_ascii=False, allow_nan=False)

    def report(self) -> str:
        """Plain-text report."""
        return self.document.report()

    def _repr_html_(self) -> str:
        """Notebook view."""
        return self.document._repr_html_()


@dataclass(frozen=True)
class FitResult:
    """Result of any fit: parameters with sigma, correlation, fit status, provenance.

    Attributes
    ----------
    kind : str
        ``"step"``, ``"free"``, ``"static"``, ...
    parameters : mapping
        Name (model.md) -> :class:`Estimate`, in display order.
    correlation_names : tuple of str
        The estimated parameters the correlation matrix refers to.
    correlation : ndarray or None
        Correlation matrix of those parameters.
    fit : FitInfo
    divergence : mapping or None
        The divergence check (free fit), JSON-safe.
    extra : mapping
        Fit-specific, JSON-safe content (per-run fits, static tables, ...).
    provenance : Provenance
    """

    kind: str
    parameters: Mapping[str, Estimate]
    correlation_names: tuple[str, ...] = ()
    correlation: np.ndarray | None = None
    fit: FitInfo = field(default_factory=FitInfo)
    divergence: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)
    provenance: Provenance = field(default_factory=Provenance)

    # -- output ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        corr = None
        if self.correlation is not None:
            corr = {"names": list(self.correlation_names), "matrix": jsonable(np.asarray(self.correlation))}
        return {
            "schema": SCHEMA,
            "kind": self.kind,
            "parameters": {k: v.to_dict() for k, v in self.parameters.items()},
            "correlation": corr,
            "fit": self.fit.to_dict(),
            "divergence": jsonable(self.divergence) if self.divergence is not None else None,
            "extra": jsonable(self.extra),
            "provenance": self.provenance.to_dict(),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, ensure_ascii=False, allow_nan=False)

    def value(self, name: str) -> float:
        return self.parameters[name].value

    def report(self) -> str:
        """Plain-text report: status, warnings, the parameter table."""
        rows = parameter_rows(self)
        head = ["parameter", "value", "+-sigma", "(%)", "bootstrap", "unit", "paper"]
        table = [head] + [[r["name"], r["value"], r["stderr"], r["rel"], r["bootstrap"], r["unit"], r["paper"]]
                          for r in rows]
        widths = [max(len(str(row[i])) for row in table) for i in range(len(head))]
        lines = [f"{self.kind} fit: {self.fit.status} (converged: {'yes' if self.fit.converged else 'NO'})"]
        if self.fit.cost is not None:
            lines.append(f"  cost {self.fit.cost:.6g}, {self.fit.n_data or 0} data, {self.fit.n_runs or 0} run(s)")
        if self.fit.rms:
            lines.append("  residual rms: " + ", ".join(f"{k} {v:.4g}" for k, v in self.fit.rms.items()))
        for row in table:
            lines.append("  " + "  ".join(str(c).rjust(w) if i else str(c).ljust(w) for i, (c, w) in enumerate(zip(row, widths))))
        for w in self.fit.warnings:
            lines.append(f"  warning: {w}")
        if self.divergence:
            d = self.divergence
            lines.append(f"  divergence predicted: {d.get('predicted')}  ({d.get('summary', '')})")
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        rows = parameter_rows(self)
        cells = "".join(
            "<tr>" + "".join(f"<td>{html.escape(str(r[k]))}</td>" for k in ("name", "value", "stderr", "rel", "bootstrap", "unit", "paper")) + "</tr>"
            for r in rows
        )
        warn = "".join(f"<li>{html.escape(w)}</li>" for w in self.fit.warnings)
        return (
            f"<div><b>{html.escape(self.kind)} fit</b>: {html.escape(self.fit.status)}"
            f"<table><tr><th>parameter</th><th>value</th><th>&plusmn;&sigma;</th><th>%</th>"
            f"<th>bootstrap</th><th>unit</th><th>paper</th></tr>{cells}</table>"
            + (f"<ul>{warn}</ul>" if warn else "") + "</div>"
        )

    # -- input ----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FitResult":
        """Read a fit document (``--json`` output, or a hand-written parameter file in the
        same schema: only ``parameters`` is required)."""
        params = {k: Estimate.from_dict(v if isinstance(v, Mapping) else {"value": v})
                  for k, v in d.get("parameters", {}).items()}
        corr = d.get("correlation") or None
        fit = d.get("fit") or {}
        return cls(
            kind=str(d.get("kind", "given")),
            parameters=params,
            correlation_names=tuple(corr["names"]) if corr else (),
            correlation=np.asarray(corr["matrix"], float) if corr else None,
            fit=FitInfo(
                cost=fit.get("cost"), rms=fit.get("rms") or {}, iterations=fit.get("iterations"),
                converged=bool(fit.get("converged", True)), status=str(fit.get("status", "ok")),
                warnings=tuple(fit.get("warnings") or ()), n_data=fit.get("n_data"), n_runs=fit.get("n_runs"),
                chisqr=fit.get("chisqr"), nvarys=fit.get("nvarys"),
            ),
            divergence=d.get("divergence"),
            extra=d.get("extra") or {},
        )


def paper_value(name: str) -> float | None:
    """The paper's Table 1 or 2 value of a parameter, for reference columns only."""
    for src in (PAPER_TABLE1, PAPER_TABLE2):
        if hasattr(src, name):
            return float(getattr(src, name))
    return None


def _fmt(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:.4g}"


def parameter_rows(result: FitResult) -> list[dict[str, str]]:
    """The parameter table as strings: the one builder of text and HTML views."""
    rows = []
    for name, e in result.parameters.items():
        rel = e.relative
        rows.append({
            "name": name,
            "value": _fmt(e.value),
            "stderr": "fixed" if e.fixed else _fmt(e.stderr),
            "rel": "-" if rel is None or e.fixed else f"{100 * rel:.1f}",
            "bootstrap": _fmt(e.stderr_bootstrap),
            "unit": e.unit or UNITS.get(name, ""),
            "paper": _fmt(paper_value(name)),
        })
    return rows


def correlation_warnings(names: Sequence[str], corr: np.ndarray, threshold: float = 0.9) -> list[str]:
    """Name the pairs of parameters the data cannot separate (|r| above ``threshold``)."""
    out = []
    n = len(names)
    for i in range(n):
        for j in range(i + 1, n):
            r = float(corr[i, j])
            if abs(r) >= threshold:
                out.append(f"{names[i]} and {names[j]} are strongly correlated (r = {r:+.3f}): "
                           "the data cannot separate them well")
    return out


def write_json(path: str | Path, result: FitResult | Mapping[str, Any]) -> Path:
    """Write a result document atomically."""
    from ftbsysid.util import atomic_write_text

    doc = result.to_dict() if isinstance(result, FitResult) else jsonable(result)
    return atomic_write_text(path, json.dumps(doc, indent=2, ensure_ascii=False, allow_nan=False) + "\n")
