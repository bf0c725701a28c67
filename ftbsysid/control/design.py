"""From a fit to a controller in one call: the ``ftbsysid control`` document.

:func:`design_controller` linearises (model.md's A, B at the fit's Table 2 values), designs
the LQR gain, evaluates it and the paper's own gain (Eq. 22) on the linear model (continuous
and sampled with the estimator), predicts both closed loops on the nonlinear model from the
paper's release, re-evaluates them over the fit's uncertainty and, given measured
closed_loop runs, compares the prediction with them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ftbsysid.util import jsonable
from ftbsysid.model.linearise import LIN_STATE_NAMES

from .closed_loop import (
    ClosedLoopPrediction,
    ClosedLoopPredictor,
    ClosedLoopSettings,
    RunComparison,
    compare_runs,
    sampled_eigenvalues,
)
from .lqr import LQR, PAPER_K, LQRResult, LQRWeights, gain_result
from .plant import ControlPlant
from .result import ControlResult, fmt
from .robustness import Robustness, RobustnessResult

SCHEMA = "ftbsysid.control/1"


@dataclass(frozen=True, eq=False)
class GainEvaluation(ControlResult):
    """One gain on the linear and nonlinear model.

    Attributes
    ----------
    lqr : LQRResult
        Gain, continuous closed-loop eigenvalues, margins.
    sampled_eigenvalues : ndarray
        Continuous-equivalent eigenvalues of the sampled loop with the estimator [1/s].
    prediction : ClosedLoopPrediction
        Nonlinear closed loop from the release.
    robustness : RobustnessResult or None
    runs : tuple of RunComparison
    """

    lqr: LQRResult
    sampled_eigenvalues: np.ndarray
    prediction: ClosedLoopPrediction
    robustness: RobustnessResult | None = None
    runs: tuple[RunComparison, ...] = ()

    @property
    def sampled_stable(self) -> bool:
        """Every eigenvalue of the sampled loop with the estimator in the left half plane."""
        return bool(self.sampled_eigenvalues.real.max() < 0)

    @property
    def title(self) -> str:
        return f"{self.lqr.label} gain"

    def rows(self) -> list[tuple[str, str]]:
        pr = self.prediction
        return [*self.lqr.rows(),
                ("sampled with estimator", "stable" if self.sampled_stable else "UNSTABLE"),
                ("slowest sampled eigenvalue [1/s]", fmt(complex(self.sampled_eigenvalues[0]))),
                *((f"nonlinear: {k}", v) for k, v in pr.rows()),
                *(() if self.robustness is None else ((f"robustness: {k}", v) for k, v in self.robustness.rows()))]

    def to_dict(self) -> dict[str, Any]:
        """The gain's document (``LQRResult.to_dict``) with the sampled loop, prediction, robustness and runs."""
        d = self.lqr.to_dict()
        d["eigenvalues_sampled"] = [[float(e.real), float(e.imag)] for e in self.sampled_eigenvalues]
        d["sampled_stable"] = self.sampled_stable
        d["prediction"] = self.prediction.to_dict()
        d["robustness"] = None if self.robustness is None else self.robustness.to_dict()
        d["runs"] = [r.to_dict() for r in self.runs]
        return d


