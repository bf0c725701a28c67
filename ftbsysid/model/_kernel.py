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
    if i > n - 2:
        i = n - 2
    if i < 0:
        i = 0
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
    if k > n - 2:
        k = n - 2
    if k < 0:
        k = 0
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
def _history_at(out, col, before, t0, h, tq, last):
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
            g_del = _history_at(out, 1, g0, t0, hg, tn - tau_c, n - 1)
            gdd_del = _history_at(out, 5, 0.0, t0, hg, tn - tau_c, n - 1)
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
            g_del = _history_at(out, 1, g0, t0, hg, tn + hh - tau_c, n)
            gdd_del = _history_at(out, 5, 0.0, t0, hg, tn + hh - tau_c, n)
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
            g_del = _history_at(out, 1, g0, t0, hg, tn + h - tau_c, n)
            gdd_del = _history_at(out, 5, 0.0, t0, hg, tn + h - tau_c, n)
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
