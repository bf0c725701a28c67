"""Forward sensitivities and long RK4 steps of the free motion, compiled.

``simulate_sens_into`` integrates the same model as ``simulate_into`` and, optionally,
the derivatives of its discrete solution with respect to chosen parameters, effect
fields and the initial attitude and rates. The effects it models are those without a
history: friction, tubing, the cancellation's inertia and gravity residuals, the
blowing-dependent damping, the hysteresis of the lags and the static bends (not the
delays or the second-order blowing: ``model.sensitivity.sensitivities_supported``).
The derivatives are those of the RK4 map itself (each stage differentiated: dk =
F_x(x_s) S_s + F_p(x_s) with S_s the sensitivity at the stage point), so they equal
the limit of finite differences of the simulated outputs, not just the sensitivities
of the exact solution; the derivative at one stage is :mod:`.stage_sens`. Sensitivity
columns ``S`` (8, nc) are d x[0..7] / d column.
Array layout: :mod:`ftbsysid.model.kernel.layout`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .integrate import rk4_update, stage_point, store_row
from .interp import mode_values, table_grad
from .layout import (
    MODE_FREE,
    MODE_STOPPED,
    N_STATE,
    P_GAMMA_LIMIT,
    P_PHI_LIMIT,
)
from .rhs import at_stop, rhs
from .stage_sens import sens_stage

@njit(cache=True)
def store_sens(sout, n, S, daux, cols):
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
def clamp_sens(x, S, plim, glim):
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


# ------------------------------------------------------------------- long steps


@njit(cache=True, inline="always")
def hermite_weights(u, hs):
    """Cubic Hermite weights (value 0, value 1, slope 0, slope 1) at the fraction u of a
    step of length hs [s]."""
    u2 = u * u
    u3 = u2 * u
    w00 = 2.0 * u3 - 3.0 * u2 + 1.0
    w01 = 1.0 - w00
    w10 = hs * (u3 - 2.0 * u2 + u)
    w11 = hs * (u3 - u2)
    return w00, w01, w10, w11


@njit(cache=True, inline="always")
def _constant(u, a, b):
    """True when u[a..b] (inclusive) are all equal."""
    for i in range(a + 1, b + 1):
        if u[i] != u[a]:
            return False
    return True


@njit(cache=True, inline="always")
def _step_intervals(cmu, n, n_t, kmax):
    """Grid intervals of the step from row n: ``kmax`` where the input is constant over
    it and it ends inside the grid, else 1."""
    kk = kmax
    if n + kk > n_t - 1:
        kk = 1
    if kk > 1 and not _constant(cmu, n, n + kk):
        kk = 1
    return kk


@njit(cache=True)
def _reaches_stop(xa, x, kk, hs, plim, glim):
    """Whether phi or gamma reaches its stop at the end of a long step or on a grid
    row inside it (cubic Hermite between the ends; the slopes are the rates)."""
    if abs(x[0]) >= plim or abs(x[1]) >= glim:
        return True
    for r in range(1, kk):
        w00, w01, w10, w11 = hermite_weights(r / kk, hs)
        if abs(w00 * xa[0] + w01 * x[0] + w10 * xa[2] + w11 * x[2]) >= plim:
            return True
        if abs(w00 * xa[1] + w01 * x[1] + w10 * xa[3] + w11 * x[3]) >= glim:
            return True
    return False


@njit(cache=True, inline="always")
def _first_stage(th, pax, gax, cax, coef, k0, eff, x, c, m, S, vary, n_g, k1, aux, d1, daux, tg,
                 cols, row, out, sout, mcoef, mv):
    """Stage 1 at grid row ``row`` (also the next step's first stage): k1, aux and d1,
    and the outputs and their sensitivities of that row."""
    rhs(th, pax, gax, cax, coef, k0, eff, x, c, m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, False, k1, aux)
    if S.shape[1]:
        sens_stage(th, pax, gax, cax, coef, k0, eff, x, c, m, S, vary, n_g, aux, d1, daux, True, tg, mcoef, mv)
        store_sens(sout, row, S, daux, cols)
    for i in range(4):
        out[row, i] = x[i]
    store_row(out, row, x, aux)


@njit(cache=True, inline="always")
def _later_stage(th, pax, gax, cax, coef, k0, eff, xa, kp, hc, c, m, Sa, dp, vary, n_g,
                 xs, k, aux_s, Ss, d, daux, tg, mcoef, mv):
    """RK4 stage at xs = xa + hc kp (and Ss = Sa + hc dp): k and, with sensitivities, d."""
    stage_point(xs, xa, hc, kp)
    rhs(th, pax, gax, cax, coef, k0, eff, xs, c, m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, False, k, aux_s)
    if Sa.shape[1]:
        for i in range(8):
            for j in range(Sa.shape[1]):
                Ss[i, j] = Sa[i, j] + hc * dp[i, j]
        sens_stage(th, pax, gax, cax, coef, k0, eff, xs, c, m, Ss, vary, n_g, aux_s, d, daux, False, tg,
                   mcoef, mv)


@njit(cache=True, inline="always")
def _keep_start(x, k1, aux, S, d1, xa, k1a, auxa, Sa, d1a):
    """Copy the start of a step (state, stage 1, auxiliaries, sensitivities and their
    stage 1) into xa, k1a, auxa, Sa, d1a, for the stages and a possible retry."""
    for i in range(N_STATE):
        xa[i] = x[i]
        k1a[i] = k1[i]
    for i in range(4):
        auxa[i] = aux[i]
    for i in range(8):
        for j in range(S.shape[1]):
            Sa[i, j] = S[i, j]
            d1a[i, j] = d1[i, j]


@njit(cache=True)
def _rk4_stages(th, pax, gax, cax, coef, k0, eff, t, cmu, n, kk, h, m, xa, k1a, Sa, d1a, vary, n_g,
                x, xs, k2, k3, k4, aux_s, Ss, d2, d3, d4, daux, tg, mcoef, mv):
    """Stages 2 to 4 of a step of ``kk`` intervals from row n (stage 1: k1a, d1a at xa,
    Sa) and the new state x; returns the step length hs [s] and hs / 6. One interval
    sees the input's first-order hold, a long one the constant input."""
    hs = kk * (t[n + 1] - t[n]) if kk == 1 else kk * h
    hh = 0.5 * hs
    if kk == 1:
        cm = 0.5 * (cmu[n] + cmu[n + 1])
        c4 = cmu[n + 1]
    else:
        cm = cmu[n]
        c4 = cmu[n]
    _later_stage(th, pax, gax, cax, coef, k0, eff, xa, k1a, hh, cm, m, Sa, d1a, vary, n_g,
                 xs, k2, aux_s, Ss, d2, daux, tg, mcoef, mv)
    _later_stage(th, pax, gax, cax, coef, k0, eff, xa, k2, hh, cm, m, Sa, d2, vary, n_g,
                 xs, k3, aux_s, Ss, d3, daux, tg, mcoef, mv)
    _later_stage(th, pax, gax, cax, coef, k0, eff, xa, k3, hs, c4, m, Sa, d3, vary, n_g,
                 xs, k4, aux_s, Ss, d4, daux, tg, mcoef, mv)
    h6 = hs / 6.0
    rk4_update(x, xa, h6, k1a, k2, k3, k4)
    return hs, h6


@njit(cache=True, inline="always")
def _sens_update(S, Sa, h6, d1, d2, d3, d4):
    """RK4 combination of the sensitivities, S = Sa + h6 (d1 + 2 d2 + 2 d3 + d4)."""
    for i in range(8):
        for j in range(S.shape[1]):
            S[i, j] = Sa[i, j] + h6 * (d1[i, j] + 2.0 * d2[i, j] + 2.0 * d3[i, j] + d4[i, j])


@njit(cache=True)
def _fill_long_step(out, sout, cols, n, kk, hs, xa, x, k1a, k1, auxa, aux, Sa, S, d1a, d1):
    """Rows strictly inside a step of ``kk`` intervals from row n: states (columns 0-3,
    6-9) and their sensitivities by cubic Hermite between the ends, accelerations and
    moments (4, 5, 10, 11) and theirs linearly."""
    nn = n + kk
    for r in range(1, kk):
        u = r / kk
        w00, w01, w10, w11 = hermite_weights(u, hs)
        row = n + r
        for i in range(8):
            v = w00 * xa[i] + w01 * x[i] + w10 * k1a[i] + w11 * k1[i]
            out[row, i if i < 4 else i + 2] = v
        out[row, 4] = (1.0 - u) * auxa[0] + u * aux[0]
        out[row, 5] = (1.0 - u) * auxa[1] + u * aux[1]
        out[row, 10] = (1.0 - u) * auxa[2] + u * aux[2]
        out[row, 11] = (1.0 - u) * auxa[3] + u * aux[3]
        if S.shape[1]:
            for ci in range(cols.shape[0]):
                col = cols[ci]
                if col < 4 or (col >= 6 and col < 10):
                    i = col if col < 4 else col - 2
                    for j in range(S.shape[1]):
                        sout[row, ci, j] = (w00 * Sa[i, j] + w01 * S[i, j]
                                            + w10 * d1a[i, j] + w11 * d1[i, j])
                else:
                    for j in range(S.shape[1]):
                        sout[row, ci, j] = (1.0 - u) * sout[n, ci, j] + u * sout[nn, ci, j]


@njit(cache=True)
def simulate_sens_into(th, pax, gax, cax, coef, k0, eff, t, cmu, x0, kmax, S0, vary, cols, out, sout, mcoef):
    """Free motion (the effects ``eff`` without a history) with RK4 steps of up to
    ``kmax`` grid intervals, and optionally forward sensitivities; fills ``out`` (N, 12);
    returns the stop index.

    With ``kmax`` = 1 every step is one grid interval and ``out`` is what
    :func:`simulate_into` gives (same operations). With ``kmax`` > 1 a step spans
    ``kmax`` intervals where the input is constant over it and the step does not reach
    a stop; elsewhere (input changing, a stop crossed, the end of the grid) one
    interval at a time, so the stops are found on the grid exactly. Rows inside a long
    step: the states (columns 0-3, 6-9) by cubic Hermite interpolation between the
    step's ends (values and derivatives), accelerations and moments (4, 5, 10, 11)
    linearly; only the end rows have the exact ones.

    ``S0`` (8, nc): initial sensitivities (d x0 / d column); columns j < len(vary) are
    parameter or effect field vary[j] (packed index, or ``V_EFFECT`` + effect index),
    the next ``mcoef.shape[0]`` the coefficients of
    the table modes ``mcoef`` (packed node data on the table's axes, added to ``coef``
    times the coefficient), the rest initial-condition directions (no direct term).
    ``sout`` (N, len(cols), nc) receives d out[:, cols] / d column. nc = 0: no
    sensitivities.
    """
    n_t = t.shape[0]
    nc = S0.shape[1]
    n_g = vary.shape[0]
    x = x0[:N_STATE].copy()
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
    S = S0.copy()
    Sa = np.empty((8, nc))
    Ss = np.empty((8, nc))
    d1 = np.empty((8, nc))
    d1a = np.empty((8, nc))
    d2 = np.empty((8, nc))
    d3 = np.empty((8, nc))
    d4 = np.empty((8, nc))
    daux = np.empty((4, nc))
    tg = np.empty((4, 2))
    mv = np.empty((mcoef.shape[0], 4))
    plim = th[P_PHI_LIMIT]
    glim = th[P_GAMMA_LIMIT]
    m = MODE_FREE
    stop = -1
    if clamp_sens(x, S, plim, glim):
        m = MODE_STOPPED
        stop = 0
    h = (t[n_t - 1] - t[0]) / (n_t - 1) if n_t > 1 else 1.0
    _first_stage(th, pax, gax, cax, coef, k0, eff, x, cmu[0], m, S, vary, n_g, k1, aux, d1, daux,
                 tg, cols, 0, out, sout, mcoef, mv)
    n = 0
    while n < n_t - 1:
        kk = _step_intervals(cmu, n, n_t, kmax)
        # keep the start of the step
        _keep_start(x, k1, aux, S, d1, xa, k1a, auxa, Sa, d1a)
        while True:
            hs, h6 = _rk4_stages(th, pax, gax, cax, coef, k0, eff, t, cmu, n, kk, h, m, xa, k1a, Sa,
                                 d1a, vary, n_g, x, xs, k2, k3, k4, aux_s, Ss, d2, d3, d4, daux, tg,
                                 mcoef, mv)
            if kk > 1 and m == MODE_FREE and _reaches_stop(xa, x, kk, hs, plim, glim):
                kk = 1  # a stop inside the long step: find it on the grid
                continue
            break
        _sens_update(S, Sa, h6, d1a, d2, d3, d4)
        nn = n + kk
        if m == MODE_FREE and clamp_sens(x, S, plim, glim):
            m = MODE_STOPPED
            stop = nn
        _first_stage(th, pax, gax, cax, coef, k0, eff, x, cmu[nn], m, S, vary, n_g, k1, aux, d1,
                     daux, tg, cols, nn, out, sout, mcoef, mv)
        if kk > 1:
            _fill_long_step(out, sout, cols, n, kk, hs, xa, x, k1a, k1, auxa, aux, Sa, S, d1a, d1)
        n = nn
    return stop


@njit(cache=True, nogil=True)  # run on several threads (ftbsysid.model.threads)
def simulate_sens_batch(th, pax, gax, cax, coef, k0, eff, t_cat, cmu_cat, offsets, x0s, kmax, vary,
                        n_ic, cols, out, sout, stops, mcoef, c0s):
    """All runs for one parameter vector and effects ``eff``, with sensitivities to the
    parameters and effect fields ``vary`` (shared columns 0..n_g-1), to the coefficients of the table modes ``mcoef``
    (shared columns n_g..n_g+n_m-1) and, when ``n_ic`` = 4, to the run's own initial
    phi, gamma, phi_d, gamma_d (the last four columns). The lags start steady at the
    initial attitude on the blowing ``c0s[r]``, so their initial sensitivities are the
    table's slopes there and each mode's moments there.
    ``out`` (N_total, 12), ``sout`` (N_total, len(cols), n_g + n_m + n_ic), ``stops``
    (n_runs,).
    """
    n_g = vary.shape[0]
    n_m = mcoef.shape[0]
    i_ic = n_g + n_m
    nc = i_ic + n_ic
    S0 = np.zeros((8, nc))
    tg = np.empty((4, 2))
    mv = np.empty((n_m, 4))
    for r in range(offsets.shape[0] - 1):
        a = offsets[r]
        b = offsets[r + 1]
        for i in range(8):
            for j in range(nc):
                S0[i, j] = 0.0
        if n_m:
            mode_values(pax, gax, cax, mcoef, k0, x0s[r, 0], x0s[r, 1], c0s[r], mv)
            for j in range(n_m):
                for i in range(4):
                    S0[4 + i, n_g + j] = mv[j, i]
        if n_ic:
            table_grad(pax, gax, cax, coef, k0, x0s[r, 0], x0s[r, 1], c0s[r], tg)
            for q in range(2):  # phi0, gamma0
                S0[q, i_ic + q] = 1.0
                for i in range(4):
                    S0[4 + i, i_ic + q] = tg[i, q]
            S0[2, i_ic + 2] = 1.0
            S0[3, i_ic + 3] = 1.0
        stops[r] = simulate_sens_into(th, pax, gax, cax, coef, k0, eff, t_cat[a:b], cmu_cat[a:b], x0s[r],
                                      kmax, S0, vary, cols, out[a:b], sout[a:b], mcoef)
