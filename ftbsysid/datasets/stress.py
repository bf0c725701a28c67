"""A stress family of static aerodynamic truths: shapes the toolkit's tables do not assume.

The default family (:class:`ftbsysid.datasets.aero.AeroTruth`) is built from low-order
polynomials with one smooth kink, which the static database represents almost exactly.
A real 70 deg delta wing at 45 deg incidence is less kind (paper, Section IV.B): its
moments are nonlinear and asymmetric, the vortex asymmetry saturates at large roll and
yaw, and the blowing increments change with attitude. This family draws such truths from
a seed, so that estimators are checked on data that does not share their assumptions.

How a stress truth is built (angles from the equilibrium, ``p = phi - phi_E``,
``g = gamma - gamma_E``; every shape parameter is a field, written to the truth file):

- **Saturation, different on each side.** Each axis enters through
  ``S(x; a+, a-) = a tanh(x / a)`` with ``a = a+`` for ``x >= 0`` and ``a-`` below: slope 1
  at the equilibrium, falling to ``sech^2(x / a)``. With the scales of 15-25 deg drawn
  here the local slope at 30 deg is at most half of that at 15 deg, on both sides and on
  both axes, and the two sides differ (the forebody's imperfection).
- **A slope change near phi = -15 deg** (the paper's): ``K b tanh((phi - phi_k) / b)``, a
  local softening of the slope by ``K`` at ``phi_k``, over a width ``b``; it adds to the
  earlier saturation of negative roll, so the two sides never mirror each other.
- **A coupling that is no product of polynomials**: the roll saturation scale shrinks or
  grows with yaw, ``a_p(g) = a_p (1 + q tanh(g / a_g))`` (the vortex burst moves with the
  sideslip the yaw angle makes), and a saturating cross term
  ``X s tanh(p g / s^2)``.
- **A vortex burst at combined roll and yaw**: ``B s_p(p) s_g(g)`` with
  ``s_g = sigmoid((|g| - g_b) / w)`` and ``s_p = sigmoid((p - p_b) / w) - a sigmoid((-p - p_b) / w)``
  (``a`` < 1: the two sides burst differently). It is zero on both axes, so neither sweep
  sees it; an off-axis grid sees it only where its rows and columns pass the onsets.
- **Blowing increments that vary with attitude by up to about +-30 %**, as the relay and
  slope of the default family times ``1 + b_p(p) + b_g(g) + b_x tanh(p / w_p) tanh(g / w_g)``.
  ``b_p`` and ``b_g`` saturate and differ by side; the last term is zero on both axes, so
  no rule that builds the increment at (phi, gamma) from the increments measured along
  the phi sweep (gamma = 0) and the gamma sweep (phi = 0), additive or multiplicative,
  recovers it off the axes.

The class shares :class:`~ftbsysid.datasets.aero.StaticTruth` with :class:`AeroTruth`
(the relay, ``gamma_moment``, ``forces``) and has the same fields for the equilibrium and
the tables, so the generator runs either.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, ClassVar, Mapping

import numpy as np

from ftbsysid.datasets.aero import StaticTruth

DEG = math.pi / 180.0


def saturate(x: np.ndarray, a_pos: float | np.ndarray, a_neg: float | np.ndarray) -> np.ndarray:
    """``a tanh(x / a)`` with ``a = a_pos`` for x >= 0 and ``a_neg`` below [same unit as x].

    Slope 1 and curvature 0 at 0 from both sides, so the join is twice differentiable.
    """
    a = np.where(x >= 0.0, a_pos, a_neg)
    return a * np.tanh(x / a)


def _side(x: np.ndarray, pos: float, neg: float, width: float) -> np.ndarray:
    """A saturating, side-dependent relative change: ``pos`` far above 0, ``-neg`` far below."""
    t = np.tanh(x / width)
    return np.where(x >= 0.0, pos * t, neg * t)


@dataclass(frozen=True)
class StressAeroTruth(StaticTruth):
    """Saturating, asymmetric, coupled static moments about P' [N m] (module docstring).

    Attributes (angles in radians, moments in N m)
    ----------
    phi_E, gamma_E : float
        Equilibrium attitude without blowing [rad].
    C_phi, C_gamma, D_phi, D_gamma : float
        Slopes of M_x and M_z at the equilibrium [N m/rad].
    sat_phi_pos, sat_phi_neg, sat_gamma_pos, sat_gamma_neg : float
        Saturation scales above and below the equilibrium [rad].
    sat_phi_gamma : float
        Relative change of the roll saturation scales with yaw, ``q`` [-].
    C_cross, D_cross : float
        Saturating cross-term amplitudes ``X`` [N m/rad^2].
    cross_scale : float
        Saturation scale ``s`` of the cross term [rad].
    kink_phi, kink_width : float
        Where and how wide the local slope change is [rad].
    C_kink, D_kink : float
        Its size in M_x and M_z [N m/rad].
    burst_x, burst_z : float
        Size of the vortex burst in M_x and M_z [N m].
    burst_phi, burst_gamma, burst_width : float
        Its onsets in |phi| and |gamma| and their width [rad].
    burst_neg : float
        Its relative size at negative roll (opposite sign) [-].
    M_y0 : float
        Pitching moment about P' [N m].
    relay_l, slope_l, relay_n, slope_n, cmu_inv, cmu_inv_phi, cmu_width : float
        The blowing relay as in :class:`AeroTruth` [N m, N m per unit C_mu, -, 1/rad, -].
    blow_phi_pos, blow_phi_neg, blow_gamma_pos, blow_gamma_neg : float
        Relative change of the increments far above and below the equilibrium [-].
    blow_width_phi, blow_width_gamma : float
        Their saturation widths [rad].
    blow_cross : float
        Relative change off the axes, zero on both sweeps [-].
    F_x, F_y0, F_z : float
        Aerodynamic forces at P' (body axes) [N].
    table_phi_max, table_gamma_max : float
        Half-widths of the truth's static tables [rad] (as in :class:`AeroTruth`).
    """

    family: ClassVar[str] = "stress"

    phi_E: float = 0.5 * DEG
    gamma_E: float = -0.3 * DEG
    C_phi: float = -0.025
    C_gamma: float = 0.022
    D_phi: float = -0.143
    D_gamma: float = 0.143
    sat_phi_pos: float = 22.0 * DEG
    sat_phi_neg: float = 16.0 * DEG
    sat_gamma_pos: float = 20.0 * DEG
    sat_gamma_neg: float = 17.0 * DEG
    sat_phi_gamma: float = 0.15
    C_cross: float = 0.010
    D_cross: float = -0.040
    cross_scale: float = 20.0 * DEG
    kink_phi: float = -15.0 * DEG
    kink_width: float = 4.0 * DEG
    C_kink: float = 0.002
    D_kink: float = 0.012
    M_y0: float = 0.004
    relay_l: float = 0.0013
    slope_l: float = 0.050
    relay_n: float = 0.022
    slope_n: float = 1.0
    cmu_inv: float = 0.0045
    cmu_inv_phi: float = 0.010
    cmu_width: float = 0.0012
    burst_x: float = 0.0025
    burst_z: float = 0.012
    burst_phi: float = 22.0 * DEG
    burst_gamma: float = 15.0 * DEG
    burst_width: float = 3.0 * DEG
    burst_neg: float = 0.5
    blow_phi_pos: float = 0.15
    blow_phi_neg: float = 0.10
    blow_gamma_pos: float = 0.08
    blow_gamma_neg: float = 0.12
    blow_width_phi: float = 20.0 * DEG
    blow_width_gamma: float = 15.0 * DEG
    blow_cross: float = 0.12
    F_x: float = -0.6
    F_y0: float = 0.0
    F_z: float = -4.0
    table_phi_max: float = 110.0 * DEG
    table_gamma_max: float = 35.0 * DEG

    def __post_init__(self) -> None:
        self._check_tables()
        for name in ("sat_phi_pos", "sat_phi_neg", "sat_gamma_pos", "sat_gamma_neg", "cross_scale",
                     "kink_width", "blow_width_phi", "blow_width_gamma", "cmu_width", "burst_width"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: a scale must be positive")
        if not abs(self.sat_phi_gamma) < 0.9:
            raise ValueError("sat_phi_gamma: the yaw change of the roll saturation must lie in (-0.9, 0.9)")

    # -- static moments -------------------------------------------------------------
    def burst(self, dp: np.ndarray, dg: np.ndarray) -> np.ndarray:
        """Unit shape of the vortex burst at attitude offsets ``dp``, ``dg`` [rad] (module doc)."""
        w = self.burst_width

        def sig(x: np.ndarray) -> np.ndarray:
            return 0.5 * (1.0 + np.tanh(0.5 * x / w))
        def s_p(x: np.ndarray) -> np.ndarray:
            return sig(x - self.burst_phi) - self.burst_neg * sig(-x - self.burst_phi)
        zero = np.zeros(1)
        # exactly zero on both axes: neither sweep sees the burst
        return ((s_p(dp) - s_p(zero)[0])
                * (sig(np.abs(dg) - self.burst_gamma) - sig(zero - self.burst_gamma)[0]))

    def _static(self, dp: np.ndarray, dg: np.ndarray, lin_p: float, lin_g: float, cross: float,
                kink: float, burst: float) -> np.ndarray:
        q = 1.0 + self.sat_phi_gamma * np.tanh(dg / self.sat_gamma_pos)
        s = self.cross_scale
        k0 = self.kink_width * math.tanh((self.phi_E - self.kink_phi) / self.kink_width)
        return (lin_p * saturate(dp, self.sat_phi_pos * q, self.sat_phi_neg * q)
                + lin_g * saturate(dg, self.sat_gamma_pos, self.sat_gamma_neg)
                + cross * s * np.tanh(dp * dg / s**2)
                + kink * (self.kink_width * np.tanh((dp + self.phi_E - self.kink_phi) / self.kink_width) - k0)
                + burst * self.burst(dp, dg))

    def blowing_scale(self, phi: Any, gamma: Any) -> np.ndarray:
        """Relative size of the blowing increments at an attitude [-] (1 at the equilibrium)."""
        dp = np.asarray(phi, float) - self.phi_E
        dg = np.asarray(gamma, float) - self.gamma_E
        return (1.0 + _side(dp, self.blow_phi_pos, self.blow_phi_neg, self.blow_width_phi)
                + _side(dg, self.blow_gamma_pos, self.blow_gamma_neg, self.blow_width_gamma)
                + self.blow_cross * np.tanh(dp / self.blow_width_phi) * np.tanh(dg / self.blow_width_gamma))

    def moments(self, phi: Any, gamma: Any, cmu: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Static aerodynamic moments about P' in body axes.

        Parameters
        ----------
        phi, gamma : array_like
            Attitude [rad].
        cmu : array_like
            Signed jet momentum coefficient [-] (+ right slot).

        Returns
        -------
        M_x, M_y, M_z : numpy.ndarray
            Roll, pitch and yaw moment about P' [N m].
        """
        phi, gamma, cmu = np.broadcast_arrays(
            np.asarray(phi, float), np.asarray(gamma, float), np.asarray(cmu, float))
        dp = phi - self.phi_E
        dg = gamma - self.gamma_E
        M_x = self._static(dp, dg, self.C_phi, self.C_gamma, self.C_cross, self.C_kink, self.burst_x)
        M_zs = self._static(dp, dg, self.D_phi, self.D_gamma, self.D_cross, self.D_kink, self.burst_z)
        relay = self._relay(phi, cmu)
        scale = self.blowing_scale(phi, gamma)
        M_x = M_x + scale * (self.relay_l * relay + self.slope_l * cmu)
        M_zs = M_zs + scale * (self.relay_n * relay + self.slope_n * cmu)
        M_y = np.full_like(phi, self.M_y0)
        # as in AeroTruth: M_gamma vanishes at the equilibrium without blowing
        M_z = M_zs - self.M_y0 * math.sin(self.phi_E) / math.cos(self.phi_E)
        return M_x, M_y, M_z

    # -- (de)serialisation ----------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"family": self.family}
        d.update({k: float(v) for k, v in asdict(self).items()})
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "StressAeroTruth":
        known = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in d.items() if k in known})


