"""Right-hand side of the rig model, compiled: state derivative, inputs, stops.

The equations are model.md's (see ``ftbsysid.model.simulate``): lags on the static
moments and on the blowing increments, and the accelerations from the 2 x 2 linear
system of the apparent-mass terms. Each switchable effect is tested against zero before
it adds anything, and what it adds when off is an exact zero, so an all-off effects
array gives the nominal model bit for bit. Array layout:
:mod:`ftbsysid.model.kernel.layout`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .interp import eval_table
from .layout import (
    E_BEND_GAMMA,
    E_BEND_PHI,
    E_BLOW_DAMPING,
    E_BLOW_WN,
    E_COULOMB_GAMMA,
    E_COULOMB_ROLL,
    E_COULOMB_VSCALE,
    E_DCPD,
    E_DDGD,
    E_DI_A,
    E_DK_G,
    E_HYST_GAMMA,
    E_HYST_PHI,
    E_HYST_V,
    E_TUBING_K_ROLL,
    E_TUBING_PHI_T,
    MODE_FREE,
    MODE_PRESCRIBED,
    P_C_F,
    P_C_GD,
    P_C_PD,
    P_C_PDD,
    P_D_F,
    P_D_GD,
    P_D_GDD,
    P_D_PD,
    P_I_A,
    P_I_MX,
    P_I_MXZ,
    P_I_MY,
    P_I_MZ,
    P_K_G,
    P_K_T,
    P_TAU_GAMMA,
    P_TAU_L,
    P_TAU_N,
    P_TAU_PHI,
)


@njit(cache=True, inline="always")
def attitude(mode, x0, x1, x2, x3, pr_phi, pr_gam, pr_pd, pr_gd):
    """(phi, gamma, phi_d, gamma_d) the right-hand side sees in ``mode``: the state's
    (x0 .. x3), the prescribed one, or the state's attitude at rest (stopped)."""
    if mode == MODE_FREE:
        return x0, x1, x2, x3
    if mode == MODE_PRESCRIBED:
        return pr_phi, pr_gam, pr_pd, pr_gd
    return x0, x1, 0.0, 0.0


@njit(cache=True, inline="always")
def _bend(m, v, lo, hi, k):
    """Static moment m plus the static extrapolation bend k e |e|, with e the excess of
    v beyond [lo, hi] (zero inside)."""
    if k != 0.0:
        e = v - min(max(v, lo), hi)
        m += k * e * abs(e)
    return m


@njit(cache=True, inline="always")
def _lag_time(tau, hyst, rate, vscale):
    """Time constant of a static-moment lag, longer by the factor 1 + hyst while the
    attitude decreases (smoothed step of the rate, the hysteresis effect)."""
    if hyst != 0.0:
        tau = tau * (1.0 + hyst * 0.5 * (1.0 - math.tanh(rate / vscale)))
    return tau


@njit(cache=True, inline="always")
def _blowing_rates(f1, f2, z1, z2, z1d, z2d, tl, tn, wn, zz):
    """Derivatives of (zeta1, zeta2, zeta1_d, zeta2_d): first-order lags tl, tn, or the
    second-order response of natural frequency wn and damping ratio zz when wn > 0."""
    if wn > 0.0:
        return (z1d, z2d, wn * wn * (f1 - z1) - 2.0 * zz * wn * z1d,
                wn * wn * (f2 - z2) - 2.0 * zz * wn * z2d)
    return (f1 - z1) / tl, (f2 - z2) / tn, 0.0, 0.0


@njit(cache=True, inline="always")
def _motion_terms(th, eff, phi, pd, gd, s, c, l1, l2, z1, z2, c_pd, d_gd):
    """Right-hand sides (r1, r2) of the 2 x 2 system for the accelerations: every
    moment but the acceleration terms, with the bearing and tubing effects."""
    imy = th[P_I_MY]
    imz = th[P_I_MZ]
    imxz = th[P_I_MXZ]
    r1 = l1 + z1 + (c_pd - th[P_C_F]) * pd + th[P_C_GD] * gd - s * c * (imz - imy) * gd * gd
    r2 = (l2 + z2 + th[P_D_PD] * pd + (d_gd - th[P_D_F]) * gd
          - 2.0 * s * c * (imy - imz) * pd * gd + pd * pd * s * imxz)
    if eff[E_COULOMB_ROLL] != 0.0:
        r1 -= eff[E_COULOMB_ROLL] * math.tanh(pd / eff[E_COULOMB_VSCALE])
    if eff[E_COULOMB_GAMMA] != 0.0:
        r2 -= eff[E_COULOMB_GAMMA] * math.tanh(gd / eff[E_COULOMB_VSCALE])
    if eff[E_TUBING_K_ROLL] != 0.0:
        ex = abs(phi) - eff[E_TUBING_PHI_T]
        if ex > 0.0:
            r1 -= eff[E_TUBING_K_ROLL] * ex * math.copysign(1.0, phi)
    return r1, r2


