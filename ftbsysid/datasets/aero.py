"""Analytic static aerodynamics used as the truth of synthetic campaigns.

The curves have the character the paper describes in Section IV.B, without copying any
one shape: roll and yaw moment nearly linear in phi about an equilibrium near zero, with a
change of slope on one side only (a forebody-tip imperfection, paper: phi about -15 deg),
less sensitivity to gamma than to phi, a cross term, and asymmetric blowing that acts as
a relay (an abrupt jump for |C_mu| below about 0.01, a flow inversion at a small C_mu, an
about linear growth beyond) whose strength and inversion point depend on attitude.

Every shape parameter is a field of :class:`AeroTruth` so a parameter file can change
any of them; campaigns drawn for tests change them at random.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

import numpy as np

DEG = math.pi / 180.0


def _softplus(x: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, x)


def _kink(x: np.ndarray, x_k: float, d_slope: float, width: float) -> np.ndarray:
    """Smooth change of slope by ``d_slope`` for x below ``x_k`` (zero far above it)."""
    if d_slope == 0.0:
        return np.zeros_like(x)
    return d_slope * width * _softplus((x_k - x) / width)


class StaticTruth:
    """What every family of static truths shares: the blowing relay in C_mu, the moment
    about the gamma axis and the forces, from the family's own :meth:`moments`.

    A family is a frozen dataclass with ``phi_E``, ``gamma_E``, the relay fields
    (``cmu_inv``, ``cmu_inv_phi``, ``cmu_width``), the forces (``F_x``, ``F_y0``,
    ``F_z``) and ``moments(phi, gamma, cmu) -> (M_x, M_y, M_z)``.
    """

    phi_E: float
    cmu_inv: float
    cmu_inv_phi: float
    cmu_width: float
    F_x: float
    F_y0: float
    F_z: float

    def moments(self, phi: Any, gamma: Any, cmu: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _check_tables(self) -> None:
        """The truth's table half-widths must lie in 2..180 deg."""
        for name in ("table_phi_max", "table_gamma_max"):
            v = getattr(self, name)
            if not (2.0 * DEG <= v <= 180.0 * DEG):
                raise ValueError(f"{name}: the table's half-width must lie in 2..180 deg, got {math.degrees(v):g} deg")

    def _relay(self, phi: np.ndarray, cmu: np.ndarray) -> np.ndarray:
        """Unit relay characteristic in C_mu, zero at C_mu = 0.

        Blowing on one side pushes the asymmetry one way once C_mu passes the inversion
        point; below it the small jet acts like a tip imperfection and the increment
        has the other sign (paper Section IV.B).
        """
        c_inv = self.cmu_inv + self.cmu_inv_phi * (phi - self.phi_E)
        w = self.cmu_width
        pos = np.tanh((cmu - c_inv) / w) - np.tanh((0.0 - c_inv) / w)
        neg = np.tanh((cmu + c_inv) / w) - np.tanh((0.0 + c_inv) / w)
        # right blowing (cmu > 0) uses the right-side inversion, left uses the mirror
        return np.where(cmu >= 0.0, pos, neg) * 0.5

    def gamma_moment(self, phi: Any, gamma: Any, cmu: Any) -> tuple[np.ndarray, np.ndarray]:
        """(M_phi, M_gamma) [N m]: roll moment and moment about the gamma axis."""
        M_x, M_y, M_z = self.moments(phi, gamma, cmu)
        phi = np.broadcast_to(np.asarray(phi, float), M_x.shape)
        return M_x, M_y * np.sin(phi) + M_z * np.cos(phi)

    def forces(self, phi: Any, gamma: Any, cmu: Any) -> np.ndarray:
        """Aerodynamic force at P' in body axes [N], shape (..., 3)."""
        M_x, _, _ = self.moments(phi, gamma, cmu)
        side = self.F_y0 + 8.0 * M_x  # side force grows with the asymmetry
        return np.stack([np.full_like(M_x, self.F_x), side, np.full_like(M_x, self.F_z)], axis=-1)



