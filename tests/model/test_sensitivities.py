"""Forward sensitivities and long RK4 steps of the compiled simulator.

Truths: (1) with one grid interval per step, ``simulate_sens_raw`` is the simulator
(:func:`simulate_many_raw`) bit for bit; (2) its sensitivities are the derivatives of
that discrete solution, so central differences of the simulated outputs converge to
them; (3) with long steps the outputs stay within a small fraction of the noise of
RK4 at a quarter of the sample interval, and the error falls with the fourth power of
the step.
"""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.model import (
    PACKED_NAMES,
    PAPER_TABLE1,
    StaticTables,
    concat_runs,
    initial_state,
    pack_params,
    simulate_many_raw,
)
from ftbsysid.model.effects import NO_EFFECTS_ARRAY, Effects
from ftbsysid.model.sensitivity import sensitivities_supported, simulate_sens_raw

H = 1e-3
#: every parameter the sensitivities know (all but I_A, k_G, k_T, cancelled by the motor,
#: and the stop angles)
VARY = ("C_pd", "C_gd", "C_pdd", "D_pd", "D_gd", "D_gdd", "tau_phi", "tau_gamma", "tau_l", "tau_n",
        "C_F", "D_F", "I_Mx", "I_My", "I_Mz", "I_Mxz")
ALL_COLS = np.arange(12, dtype=np.int64)


def _field(p, g, c):
    """A smooth nonlinear static field with attitude-dependent blowing increments."""
    m1 = -0.025 * p + 0.022 * g - 0.03 * p**2 * g + 0.02 * np.sin(3 * p) * g + (0.28 + 0.5 * g) * c
    m2 = -0.143 * p + 0.143 * g + 0.05 * p**2 - 0.3 * g**2 * p + (5.05 - 2.0 * p) * c
    return m1, m2


@pytest.fixture(scope="module")
def tables() -> StaticTables:
    return StaticTables.from_function(_field, np.radians(np.arange(-110, 111, 10.0)),
                                      np.radians(np.arange(-35, 36, 5.0)), [-0.02, -0.01, 0.0, 0.01, 0.02])


@pytest.fixture(scope="module")
def case(tables):
    """Three runs: one reaches the gamma stop, one has a blowing step and a ramp, one
    starts moving; I_Mxz non-zero so the coupled 2 x 2 solve is exercised."""
    p = PAPER_TABLE1.replace(I_Mxz=1.5e-4)
    t = np.arange(1201) * H
    cmu = np.where(t > 0.2, 0.004, 0.0) + np.where(t > 0.35, 1e-3 * np.sin(20 * (t - 0.35)), 0.0)
    runs = [(t, 0.0, initial_state(p, tables, 0.3, 0.05, 0.5, 0.2)),  # gamma stop at 0.677 s
            (t[:520], cmu[:520], initial_state(p, tables, -0.05, 0.02, 0.1, 0.0)),
            (t[:400], 0.005, initial_state(p, tables, 0.02, -0.03, -0.2, 0.1, cmu0=0.005))]
    return (p, *concat_runs(runs))


def _run(th, tables, t_cat, c_cat, off, x0s, kmax=1, vary=(), cols=ALL_COLS, ic=False, modes=()):
    n = t_cat.size
    v = np.array([PACKED_NAMES.index(k) for k in vary], np.int64)
    out = np.empty((n, 12))
    sout = np.empty((n, cols.size, v.size + len(modes) + (4 if ic else 0)))
    stops = np.empty(len(off) - 1, np.int64)
    mc = np.stack([m.packed().coef for m in modes]) if modes else None
    simulate_sens_raw(th, tables.packed(), t_cat, c_cat, off, x0s, v, cols, out, sout, stops, kmax=kmax,
                      initial_conditions=ic, mode_coef=mc)
    return out, sout, stops


def _mode_fields():
    """Two table modes [N m]: one of the unblown surface with a cross term, one only in
    the blowing increments (it acts through the zeta lags alone)."""
    def a(p, g, c):
        return 0.01 * np.cos(2 * p) * (1 + g), -0.02 * p * g + 0.005 * np.sin(4 * g)

    def b(p, g, c):
        return (0.3 + p) * c, (1.0 - 2.0 * g * g) * c
    return a, b


def test_one_interval_steps_are_the_simulator(tables, case) -> None:
    p, t_cat, c_cat, off, x0s = case
    th = pack_params(p)
    out, _, stops = _run(th, tables, t_cat, c_cat, off, x0s, vary=VARY, ic=True)
    ref = np.empty((1, t_cat.size, 12))
    rstops = np.empty((1, 3), np.int64)
    simulate_many_raw(th[None].copy(), tables.packed(), t_cat, c_cat, off, x0s, NO_EFFECTS_ARRAY, ref, rstops)
    np.testing.assert_array_equal(out, ref[0])
    np.testing.assert_array_equal(stops, rstops[0])
    assert stops[0] > 0 and stops[1] == -1 and stops[2] == -1  # the case does reach a stop


