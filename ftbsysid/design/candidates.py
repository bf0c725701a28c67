"""Candidate runs of an experiment design and what each costs in tunnel time.

Three kinds of run can be added to a campaign: a static hold (a locked attitude with
held blowing), a free release (from any attitude, blown or not) and a step run (a
locked attitude, the blowing stepped). Each knows its tunnel time [min]; the
generator lays them over the rig's envelope on the grid the datasets' plans use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

#: Minutes to set up one hold: move to the attitude, lock, set the blowing, let the
#: flow and the balance settle, and take its wind-off point for the tare.
HOLD_SETUP_MIN = 0.75
#: Minutes to set up one free run: lock at the release attitude, set and settle the
#: blowing, release, catch the model at the stop and re-arm the release.
FREE_SETUP_MIN = 4.0
#: Minutes of recording a free run (the lock before release and the motion) beyond its set-up.
FREE_RECORD_MIN = 0.5
#: Minutes to set up one step run: lock, set the first blowing level, settle.
STEP_SETUP_MIN = 2.5
#: Minutes of recording a step run beyond its set-up.
STEP_RECORD_MIN = 0.25
#: Grid of the candidate holds [deg]: the dense tunnel-day plan's off-axis grid (every
#: 5 deg, phi to +-55 deg as far as divergent runs roll, gamma to +-25 deg short of the stop).
HOLD_PHI_DEG = tuple(float(x) for x in range(-55, 56, 5))
HOLD_GAMMA_DEG = tuple(float(x) for x in range(-25, 26, 5))
#: Durations a candidate hold may have [s].
HOLD_SECONDS = (2.0,)
#: Release attitudes of candidate free runs, offsets (phi, gamma) from the equilibrium
#: [deg]: along phi to +-20 deg and along gamma to +-10 deg.
RELEASE_OFFSETS_DEG = ((0.0, 0.0), (-20.0, 0.0), (-10.0, 0.0), (10.0, 0.0), (20.0, 0.0), (0.0, -10.0), (0.0, 10.0))
#: Attitudes of candidate step runs [deg].
STEP_ATTITUDES_DEG = ((0.0, 0.0), (15.0, 0.0), (-15.0, 0.0), (0.0, 10.0), (0.0, -10.0))


@dataclass(frozen=True)
class Hold:
    """A static hold at (phi, gamma) with blowing C_mu for ``seconds``.

    Attributes
    ----------
    phi_deg, gamma_deg : float
        Locked attitude [deg].
    cmu : float
        Held blowing [-].
    seconds : float
        Duration of the hold's record [s].
    """

    phi_deg: float
    gamma_deg: float
    cmu: float
    seconds: float = HOLD_SECONDS[0]

    kind = "hold"

    @property
    def cost_min(self) -> float:
        """Tunnel time [min]: set-up and settling plus the hold itself."""
        return HOLD_SETUP_MIN + self.seconds / 60.0

    def label(self) -> str:
        """One-line description."""
        return f"hold at phi {self.phi_deg:+.0f}, gamma {self.gamma_deg:+.0f} deg, C_mu {self.cmu:+.3g}, {self.seconds:g} s"

    def to_dict(self) -> dict[str, float]:
        """The plan.json entry."""
        return {"phi_deg": self.phi_deg, "gamma_deg": self.gamma_deg, "cmu": self.cmu, "seconds": self.seconds}


@dataclass(frozen=True)
class FreeRelease:
    """A free run released at (phi0, gamma0) with constant blowing C_mu.

    Attributes
    ----------
    phi_deg, gamma_deg : float
        Release attitude [deg] (off the equilibrium allowed).
    cmu : float
        Blowing held through the run [-].
    """

    phi_deg: float
    gamma_deg: float
    cmu: float

    kind = "free"

    @property
    def cost_min(self) -> float:
        """Tunnel time [min]: set-up, release and recapture plus the record."""
        return FREE_SETUP_MIN + FREE_RECORD_MIN

    def label(self) -> str:
        """One-line description."""
        return f"free release at phi {self.phi_deg:+.1f}, gamma {self.gamma_deg:+.1f} deg, C_mu {self.cmu:+.3g}"

    def to_dict(self) -> dict[str, float]:
        """The plan.json entry."""
        return {"phi_deg": self.phi_deg, "gamma_deg": self.gamma_deg, "cmu": self.cmu}


@dataclass(frozen=True)
class StepRun:
    """A locked attitude with the blowing stepped from ``cmu_from`` to ``cmu_to``.

    Attributes
    ----------
    phi_deg, gamma_deg : float
        Locked attitude [deg].
    cmu_from, cmu_to : float
        Blowing before and after the step [-].
    """

    phi_deg: float
    gamma_deg: float
    cmu_from: float
    cmu_to: float

    kind = "step"

    @property
    def cost_min(self) -> float:
        """Tunnel time [min]: set-up and settling plus the record."""
        return STEP_SETUP_MIN + STEP_RECORD_MIN

    def label(self) -> str:
        """One-line description."""
        return (f"step run at phi {self.phi_deg:+.0f}, gamma {self.gamma_deg:+.0f} deg, "
                f"C_mu {self.cmu_from:+.3g} -> {self.cmu_to:+.3g}")

    def to_dict(self) -> dict[str, float]:
        """The plan.json entry."""
        return {"phi_deg": self.phi_deg, "gamma_deg": self.gamma_deg, "cmu_from": self.cmu_from,
                "cmu_to": self.cmu_to}


Candidate = Hold | FreeRelease | StepRun


@dataclass(frozen=True)
class CandidateSet:
    """The runs a design may choose from.

    Attributes
    ----------
    holds, releases, steps : tuple
        Candidates of each kind.
    """

    holds: tuple[Hold, ...]
    releases: tuple[FreeRelease, ...]
    steps: tuple[StepRun, ...]

    @property
    def all(self) -> tuple[Any, ...]:
        """Every candidate, holds first."""
        return self.holds + self.releases + self.steps

    @property
    def cheapest_min(self) -> float:
        """Tunnel time of the cheapest candidate [min] (inf when there is none)."""
        return min((c.cost_min for c in self.all), default=float("inf"))


def generate_candidates(levels: Sequence[float], equilibrium_deg: tuple[float, float] = (0.0, 0.0),
                        phi_limit_deg: float = 105.0, gamma_limit_deg: float = 30.0,
                        step_pairs: Sequence[tuple[float, float]] = ((0.0, 0.02), (0.0, -0.02)),
                        coarse: bool = False) -> CandidateSet:
    """Candidates over the rig's envelope.

    Holds on the dense grid (``HOLD_PHI_DEG`` x ``HOLD_GAMMA_DEG``, inside the stops) at
    every blowing level the tables hold surfaces for; free releases about the
    equilibrium (``RELEASE_OFFSETS_DEG``) at those levels; step runs at ``STEP_ATTITUDES_DEG``
    with the given C_mu pairs.

    Parameters
    ----------
    levels : sequence of float
        Blowing levels a run may use [-] (0 first; levels the tables can represent).
    equilibrium_deg : (float, float)
        Equilibrium attitude the releases are laid about [deg].
    phi_limit_deg, gamma_limit_deg : float
        The rig's stops [deg]; holds stay 5 deg inside them.
    step_pairs : sequence of (float, float)
        (C_mu from, C_mu to) of the candidate step runs [-].
    coarse : bool
        Every other grid line of the holds and three releases per level (fast
        designs, tests).

    Returns
    -------
    CandidateSet
    """
    levels = tuple(dict.fromkeys(float(c) for c in levels)) or (0.0,)
    ph = [p for p in HOLD_PHI_DEG if abs(p) <= phi_limit_deg - 5.0]
    ga = [g for g in HOLD_GAMMA_DEG if abs(g) <= gamma_limit_deg - 5.0]
    offsets = RELEASE_OFFSETS_DEG
    if coarse:
        ph, ga = ph[::2], ga[::2]
        offsets = offsets[:1] + offsets[1:5:3]
    holds = tuple(Hold(p, g, c, s) for c in levels for p in ph for g in ga for s in HOLD_SECONDS)
    p0, g0 = equilibrium_deg
    releases = tuple(FreeRelease(round(p0 + dp, 2), round(g0 + dg, 2), c)
                     for c in levels for dp, dg in offsets
                     if abs(p0 + dp) < phi_limit_deg - 5.0 and abs(g0 + dg) < gamma_limit_deg - 5.0)
    steps = tuple(StepRun(p, g, a, b) for p, g in STEP_ATTITUDES_DEG for a, b in step_pairs)
    return CandidateSet(holds, releases, steps)


def candidate_from_dict(kind: str, d: dict[str, Any]) -> Any:
    """A candidate from its plan.json entry (``kind``: hold, free or step)."""
    cls = {"hold": Hold, "free": FreeRelease, "step": StepRun}[kind]
    return cls(**{k: float(v) for k, v in d.items()})


def as_array(cands: Sequence[Hold]) -> np.ndarray:
    """(n, 3) phi [rad], gamma [rad], C_mu of holds."""
    return np.array([[np.radians(h.phi_deg), np.radians(h.gamma_deg), h.cmu] for h in cands], float).reshape(-1, 3)
