"""The step fit's result: joint document, per-run documents, the text report."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from ftbsysid.fits.result import FitResult, ResultView
from ftbsysid.fits.step.common import CHANNEL_LAG, UNIT


def _fmt(x: Any, nd: int = 4) -> str:
    """``x`` to ``nd`` significant digits; ``-`` for None or non-finite."""
    if x is None:
        return "-"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f"{x:.{nd}g}" if math.isfinite(x) else "-"


def _pm(e: Mapping[str, Any] | None, scale: float = 1.0, nd: int = 4) -> str:
    """``value +- sigma`` of an estimate dict, scaled; ``*`` marks a value at a bound."""
    if not e:
        return "-"
    v = e.get("value")
    s = e.get("stderr")
    if v is None:
        return "-"
    vs = v * scale
    if s is not None and abs(vs) < 1e-6 * abs(s * scale):
        vs = 0.0
    if e.get("fixed"):
        return f"{_fmt(vs, nd)} (fixed)"
    mark = "*" if "bound" in str(e.get("note", "")) else ""
    return f"{_fmt(vs, nd)}{mark} +- {_fmt(None if s is None else s * scale, 2)}"


@dataclass(frozen=True)
class StepFitResult(ResultView):
    """Joint and per-run results of a step fit (the joint one is the document ``result``).

    Attributes
    ----------
    result : FitResult
        The joint fit (kind ``"step"``): ``tau_l``, ``tau_n`` (and ``T_d_l``, ``T_d_n``)
        [s]; per-run gains ``K_l_<run>``, ``K_n_<run>`` (of the whole step) [N m];
        ``extra.per_run``, ``extra.spread``, ``extra.diagnostics``.
    per_run : tuple of FitResult
        Every run fitted alone (``tau_l, tau_n, [T_d_l, T_d_n], K_l, K_n``).
    run_ids : tuple of str
    options : mapping
        The estimator's settings (what :func:`fitted_curves` re-prepares a run with).
    """

    result: FitResult
    per_run: tuple[FitResult, ...] = ()
    run_ids: tuple[str, ...] = ()
    options: Mapping[str, Any] = field(default_factory=dict)
    _values: Mapping[str, Mapping[str, float]] = field(default_factory=dict, repr=False)

    def report(self) -> str:
        """Text report: one table with the joint fit and every run, the spread, warnings."""
        r = self.result
        ex = r.extra
        rows_in = ex.get("per_run", [])
        chans = list(ex.get("settings", {}).get("channels", []))
        delay = bool(ex.get("settings", {}).get("delay"))
        lagname = {c: CHANNEL_LAG[c] for c in chans}
        head = ["run", "step [s]", "C_mu"]
        for c in chans:
            lg = lagname[c]
            head += [f"tau_{lg} [ms]"] + ([f"T_d_{lg} [ms]"] if delay else []) + [f"K_{lg} [{UNIT[c]}]", f"rms/noise {c}"]
        table = [head]
        jrow = ["joint", "", ""]
        diag = ex.get("diagnostics", {})
        for c in chans:
            lg = lagname[c]
            jrow.append(_pm(r.parameters[f"tau_{lg}"].to_dict(), 1e3, 4))
            if delay:
                jrow.append(_pm(r.parameters[f"T_d_{lg}"].to_dict(), 1e3, 3))
            jrow.append("per run")
            d = diag.get(c, {})
            jrow.append(_fmt(d.get("rms_ratio"), 3))
        table.append(jrow)
        for row in rows_in:
            cells = [row["run_id"], f"{row['t_step']:.4f} {row['step_source'][:3]}",
                     f"{row['cmu_before']:+.4g}->{row['cmu_after']:+.4g}"]
            for c in chans:
                lg = lagname[c]
                sub = row.get(c, {})
                cells.append(_pm(sub.get("tau"), 1e3, 4))
                if delay:
                    cells.append(_pm(sub.get("delay"), 1e3, 3))
                cells.append(_pm(sub.get("gain") or sub.get("gain_joint"), 1.0, 4))
                n = sub.get("noise")
                cells.append(_fmt(sub.get("rms") / n if n else None, 3))
            table.append(cells)
        widths = [max(len(str(x[i])) for x in table) for i in range(len(head))]
        lines = [f"step fit: {r.fit.status} (converged: {'yes' if r.fit.converged else 'NO'}), "
                 f"{r.fit.n_runs} run(s), {r.fit.n_data} data"]
        for k, row in enumerate(table):
            lines.append("  " + "  ".join(str(c).ljust(w) if i == 0 else str(c).rjust(w)
                                          for i, (c, w) in enumerate(zip(row, widths))))
            if k == 1:
                lines.append("  " + "-" * (sum(widths) + 2 * (len(widths) - 1)))
        sp = ex.get("spread", {})
        for name, e in sp.items():
            s = f"  spread {name}: per-run std {_fmt(e['std'] * 1e3, 3)} ms"
            if "chi2" in e:
                s += f", chi2 {e['chi2']:.2f} / {e['dof']} dof (p = {_fmt(e['p_value'], 2)})"
            lines.append(s)
        if any("*" in str(c) for row in table for c in row):
            lines.append("  * at a bound of the parameter")
        for w in r.fit.warnings:
            lines.append(f"  warning: {w}")
        return "\n".join(lines)

    def __str__(self) -> str:  # pragma: no cover - convenience
        return self.report()
