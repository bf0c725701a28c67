"""Interpolation of the packed static tables, compiled.

One rule everywhere (see ``ftbsysid.model.tables``): tensor-product cubic Hermite in phi
and gamma, continued linearly beyond the axes, piecewise linear in cmu and clamped to its
axis. The simulator, the sensitivities and ``StaticTables`` all call these functions, so
a table has one interpolant. Array layout: :mod:`ftbsysid.model.kernel.layout`.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def hermite_basis(ax, x):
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
def cmu_weights(cax, c):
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
def hermite_patch(coef, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1):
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
    i0, i1, pa0, pa1, pb0, pb1, _, _, _, _ = hermite_basis(pax, p)
    j0, j1, ga0, ga1, gb0, gb1, _, _, _, _ = hermite_basis(gax, g)
    k, kk, w = cmu_weights(cax, c)
    a1 = hermite_patch(coef, k0, 0, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
    a2 = hermite_patch(coef, k0, 1, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
    if k == k0 and w == 0.0:
        # cmu exactly at 0 (or the only node): no increment, and no rounding noise
        return a1, a2, 0.0, 0.0
    if k == kk:
        v1 = hermite_patch(coef, k, 0, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
        v2 = hermite_patch(coef, k, 1, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
    else:
        v1 = ((1.0 - w) * hermite_patch(coef, k, 0, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
              + w * hermite_patch(coef, kk, 0, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1))
        v2 = ((1.0 - w) * hermite_patch(coef, k, 1, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
              + w * hermite_patch(coef, kk, 1, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1))
    return a1, a2, v1 - a1, v2 - a2


@njit(cache=True)
def eval_points(pax, gax, cax, coef, k0, p, g, c, out):
    """Vectorised evaluation for Python: out[:, 0..9] per point.

    Columns: total M_phi, total M_gamma at cmu, dM_phi/dphi, dM_phi/dgamma,
    dM_gamma/dphi, dM_gamma/dgamma (total, at cmu), M_phi^AS, M_gamma^AS, F1, F2.
    """
    for n in range(p.shape[0]):
        i0, i1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1 = hermite_basis(pax, p[n])
        j0, j1, ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1 = hermite_basis(gax, g[n])
        k, kk, w = cmu_weights(cax, c[n])
        m1, m2, f1, f2 = eval_table(pax, gax, cax, coef, k0, p[n], g[n], c[n])
        for q in range(2):
            dp = ((1.0 - w) * hermite_patch(coef, k, q, i0, i1, j0, j1, pd0, pd1, pe0, pe1,
                                            ga0, ga1, gb0, gb1)
                  + w * hermite_patch(coef, kk, q, i0, i1, j0, j1, pd0, pd1, pe0, pe1,
                                      ga0, ga1, gb0, gb1))
            dg = ((1.0 - w) * hermite_patch(coef, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1,
                                            gd0, gd1, ge0, ge1)
                  + w * hermite_patch(coef, kk, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1,
                                      gd0, gd1, ge0, ge1))
            out[n, 2 + 2 * q] = dp
            out[n, 3 + 2 * q] = dg
        out[n, 0] = m1 + f1
        out[n, 1] = m2 + f2
        out[n, 6] = m1
        out[n, 7] = m2
        out[n, 8] = f1
        out[n, 9] = f2


@njit(cache=True)
def hermite_patch3(coef, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1,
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
    i0, i1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1 = hermite_basis(pax, p)
    j0, j1, ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1 = hermite_basis(gax, g)
    k, kk, w = cmu_weights(cax, c)
    for q in range(2):
        _, ap, ag = hermite_patch3(coef, k0, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1,
                            ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1)
        tg[q, 0] = ap
        tg[q, 1] = ag
        if k == k0 and w == 0.0:
            tg[2 + q, 0] = 0.0
            tg[2 + q, 1] = 0.0
        elif k == kk:
            _, vp, vg = hermite_patch3(coef, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1,
                                ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1)
            tg[2 + q, 0] = vp - ap
            tg[2 + q, 1] = vg - ag
        else:
            _, vp, vg = hermite_patch3(coef, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1,
                                ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1)
            _, up, ug = hermite_patch3(coef, kk, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, pd0, pd1, pe0, pe1,
                                ga0, ga1, gb0, gb1, gd0, gd1, ge0, ge1)
            tg[2 + q, 0] = (1.0 - w) * vp + w * up - ap
            tg[2 + q, 1] = (1.0 - w) * vg + w * ug - ag


@njit(cache=True)
def mode_values(pax, gax, cax, mcoef, k0, p, g, c, mv):
    """(M_phi^AS, M_gamma^AS, F1, F2) of every table mode at (p, g, c) into ``mv``
    (n_modes, 4) [N m]; ``mcoef`` (n_modes, ...) stacks the modes' packed node data on
    the table's axes, so the interpolation weights are computed once for all of them
    (the values :func:`eval_table` gives for each)."""
    i0, i1, pa0, pa1, pb0, pb1, _, _, _, _ = hermite_basis(pax, p)
    j0, j1, ga0, ga1, gb0, gb1, _, _, _, _ = hermite_basis(gax, g)
    k, kk, w = cmu_weights(cax, c)
    no_blowing = k == k0 and w == 0.0
    for m in range(mcoef.shape[0]):
        cf = mcoef[m]
        for q in range(2):
            a = hermite_patch(cf, k0, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1, ga0, ga1, gb0, gb1)
            mv[m, q] = a
            if no_blowing:
                mv[m, 2 + q] = 0.0
            elif k == kk:
                mv[m, 2 + q] = hermite_patch(cf, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1,
                                             ga0, ga1, gb0, gb1) - a
            else:
                v = ((1.0 - w) * hermite_patch(cf, k, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1,
                                               ga0, ga1, gb0, gb1)
                     + w * hermite_patch(cf, kk, q, i0, i1, j0, j1, pa0, pa1, pb0, pb1,
                                         ga0, ga1, gb0, gb1))
                mv[m, 2 + q] = v - a
