"""The derivative of one RK4 stage along the forward-sensitivity columns, compiled.

``sens_stage`` is dS = F_x S + F_p at one stage point of the free or stopped motion: the
state partials of the right-hand side (:mod:`.rhs`) with the effects that have no
history, and each column's direct term (a parameter, an effect field as ``V_EFFECT`` +
its index, or a table mode). The integrator that carries the columns through the RK4
steps is :mod:`.sensitivities`. Array layout: :mod:`.layout`.
"""


from __future__ import annotations

import math

from numba import njit

from .interp import eval_table, mode_values, table_grad
from .layout import (
    E_BEND_GAMMA,
    E_BEND_PHI,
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
    P_C_F,
    P_C_GD,
    P_C_PD,
    P_C_PDD,
    P_D_F,
    P_D_GD,
    P_D_GDD,
    P_D_PD,
    P_I_MX,
    P_I_MXZ,
    P_I_MY,
    P_I_MZ,
    P_TAU_GAMMA,
    P_TAU_L,
    P_TAU_N,
    P_TAU_PHI,
    V_EFFECT,
)
from .rhs import _lag_time

@njit(cache=True, inline="always")
def _needs_lag_values(vary, n_g, eff):
    """Whether the stage needs the lags' inputs (M^AS - lambda, F - zeta): a lag time
    constant or a hysteresis field is varied, or a hysteresis is on (its rate partial)."""
    if eff[E_HYST_PHI] != 0.0 or eff[E_HYST_GAMMA] != 0.0:
        return True
    for j in range(n_g):
        v = vary[j]
        if v == P_TAU_PHI or v == P_TAU_GAMMA or v == P_TAU_L or v == P_TAU_N:
            return True
        if v == V_EFFECT + E_HYST_PHI or v == V_EFFECT + E_HYST_GAMMA:
            return True
    return False


@njit(cache=True, inline="always")
def _motion_partials(th, eff, phi, gam, pd, gd, acmu):
    """The 2 x 2 system of the accelerations at one stage and its state partials, with
    the switched-on effects' terms (``rhs._motion_terms`` and ``_free_accelerations``).

    Returns (s, c, sc, a11, a12, a22, det, r1_phi, r2_phi, r1_pd, r1_gd, r2_pd, r2_gd,
    a12_phi, a22_phi, r2_gam): sin and cos of phi and their product, the matrix entries
    and determinant, and the partial derivatives of the right-hand sides r1, r2 and of
    the matrix entries with respect to the states.
    """
    imx = th[P_I_MX]
    imy = th[P_I_MY]
    imz = th[P_I_MZ]
    imxz = th[P_I_MXZ]
    s = math.sin(phi)
    c = math.cos(phi)
    sc = s * c
    c2s2 = c * c - s * s
    a11 = imx - th[P_C_PDD]
    a12 = c * imxz
    a22 = imy * s * s + imz * c * c - th[P_D_GDD] + eff[E_DI_A]
    det = a11 * a22 - a12 * a12
    r1_phi = -c2s2 * (imz - imy) * gd * gd
    r2_phi = -2.0 * c2s2 * (imy - imz) * pd * gd + pd * pd * c * imxz
    r1_pd = th[P_C_PD] + eff[E_DCPD] * acmu - th[P_C_F]
    r1_gd = th[P_C_GD] - 2.0 * sc * (imz - imy) * gd
    r2_pd = th[P_D_PD] - 2.0 * sc * (imy - imz) * gd + 2.0 * pd * s * imxz
    r2_gd = th[P_D_GD] + eff[E_DDGD] * acmu - th[P_D_F] - 2.0 * sc * (imy - imz) * pd
    r2_gam = 0.0
    if eff[E_COULOMB_ROLL] != 0.0:
        tv = math.tanh(pd / eff[E_COULOMB_VSCALE])
        r1_pd -= eff[E_COULOMB_ROLL] * (1.0 - tv * tv) / eff[E_COULOMB_VSCALE]
    if eff[E_COULOMB_GAMMA] != 0.0:
        tv = math.tanh(gd / eff[E_COULOMB_VSCALE])
        r2_gd -= eff[E_COULOMB_GAMMA] * (1.0 - tv * tv) / eff[E_COULOMB_VSCALE]
    if eff[E_TUBING_K_ROLL] != 0.0 and abs(phi) - eff[E_TUBING_PHI_T] > 0.0:
        r1_phi -= eff[E_TUBING_K_ROLL]
    if eff[E_DK_G] != 0.0:
        r2_gam = -eff[E_DK_G] * math.cos(gam)
    a12_phi = -s * imxz
    a22_phi = 2.0 * sc * (imy - imz)
    return (s, c, sc, a11, a12, a22, det, r1_phi, r2_phi, r1_pd, r1_gd, r2_pd, r2_gd,
            a12_phi, a22_phi, r2_gam)