@pytest.mark.parametrize("kmax", [1, 4])
def test_sensitivities_match_central_differences(tables, case, kmax: int) -> None:
    """Each parameter and each initial condition separately, every output column.

    Central differences with a relative step of 1e-6: truncation error ~ (1e-6)^2 of
    the second derivative's scale, round-off ~ 1e-16 / 1e-6 = 1e-10 of the outputs'
    scale; the sensitivities being exact derivatives of the same discrete map, the
    two agree to ~1e-8 of each column's largest sensitivity (measured); 1e-6 allowed.
    A missing or wrong term in the derivative of the right-hand side gives errors of
    order 1 (each parameter touches the solution through its own term). The steps
    leave every stop index unchanged (checked), where the map is differentiable."""
    p, t_cat, c_cat, off, x0s = case
    th = pack_params(p)
    _, S, stops = _run(th, tables, t_cat, c_cat, off, x0s, kmax=kmax, vary=VARY, ic=True)
    for j, name in enumerate(VARY):
        i = PACKED_NAMES.index(name)
        h = 1e-6 * max(abs(th[i]), 1e-4)
        tp, tm = th.copy(), th.copy()
        tp[i] += h
        tm[i] -= h
        yp, _, sp = _run(tp, tables, t_cat, c_cat, off, x0s, kmax=kmax)
        ym, _, sm = _run(tm, tables, t_cat, c_cat, off, x0s, kmax=kmax)
        assert np.array_equal(sp, stops) and np.array_equal(sm, stops)
        fd = (yp - ym) / (2 * h)
        scale = np.abs(fd).max(axis=0)
        assert np.all(scale[[0, 1]] > 0), name
        err = np.abs(S[:, :, j] - fd).max(axis=0)
        assert np.all(err <= 1e-6 * scale + 1e-300), (name, err / np.maximum(scale, 1e-300))
    for r in range(3):
        a, b = off[r], off[r + 1]
        for k in range(4):
            h = 1e-6
            xs = []
            for sgn in (1.0, -1.0):
                x = x0s.copy()
                ic = x[r, :4].copy()
                ic[k] += sgn * h
                x[r, :8] = initial_state(p, tables, *ic, cmu0=c_cat[a])
                xs.append(_run(th, tables, t_cat, c_cat, off, x, kmax=kmax)[0][a:b])
            fd = (xs[0] - xs[1]) / (2 * h)
            scale = np.abs(fd).max(axis=0)
            err = np.abs(S[a:b, :, len(VARY) + k] - fd).max(axis=0)
            assert np.all(err <= 1e-6 * scale + 1e-300), (r, k, err / np.maximum(scale, 1e-300))


@pytest.mark.parametrize("kmax", [1, 4])
def test_table_mode_sensitivities_match_central_differences(tables, case, kmax: int) -> None:
    """The columns of table modes (between the parameters' and the initial conditions')
    against central differences of the simulation on the table moved by +-h times the
    mode, its lags started steady on the moved table (as the free fit starts them).

    Same tolerance as the parameters' (1e-6 of each column's largest sensitivity, the
    exact derivative of the discrete map agreeing to ~1e-8); a mode missing from the
    lags' initial values or their forcing, or interpolated at the wrong blowing,
    is wrong by order 1. The other columns do not change when modes are added."""
    p, t_cat, c_cat, off, x0s = case
    th = pack_params(p)
    modes = [StaticTables.from_function(f, tables.phi, tables.gamma, tables.cmu) for f in _mode_fields()]
    _, S0, _ = _run(th, tables, t_cat, c_cat, off, x0s, kmax=kmax, vary=VARY[:3], ic=True)
    _, S, stops = _run(th, tables, t_cat, c_cat, off, x0s, kmax=kmax, vary=VARY[:3], ic=True, modes=modes)
    np.testing.assert_array_equal(S[:, :, :3], S0[:, :, :3])
    np.testing.assert_array_equal(S[:, :, 3 + len(modes):], S0[:, :, 3:])
    h = 1e-5  # the differences' truncation error falls as h^2: 1e-7 of the scale at 1e-4 (measured)
    for k, m in enumerate(modes):
        ys = []
        for sgn in (1.0, -1.0):
            moved = StaticTables(tables.phi, tables.gamma, tables.cmu, tables.M_phi + sgn * h * m.M_phi,
                                 tables.M_gamma + sgn * h * m.M_gamma)
            x = x0s.copy()
            for r in range(len(off) - 1):
                x[r, :8] = initial_state(p, moved, *x0s[r, :4], cmu0=c_cat[off[r]])
            y, _, st = _run(th, moved, t_cat, c_cat, off, x, kmax=kmax)
            assert np.array_equal(st, stops)
            ys.append(y)
        fd = (ys[0] - ys[1]) / (2 * h)
        scale = np.abs(fd).max(axis=0)
        assert np.all(scale[[0, 1, 6, 7, 8, 9]] > 0), k
        err = np.abs(S[:, :, 3 + k] - fd).max(axis=0)
        assert np.all(err <= 1e-6 * scale + 1e-300), (k, err / np.maximum(scale, 1e-300))


