"""Aerodynamic loads about P' from the zeroed balance loads: tare, transfer, inertial correction."""

from __future__ import annotations

from typing import Any

import numpy as np


def inertial_reaction(phi, phi_d, phi_dd, gamma_d, gamma_dd, rig: dict[str, Any]) -> np.ndarray:
    """dH_P'/dt (N, 3) [N m] of the model about P' in body axes (docs/architecture.md).

    Parameters
    ----------
    phi, phi_d, phi_dd : numpy.ndarray
        Roll angle [rad], rate [rad/s], acceleration [rad/s^2].
    gamma_d, gamma_dd : numpy.ndarray
        Gamma rate [rad/s] and acceleration [rad/s^2].
    rig : dict
        Rig constants (file names, ``I_Mx_kgm2`` ...).
    """
    s, c = np.sin(phi), np.cos(phi)
    w = np.column_stack([phi_d, gamma_d * s, gamma_d * c])
    wd = np.column_stack([phi_dd, gamma_dd * s + gamma_d * phi_d * c,
                          gamma_dd * c - gamma_d * phi_d * s])
    ixz = rig["I_Mxz_kgm2"]
    inertia = np.array([[rig["I_Mx_kgm2"], 0.0, ixz], [0.0, rig["I_My_kgm2"], 0.0],
                        [ixz, 0.0, rig["I_Mz_kgm2"]]])
    H = w @ inertia.T
    return wd @ inertia.T + np.cross(w, H)


def aero_loads(cols: dict[str, np.ndarray], balance: np.ndarray, tare6: np.ndarray,
               rig: dict[str, Any], q_Pa: float) -> dict[str, np.ndarray]:
    """Aerodynamic loads about P' from the zeroed balance loads.

    Parameters
    ----------
    cols : dict
        Output columns of :func:`~ftbsysid.ingest.units.convert_slice` (attitude and rates).
    balance : numpy.ndarray
        (N, 6) zeroed balance loads at the balance centre [N, N m].
    tare6 : numpy.ndarray
        (N, 6) weight tare at the balance centre [N, N m].
    rig : dict
        Rig constants (file names).
    q_Pa : float
        Dynamic pressure [Pa]; 0 (wind off) gives NaN coefficients.

    Returns
    -------
    dict
        ``Fx, Fy, Fz`` (aerodynamic force at the balance [N]), ``Mx, My, Mz``
        (aerodynamic moment about P' [N m]), ``M_phi, M_gamma`` [N m], ``C_l, C_n`` [-].
    """
    F = balance[:, :3] - tare6[:, :3]
    MB = balance[:, 3:] - tare6[:, 3:]
    MP = MB + np.cross(np.asarray(rig["balance_from_pivot_m"], float), F)
    M = MP + inertial_reaction(cols["phi"], cols["phi_d"], cols["phi_dd"], cols["gamma_d"],
                               cols["gamma_dd"], rig)
    phi = cols["phi"]
    qSb = q_Pa * rig["S_ref_m2"] * rig["b_m"]
    with np.errstate(invalid="ignore", divide="ignore"):
        cl = M[:, 0] / qSb if qSb > 0 else np.full(phi.size, np.nan)
        cn = M[:, 2] / qSb if qSb > 0 else np.full(phi.size, np.nan)
    return dict(Fx=F[:, 0], Fy=F[:, 1], Fz=F[:, 2], Mx=M[:, 0], My=M[:, 1], Mz=M[:, 2],
                M_phi=M[:, 0], M_gamma=M[:, 1] * np.sin(phi) + M[:, 2] * np.cos(phi),
                C_l=cl, C_n=cn)