@njit(cache=True, inline="always")
def _lag_sens(pi, dphi, dgam, dl1, dl2, dz1, dz2, tgv, taus, tau0, lag_in):
    """Rows 4 to 7 of a dS column: the four lags along (dphi, dgam, dl1 .. dz2), with the
    direct term of a varied time constant (``pi`` its packed index, -1 for none).
    ``tgv`` is the table gradient ``tg`` row by row, ``taus`` the four time constants
    in force (the hysteresis lengthens the first two), ``tau0`` the parameters tau_phi
    and tau_gamma, ``lag_in`` the four lag inputs minus states (M^AS - lambda, F - zeta)."""
    g00, g01, g10, g11, g20, g21, g30, g31 = tgv
    tphi, tgam, tl, tn = taus
    e4 = (g00 * dphi + g01 * dgam - dl1) / tphi
    e5 = (g10 * dphi + g11 * dgam - dl2) / tgam
    e6 = (g20 * dphi + g21 * dgam - dz1) / tl
    e7 = (g30 * dphi + g31 * dgam - dz2) / tn
    if pi == P_TAU_PHI:
        e4 -= lag_in[0] / (tphi * tau0[0])
    elif pi == P_TAU_GAMMA:
        e5 -= lag_in[1] / (tgam * tau0[1])
    elif pi == P_TAU_L:
        e6 -= lag_in[2] / (tl * tl)
    elif pi == P_TAU_N:
        e7 -= lag_in[3] / (tn * tn)
    return e4, e5, e6, e7


@njit(cache=True, inline="always")
def _effect_lag_terms(pi, eff, pd, gd, taus, tau0, lag_in, bends):
    """Direct terms of an effect field ``pi`` (a ``V_EFFECT`` code) in rows 4 and 5:
    the hysteresis factors and the static bends; zeros for any other column."""
    tphi, tgam = taus[0], taus[1]
    if pi == V_EFFECT + E_HYST_PHI:
        return -lag_in[0] / (tphi * tphi) * tau0[0] * 0.5 * (1.0 - math.tanh(pd / eff[E_HYST_V])), 0.0
    if pi == V_EFFECT + E_HYST_GAMMA:
        return 0.0, -lag_in[1] / (tgam * tgam) * tau0[1] * 0.5 * (1.0 - math.tanh(gd / eff[E_HYST_V]))
    if pi == V_EFFECT + E_BEND_PHI:
        return bends[0] * abs(bends[0]) / tphi, 0.0
    if pi == V_EFFECT + E_BEND_GAMMA:
        return 0.0, bends[1] * abs(bends[1]) / tgam
    return 0.0, 0.0


@njit(cache=True, inline="always")
def _hysteresis_rates(th, eff, pd, gd):
    """d tau_phi_eff / d phi_d and d tau_gamma_eff / d gamma_d of the hysteresis (zeros
    when off)."""
    hp = hg = 0.0
    if eff[E_HYST_PHI] != 0.0:
        tv = math.tanh(pd / eff[E_HYST_V])
        hp = -th[P_TAU_PHI] * eff[E_HYST_PHI] * 0.5 * (1.0 - tv * tv) / eff[E_HYST_V]
    if eff[E_HYST_GAMMA] != 0.0:
        tv = math.tanh(gd / eff[E_HYST_V])
        hg = -th[P_TAU_GAMMA] * eff[E_HYST_GAMMA] * 0.5 * (1.0 - tv * tv) / eff[E_HYST_V]
    return hp, hg


