"""Classical RK4 on the caller's grid, compiled: one run, or many in one call.

Within a step the input is linearly interpolated (first-order hold: the two midpoint
stages see the mean of the end values); the dead time and the cancellation delay read
the input and the run's own output history on the grid. Output row n holds the state at
t[n] and the accelerations and moments of the stage-1 evaluation there. Array layout:
:mod:`ftbsysid.model.kernel.layout`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .layout import (
    E_T_D,
    E_TAU_C,
    MODE_FREE,
    MODE_PRESCRIBED,
    MODE_STOPPED,
    N_STATE,
    P_GAMMA_LIMIT,
    P_PHI_LIMIT,
)
from .rhs import at_stop, input_at, rhs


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
def store_row(out, n, x, aux):
    """Output row n from the state and the auxiliaries of ``rhs`` (columns 4, 5, 10,
    11); columns 0 to 3 (attitude and rates) are the caller's."""
    out[n, 4] = aux[0]
    out[n, 5] = aux[1]
    for i in range(4):
        out[n, 6 + i] = x[4 + i]
    out[n, 10] = aux[2]
    out[n, 11] = aux[3]


@njit(cache=True, inline="always")
def _delayed(out, g0, t0, h, tq, last):
    """Delayed gamma and gamma_dd of the cancellation at tq (held: g0 and 0 before)."""
    return (history_at(out, 1, g0, t0, h, tq, last),
            history_at(out, 5, 0.0, t0, h, tq, last))


@njit(cache=True, inline="always")
def _prescribed_row(pres, n):
    """The six prescribed signals (phi, gamma, rates, accelerations) at row n."""
    return pres[n, 0], pres[n, 1], pres[n, 2], pres[n, 3], pres[n, 4], pres[n, 5]


@njit(cache=True, inline="always")
def _prescribed_mid(pres, n):
    """The six prescribed signals midway between rows n and n + 1 (linear)."""
    return (0.5 * (pres[n, 0] + pres[n + 1, 0]), 0.5 * (pres[n, 1] + pres[n + 1, 1]),
            0.5 * (pres[n, 2] + pres[n + 1, 2]), 0.5 * (pres[n, 3] + pres[n + 1, 3]),
            0.5 * (pres[n, 4] + pres[n + 1, 4]), 0.5 * (pres[n, 5] + pres[n + 1, 5]))


@njit(cache=True, inline="always")
def _step_inputs(cmu, n, t0, hg, tn, hh, h, t_d):
    """Blowing seen at the midpoint and at the end of step n (with the dead time)."""
    if t_d > 0.0:
        return input_at(cmu, t0, hg, tn + hh - t_d), input_at(cmu, t0, hg, tn + h - t_d)
    return 0.5 * (cmu[n] + cmu[n + 1]), cmu[n + 1]


@njit(cache=True, inline="always")
def stage_point(xs, x, h, k):
    """RK4 stage point xs = x + h k."""
    for i in range(xs.shape[0]):
        xs[i] = x[i] + h * k[i]


@njit(cache=True, inline="always")
def rk4_update(x, xa, h6, k1, k2, k3, k4):
    """RK4 combination x = xa + h6 (k1 + 2 k2 + 2 k3 + k4), h6 the step over 6."""
    for i in range(x.shape[0]):
        x[i] = xa[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, inline="always")
def _store_attitude(out, n, x, prescribed, p0, p1, p2, p3):
    """Columns 0 to 3 of row n: the prescribed attitude and rates, or the state's."""
    if prescribed:
        out[n, 0] = p0
        out[n, 1] = p1
        out[n, 2] = p2
        out[n, 3] = p3
    else:
        out[n, 0] = x[0]
        out[n, 1] = x[1]
        out[n, 2] = x[2]
        out[n, 3] = x[3]


@njit(cache=True, nogil=True)  # run on several threads (ftbsysid.model.threads)
def simulate_into(th, pax, gax, cax, coef, k0, eff, t, cmu, x0, mode, pres, out):
    """Classical RK4 on the grid ``t``; fills ``out`` (N, 12); returns the stop index.

    Within a step the input is linearly interpolated (first-order hold: stages 2 and 3
    see the mean of the end values). In prescribed mode ``pres`` (N, 6) holds phi,
    gamma, phi_d, gamma_d, phi_dd, gamma_dd on the grid, also interpolated linearly.
    """
    n_t = t.shape[0]
    x = x0[:N_STATE].copy()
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
    g_del = gdd_del = 0.0
    p0 = p1 = p2 = p3 = p4 = p5 = 0.0
    for n in range(n_t):
        tn = t[n]
        # stage 1 at t_n, which also gives the outputs of row n
        c1 = input_at(cmu, t0, hg, tn - t_d) if t_d > 0.0 else cmu[n]
        if use_delay:
            g_del, gdd_del = _delayed(out, g0, t0, hg, tn - tau_c, n - 1)
        if m == MODE_PRESCRIBED:
            p0, p1, p2, p3, p4, p5 = _prescribed_row(pres, n)
        rhs(th, pax, gax, cax, coef, k0, eff, x, c1, m, p0, p1, p2, p3, p4, p5,
            g_del, gdd_del, use_delay, k1, aux)
        _store_attitude(out, n, x, m == MODE_PRESCRIBED, p0, p1, p2, p3)
        store_row(out, n, x, aux)
        if n == n_t - 1:
            break
        h = t[n + 1] - tn
        hh = 0.5 * h
        # stages 2 and 3 at the midpoint
        cm, c4 = _step_inputs(cmu, n, t0, hg, tn, hh, h, t_d)
        if use_delay:
            g_del, gdd_del = _delayed(out, g0, t0, hg, tn + hh - tau_c, n)
        if m == MODE_PRESCRIBED:
            p0, p1, p2, p3, p4, p5 = _prescribed_mid(pres, n)
        stage_point(xs, x, hh, k1)
        rhs(th, pax, gax, cax, coef, k0, eff, xs, cm, m, p0, p1, p2, p3, p4, p5,
            g_del, gdd_del, use_delay, k2, aux)
        stage_point(xs, x, hh, k2)
        rhs(th, pax, gax, cax, coef, k0, eff, xs, cm, m, p0, p1, p2, p3, p4, p5,
            g_del, gdd_del, use_delay, k3, aux)
        # stage 4 at t_n+1
        if use_delay:
            g_del, gdd_del = _delayed(out, g0, t0, hg, tn + h - tau_c, n)
        if m == MODE_PRESCRIBED:
            p0, p1, p2, p3, p4, p5 = _prescribed_row(pres, n + 1)
        stage_point(xs, x, h, k3)
        rhs(th, pax, gax, cax, coef, k0, eff, xs, c4, m, p0, p1, p2, p3, p4, p5,
            g_del, gdd_del, use_delay, k4, aux)
        rk4_update(x, x, h / 6.0, k1, k2, k3, k4)
        # mechanical stops: the attitude stays frozen at the stop from here on
        if m == MODE_FREE and at_stop(x, plim, glim):
            m = MODE_STOPPED
            stop = n + 1
    return stop


@njit(cache=True, nogil=True)  # run on several threads (ftbsysid.model.threads)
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