@dataclass(frozen=True)
class AeroTruth(StaticTruth):
    """Static aerodynamic moments about P' [N m] as smooth functions of attitude and C_mu.

    Attributes (angles in radians, moments in N m)
    ----------
    phi_E, gamma_E : float
        Equilibrium attitude without blowing [rad]: M_phi^AS = M_gamma^AS = 0 there.
    C_phi, C_gamma, D_phi, D_gamma : float
        Linear slopes of M_x and M_z about the equilibrium [N m/rad] (the model's
        derivatives follow from these plus the kink, curvature and pitch terms).
    C_phigam, D_phigam : float
        Cross terms in (phi - phi_E)(gamma - gamma_E) [N m/rad^2].
    C_phi3, D_phi3 : float
        Cubic terms in (phi - phi_E) [N m/rad^3].
    kink_phi, kink_width : float
        Where and how sharply the slope changes on the negative-phi side [rad].
    C_kink, D_kink : float
        Slope change of M_x and M_z below ``kink_phi`` [N m/rad].
    M_y0 : float
        Pitching moment about P' [N m]; enters M_gamma through the tilt of the gamma axis.
    relay_l, relay_n : float
        Half-jump of the roll and yaw increments across the inversion [N m].
    slope_l, slope_n : float
        About linear growth of the increments beyond the jump [N m per unit C_mu].
    cmu_inv : float
        C_mu at which the flow asymmetry inverts at the equilibrium [-].
    cmu_inv_phi : float
        Shift of the inversion point with roll [1/rad].
    cmu_width : float
        Width of the jump in C_mu [-].
    blow_phi : float
        Relative change of the blowing increments per rad of roll [1/rad].
    F_x, F_y0, F_z : float
        Aerodynamic forces at P' (axial, side, normal, body axes) [N]; needed for the
        balance, not for the model.
    table_phi_max, table_gamma_max : float
        Half-widths of the truth's static tables, on which the simulator runs [rad].
        Beyond them the simulated static moments are the tables' linear extrapolation
        (plus the ``static_extrapolation`` bend, if the truth holds it), not these
        functions. The defaults reach beyond the rig's stops (105 deg, 30 deg); a
        campaign whose truth bends beyond its static sweeps narrows them to the sweeps.
    """

    phi_E: float = 0.5 * DEG
    gamma_E: float = -0.3 * DEG
    C_phi: float = -0.025
    C_gamma: float = 0.022
    D_phi: float = -0.143
    D_gamma: float = 0.143
    C_phigam: float = 0.010
    D_phigam: float = -0.040
    C_phi3: float = -0.004
    D_phi3: float = 0.050
    kink_phi: float = -15.0 * DEG
    kink_width: float = 3.0 * DEG
    C_kink: float = -0.030
    D_kink: float = 0.120
    M_y0: float = 0.004
    relay_l: float = 0.0013
    slope_l: float = 0.050
    relay_n: float = 0.022
    slope_n: float = 1.0
    cmu_inv: float = 0.0045
    cmu_inv_phi: float = 0.010
    cmu_width: float = 0.0012
    blow_phi: float = 0.8
    F_x: float = -0.6
    F_y0: float = 0.0
    F_z: float = -4.0
    table_phi_max: float = 110.0 * DEG
    table_gamma_max: float = 35.0 * DEG

    def __post_init__(self) -> None:
        self._check_tables()

    # -- static moments -------------------------------------------------------------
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
            np.asarray(phi, float), np.asarray(gamma, float), np.asarray(cmu, float)
        )
        dp = phi - self.phi_E
        dg = gamma - self.gamma_E
        k0 = self.kink_width * math.log1p(math.exp((self.kink_phi - self.phi_E) / self.kink_width))
        kx = _kink(phi, self.kink_phi, self.C_kink, self.kink_width) - self.C_kink * k0
        kz = _kink(phi, self.kink_phi, self.D_kink, self.kink_width) - self.D_kink * k0
        M_x = self.C_phi * dp + self.C_gamma * dg + self.C_phigam * dp * dg + self.C_phi3 * dp**3 + kx
        M_zs = self.D_phi * dp + self.D_gamma * dg + self.D_phigam * dp * dg + self.D_phi3 * dp**3 + kz
        relay = self._relay(phi, cmu)
        scale = 1.0 + self.blow_phi * dp
        M_x = M_x + scale * (self.relay_l * relay + self.slope_l * cmu)
        M_zs = M_zs + scale * (self.relay_n * relay + self.slope_n * cmu)
        M_y = np.full_like(phi, self.M_y0)
        # M_zs is the yaw moment that makes M_gamma vanish at the equilibrium: subtract
        # the pitching moment's share of the gamma axis there.
        c_e, s_e = math.cos(self.phi_E), math.sin(self.phi_E)
        M_z = M_zs - self.M_y0 * s_e / c_e
        return M_x, M_y, M_z

    # -- (de)serialisation ----------------------------------------------------------
    def to_dict(self) -> dict[str, float]:
        """Every shape parameter by name [SI, rad]."""
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "AeroTruth":
        """From ``to_dict`` output; unknown keys are ignored, missing ones take the defaults."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in d.items() if k in known})
