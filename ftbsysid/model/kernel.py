"""Compiled core: table interpolation, right-hand side and the RK4 loop.

Private; the public wrappers are in ``tables.py`` and ``simulate.py``. Everything here
takes plain arrays so numba can compile it once (``cache=True``).

Packed tables (see ``StaticTables.packed``): axes ``pax`` (phi), ``gax`` (gamma),
``cax`` (cmu), node data ``coef`` of shape (n_phi, n_gamma, n_cmu, 2, 4) holding, for
moment q (0 = M_phi, 1 = M_gamma), the value, d/dphi, d/dgamma and d2/dphi dgamma at
each node, and ``k0`` the index of cmu = 0.

Internal state (10): [phi, gamma, phi_d, gamma_d, lambda1, lambda2, zeta1, zeta2,
zeta1_d, zeta2_d]; the last two are used only by the second-order blowing effect.

Output rows (12 columns): phi, gamma, phi_d, gamma_d, phi_dd, gamma_dd, lambda1,
lambda2, zeta1, zeta2, M_phi_A, M_gamma_A.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import effects as _e

# Parameter-vector indices; must match params.PACKED_NAMES (checked in simulate.py).
P_C_PD = 0
P_C_GD = 1
P_C_PDD = 2
P_D_PD = 3
P_D_GD = 4
P_D_GDD = 5
P_TAU_PHI = 6
P_TAU_GAMMA = 7
P_TAU_L = 8
P_TAU_N = 9
P_C_F = 10
P_D_F = 11
P_I_MX = 12
P_I_MY = 13
P_I_MZ = 14
P_I_MXZ = 15
P_I_A = 16
P_K_G = 17
P_K_T = 18
P_PHI_LIMIT = 19
P_GAMMA_LIMIT = 20
N_PARAMS = 21

N_STATE = 10
N_OUT = 12

MODE_FREE = 0
MODE_PRESCRIBED = 1
MODE_STOPPED = 2

E_COULOMB_ROLL = _e.I_COULOMB_ROLL
E_COULOMB_GAMMA = _e.I_COULOMB_GAMMA
E_COULOMB_VSCALE = _e.I_COULOMB_VSCALE
E_TUBING_K_ROLL = _e.I_TUBING_K_ROLL
E_TUBING_PHI_T = _e.I_TUBING_PHI_T
E_DI_A = _e.I_DI_A
E_DK_G = _e.I_DK_G
E_TAU_C = _e.I_TAU_C
E_T_D = _e.I_T_D
E_BLOW_WN = _e.I_BLOW_WN
E_BLOW_DAMPING = _e.I_BLOW_DAMPING
E_DCPD = _e.I_DCPD_DCMU
E_DDGD = _e.I_DDGD_DCMU
E_HYST_PHI = _e.I_HYST_PHI
E_HYST_GAMMA = _e.I_HYST_GAMMA
E_HYST_V = _e.I_HYST_VSCALE
E_BEND_PHI = _e.I_BEND_PHI
E_BEND_GAMMA = _e.I_BEND_GAMMA


# ----------------------------------------------------------------------------- tables


@njit(cache=True)
def _basis(ax, x):
    """Cubic Hermite weights on axis ``ax`` at ``x``, extended linearly beyond the ends.

    Returns the left and right node indices, the four weights of (f_i, f_i+1, f'_i,
    f'_i+1) for the value, and the four for d/dx. Beyond an end the value is the edge
    value plus the edge slope times the excess (so the interpolant stays C1 there).
    A single-node axis gives a constant.
    """
    n = ax.shape[0]
    if n == 1:
        return 0, 0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    xc = min(max(x, ax[0]), ax[n - 1])
    e = x - xc
    i = np.searchsorted(ax, xc, side="right") - 1
    i = min(i, n - 2)
    i = max(i, 0)
    h = ax[i + 1] - ax[i]
    u = (xc - ax[i]) / h
    u2 = u * u
    u3 = u2 * u
    h00 = 2.0 * u3 - 3.0 * u2 + 1.0
    h01 = -2.0 * u3 + 3.0 * u2
    h10 = u3 - 2.0 * u2 + u
    h11 = u3 - u2
    d00 = (6.0 * u2 - 6.0 * u) / h
    d01 = -d00
    d10 = 3.0 * u2 - 4.0 * u + 1.0
    d11 = 3.0 * u2 - 2.0 * u
    return (i, i + 1, h00 + e * d00, h01 + e * d01, h * h10 + e * d10, h * h11 + e * d11,
            d00, d01, d10, d11)


@njit(cache=True)
def _cmu_weights(cax, c):
    """Piecewise-linear weights in cmu, clamped to the axis."""
    n = cax.shape[0]
    if n == 1:
        return 0, 0, 0.0
    cc = min(max(c, cax[0]), cax[n - 1])
    k = np.searchsorted(cax, cc, side="right") - 1
    k = min(k, n - 2)
    k = max(k, 0)
    w = (cc - cax[k]) / (cax[k + 1] - cax[k])
    return k, k + 1, w


@njit(cache=True)
def _patch(coef, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1):
    """Tensor-product Hermite combination of the node data of slice k, moment q."""
    c00 = coef[i0, j0, k, q]
    c01 = coef[i0, j1, k, q]
    c10 = coef[i1, j0, k, q]
    c11 = coef[i1, j1, k, q]
    return (pa0 * (ga0 * c00[0] + ga1 * c01[0] + gb0 * c00[2] + gb1 * c01[2])
            + pa1 * (ga0 * c10[0] + ga1 * c11[0] + gb0 * c10[2] + gb1 * c11[2])
            + pb0 * (ga0 * c00[1] + ga1 * c01[1] + gb0 * c00[3] + gb1 * c01[3])
            + pb1 * (ga0 * c10[1] + ga1 * c11[1] + gb0 * c10[3] + gb1 * c11[3]))


@njit(cache=True)
def eval_table(pax, gax, cax, coef, k0, p, g, c):
    """Return (M_phi^AS, M_gamma^AS, F1, F2) at (p, g, c) [N m]."""
    i0, i1, pa0, pa1, pb0, pb1, _, _, _, _ = _basis(pax, p)
    j0, j1, ga0, ga1, gb0, gb1, _, _, _, _ = _basis(gax, g)
    k, kk, w = _cmu_weights(cax, c)
    a1 = _patch(coef, k0, 0, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
    a2 = _patch(coef, k0, 1, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
    if k == k0 and w == 0.0:
        # cmu exactly at 0 (or the only node): no increment, and no rounding noise
        return a1, a2, 0.0, 0.0
    if k == kk:
        v1 = _patch(coef, k, 0, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
        v2 = _patch(coef, k, 1, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
    else:
        v1 = ((1.0 - w) * _patch(coef, k, 0, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
              + w * _patch(coef, kk, 0, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1))
        v2 = ((1.0 - w) * _patch(coef, k, 1, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
              + w * _patch(coef, kk, 1, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1))
    return a1, a2, v1 - a1, v2 - a2


@njit(cache=True)
def eval_points(pax, gax, cax, coef, k0, p, g, c, out):
    """Vectorised evaluation for Python: out[:, 0..9] per point.

    Columns: total M_phi, total M_gamma at cmu, dM_phi/dphi, dM_phi/dgamma,
    dM_gamma/dphi, dM_gamma/dgamma (total, at cmu), M_phi^AS, M_gamma^AS, F1, F2.
    """
    for n in range(p.shape[0]):
        i0, i1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1 = _basis(pax, p[n])
        j0, j1, ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1 = _basis(gax, g[n])
        k, kk, w = _cmu_weights(cax, c[n])
        m1, m2, f1, f2 = eval_table(pax, gax, cax, coef, k0, p[n], g[n], c[n])
        for q in range(2):
            dp = ((1.0 - w) * _patch(coef, k, q, i0, i1, j0, j1, pd0, pd1, pe0, pe1, ga0, ga1, gb0, gb1)
                  + w * _patch(coef, kk, q, i0, i1, j0, j1, pd0, pd1, pe0, pe1, ga0, ga1, gb0, gb1))
            dg = ((1.0 - w) * _patch(coef, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, gd0, gd1, ge0, ge1)
                  + w * _patch(coef, kk, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, gd0, gd1, ge0, ge1))
            out[n, 2 + 2 * q] = dp
            out[n, 3 + 2 * q] = dg
        out[n, 0] = m1 + f1
        out[n, 1] = m2 + f2
        out[n, 6] = m1
        out[n, 7] = m2
        out[n, 8] = f1
        out[n, 9] = f2


# ------------------------------------------------------------------ right-hand side


@njit(cache=True)
def rhs(th, pax, gax, cax, coef, k0, eff, x, cmu, mode,
        pr_phi, pr_gam, pr_pd, pr_gd, pr_pdd, pr_gdd, g_del, gdd_del, use_delay, dx, aux):
    """State derivative ``dx`` (10) and ``aux`` = (phi_dd, gamma_dd, M_phi_A, M_gamma_A).

    ``mode``: free motion, prescribed attitude (pr_* used), or stopped (attitude frozen).
    ``cmu`` is the blowing the model sees (dead time already applied). ``g_del``,
    ``gdd_del`` are the delayed gamma and gamma_dd of the cancellation, used when
    ``use_delay``.
    """
    if mode == MODE_FREE:
        phi = x[0]
        gam = x[1]
        pd = x[2]
        gd = x[3]
    elif mode == MODE_PRESCRIBED:
        phi = pr_phi
        gam = pr_gam
        pd = pr_pd
        gd = pr_gd
    else:
        phi = x[0]
        gam = x[1]
        pd = 0.0
        gd = 0.0
    l1 = x[4]
    l2 = x[5]
    z1 = x[6]
    z2 = x[7]

    mas1, mas2, f1, f2 = eval_table(pax, gax, cax, coef, k0, phi, gam, cmu)
    # static_extrapolation: bend beyond the covered range (zero excess inside)
    if eff[E_BEND_PHI] != 0.0:
        e = phi - min(max(phi, pax[0]), pax[pax.shape[0] - 1])
        mas1 += eff[E_BEND_PHI] * e * abs(e)
    if eff[E_BEND_GAMMA] != 0.0:
        e = gam - min(max(gam, gax[0]), gax[gax.shape[0] - 1])
        mas2 += eff[E_BEND_GAMMA] * e * abs(e)

    acmu = abs(cmu)
    c_pd = th[P_C_PD] + eff[E_DCPD] * acmu
    d_gd = th[P_D_GD] + eff[E_DDGD] * acmu
    c_gd = th[P_C_GD]
    d_pd = th[P_D_PD]
    c_pdd = th[P_C_PDD]
    d_gdd = th[P_D_GDD]

    tphi = th[P_TAU_PHI]
    tgam = th[P_TAU_GAMMA]
    if eff[E_HYST_PHI] != 0.0:
        tphi = tphi * (1.0 + eff[E_HYST_PHI] * 0.5 * (1.0 - math.tanh(pd / eff[E_HYST_V])))
    if eff[E_HYST_GAMMA] != 0.0:
        tgam = tgam * (1.0 + eff[E_HYST_GAMMA] * 0.5 * (1.0 - math.tanh(gd / eff[E_HYST_V])))
    dx[4] = (mas1 - l1) / tphi
    dx[5] = (mas2 - l2) / tgam

    wn = eff[E_BLOW_WN]
    if wn > 0.0:
        zz = eff[E_BLOW_DAMPING]
        dx[6] = x[8]
        dx[7] = x[9]
        dx[8] = wn * wn * (f1 - z1) - 2.0 * zz * wn * x[8]
        dx[9] = wn * wn * (f2 - z2) - 2.0 * zz * wn * x[9]
    else:
        dx[6] = (f1 - z1) / th[P_TAU_L]
        dx[7] = (f2 - z2) / th[P_TAU_N]
        dx[8] = 0.0
        dx[9] = 0.0

    if mode == MODE_FREE:
        s = math.sin(phi)
        c = math.cos(phi)
        imx = th[P_I_MX]
        imy = th[P_I_MY]
        imz = th[P_I_MZ]
        imxz = th[P_I_MXZ]
        # Everything but the accelerations, moved to the right-hand side.
        r1 = l1 + z1 + (c_pd - th[P_C_F]) * pd + c_gd * gd - s * c * (imz - imy) * gd * gd
        r2 = (l2 + z2 + d_pd * pd + (d_gd - th[P_D_F]) * gd
              - 2.0 * s * c * (imy - imz) * pd * gd + pd * pd * s * imxz)
        if eff[E_COULOMB_ROLL] != 0.0:
            r1 -= eff[E_COULOMB_ROLL] * math.tanh(pd / eff[E_COULOMB_VSCALE])
        if eff[E_COULOMB_GAMMA] != 0.0:
            r2 -= eff[E_COULOMB_GAMMA] * math.tanh(gd / eff[E_COULOMB_VSCALE])
        if eff[E_TUBING_K_ROLL] != 0.0:
            ex = abs(phi) - eff[E_TUBING_PHI_T]
            if ex > 0.0:
                r1 -= eff[E_TUBING_K_ROLL] * ex * math.copysign(1.0, phi)
        a11 = imx - c_pdd
        a12 = c * imxz
        j_eff = imy * s * s + imz * c * c - d_gdd
        if use_delay:
            # The motor torque uses delayed signals, so the suspension terms no longer
            # cancel inside one instant: keep I_A on the left, the motor on the right.
            a22 = th[P_I_A] + j_eff
            r2 += ((th[P_I_A] - eff[E_DI_A]) * gdd_del
                   + (th[P_K_G] - eff[E_DK_G]) * math.sin(g_del) - th[P_K_G] * math.sin(gam)
                   + th[P_K_T] * (g_del - gam))
        else:
            # I_A gamma_dd, k_G sin(gamma), k_T gamma cancelled; only the residuals stay
            # (written as additions of exact zeros when off: bit-identical results).
            a22 = j_eff + eff[E_DI_A]
            r2 -= eff[E_DK_G] * math.sin(gam)
        det = a11 * a22 - a12 * a12
        pdd = (r1 * a22 - a12 * r2) / det
        gdd = (a11 * r2 - a12 * r1) / det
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


# ----------------------------------------------------------------------- the loop


@njit(cache=True)
def _input_at(u, t0, h, tq):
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
def history_at(out, col, before, t0, h, tq, last):
    """Delayed value of output column ``col`` at tq, from rows 0..last only."""
    if tq <= t0 or last < 0:
        return before
    r = (tq - t0) / h
    i = int(r)
    if i >= last:
        return out[last, col]
    w = r - i
    return out[i, col] * (1.0 - w) + out[i + 1, col] * w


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


@njit(cache=True)
def store_row(out, n, x, aux):
    """Output row n from the state and the auxiliaries of ``rhs`` (columns 4, 5, 10,
    11); columns 0 to 3 (attitude and rates) are the caller's."""
    out[n, 4] = aux[0]
    out[n, 5] = aux[1]
    for i in range(4):
        out[n, 6 + i] = x[4 + i]
    out[n, 10] = aux[2]
    out[n, 11] = aux[3]


@njit(cache=True)
def simulate_into(th, pax, gax, cax, coef, k0, eff, t, cmu, x0, mode, pres, out):
    """Classical RK4 on the grid ``t``; fills ``out`` (N, 12); returns the stop index.

    Within a step the input is linearly interpolated (first-order hold: stages 2 and 3
    see the mean of the end values). In prescribed mode ``pres`` (N, 6) holds phi,
    gamma, phi_d, gamma_d, phi_dd, gamma_dd on the grid, also interpolated linearly.
    """
    n_t = t.shape[0]
    x = np.empty(N_STATE)
    for i in range(N_STATE):
        x[i] = x0[i]
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    xs = np.empty(N_STATE)
    aux = np.empty(4)
    t0 = t[0]
    hg = (t[n_t - 1] - t0) / (n_t - 1) if n_t > 1 else 1.0
    t_d = eff[E_T_D]
    tau_c = eff[E_TAU_C]
    use_delay = tau_c > 0.0
    g0 = x0[1]
    plim = th[P_PHI_LIMIT]
    glim = th[P_GAMMA_LIMIT]
    m = mode
    stop = -1
    if m == MODE_FREE and at_stop(x, plim, glim):
        m = MODE_STOPPED
        stop = 0
    g_del = 0.0
    gdd_del = 0.0
    p0 = 0.0
    p1 = 0.0
    p2 = 0.0
    p3 = 0.0
    p4 = 0.0
    p5 = 0.0
    for n in range(n_t):
        tn = t[n]
        # ---- stage 1 at t_n (also gives the outputs of row n)
        if t_d > 0.0:
            c1 = _input_at(cmu, t0, hg, tn - t_d)
        else:
            c1 = cmu[n]
        if use_delay:
            g_del = history_at(out, 1, g0, t0, hg, tn - tau_c, n - 1)
            gdd_del = history_at(out, 5, 0.0, t0, hg, tn - tau_c, n - 1)
        if m == MODE_PRESCRIBED:
            p0 = pres[n, 0]
            p1 = pres[n, 1]
            p2 = pres[n, 2]
            p3 = pres[n, 3]
            p4 = pres[n, 4]
            p5 = pres[n, 5]
        rhs(th, pax, gax, cax, coef, k0, eff, x, c1, m, p0, p1, p2, p3, p4, p5,
            g_del, gdd_del, use_delay, k1, aux)
        if m == MODE_PRESCRIBED:
            out[n, 0] = p0
            out[n, 1] = p1
            out[n, 2] = p2
            out[n, 3] = p3
        else:
            out[n, 0] = x[0]
            out[n, 1] = x[1]
            out[n, 2] = x[2]
            out[n, 3] = x[3]
        store_row(out, n, x, aux)
        if n == n_t - 1:
            break
        h = t[n + 1] - tn
        hh = 0.5 * h
        # ---- stages 2 and 3 at the midpoint
        if t_d > 0.0:
            cm = _input_at(cmu, t0, hg, tn + hh - t_d)
            c4 = _input_at(cmu, t0, hg, tn + h - t_d)
        else:
            cm = 0.5 * (cmu[n] + cmu[n + 1])
            c4 = cmu[n + 1]
        if use_delay:
            g_del = history_at(out, 1, g0, t0, hg, tn + hh - tau_c, n)
            gdd_del = history_at(out, 5, 0.0, t0, hg, tn + hh - tau_c, n)
        if m == MODE_PRESCRIBED:
            p0 = 0.5 * (pres[n, 0] + pres[n + 1, 0])
            p1 = 0.5 * (pres[n, 1] + pres[n + 1, 1])
            p2 = 0.5 * (pres[n, 2] + pres[n + 1, 2])
            p3 = 0.5 * (pres[n, 3] + pres[n + 1, 3])
            p4 = 0.5 * (pres[n, 4] + pres[n + 1, 4])
            p5 = 0.5 * (pres[n, 5] + pres[n + 1, 5])
        for i in range(N_STATE):
            xs[i] = x[i] + hh * k1[i]
        rhs(th, pax, gax, cax, coef, k0, eff, xs, cm, m, p0, p1, p2, p3, p4, p5,
            g_del, gdd_del, use_delay, k2, aux)
        for i in range(N_STATE):
            xs[i] = x[i] + hh * k2[i]
        rhs(th, pax, gax, cax, coef, k0, eff, xs, cm, m, p0, p1, p2, p3, p4, p5,
            g_del, gdd_del, use_delay, k3, aux)
        # ---- stage 4 at t_n+1
        if use_delay:
            g_del = history_at(out, 1, g0, t0, hg, tn + h - tau_c, n)
            gdd_del = history_at(out, 5, 0.0, t0, hg, tn + h - tau_c, n)
        if m == MODE_PRESCRIBED:
            p0 = pres[n + 1, 0]
            p1 = pres[n + 1, 1]
            p2 = pres[n + 1, 2]
            p3 = pres[n + 1, 3]
            p4 = pres[n + 1, 4]
            p5 = pres[n + 1, 5]
        for i in range(N_STATE):
            xs[i] = x[i] + h * k3[i]
        rhs(th, pax, gax, cax, coef, k0, eff, xs, c4, m, p0, p1, p2, p3, p4, p5,
            g_del, gdd_del, use_delay, k4, aux)
        h6 = h / 6.0
        for i in range(N_STATE):
            x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        # ---- mechanical stops: freeze the attitude at the stop
        if m == MODE_FREE and at_stop(x, plim, glim):
            m = MODE_STOPPED
            stop = n + 1
    return stop


@njit(cache=True)
def simulate_batch(thetas, pax, gax, cax, coef, k0, eff, t_cat, cmu_cat, offsets, x0s,
                   out, stops):
    """Free runs for several parameter vectors and several runs in one call.

    ``thetas`` (m, 21); run r occupies rows offsets[r]:offsets[r+1] of ``t_cat``,
    ``cmu_cat`` and of ``out[j]`` (m, N_total, 12); ``x0s`` (n_runs, 10);
    ``stops`` (m, n_runs).
    """
    dummy = np.zeros((1, 6))
    for j in range(thetas.shape[0]):
        for r in range(offsets.shape[0] - 1):
            a = offsets[r]
            b = offsets[r + 1]
            stops[j, r] = simulate_into(thetas[j], pax, gax, cax, coef, k0, eff,
                                        t_cat[a:b], cmu_cat[a:b], x0s[r], MODE_FREE,
                                        dummy, out[j, a:b])


@njit(cache=True)
def rhs_free(th, pax, gax, cax, coef, k0, eff, x, cmu, dx):
    """Instantaneous free-motion derivative (no delays) for Python callers; returns aux."""
    aux = np.empty(4)
    rhs(th, pax, gax, cax, coef, k0, eff, x, cmu, MODE_FREE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, False, dx, aux)
    return aux


# ------------------------------------------------ forward sensitivities, long steps
#
# ``simulate_sens_into`` integrates the same model as ``simulate_into`` (no effects) and,
# optionally, the derivatives of its discrete solution with respect to chosen parameters
# and to the initial attitude and rates. The derivatives are those of the RK4 map itself
# (each stage differentiated: dk = F_x(x_s) S_s + F_p(x_s) with S_s the sensitivity at
# the stage point), so they equal the limit of finite differences of the simulated
# outputs, not just the sensitivities of the exact solution.


@njit(cache=True)
def _patch3(coef, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1,
            ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1):
    """Value, d/dphi and d/dgamma of the Hermite patch of slice k, moment q."""
    c00 = coef[i0, j0, k, q]
    c01 = coef[i0, j1, k, q]
    c10 = coef[i1, j0, k, q]
    c11 = coef[i1, j1, k, q]
    g0v = ga0 * c00[0] + ga1 * c01[0] + gb0 * c00[2] + gb1 * c01[2]
    g1v = ga0 * c10[0] + ga1 * c11[0] + gb0 * c10[2] + gb1 * c11[2]
    g0p = ga0 * c00[1] + ga1 * c01[1] + gb0 * c00[3] + gb1 * c01[3]
    g1p = ga0 * c10[1] + ga1 * c11[1] + gb0 * c10[3] + gb1 * c11[3]
    h0v = gd0 * c00[0] + gd1 * c01[0] + ge0 * c00[2] + ge1 * c01[2]
    h1v = gd0 * c10[0] + gd1 * c11[0] + ge0 * c10[2] + ge1 * c11[2]
    h0p = gd0 * c00[1] + gd1 * c01[1] + ge0 * c00[3] + ge1 * c01[3]
    h1p = gd0 * c10[1] + gd1 * c11[1] + ge0 * c10[3] + ge1 * c11[3]
    v = pa0 * g0v + pa1 * g1v + pb0 * g0p + pb1 * g1p
    dp = pd0 * g0v + pd1 * g1v + pe0 * g0p + pe1 * g1p
    dg = pa0 * h0v + pa1 * h1v + pb0 * h0p + pb1 * h1p
    return v, dp, dg


@njit(cache=True)
def table_grad(pax, gax, cax, coef, k0, p, g, c, tg):
    """d/dphi and d/dgamma of (M_phi^AS, M_gamma^AS, F1, F2) at (p, g, c) into
    ``tg`` (4, 2); the same interpolant as :func:`eval_table` (values not returned)."""
    i0, i1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1 = _basis(pax, p)
    j0, j1, ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1 = _basis(gax, g)
    k, kk, w = _cmu_weights(cax, c)
    for q in range(2):
        _, ap, ag = _patch3(coef, k0, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1,
                            ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1)
        tg[q, 0] = ap
        tg[q, 1] = ag
        if k == k0 and w == 0.0:
            tg[2 + q, 0] = 0.0
            tg[2 + q, 1] = 0.0
        elif k == kk:
            _, vp, vg = _patch3(coef, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1,
                                ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1)
            tg[2 + q, 0] = vp - ap
            tg[2 + q, 1] = vg - ag
        else:
            _, vp, vg = _patch3(coef, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1,
                                ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1)
            _, up, ug = _patch3(coef, kk, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1,
                                ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1)
            tg[2 + q, 0] = (1.0 - w) * vp + w * up - ap
            tg[2 + q, 1] = (1.0 - w) * vg + w * ug - ag


@njit(cache=True)
def _sens_stage(th, pax, gax, cax, coef, k0, x, cmu, mode, S, vary, n_g, aux, dS, daux, want_aux, tg):
    """Derivative of the state derivative along the sensitivity columns ``S`` (8, nc):
    dS = F_x S + F_p (the F_p part only in the first ``n_g`` columns, parameter
    ``vary[j]`` for column j). ``aux`` holds phi_dd, gamma_dd of the same stage from
    :func:`rhs`. With ``want_aux`` also daux (4, nc): d(phi_dd, gamma_dd, M_phi_A,
    M_gamma_A). Free or stopped mode, no effects."""
    nc = S.shape[1]
    phi = x[0]
    gam = x[1]
    free = mode == MODE_FREE
    pd = x[2] if free else 0.0
    gd = x[3] if free else 0.0
    l1 = x[4]
    l2 = x[5]
    z1 = x[6]
    z2 = x[7]
    table_grad(pax, gax, cax, coef, k0, phi, gam, cmu, tg)
    need_mas = False
    for j in range(n_g):
        if vary[j] == P_TAU_PHI or vary[j] == P_TAU_GAMMA or vary[j] == P_TAU_L or vary[j] == P_TAU_N:
            need_mas = True
    mas1 = 0.0
    mas2 = 0.0
    f1 = 0.0
    f2 = 0.0
    if need_mas:
        mas1, mas2, f1, f2 = eval_table(pax, gax, cax, coef, k0, phi, gam, cmu)
    tphi = th[P_TAU_PHI]
    tgam = th[P_TAU_GAMMA]
    tl = th[P_TAU_L]
    tn = th[P_TAU_N]
    pdd = aux[0]
    gdd = aux[1]
    c_pd = th[P_C_PD]
    c_gd = th[P_C_GD]
    c_pdd = th[P_C_PDD]
    d_pd = th[P_D_PD]
    d_gd = th[P_D_GD]
    d_gdd = th[P_D_GDD]
    imx = th[P_I_MX]
    imy = th[P_I_MY]
    imz = th[P_I_MZ]
    imxz = th[P_I_MXZ]
    s = math.sin(phi)
    c = math.cos(phi)
    sc = s * c
    c2s2 = c * c - s * s
    a11 = imx - c_pdd
    a12 = c * imxz
    a22 = imy * s * s + imz * c * c - d_gdd
    det = a11 * a22 - a12 * a12
    # partial derivatives of r1, r2 (the right-hand sides of the 2 x 2 system) and of
    # the matrix entries with respect to the states
    r1_phi = -c2s2 * (imz - imy) * gd * gd
    r2_phi = -2.0 * c2s2 * (imy - imz) * pd * gd + pd * pd * c * imxz
    r1_pd = c_pd - th[P_C_F]
    r1_gd = c_gd - 2.0 * sc * (imz - imy) * gd
    r2_pd = d_pd - 2.0 * sc * (imy - imz) * gd + 2.0 * pd * s * imxz
    r2_gd = d_gd - th[P_D_F] - 2.0 * sc * (imy - imz) * pd
    a12_phi = -s * imxz
    a22_phi = 2.0 * sc * (imy - imz)
    for j in range(nc):
        dphi = S[0, j]
        dgam = S[1, j]
        dpd = S[2, j]
        dgd = S[3, j]
        dl1 = S[4, j]
        dl2 = S[5, j]
        dz1 = S[6, j]
        dz2 = S[7, j]
        e4 = (tg[0, 0] * dphi + tg[0, 1] * dgam - dl1) / tphi
        e5 = (tg[1, 0] * dphi + tg[1, 1] * dgam - dl2) / tgam
        e6 = (tg[2, 0] * dphi + tg[2, 1] * dgam - dz1) / tl
        e7 = (tg[3, 0] * dphi + tg[3, 1] * dgam - dz2) / tn
        # direct parameter terms
        dr1 = 0.0
        dr2 = 0.0
        da11 = 0.0
        da12 = 0.0
        da22 = 0.0
        dm1 = 0.0
        dm2 = 0.0
        if j < n_g:
            pi = vary[j]
            if pi == P_C_PD:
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
            elif pi == P_TAU_PHI:
                e4 -= (mas1 - l1) / (tphi * tphi)
            elif pi == P_TAU_GAMMA:
                e5 -= (mas2 - l2) / (tgam * tgam)
            elif pi == P_TAU_L:
                e6 -= (f1 - z1) / (tl * tl)
            elif pi == P_TAU_N:
                e7 -= (f2 - z2) / (tn * tn)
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
            # I_A, k_G, k_T cancel (no delay), the limits act only through the stop
        dS[4, j] = e4
        dS[5, j] = e5
        dS[6, j] = e6
        dS[7, j] = e7
        if free:
            dr1 += dl1 + dz1 + r1_phi * dphi + r1_pd * dpd + r1_gd * dgd
            dr2 += dl2 + dz2 + r2_phi * dphi + r2_pd * dpd + r2_gd * dgd
            da12 += a12_phi * dphi
            da22 += a22_phi * dphi
            q1 = dr1 - (da11 * pdd + da12 * gdd)
            q2 = dr2 - (da12 * pdd + da22 * gdd)
            dpdd = (q1 * a22 - a12 * q2) / det
            dgdd = (a11 * q2 - a12 * q1) / det
            dS[0, j] = dpd
            dS[1, j] = dgd
            dS[2, j] = dpdd
            dS[3, j] = dgdd
        else:
            dpdd = 0.0
            dgdd = 0.0
            dS[0, j] = 0.0
            dS[1, j] = 0.0
            dS[2, j] = 0.0
            dS[3, j] = 0.0
        if want_aux:
            daux[0, j] = dpdd
            daux[1, j] = dgdd
            daux[2, j] = dl1 + dz1 + c_pd * dpd + c_gd * dgd + c_pdd * dpdd + dm1
            daux[3, j] = dl2 + dz2 + d_pd * dpd + d_gd * dgd + d_gdd * dgdd + dm2


@njit(cache=True)
def _store_sens(sout, n, S, daux, cols):
    """Sensitivities of the output columns ``cols`` at row n (see ``store_row``)."""
    for ci in range(cols.shape[0]):
        col = cols[ci]
        for j in range(S.shape[1]):
            if col < 4:
                v = S[col, j]
            elif col == 4:
                v = daux[0, j]
            elif col == 5:
                v = daux[1, j]
            elif col < 10:
                v = S[col - 2, j]
            else:
                v = daux[col - 8, j]
            sout[n, ci, j] = v


@njit(cache=True)
def _constant(u, a, b):
    """True when u[a..b] (inclusive) are all equal."""
    for i in range(a + 1, b + 1):
        if u[i] != u[a]:
            return False
    return True


@njit(cache=True)
def simulate_sens_into(th, pax, gax, cax, coef, k0, t, cmu, x0, kmax, S0, vary, cols, out, sout):
    """Free motion (no effects) with RK4 steps of up to ``kmax`` grid intervals, and
    optionally forward sensitivities; fills ``out`` (N, 12); returns the stop index.

    With ``kmax`` = 1 every step is one grid interval and ``out`` is what
    :func:`simulate_into` gives (same operations). With ``kmax`` > 1 a step spans
    ``kmax`` intervals where the input is constant over it and the step does not reach
    a stop; elsewhere (input changing, a stop crossed, the end of the grid) one
    interval at a time, so the stops are found on the grid exactly as before. Rows
    inside a long step: the states (columns 0-3, 6-9) by cubic Hermite interpolation
    between the step's ends (values and derivatives), accelerations and moments
    (4, 5, 10, 11) linearly; only the end rows have the exact ones.

    ``S0`` (8, nc): initial sensitivities (d x0 / d column); columns j < len(vary) are
    parameter vary[j] (packed index), the rest initial-condition directions (no direct
    term). ``sout`` (N, len(cols), nc) receives d out[:, cols] / d column. nc = 0:
    no sensitivities.
    """
    n_t = t.shape[0]
    nc = S0.shape[1]
    n_g = vary.shape[0]
    x = np.empty(N_STATE)
    for i in range(N_STATE):
        x[i] = x0[i]
    xa = np.empty(N_STATE)
    k1 = np.empty(N_STATE)
    k1a = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    xs = np.empty(N_STATE)
    aux = np.empty(4)
    auxa = np.empty(4)
    aux_s = np.empty(4)
    S = np.empty((8, nc))
    Sa = np.empty((8, nc))
    Ss = np.empty((8, nc))
    d1 = np.empty((8, nc))
    d1a = np.empty((8, nc))
    d2 = np.empty((8, nc))
    d3 = np.empty((8, nc))
    d4 = np.empty((8, nc))
    daux = np.empty((4, nc))
    tg = np.empty((4, 2))
    for i in range(8):
        for j in range(nc):
            S[i, j] = S0[i, j]
    plim = th[P_PHI_LIMIT]
    glim = th[P_GAMMA_LIMIT]
    eff0 = np.zeros(18)
    m = MODE_FREE
    stop = -1
    if _clamp_sens(x, S, plim, glim):
        m = MODE_STOPPED
        stop = 0
    h = (t[n_t - 1] - t[0]) / (n_t - 1) if n_t > 1 else 1.0
    # stage 1 at row 0
    rhs(th, pax, gax, cax, coef, k0, eff0, x, cmu[0], m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, False, k1, aux)
    if nc:
        _sens_stage(th, pax, gax, cax, coef, k0, x, cmu[0], m, S, vary, n_g, aux, d1, daux, True, tg)
        _store_sens(sout, 0, S, daux, cols)
    for i in range(4):
        out[0, i] = x[i]
    store_row(out, 0, x, aux)
    n = 0
    while n < n_t - 1:
        kk = kmax
        if n + kk > n_t - 1:
            kk = 1
        if kk > 1 and not _constant(cmu, n, n + kk):
            kk = 1
        # keep the start of the step
        for i in range(N_STATE):
            xa[i] = x[i]
            k1a[i] = k1[i]
        for i in range(4):
            auxa[i] = aux[i]
        for i in range(8):
            for j in range(nc):
                Sa[i, j] = S[i, j]
                d1a[i, j] = d1[i, j]
        while True:
            hs = kk * (t[n + 1] - t[n]) if kk == 1 else kk * h
            hh = 0.5 * hs
            if kk == 1:
                cm = 0.5 * (cmu[n] + cmu[n + 1])
                c4 = cmu[n + 1]
            else:
                cm = cmu[n]
                c4 = cmu[n]
            for i in range(N_STATE):
                xs[i] = xa[i] + hh * k1a[i]
            rhs(th, pax, gax, cax, coef, k0, eff0, xs, cm, m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                0.0, 0.0, False, k2, aux_s)
            if nc:
                for i in range(8):
                    for j in range(nc):
                        Ss[i, j] = Sa[i, j] + hh * d1a[i, j]
                _sens_stage(th, pax, gax, cax, coef, k0, xs, cm, m, Ss, vary, n_g, aux_s, d2, daux, False, tg)
            for i in range(N_STATE):
                xs[i] = xa[i] + hh * k2[i]
            rhs(th, pax, gax, cax, coef, k0, eff0, xs, cm, m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                0.0, 0.0, False, k3, aux_s)
            if nc:
                for i in range(8):
                    for j in range(nc):
                        Ss[i, j] = Sa[i, j] + hh * d2[i, j]
                _sens_stage(th, pax, gax, cax, coef, k0, xs, cm, m, Ss, vary, n_g, aux_s, d3, daux, False, tg)
            for i in range(N_STATE):
                xs[i] = xa[i] + hs * k3[i]
            rhs(th, pax, gax, cax, coef, k0, eff0, xs, c4, m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                0.0, 0.0, False, k4, aux_s)
            if nc:
                for i in range(8):
                    for j in range(nc):
                        Ss[i, j] = Sa[i, j] + hs * d3[i, j]
                _sens_stage(th, pax, gax, cax, coef, k0, xs, c4, m, Ss, vary, n_g, aux_s, d4, daux, False, tg)
            h6 = hs / 6.0
            for i in range(N_STATE):
                x[i] = xa[i] + h6 * (k1a[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if kk > 1 and m == MODE_FREE and _reaches_stop(xa, x, kk, hs, plim, glim):
                kk = 1  # a stop inside the long step: find it on the grid
                continue
            break
        for i in range(8):
            for j in range(nc):
                S[i, j] = Sa[i, j] + h6 * (d1a[i, j] + 2.0 * d2[i, j] + 2.0 * d3[i, j] + d4[i, j])
        nn = n + kk
        if m == MODE_FREE and _clamp_sens(x, S, plim, glim):
            m = MODE_STOPPED
            stop = nn
        # stage 1 at the end of the step (also the next step's first stage)
        rhs(th, pax, gax, cax, coef, k0, eff0, x, cmu[nn], m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, False, k1, aux)
        if nc:
            _sens_stage(th, pax, gax, cax, coef, k0, x, cmu[nn], m, S, vary, n_g, aux, d1, daux, True, tg)
            _store_sens(sout, nn, S, daux, cols)
        for i in range(4):
            out[nn, i] = x[i]
        store_row(out, nn, x, aux)
        # rows inside a long step
        for r in range(1, kk):
            u = r / kk
            u2 = u * u
            u3 = u2 * u
            w00 = 2.0 * u3 - 3.0 * u2 + 1.0
            w01 = 1.0 - w00
            w10 = hs * (u3 - 2.0 * u2 + u)
            w11 = hs * (u3 - u2)
            row = n + r
            for i in range(8):
                v = w00 * xa[i] + w01 * x[i] + w10 * k1a[i] + w11 * k1[i]
                out[row, i if i < 4 else i + 2] = v
            out[row, 4] = (1.0 - u) * auxa[0] + u * aux[0]
            out[row, 5] = (1.0 - u) * auxa[1] + u * aux[1]
            out[row, 10] = (1.0 - u) * auxa[2] + u * aux[2]
            out[row, 11] = (1.0 - u) * auxa[3] + u * aux[3]
            if nc:
                for ci in range(cols.shape[0]):
                    col = cols[ci]
                    if col < 4 or (col >= 6 and col < 10):
                        i = col if col < 4 else col - 2
                        for j in range(nc):
                            sout[row, ci, j] = (w00 * Sa[i, j] + w01 * S[i, j]
                                                + w10 * d1a[i, j] + w11 * d1[i, j])
                    else:
                        for j in range(nc):
                            sout[row, ci, j] = (1.0 - u) * sout[n, ci, j] + u * sout[nn, ci, j]
        n = nn
    return stop


@njit(cache=True)
def _reaches_stop(xa, x, kk, hs, plim, glim):
    """Whether phi or gamma reaches its stop at the end of a long step or on a grid
    row inside it (cubic Hermite between the ends; the slopes are the rates)."""
    if abs(x[0]) >= plim or abs(x[1]) >= glim:
        return True
    for r in range(1, kk):
        u = r / kk
        u2 = u * u
        u3 = u2 * u
        w00 = 2.0 * u3 - 3.0 * u2 + 1.0
        w01 = 1.0 - w00
        w10 = hs * (u3 - 2.0 * u2 + u)
        w11 = hs * (u3 - u2)
        if abs(w00 * xa[0] + w01 * x[0] + w10 * xa[2] + w11 * x[2]) >= plim:
            return True
        if abs(w00 * xa[1] + w01 * x[1] + w10 * xa[3] + w11 * x[3]) >= glim:
            return True
    return False


@njit(cache=True)
def _clamp_sens(x, S, plim, glim):
    """:func:`at_stop` with the sensitivities: a clamped coordinate and both rates no
    longer depend on anything."""
    hit_p = abs(x[0]) >= plim
    hit_g = abs(x[1]) >= glim
    if not at_stop(x, plim, glim):
        return False
    for j in range(S.shape[1]):
        if hit_p:
            S[0, j] = 0.0
        if hit_g:
            S[1, j] = 0.0
        S[2, j] = 0.0
        S[3, j] = 0.0
    return True


@njit(cache=True)
def simulate_sens_batch(th, pax, gax, cax, coef, k0, t_cat, cmu_cat, offsets, x0s, kmax, vary,
                        n_ic, cols, out, sout, stops):
    """All runs for one parameter vector, with sensitivities to the parameters
    ``vary`` (shared columns 0..n_g-1) and, when ``n_ic`` = 4, to the run's own
    initial phi, gamma, phi_d, gamma_d (columns n_g..n_g+3; the lags start steady at
    the initial attitude, so their initial sensitivities are the table's slopes there).
    ``out`` (N_total, 12), ``sout`` (N_total, len(cols), n_g + n_ic), ``stops`` (n_runs,).
    """
    n_g = vary.shape[0]
    nc = n_g + n_ic
    S0 = np.zeros((8, nc))
    tg = np.empty((4, 2))
    for r in range(offsets.shape[0] - 1):
        a = offsets[r]
        b = offsets[r + 1]
        for i in range(8):
            for j in range(nc):
                S0[i, j] = 0.0
        if n_ic:
            table_grad(pax, gax, cax, coef, k0, x0s[r, 0], x0s[r, 1], cmu_cat[a], tg)
            for q in range(2):  # phi0, gamma0
                S0[q, n_g + q] = 1.0
                for i in range(4):
                    S0[4 + i, n_g + q] = tg[i, q]
            S0[2, n_g + 2] = 1.0
            S0[3, n_g + 3] = 1.0
        stops[r] = simulate_sens_into(th, pax, gax, cax, coef, k0, t_cat[a:b], cmu_cat[a:b], x0s[r],
                                      kmax, S0, vary, cols, out[a:b], sout[a:b])