#: Ranges the shape parameters are drawn from (uniform; angles in degrees where named so).
STRESS_RANGES: Mapping[str, tuple[float, float]] = {
    "C_phi": (-0.032, -0.019), "C_gamma": (0.016, 0.028),
    "D_phi": (-0.18, -0.11), "D_gamma": (0.11, 0.18),
    "sat_phi_pos_deg": (19.0, 25.0), "sat_phi_ratio": (0.7, 0.85),
    "sat_gamma_large_deg": (19.0, 24.0), "sat_gamma_ratio": (0.7, 0.85),
    "sat_phi_gamma": (-0.25, 0.25),
    "C_cross": (-0.02, 0.02), "D_cross": (-0.08, 0.08), "cross_scale_deg": (15.0, 30.0),
    "kink_phi_deg": (-18.0, -12.0), "kink_width_deg": (3.0, 6.0),
    "C_kink": (0.0, 0.003), "D_kink": (0.0, 0.018),
    "burst_x_abs": (0.0015, 0.004), "burst_z_abs": (0.008, 0.02),
    "burst_phi_deg": (18.0, 26.0), "burst_gamma_deg": (12.0, 18.0), "burst_width_deg": (2.0, 4.0),
    "burst_neg": (0.3, 0.8),
    "blow_phi_pos": (0.05, 0.2), "blow_phi_neg": (0.05, 0.2),
    "blow_gamma_pos": (0.04, 0.15), "blow_gamma_neg": (0.04, 0.15),
    "blow_width_phi_deg": (15.0, 30.0), "blow_width_gamma_deg": (10.0, 20.0),
    "blow_cross_abs": (0.08, 0.18),
}