@njit(cache=True, inline="always")
def _free_accelerations(th, eff, phi, gam, pd, gd, l1, l2, z1, z2, c_pd, d_gd,
                        g_del, gdd_del, use_delay):
    """(phi_dd, gamma_dd) [rad/s^2] of the free motion: the 2 x 2 system of the
    inertias and apparent masses, solved by Cramer's rule."""
    s = math.sin(phi)
    c = math.cos(phi)
    r1, r2 = _motion_terms(th, eff, phi, pd, gd, s, c, l1, l2, z1, z2, c_pd, d_gd)
    a11 = th[P_I_MX] - th[P_C_PDD]
    a12 = c * th[P_I_MXZ]
    j_eff = th[P_I_MY] * s * s + th[P_I_MZ] * c * c - th[P_D_GDD]
    if use_delay:
        # The motor torque uses delayed signals, so the suspension terms do not cancel
        # within one instant: I_A stays on the left, the motor torque on the right.
        a22 = th[P_I_A] + j_eff
        r2 += ((th[P_I_A] - eff[E_DI_A]) * gdd_del
               + (th[P_K_G] - eff[E_DK_G]) * math.sin(g_del) - th[P_K_G] * math.sin(gam)
               + th[P_K_T] * (g_del - gam))
    else:
        # I_A gamma_dd, k_G sin(gamma) and k_T gamma cancel; only the residuals stay,
        # written as additions of exact zeros when off so the results are bit-identical.
        a22 = j_eff + eff[E_DI_A]
        r2 -= eff[E_DK_G] * math.sin(gam)
    det = a11 * a22 - a12 * a12
    pdd = (r1 * a22 - a12 * r2) / det
    gdd = (a11 * r2 - a12 * r1) / det
    return pdd, gdd


@njit(cache=True)
def rhs(th, pax, gax, cax, coef, k0, eff, x, cmu, mode,
        pr_phi, pr_gam, pr_pd, pr_gd, pr_pdd, pr_gdd, g_del, gdd_del, use_delay, dx, aux):
    """State derivative ``dx`` (10) and ``aux`` = (phi_dd, gamma_dd, M_phi_A, M_gamma_A).

    ``mode``: free motion, prescribed attitude (pr_* used), or stopped (attitude frozen).
    ``cmu`` is the blowing the model sees (dead time already applied). ``g_del``,
    ``gdd_del`` are the delayed gamma and gamma_dd of the cancellation, used when
    ``use_delay``.
    """
    phi, gam, pd, gd = attitude(mode, x[0], x[1], x[2], x[3], pr_phi, pr_gam, pr_pd, pr_gd)
    l1 = x[4]
    l2 = x[5]
    z1 = x[6]
    z2 = x[7]
    mas1, mas2, f1, f2 = eval_table(pax, gax, cax, coef, k0, phi, gam, cmu)
    mas1 = _bend(mas1, phi, pax[0], pax[pax.shape[0] - 1], eff[E_BEND_PHI])
    mas2 = _bend(mas2, gam, gax[0], gax[gax.shape[0] - 1], eff[E_BEND_GAMMA])
    acmu = abs(cmu)
    c_pd = th[P_C_PD] + eff[E_DCPD] * acmu
    d_gd = th[P_D_GD] + eff[E_DDGD] * acmu
    c_gd = th[P_C_GD]
    d_pd = th[P_D_PD]
    c_pdd = th[P_C_PDD]
    d_gdd = th[P_D_GDD]
    tphi = _lag_time(th[P_TAU_PHI], eff[E_HYST_PHI], pd, eff[E_HYST_V])
    tgam = _lag_time(th[P_TAU_GAMMA], eff[E_HYST_GAMMA], gd, eff[E_HYST_V])
    dx[4] = (mas1 - l1) / tphi
    dx[5] = (mas2 - l2) / tgam
    dx[6], dx[7], dx[8], dx[9] = _blowing_rates(f1, f2, z1, z2, x[8], x[9], th[P_TAU_L], th[P_TAU_N],
                                                eff[E_BLOW_WN], eff[E_BLOW_DAMPING])
    if mode == MODE_FREE:
        pdd, gdd = _free_accelerations(th, eff, phi, gam, pd, gd, l1, l2, z1, z2, c_pd, d_gd,
                                       g_del, gdd_del, use_delay)
        dx[0] = pd
        dx[1] = gd
        dx[2] = pdd
        dx[3] = gdd
    else:
        if mode == MODE_PRESCRIBED:
            pdd = pr_pdd
            gdd = pr_gdd
        else:
            pdd = 0.0
            gdd = 0.0
        dx[0] = 0.0
        dx[1] = 0.0
        dx[2] = 0.0
        dx[3] = 0.0
    aux[0] = pdd
    aux[1] = gdd
    aux[2] = l1 + z1 + c_pd * pd + c_gd * gd + c_pdd * pdd
    aux[3] = l2 + z2 + d_pd * pd + d_gd * gd + d_gdd * gdd


@njit(cache=True)
def rhs_free(th, pax, gax, cax, coef, k0, eff, x, cmu, dx):
    """Instantaneous free-motion derivative (no delays) for Python callers; returns aux."""
    aux = np.empty(4)
    rhs(th, pax, gax, cax, coef, k0, eff, x, cmu, MODE_FREE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, False, dx, aux)
    return aux


@njit(cache=True)
def input_at(u, t0, h, tq):
    """Linear interpolation of the uniform-grid input u at tq; u[0] before the start."""
    if tq <= t0:
        return u[0]
    r = (tq - t0) / h
    i = int(r)
    n = u.shape[0]
    if i >= n - 1:
        return u[n - 1]
    w = r - i
    return u[i] * (1.0 - w) + u[i + 1] * w


@njit(cache=True)
def at_stop(x, plim, glim):
    """Mechanical stops: if phi or gamma reached its limit, freeze the attitude there
    (clamped, rates zero) and return True."""
    if abs(x[0]) < plim and abs(x[1]) < glim:
        return False
    if abs(x[0]) >= plim:
        x[0] = math.copysign(plim, x[0])
    if abs(x[1]) >= glim:
        x[1] = math.copysign(glim, x[1])
    x[2] = 0.0
    x[3] = 0.0
    return True
