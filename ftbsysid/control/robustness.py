"""Robustness of a controller: the closed loop over the fit's parameter uncertainty.

Monte Carlo: parameter sets are drawn from the normal distribution of the fit (its values
and covariance, :attr:`ControlPlant.cov`); for each draw the *plant* changes while the
controller (gain K and the estimator built from the nominal model) stays as designed.
Each draw is judged on the sampled closed loop of plant, estimator and gain
(:func:`~ftbsysid.control.closed_loop.sampled_loop`: stable when every eigenvalue lies in
the unit circle) and, for the first ``n_nonlinear`` draws, on the nonlinear prediction
from the release (settled without reaching a stop).

Draws outside the model's domain (a lag or an apparent inertia <= 0) are counted apart,
not as stable or unstable. Static tables given with the plant are not redrawn (their
uncertainty lives in the static database, not in the fit document); tables built from the
document's linear derivatives are rebuilt for each draw of those derivatives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ftbsysid.util import jsonable
from ftbsysid.model import LinearBlowing, ModelParams, linear_matrices

from .closed_loop import ClosedLoopPredictor, sampled_loop
from .plant import BLOWING_NAMES, ControlPlant
from .result import ControlResult, fmt


@dataclass(frozen=True, eq=False)
class RobustnessResult(ControlResult):
    """Fraction of parameter draws the controller keeps stable.

    Attributes
    ----------
    label : str
        Which gain.
    varied : tuple of str
        Parameters drawn (those with a sigma in the fit document).
    n_draws, n_valid : int
        Draws made; draws inside the model's domain.
    fraction_stable : float
        Of the valid draws, the fraction whose sampled closed loop is stable (NaN if none
        valid or nothing varied).
    ci95 : (float, float)
        Wilson 95 % interval of that fraction.
    spectral_radius : (float, float, float)
        5th, 50th and 95th percentile of the largest |z| of the sampled loop [-].
    n_nonlinear : int
        Draws also run on the nonlinear model.
    fraction_stable_nonlinear : float
        Of those, the fraction that settled without a stop (NaN if none).
    """

    label: str
    varied: tuple[str, ...]
    n_draws: int
    n_valid: int
    fraction_stable: float
    ci95: tuple[float, float]
    spectral_radius: tuple[float, float, float]
    n_nonlinear: int
    fraction_stable_nonlinear: float

    @property
    def title(self) -> str:
        return f"robustness of the {self.label} gain over the fit's uncertainty"

    def rows(self) -> list[tuple[str, str]]:
        sr = self.spectral_radius
        return [("varied", ", ".join(self.varied) or "-"), ("draws (valid)", f"{self.n_draws} ({self.n_valid})"),
                ("stable [%]", fmt(100 * self.fraction_stable, 3)),
                ("95 % interval [%]", f"{fmt(100 * self.ci95[0], 3)} .. {fmt(100 * self.ci95[1], 3)}"),
                ("spectral radius 5, 50, 95 % [-]", ", ".join(fmt(x) for x in sr)),
                ("nonlinear stable [%]", f"{fmt(100 * self.fraction_stable_nonlinear, 3)} of {self.n_nonlinear}")]

    def to_dict(self) -> dict[str, Any]:
        """Every field by name, JSON-safe (NaN as null)."""
        return jsonable(dict(vars(self)))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial fraction k / n."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def _valid(p: ModelParams) -> bool:
    return bool(min(p.tau_phi, p.tau_gamma, p.tau_l, p.tau_n) > 0 and p.I_Mx - p.C_pdd > 0
                and p.I_Mz - p.D_gdd > 0)


class Robustness:
    """Monte Carlo over the parameter covariance.

    Parameters
    ----------
    n_draws : int
        Parameter sets drawn.
    seed : int
        Seed of ``numpy.random.default_rng``.
    n_nonlinear : int
        How many of the draws are also run through the nonlinear closed loop.

    Attributes
    ----------
    result_ : RobustnessResult
        The last evaluation, set by :meth:`fit`.
    """

    def __init__(self, n_draws: int = 1000, seed: int = 0, n_nonlinear: int = 0) -> None:
        if n_draws < 1 or n_nonlinear < 0:
            raise ValueError("n_draws must be >= 1 and n_nonlinear >= 0")
        self.n_draws = int(n_draws)
        self.seed = int(seed)
        self.n_nonlinear = int(n_nonlinear)

    def fit(self, plant: ControlPlant, K: Any, predictor: ClosedLoopPredictor | None = None,
            release: tuple[float, float] = (math.radians(38.0), math.radians(14.0)),
            label: str = "lqr") -> RobustnessResult:
        """Draw, build each draw's plant, judge the closed loop.

        Parameters
        ----------
        plant : ControlPlant
            Nominal plant with ``cov_names`` and ``cov``.
        K : array_like
            (8,) gain.
        predictor : ClosedLoopPredictor, optional
            Sample rate and estimator of the loop, and the nonlinear runs.
        release : (float, float)
            Release attitude of the nonlinear runs [rad].
        """
        pred = predictor or ClosedLoopPredictor()
        K = np.asarray(K, float).reshape(8)
        est = pred.estimator(plant.params, plant.blowing)
        names = plant.cov_names
        nan = float("nan")
        if not names or plant.cov is None:
            self.result_ = RobustnessResult(label, (), 0, 0, nan, (nan, nan), (nan, nan, nan), 0, nan)
            return self.result_
        rng = np.random.default_rng(self.seed)
        mean = np.array([float(getattr(plant.blowing if n in BLOWING_NAMES else plant.params, n)) for n in names])
        draws = rng.multivariate_normal(mean, plant.cov, size=self.n_draws, method="eigh")
        radii = []
        n_stable = 0
        nl_done = 0
        nl_stable = 0
        tables = None
        for d in draws:
            pv = {n: float(v) for n, v in zip(names, d) if n not in BLOWING_NAMES}
            bv = {n: float(v) for n, v in zip(names, d) if n in BLOWING_NAMES}
            p = plant.params.replace(**pv) if pv else plant.params
            b = LinearBlowing(**{**plant.blowing.to_dict(), **bv})
            if not _valid(p):
                continue
            A, B = linear_matrices(p, b)
            r = float(np.max(np.abs(np.linalg.eigvals(sampled_loop(A, B, K, est)))))
            radii.append(r)
            n_stable += r < 1.0
            if nl_done < self.n_nonlinear:
                drawn = plant.with_params(p, b)
                if tables is None or bv:
                    tables = drawn.nonlinear_tables()[0]
                res = pred.predict(p, tables, plant.params, plant.blowing, K, release[0], release[1],
                                   plant.phi_E, plant.gamma_E, label=label)
                nl_done += 1
                nl_stable += res.stable
        n_valid = len(radii)
        q = np.percentile(radii, [5, 50, 95]) if radii else np.full(3, nan)
        self.result_ = RobustnessResult(
            label=label, varied=tuple(names), n_draws=self.n_draws, n_valid=n_valid,
            fraction_stable=n_stable / n_valid if n_valid else nan, ci95=wilson(n_stable, n_valid),
            spectral_radius=(float(q[0]), float(q[1]), float(q[2])), n_nonlinear=nl_done,
            fraction_stable_nonlinear=nl_stable / nl_done if nl_done else nan,
        )
        return self.result_