def draw_stress_truth(rng: np.random.Generator, base: StressAeroTruth | None = None) -> StressAeroTruth:
    """Draw a stress truth's shape parameters from ``STRESS_RANGES``.

    Parameters
    ----------
    rng : numpy.random.Generator
        The campaign's generator (so the seed decides the shapes).
    base : StressAeroTruth, optional
        Fields not drawn (equilibrium, relay, forces, tables) come from here.

    Returns
    -------
    StressAeroTruth
    """
    base = base or StressAeroTruth()
    drawn: dict[str, float] = {}
    for key, (lo, hi) in STRESS_RANGES.items():
        v = float(rng.uniform(lo, hi))
        drawn[key[:-4] if key.endswith("_deg") else key] = v * DEG if key.endswith("_deg") else v
    for key in ("blow_cross", "burst_x", "burst_z"):  # signs drawn too
        v = drawn.pop(f"{key}_abs")
        drawn[key] = v if rng.uniform() < 0.5 else -v
    # negative roll saturates earlier (the forebody's imperfection, paper Section IV.B)
    drawn["sat_phi_neg"] = drawn["sat_phi_pos"] * drawn.pop("sat_phi_ratio")
    # one side of gamma saturates earlier than the other; which one is drawn too
    large = drawn.pop("sat_gamma_large")
    small = large * drawn.pop("sat_gamma_ratio")
    pos_first = rng.uniform() < 0.5
    drawn["sat_gamma_pos"], drawn["sat_gamma_neg"] = (small, large) if pos_first else (large, small)
    truth = replace(base, **drawn)
    return _scale_blowing(truth, float(rng.uniform(*BLOWING_SPREAD)))


