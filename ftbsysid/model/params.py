"""Parameters of the two-degree-of-freedom FTB rig model.

Names follow ``model.md`` (the paper's Table 1 and 2) everywhere: in code, JSON and
reports. Values are SI, angles in radians.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Mapping, Sequence

import numpy as np

#: Unit of every named parameter, for tables and JSON.
UNITS: dict[str, str] = {
    "tau_phi": "s",
    "tau_gamma": "s",
    "tau_l": "s",
    "tau_n": "s",
    "C_pd": "N m s",
    "C_gd": "N m s",
    "C_pdd": "N m s^2",
    "D_pd": "N m s",
    "D_gd": "N m s",
    "D_gdd": "N m s^2",
    "C_F": "N m s",
    "D_F": "N m s",
    "I_Mx": "kg m^2",
    "I_My": "kg m^2",
    "I_Mz": "kg m^2",
    "I_Mxz": "kg m^2",
    "I_A": "kg m^2",
    "k_G": "N m",
    "k_T": "N m",
    "phi_limit": "rad",
    "gamma_limit": "rad",
    "C_phi": "N m/rad",
    "C_gamma": "N m/rad",
    "D_phi": "N m/rad",
    "D_gamma": "N m/rad",
    "C_mu0": "1",
    "C_B": "N m",
    "D_B": "N m",
}

#: The aerodynamic parameters a free-motion fit estimates (paper Section V).
FREE_FIT_NAMES: tuple[str, ...] = (
    "C_pd",
    "C_gd",
    "C_pdd",
    "D_pd",
    "D_gd",
    "D_gdd",
    "tau_phi",
    "tau_gamma",
)

#: The blowing lags a step fit estimates.
STEP_FIT_NAMES: tuple[str, ...] = ("tau_l", "tau_n")


@dataclass(frozen=True)
class ModelParams:
    """All scalar parameters of the nonlinear model (model.md).

    Attributes
    ----------
    tau_phi, tau_gamma : float
        Lags of the static moments without blowing [s].
    tau_l, tau_n : float
        Lags of the blowing increments of roll and gamma moment [s].
    C_pd, C_gd : float
        Roll-moment damping in phi_d and gamma_d [N m s].
    C_pdd : float
        Roll apparent mass [N m s^2].
    D_pd, D_gd : float
        Gamma-moment damping in phi_d and gamma_d [N m s].
    D_gdd : float
        Gamma apparent mass [N m s^2].
    C_F, D_F : float
        Viscous friction of the phi and gamma bearings [N m s].
    I_Mx, I_My, I_Mz, I_Mxz : float
        Model inertias about P', body axes [kg m^2].
    I_A : float
        Suspension inertia about the gamma axis [kg m^2].
    k_G, k_T : float
        Suspension gravity and tubing restoring constants [N m] (per rad for k_T).
    phi_limit, gamma_limit : float
        Mechanical stops [rad].
    """

    tau_phi: float = 0.035
    tau_gamma: float = 0.023
    tau_l: float = 0.040
    tau_n: float = 0.023
    C_pd: float = -0.44e-3
    C_gd: float = -1.02e-3
    C_pdd: float = 0.4e-4
    D_pd: float = 1.03e-3
    D_gd: float = -2.5e-3
    D_gdd: float = -1.18e-3
    C_F: float = 1.1e-3
    D_F: float = 8.5e-3
    I_Mx: float = 2.60e-4
    I_My: float = 3.19e-3
    I_Mz: float = 3.22e-3
    I_Mxz: float = 0.0
    I_A: float = 0.159
    k_G: float = 3.305
    k_T: float = 0.0
    phi_limit: float = math.radians(105.0)
    gamma_limit: float = math.radians(30.0)

    def replace(self, **changes: float) -> "ModelParams":
        """Return a copy with some values changed (unknown names raise ``KeyError``)."""
        unknown = set(changes) - set(self.names())
        if unknown:
            raise KeyError(f"unknown model parameter(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **{k: float(v) for k, v in changes.items()})

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Field names in declaration order."""
        return tuple(f.name for f in fields(cls))

    def to_dict(self) -> dict[str, float]:
        """Mapping name -> value (SI units, see ``UNITS``)."""
        return {n: float(getattr(self, n)) for n in self.names()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ModelParams":
        """Build from a mapping of name to value, or to ``{"value": ...}`` (fit JSON)."""
        vals: dict[str, float] = {}
        for k, v in d.items():
            if k not in cls.names():
                continue
            vals[k] = float(v["value"] if isinstance(v, Mapping) else v)
        return cls(**vals)


@dataclass(frozen=True)
class LinearBlowing:
    """Static derivatives and describing-function gains of Table 2 (paper Eq. 12, 15).

    Attributes
    ----------
    C_phi, C_gamma, D_phi, D_gamma : float
        Slopes of M_phi^AS and M_gamma^AS at the equilibrium [N m/rad].
    C_mu0 : float
        Bias of asymmetric blowing [-].
    C_B, D_B : float
        Describing-function gains of the blowing increments [N m].
    """

    C_phi: float = -0.025
    C_gamma: float = 0.022
    D_phi: float = -0.143
    D_gamma: float = 0.143
    C_mu0: float = 0.01
    C_B: float = 0.28
    D_B: float = 5.05

    def to_dict(self) -> dict[str, float]:
        """Mapping name -> value (units as in ``UNITS``)."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


PAPER_TABLE1 = ModelParams()
"""The paper's Table 1 values, for reference columns in reports and as defaults of the
synthetic campaign. Never used as the answer of a fit."""

PAPER_TABLE2 = LinearBlowing()
"""The paper's Table 2 values."""


#: Order of the flat parameter vector of the compiled simulator
#: (``ftbsysid.model.simulate.simulate_raw``): the free-fit parameters first, then the
#: blowing lags, then the rig constants, so that a fitter can slice the leading block.
PACKED_NAMES: tuple[str, ...] = FREE_FIT_NAMES + STEP_FIT_NAMES + (
    "C_F",
    "D_F",
    "I_Mx",
    "I_My",
    "I_Mz",
    "I_Mxz",
    "I_A",
    "k_G",
    "k_T",
    "phi_limit",
    "gamma_limit",
)

# The packed vector must hold every parameter exactly once; fail at import otherwise.
assert sorted(PACKED_NAMES) == sorted(ModelParams.names()), "PACKED_NAMES out of sync"


def pack_params(params: ModelParams) -> np.ndarray:
    """Flat float64 vector of all parameters in ``PACKED_NAMES`` order (SI units).

    Parameters
    ----------
    params : ModelParams
        The parameters.

    Returns
    -------
    numpy.ndarray
        Shape (len(PACKED_NAMES),) [mixed units, see ``UNITS``].
    """
    return np.array([float(getattr(params, n)) for n in PACKED_NAMES], dtype=np.float64)


def unpack_params(theta: Sequence[float] | np.ndarray) -> ModelParams:
    """Inverse of :func:`pack_params`; ``theta`` in ``PACKED_NAMES`` order (SI units)."""
    if len(theta) != len(PACKED_NAMES):
        raise ValueError(f"expected {len(PACKED_NAMES)} values, got {len(theta)}")
    return ModelParams(**{n: float(v) for n, v in zip(PACKED_NAMES, theta)})