@njit(cache=True, inline="always")
def _direct_terms(pi, pd, gd, pdd, gdd, pt, eff, phi, gam, acmu):
    """Direct derivatives by parameter or effect field ``pi`` of (r1, r2, a11, a12, a22)
    and of the moments M_phi_A, M_gamma_A (dm1, dm2); zeros for any other index. I_A,
    k_G and k_T cancel (no delay) and the stop angles act only through the stop."""
    s, c, sc = pt[0], pt[1], pt[2]
    dr1 = dr2 = da11 = da12 = da22 = dm1 = dm2 = 0.0
    if pi >= V_EFFECT:
        e = pi - V_EFFECT
        if e == E_COULOMB_ROLL:
            dr1 = -math.tanh(pd / eff[E_COULOMB_VSCALE])
        elif e == E_COULOMB_GAMMA:
            dr2 = -math.tanh(gd / eff[E_COULOMB_VSCALE])
        elif e == E_TUBING_K_ROLL:
            ex = abs(phi) - eff[E_TUBING_PHI_T]
            if ex > 0.0:
                dr1 = -ex * math.copysign(1.0, phi)
        elif e == E_DI_A:
            da22 = 1.0
        elif e == E_DK_G:
            dr2 = -math.sin(gam)
        elif e == E_DCPD:
            dr1 = acmu * pd
            dm1 = acmu * pd
        elif e == E_DDGD:
            dr2 = acmu * gd
            dm2 = acmu * gd
    elif pi == P_C_PD:
        dr1 = pd
        dm1 = pd
    elif pi == P_C_GD:
        dr1 = gd
        dm1 = gd
    elif pi == P_C_PDD:
        da11 = -1.0
        dm1 = pdd
    elif pi == P_D_PD:
        dr2 = pd
        dm2 = pd
    elif pi == P_D_GD:
        dr2 = gd
        dm2 = gd
    elif pi == P_D_GDD:
        da22 = -1.0
        dm2 = gdd
    elif pi == P_C_F:
        dr1 = -pd
    elif pi == P_D_F:
        dr2 = -gd
    elif pi == P_I_MX:
        da11 = 1.0
    elif pi == P_I_MY:
        dr1 = sc * gd * gd
        dr2 = -2.0 * sc * pd * gd
        da22 = s * s
    elif pi == P_I_MZ:
        dr1 = -sc * gd * gd
        dr2 = 2.0 * sc * pd * gd
        da22 = c * c
    elif pi == P_I_MXZ:
        dr2 = pd * pd * s
        da12 = c
    return dr1, dr2, da11, da12, da22, dm1, dm2


@njit(cache=True, inline="always")
def _accel_sens(pt, dphi, dgam, dpd, dgd, dl1, dl2, dz1, dz2, pdd, gdd, dr1, dr2, da11, da12, da22):
    """Derivatives (dphi_dd, dgamma_dd) along one column: the 2 x 2 system differentiated,
    the direct terms (dr1 .. da22) plus the state partials times the column."""
    (_, _, _, a11, a12, a22, det, r1_phi, r2_phi, r1_pd, r1_gd, r2_pd, r2_gd,
     a12_phi, a22_phi, r2_gam) = pt
    dr1 += dl1 + dz1 + r1_phi * dphi + r1_pd * dpd + r1_gd * dgd
    dr2 += dl2 + dz2 + r2_phi * dphi + r2_gam * dgam + r2_pd * dpd + r2_gd * dgd
    da12 += a12_phi * dphi
    da22 += a22_phi * dphi
    q1 = dr1 - (da11 * pdd + da12 * gdd)
    q2 = dr2 - (da12 * pdd + da22 * gdd)
    dpdd = (q1 * a22 - a12 * q2) / det
    dgdd = (a11 * q2 - a12 * q1) / det
    return dpdd, dgdd


@njit(cache=True, inline="always")
def _moment_sens(dmp, dpd, dgd, dl1, dl2, dz1, dz2, dpdd, dgdd, dm1, dm2):
    """Derivatives of (M_phi_A, M_gamma_A) along one column; ``dmp`` the damping and
    apparent-mass parameters (C_pd, C_gd, C_pdd, D_pd, D_gd, D_gdd)."""
    c_pd, c_gd, c_pdd, d_pd, d_gd, d_gdd = dmp
    return (dl1 + dz1 + c_pd * dpd + c_gd * dgd + c_pdd * dpdd + dm1,
            dl2 + dz2 + d_pd * dpd + d_gd * dgd + d_gdd * dgdd + dm2)