#: Largest relative change of the blowing increments over the envelope, drawn per truth [-].
BLOWING_SPREAD = (0.25, 0.35)

#: The attitudes a campaign's runs reach: releases to |phi| 45 deg, the gamma stops [deg].
ENVELOPE_DEG = (45.0, 28.0)


def blowing_spread(truth: StressAeroTruth, envelope_deg: tuple[float, float] = ENVELOPE_DEG) -> float:
    """Largest ``|blowing_scale - 1|`` over the envelope (a 1 deg grid) [-]."""
    p = np.radians(np.arange(-envelope_deg[0], envelope_deg[0] + 0.5, 1.0))
    g = np.radians(np.arange(-envelope_deg[1], envelope_deg[1] + 0.5, 1.0))
    P, G = np.meshgrid(p, g, indexing="ij")
    return float(np.max(np.abs(truth.blowing_scale(P, G) - 1.0)))


def _scale_blowing(truth: StressAeroTruth, spread: float) -> StressAeroTruth:
    """Scale the attitude terms of the blowing so that their largest change is ``spread``."""
    k = spread / blowing_spread(truth)
    names = ("blow_phi_pos", "blow_phi_neg", "blow_gamma_pos", "blow_gamma_neg", "blow_cross")
    return replace(truth, **{n: getattr(truth, n) * k for n in names})