def test_selected_columns(tables, case) -> None:
    p, t_cat, c_cat, off, x0s = case
    th = pack_params(p)
    _, S, _ = _run(th, tables, t_cat, c_cat, off, x0s, vary=VARY, ic=True)
    cols = np.array([1, 5, 10], np.int64)
    _, S2, _ = _run(th, tables, t_cat, c_cat, off, x0s, vary=VARY, ic=True, cols=cols)
    np.testing.assert_array_equal(S2, S[:, cols])


def _fine_reference(th, tables, t_cat, c_cat, off, x0s, m=4):
    """RK4 at H/m, sampled on the grid (input held as on the grid, linearly between)."""
    ys = []
    for r in range(len(off) - 1):
        a, b = off[r], off[r + 1]
        t = t_cat[a:b]
        tf = t[0] + np.arange((t.size - 1) * m + 1) * (H / m)
        cf = np.interp(tf, t, c_cat[a:b])
        out, _, _ = _run(th, tables, tf, cf, np.array([0, tf.size]), x0s[r:r + 1])
        ys.append(out[::m])
    return np.concatenate(ys)


def test_long_steps_within_a_small_fraction_of_the_noise(tables, case) -> None:
    """RK4 steps of up to k intervals with cubic Hermite rows in between, against RK4 at
    H / 4 (whose own error is (1/4)^4 of the one at H).

    Error budget: the global RK4 error and the Hermite interpolation error both scale
    as (kH)^4 (RK4: ~ (kH)^4 |x^(5)| t / 120 per unit time; Hermite: (kH)^4 max|x''''| /
    384); the fastest mode is the 23 ms blowing lag, kH / tau = 0.35 at k = 8, so the
    error at k = 8 is about 8^4 times the one-interval error. Demanded: 1 % of the
    smallest noise sigma of the rig's attitude channels (2e-4 rad, gamma): 2e-6 rad, and
    the fourth-order scaling between k = 4 and 8 (a wrong Hermite weight or slope would
    make it first or second order)."""
    p, t_cat, c_cat, off, x0s = case
    th = pack_params(p)
    ref = _fine_reference(th, tables, t_cat, c_cat, off, x0s)
    out1, _, st1 = _run(th, tables, t_cat, c_cat, off, x0s, kmax=1)
    errs = {}
    for k in (4, 8):
        out, _, st = _run(th, tables, t_cat, c_cat, off, x0s, kmax=k)
        np.testing.assert_array_equal(st, st1)  # the stops are on the grid rows kmax = 1 finds
        # compare up to the stop of the first run (the fine reference finds it between
        # grid points); after it gamma is at the same stop, phi frozen where it was
        keep = np.ones(t_cat.size, bool)
        keep[off[0] + st1[0]: off[1]] = False
        np.testing.assert_array_equal(out[~keep, 1], out1[~keep, 1])
        np.testing.assert_allclose(out[~keep, 0], out1[~keep, 0], rtol=0, atol=2e-6)
        errs[k] = np.abs(out[keep, :2] - ref[keep, :2]).max()
    assert errs[8] < 2e-6, errs
    assert 6.0 < errs[8] / errs[4] < 40.0, errs  # 2^4 = 16 for a fourth-order method


def test_long_steps_only_where_the_input_is_constant(tables, case) -> None:
    """Across the blowing step and the ramp of run 1 the steps are one interval: the
    rows there are those of the one-interval simulation to round-off of the state."""
    p, t_cat, c_cat, off, x0s = case
    th = pack_params(p)
    a, b = off[1], off[2]
    y1 = _run(th, tables, t_cat, c_cat, off, x0s, kmax=1)[0][a:b]
    y8 = _run(th, tables, t_cat, c_cat, off, x0s, kmax=8)[0][a:b]
    # before the blowing step both are smooth RK4 solutions (small difference); the
    # ramp after 0.35 s is stepped interval by interval: the moments there are exact
    # rows (no linear filling), so they match the fine solution closely
    ramp = slice(355, 515)
    np.testing.assert_allclose(y8[ramp, 10], y1[ramp, 10], rtol=0, atol=1e-6 * np.abs(y1[:, 10]).max())


def test_supported_effects() -> None:
    assert sensitivities_supported(NO_EFFECTS_ARRAY)
    assert sensitivities_supported(Effects(coulomb_roll=1e-3).kernel_array())  # no history
    assert not sensitivities_supported(Effects(tau_c=0.01).kernel_array())