@njit(cache=True)
def sens_stage(th, pax, gax, cax, coef, k0, eff, x, cmu, mode, S, vary, n_g, aux, dS, daux, want_aux, tg,
               mcoef, mv):
    """Derivative of the state derivative along the sensitivity columns ``S`` (8, nc):
    dS = F_x S + F_p (the F_p part only in the first ``n_g`` columns, parameter or
    effect field ``vary[j]`` for column j). ``aux`` holds phi_dd, gamma_dd of the same
    stage from :func:`rhs`. With ``want_aux`` also daux (4, nc): d(phi_dd, gamma_dd,
    M_phi_A, M_gamma_A). Columns n_g .. n_g + n_m - 1 are the table modes ``mcoef``
    (n_m, ...): a mode enters only through the lags' inputs, so its direct term is its
    moments at the stage point over the lag times. Free or stopped mode, the effects
    ``eff`` without a history; ``tg`` (4, 2) and ``mv`` (n_m, 4) are workspace."""
    free = mode == MODE_FREE
    pd = x[2] if free else 0.0
    gd = x[3] if free else 0.0
    acmu = abs(cmu)
    table_grad(pax, gax, cax, coef, k0, x[0], x[1], cmu, tg)
    # the static bends beyond the table's axes (rhs._bend): excess angles and slopes
    ep = x[0] - min(max(x[0], pax[0]), pax[pax.shape[0] - 1])
    eg = x[1] - min(max(x[1], gax[0]), gax[gax.shape[0] - 1])
    mas1 = mas2 = f1 = f2 = 0.0
    if _needs_lag_values(vary, n_g, eff):
        mas1, mas2, f1, f2 = eval_table(pax, gax, cax, coef, k0, x[0], x[1], cmu)
        mas1 += eff[E_BEND_PHI] * ep * abs(ep)
        mas2 += eff[E_BEND_GAMMA] * eg * abs(eg)
    tgv = (tg[0, 0] + 2.0 * eff[E_BEND_PHI] * abs(ep), tg[0, 1], tg[1, 0],
           tg[1, 1] + 2.0 * eff[E_BEND_GAMMA] * abs(eg), tg[2, 0], tg[2, 1], tg[3, 0], tg[3, 1])
    tau0 = (th[P_TAU_PHI], th[P_TAU_GAMMA])
    taus = (_lag_time(th[P_TAU_PHI], eff[E_HYST_PHI], pd, eff[E_HYST_V]),
            _lag_time(th[P_TAU_GAMMA], eff[E_HYST_GAMMA], gd, eff[E_HYST_V]), th[P_TAU_L], th[P_TAU_N])
    hp, hg = _hysteresis_rates(th, eff, pd, gd)
    lag_in = (mas1 - x[4], mas2 - x[5], f1 - x[6], f2 - x[7])
    bends = (ep, eg)
    dmp = (th[P_C_PD] + eff[E_DCPD] * acmu, th[P_C_GD], th[P_C_PDD], th[P_D_PD],
           th[P_D_GD] + eff[E_DDGD] * acmu, th[P_D_GDD])
    pdd = aux[0]
    gdd = aux[1]
    pt = _motion_partials(th, eff, x[0], x[1], pd, gd, acmu)
    n_m = mcoef.shape[0]
    if n_m:
        mode_values(pax, gax, cax, mcoef, k0, x[0], x[1], cmu, mv)
    for j in range(S.shape[1]):
        dphi, dgam, dpd, dgd = S[0, j], S[1, j], S[2, j], S[3, j]
        dl1, dl2, dz1, dz2 = S[4, j], S[5, j], S[6, j], S[7, j]
        pi = vary[j] if j < n_g else -1
        dS[4, j], dS[5, j], dS[6, j], dS[7, j] = _lag_sens(pi, dphi, dgam, dl1, dl2, dz1, dz2,
                                                           tgv, taus, tau0, lag_in)
        if pi >= V_EFFECT:
            e4, e5 = _effect_lag_terms(pi, eff, pd, gd, taus, tau0, lag_in, bends)
            dS[4, j] += e4
            dS[5, j] += e5
        if free and hp != 0.0:
            dS[4, j] -= lag_in[0] / (taus[0] * taus[0]) * hp * dpd
        if free and hg != 0.0:
            dS[5, j] -= lag_in[1] / (taus[1] * taus[1]) * hg * dgd
        if j >= n_g and j < n_g + n_m:
            dS[4, j] += mv[j - n_g, 0] / taus[0]
            dS[5, j] += mv[j - n_g, 1] / taus[1]
            dS[6, j] += mv[j - n_g, 2] / taus[2]
            dS[7, j] += mv[j - n_g, 3] / taus[3]
        dr1, dr2, da11, da12, da22, dm1, dm2 = _direct_terms(pi, pd, gd, pdd, gdd, pt, eff, x[0], x[1], acmu)
        if free:
            dpdd, dgdd = _accel_sens(pt, dphi, dgam, dpd, dgd, dl1, dl2, dz1, dz2, pdd, gdd,
                                     dr1, dr2, da11, da12, da22)
            dS[0, j] = dpd
            dS[1, j] = dgd
        else:
            dpdd = 0.0
            dgdd = 0.0
            dS[0, j] = 0.0
            dS[1, j] = 0.0
        dS[2, j] = dpdd
        dS[3, j] = dgdd
        if want_aux:
            daux[0, j] = dpdd
            daux[1, j] = dgdd
            daux[2, j], daux[3, j] = _moment_sens(dmp, dpd, dgd, dl1, dl2, dz1, dz2, dpdd, dgdd,
                                                  dm1, dm2)
