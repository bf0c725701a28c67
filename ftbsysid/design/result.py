"""The result of an experiment design and its ``ftbsysid.design/1`` document."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ftbsysid.design.candidates import FreeRelease, Hold, StepRun
from ftbsysid.design.plan import Choice

#: Schema name of the plan document.
SCHEMA = "ftbsysid.design/1"


@dataclass(frozen=True)
class DesignResult:
    """A plan of runs to add and what it predicts.

    Attributes
    ----------
    choices : tuple of Choice
        The chosen runs in the order chosen, each with its cost and why.
    now, after : dict
        Predicted sigma per parameter before and after the plan [SI].
    table_now, table_after : dict
        The static table's share of each sigma [SI].
    reported : dict
        The free fit's own stderr [SI] (what ``now`` reproduces).
    values : dict
        The estimate [SI].
    budget_min : float
        The budget [min].
    targets : dict
        Relative sigma targets (empty: D-optimal).
    discriminate : tuple of str
        The two effects to tell apart (empty: none).
    separation : dict
        For ``discriminate``: expected chi-square difference now added by the plan.
    paths : tuple
        (phi, gamma, C_mu) of the campaign's free paths [rad] (report).
    planned_paths : tuple
        Same for the chosen free releases, simulated at the estimate.
    holds : ndarray
        (n, 3) the campaign's holds, phi [rad], gamma [rad], C_mu.
    table_sigma : dict
        Map of the table's sigma for the report: ``phi``, ``gamma`` axes [deg] and
        ``now``, ``after`` (n_phi, n_gamma) of M_gamma at no blowing [N m].
    predicted_now : dict
        The design's own prediction of the sigma now, before scaling to the fit's
        reported one (``now`` and ``after`` are scaled by reported / predicted, so that
        the plan's gain is applied to what the fit reports) [SI].
    """

    choices: tuple[Choice, ...]
    now: Mapping[str, float]
    after: Mapping[str, float]
    table_now: Mapping[str, float]
    table_after: Mapping[str, float]
    reported: Mapping[str, float]
    values: Mapping[str, float]
    budget_min: float
    targets: Mapping[str, float] = field(default_factory=dict)
    discriminate: tuple[str, ...] = ()
    separation: Mapping[str, float] = field(default_factory=dict)
    paths: tuple[Any, ...] = ()
    planned_paths: tuple[Any, ...] = ()
    holds: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    table_sigma: Mapping[str, Any] = field(default_factory=dict)
    predicted_now: Mapping[str, float] = field(default_factory=dict)

    @property
    def cost_min(self) -> float:
        """Tunnel time of the plan [min]."""
        return float(sum(c.cost_min for c in self.choices))

    def _of(self, cls: type) -> list[dict[str, float]]:
        return [c.candidate.to_dict() for c in self.choices if isinstance(c.candidate, cls)]

    def to_dict(self) -> dict[str, Any]:
        """The ``ftbsysid.design/1`` document (docs/fit-schema.md)."""
        return {
            "schema": SCHEMA,
            "holds": self._of(Hold),
            "free_releases": self._of(FreeRelease),
            "step_runs": self._of(StepRun),
            "predicted_stderr": {n: {"now": float(self.now[n]), "after": float(self.after[n])} for n in self.now},
            "cost_min": round(self.cost_min, 4),
            "why": [c.why for c in self.choices],
        }

    def to_json(self) -> str:
        """The document as JSON text."""
        return json.dumps(self.to_dict(), indent=2, allow_nan=False)

    def report(self) -> str:
        """Text report: sigma now and after per parameter, then the chosen runs."""
        lines = [f"experiment design: {len(self.choices)} runs, {self.cost_min:.1f} of {self.budget_min:g} min"
                 + (f"; telling {self.discriminate[0]} from {self.discriminate[1]}" if self.discriminate else "")]
        lines.append(f"{'parameter':<10} {'value':>11} {'sigma now':>11} {'after':>11} {'ratio':>6} "
                     f"{'table now':>10} {'after':>10}" + (f" {'target':>7}" if self.targets else ""))
        for n in self.now:
            v = self.values.get(n, float("nan"))
            a, b = self.now[n], self.after[n]
            tn, ta = self.table_now.get(n), self.table_after.get(n)
            t = f" {self.targets[n]:>7.3g}" if n in self.targets else (" " * 8 if self.targets else "")
            lines.append(f"{n:<10} {v:>11.4g} {a:>11.3g} {b:>11.3g} {b / a if a else float('nan'):>6.2f} "
                         f"{_g(tn):>10} {_g(ta):>10}" + t + (f"   (relative {b / abs(v):.3g})" if v else ""))
        if self.separation:
            lines.append(f"expected chi-square between {self.discriminate[0]} and {self.discriminate[1]}: "
                         f"{self.separation.get('now', 0.0):.3g} in the campaign's free runs, "
                         f"+{self.separation.get('added', 0.0):.3g} from the plan")
        lines.append("runs:")
        lines += [f"  {c.cost_min:5.2f} min  {c.why}" for c in self.choices] or ["  (none)"]
        return "\n".join(lines)


def _g(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"