@dataclass(frozen=True, eq=False)
class ControlDesign(ControlResult):
    """Everything ``ftbsysid control`` reports.

    Attributes
    ----------
    plant : ControlPlant
    A, B : ndarray
        Linearised model (model.md), state LIN_STATE_NAMES, input dC_mu.
    eig_open : ndarray
        Eigenvalues of A [1/s].
    gains : dict
        ``{"lqr": GainEvaluation, "paper": GainEvaluation}``.
    settings : ClosedLoopSettings
    tables_note : str
        Which static tables the nonlinear prediction used.
    warnings : tuple of str
    """

    plant: ControlPlant
    A: np.ndarray
    B: np.ndarray
    eig_open: np.ndarray
    gains: dict[str, GainEvaluation]
    settings: ClosedLoopSettings
    release: tuple[float, float]
    tables_note: str
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        """The ``ftbsysid control --json`` document (schema ``ftbsysid.control/1``)."""
        return jsonable({
            "schema": SCHEMA,
            "state": list(LIN_STATE_NAMES),
            "input": "dC_mu",
            "A": self.A, "B": self.B, "K": self.gains["lqr"].lqr.K,
            "eigenvalues_open": [[float(e.real), float(e.imag)] for e in self.eig_open],
            "eigenvalues_closed": self.gains["lqr"].to_dict()["eigenvalues_closed"],
            "plant": self.plant.to_dict(),
            "settings": self.settings.to_dict(),
            "release_deg": [math.degrees(self.release[0]), math.degrees(self.release[1])],
            "tables": self.tables_note,
            "gains": {k: g.to_dict() for k, g in self.gains.items()},
            "warnings": list(self.warnings),
        })

    @property
    def title(self) -> str:
        return f"control design from {self.plant.source or 'parameters'}"

    def rows(self) -> list[tuple[str, str]]:
        unst = [e for e in self.eig_open if e.real > 0]
        return [("unstable open-loop eigenvalues [1/s]", ", ".join(fmt(complex(e), 3) for e in unst) or "none"),
                *((f"{k}: {q}", v) for k, g in self.gains.items() for q, v in g.rows()),
                *(("warning", w) for w in self.warnings)]

    def report(self) -> str:
        """Plain-text summary (the ``ftbsysid control`` command's output)."""
        ev = self.eig_open
        lines = [f"control design from {self.plant.source or 'parameters'}",
                 "  open loop: unstable eigenvalues "
                 + (", ".join(f"{e.real:+.3g}{e.imag:+.3g}j" for e in ev if e.real > 0) or "none")]
        for k, g in self.gains.items():
            lq, pr, m = g.lqr, g.prediction, g.lqr.margins
            slow = lq.eig_closed[0]
            lines.append(f"  {k} gain K = [" + ", ".join(f"{x:.5g}" for x in lq.K) + "]")
            lines.append(f"    closed loop: slowest {slow.real:+.3g} +- {abs(slow.imag):.3g}j 1/s, "
                         f"sampled with estimator: {'stable' if g.sampled_stable else 'UNSTABLE'} "
                         f"(slowest {g.sampled_eigenvalues[0].real:+.3g} 1/s)")
            lines.append(f"    margins: gain x{m.gain_low:.3g} .. x{m.gain_high:.3g}, phase "
                         f"{m.phase_margin_deg:.1f} deg at {m.crossover:.3g} rad/s, delay {1e3 * m.delay_margin:.1f} ms")
            st = pr.settling_time
            lines.append(f"    nonlinear from ({math.degrees(self.release[0]):.0f}, {math.degrees(self.release[1]):.0f}) deg: "
                         + (f"settles in {st:.2f} s" if pr.stable else
                            ("reaches a stop" if math.isfinite(pr.stop_time) else "does not settle"))
                         + f", C_mu mean {pr.mean_cmu:+.4f} (|C_mu| {pr.mean_abs_cmu:.4f}; right slot "
                           f"{pr.mean_slot[0]:.4f}, left {pr.mean_slot[1]:.4f}), peak {pr.peak_cmu:.4f}")
            osc = pr.residual_oscillation()
            lines.append(f"    after settling: rms phi {math.degrees(osc[0]):.2f} deg, gamma {math.degrees(osc[1]):.2f} deg, "
                         f"blowing switches side {osc[2]:.0f} times/s (relay limit cycle)")
            if g.robustness is not None and g.robustness.n_valid:
                r = g.robustness
                lines.append(f"    robustness: {100 * r.fraction_stable:.1f} % of {r.n_valid} draws stable "
                             f"(95 % {100 * r.ci95[0]:.1f}..{100 * r.ci95[1]:.1f} %)"
                             + (f", nonlinear {100 * r.fraction_stable_nonlinear:.0f} % of {r.n_nonlinear}"
                                if r.n_nonlinear else ""))
            for c in g.runs:
                lines.append(f"    run {c.run_id}: rms phi {c.rms_phi_deg:.2f} deg, gamma {c.rms_gamma_deg:.2f} deg; "
                             f"peak C_mu measured {c.peak_cmu[0]:.4f} predicted {c.peak_cmu[1]:.4f}")
        for w in self.warnings:
            lines.append(f"  warning: {w}")
        return "\n".join(lines)


def design_controller(
    plant: ControlPlant,
    weights: LQRWeights | None = None,
    settings: ClosedLoopSettings | None = None,
    release: tuple[float, float] = (math.radians(38.0), math.radians(14.0)),
    robustness: Robustness | None = None,
    runs: Sequence[Any] = (),
    paper_gain: bool = True,
) -> ControlDesign:
    """Linearise, design, evaluate, predict (see the module docstring).

    Parameters
    ----------
    plant : ControlPlant
        From :func:`~ftbsysid.control.plant.load_plant`.
    weights : LQRWeights, optional
    settings : ClosedLoopSettings, optional
    release : (float, float)
        Release attitude of the prediction [rad] (paper Fig. 13: about 38 and 14 deg).
    robustness : Robustness, optional
        Monte Carlo settings (None: skipped).
    runs : sequence of Run
        Measured closed_loop runs to compare with (flown with the LQR gain designed here).
    paper_gain : bool
        Also evaluate the paper's K (Eq. 22).

    Raises
    ------
    numpy.linalg.LinAlgError
        If the Riccati equation has no stabilising solution.
    """
    settings = settings or ClosedLoopSettings()
    pred = ClosedLoopPredictor(settings)
    A, B = plant.matrices()
    tables, note = plant.nonlinear_tables()
    est = pred.estimator(plant.params, plant.blowing)
    warnings = list(plant.warnings)
    gains: dict[str, GainEvaluation] = {}
    todo: list[tuple[str, LQRResult]] = [("lqr", LQR(weights).fit(A, B))]
    if paper_gain:
        todo.append(("paper", gain_result(A, B, PAPER_K, label="paper")))
    for label, lq in todo:
        p = pred.predict(plant.params, tables, plant.params, plant.blowing, lq.K, release[0], release[1],
                         plant.phi_E, plant.gamma_E, label=label)
        rob = robustness.fit(plant, lq.K, pred, release, label=label) if robustness is not None else None
        cmp_ = tuple(compare_runs(pred, plant.params, tables, plant.blowing, lq.K, plant.phi_E, plant.gamma_E, runs)) \
            if (runs and label == "lqr") else ()
        gains[label] = GainEvaluation(lq, sampled_eigenvalues(A, B, lq.K, est), p, rob, cmp_)
        if not lq.stable:
            warnings.append(f"{label} gain: the linear closed loop is unstable")
    if robustness is not None and not plant.cov_names:
        warnings.append("no parameter uncertainty in the fit document: robustness not evaluated")
    return ControlDesign(plant=plant, A=A, B=B, eig_open=gains["lqr"].lqr.eig_open, gains=gains,
                         settings=settings, release=release, tables_note=note, warnings=tuple(warnings))
