"""Truth tests of the compiled simulator (ftbsysid.model.simulate)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ftbsysid.model import (
    FREE_FIT_NAMES,
    PACKED_NAMES,
    PAPER_TABLE1,
    PAPER_TABLE2,
    ModelParams,
    StaticTables,
    Trajectory,
    concat_runs,
    initial_state,
    pack_params,
    simulate,
    simulate_locked,
    simulate_many,
    simulate_many_raw,
    simulate_raw,
    unpack_params,
)
from ftbsysid.model.effects import NO_EFFECTS_ARRAY

LIN = PAPER_TABLE2
T = np.arange(2001) * 1e-3  # 2 s at 1 kHz


def _linear_tables() -> StaticTables:
    return StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi, LIN.D_gamma, LIN.C_B, LIN.D_B)


def _quad(p, g, c):
    """A biquadratic static field (reproduced exactly by the table inside its axes)."""
    m1 = -0.025 * p + 0.022 * g - 0.03 * p**2 * g + 0.02 * p * g + 0.28 * c
    m2 = -0.143 * p + 0.143 * g + 0.05 * p**2 - 0.3 * g**2 * p + 5.05 * c
    return m1, m2


def _reference_rhs(p: ModelParams, static, cmu_of_t):
    """model.md's equations written out independently of the package.

    M_phi^A = l1 + z1 + C_pd pd + C_gd gd + C_pdd pdd, likewise M_gamma^A; the
    suspension is cancelled (I_A gamma_dd on both sides drops out, k_G and k_T too), so
      I_Mx pdd + s c (I_Mz - I_My) gd^2 + c I_Mxz gdd = M_phi^A - C_F pd
      (I_My s^2 + I_Mz c^2) gdd + 2 s c (I_My - I_Mz) pd gd + (pdd c - pd^2 s) I_Mxz
                                                             = M_gamma^A - D_F gd
    solved as a 2 x 2 system; lags tau lambda' + lambda = M^AS, tau zeta' + zeta = F(cmu).
    """

    def f(t, x):
        phi, gam, pd, gd, l1, l2, z1, z2 = x
        s, c = math.sin(phi), math.cos(phi)
        cmu = cmu_of_t(t)
        mas1, mas2 = static(phi, gam, 0.0)
        t1, t2 = static(phi, gam, cmu)
        M = np.array([
            [p.I_Mx - p.C_pdd, c * p.I_Mxz],
            [c * p.I_Mxz, p.I_My * s**2 + p.I_Mz * c**2 - p.D_gdd],
        ])
        r = np.array([
            l1 + z1 + (p.C_pd - p.C_F) * pd + p.C_gd * gd - s * c * (p.I_Mz - p.I_My) * gd**2,
            l2 + z2 + p.D_pd * pd + (p.D_gd - p.D_F) * gd
            - 2 * s * c * (p.I_My - p.I_Mz) * pd * gd + pd**2 * s * p.I_Mxz,
        ])
        pdd, gdd = np.linalg.solve(M, r)
        return [pd, gd, pdd, gdd, (mas1 - l1) / p.tau_phi, (mas2 - l2) / p.tau_gamma,
                (t1 - mas1 - z1) / p.tau_l, (t2 - mas2 - z2) / p.tau_n]

    return f


@pytest.mark.slow
@pytest.mark.parametrize("case", ["linear", "quadratic"])
def test_against_solve_ivp(case: str) -> None:
    """RK4 at 1 kHz vs DOP853 at rtol 1e-11 on the same ODE written independently.

    A non-zero I_Mxz exercises the coupled 2 x 2 solve; a sinusoidal cmu (linearly
    interpolated in both) exercises the blowing lags; the run reaches |phi| ~ 0.4 rad so
    sin/cos terms matter. Expected agreement: RK4's global error at h = 1 ms with the
    fastest time constant 23 ms is ~1e-8 of the amplitude; we demand 1e-6.
    """
    # wide stops: this test is about the ODE, not the stop logic
    p = PAPER_TABLE1.replace(I_Mxz=1.5e-4, phi_limit=3.0, gamma_limit=1.5)
    if case == "linear":
        tb = _linear_tables()

        def static(ph, ga, c):
            return (LIN.C_phi * ph + LIN.C_gamma * ga + LIN.C_B * c,
                    LIN.D_phi * ph + LIN.D_gamma * ga + LIN.D_B * c)
    else:
        tb = StaticTables.from_function(_quad, np.radians(np.arange(-100, 101, 10.0)),
                                        np.radians(np.arange(-35, 36, 5.0)),
                                        [-0.1, 0.0, 0.1])
        static = _quad
    t = T[:1201]  # 1.2 s: the unstable mode grows the excursion to |phi| ~ 0.23 rad
    cmu = 2e-4 * np.sin(2 * np.pi * 1.5 * t)
    x0 = initial_state(p, tb, 0.02, -0.01, 0.1, 0.0)
    tr = simulate(p, tb, t, cmu, x0)
    assert tr.stop_index == -1
    assert np.max(np.abs(tr.phi)) > 0.2  # a genuinely nonlinear excursion
    assert np.all(tb.covers(tr.phi, tr.gamma, cmu))  # quadratic table exact only inside
    ref = solve_ivp(_reference_rhs(p, static, lambda tt: np.interp(tt, t, cmu)), (t[0], t[-1]),
                    x0, method="DOP853", rtol=1e-11, atol=1e-13, t_eval=t)
    state = tr.state()
    for i in range(8):
        scale = np.max(np.abs(ref.y[i]))
        np.testing.assert_allclose(state[:, i], ref.y[i], rtol=0, atol=1e-6 * scale)
    # the reported moments are model.md Eq. 8 on the reported states/accelerations
    np.testing.assert_allclose(
        tr.M_phi_A,
        tr.lambda1 + tr.zeta1 + p.C_pd * tr.phi_d + p.C_gd * tr.gamma_d + p.C_pdd * tr.phi_dd,
        atol=1e-15)
    np.testing.assert_allclose(
        tr.M_gamma_A, tr.lambda2 + tr.zeta2 + p.D_pd * tr.phi_d + p.D_gd * tr.gamma_d
        + p.D_gdd * tr.gamma_dd, atol=1e-15)


def test_rk4_fourth_order() -> None:
    """Halving the step must cut the error by ~16 (classical RK4); checks the stage
    bookkeeping (a wrong stage would fall to order 1 to 3: ratio 2 to 8). At h = 2 ms
    the lag modes (h / tau ~ 0.1) still add a 5th-order term that raises the ratio above
    16 (it approaches 16 as h shrinks); the bounds allow for that."""
    p = PAPER_TABLE1
    tb = _linear_tables()
    x0 = initial_state(p, tb, 0.05, 0.0, 0.0, 0.5)
    t_end = 0.5
    errs = []
    fine = simulate(p, tb, np.linspace(0, t_end, 8001), 0.0, x0).phi[-1]
    for n in (251, 501):  # h = 2 ms and 1 ms: truncation error still above round-off
        errs.append(abs(simulate(p, tb, np.linspace(0, t_end, n), 0.0, x0).phi[-1] - fine))
    assert 13 < errs[0] / errs[1] < 26


def test_equilibrium_is_rest() -> None:
    """Started at the static equilibrium with the lags steady, nothing moves."""
    p = PAPER_TABLE1
    tb = StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi, LIN.D_gamma, phi_E=0.2,
                             gamma_E=0.1)
    x0 = initial_state(p, tb, 0.2, 0.1)
    tr = simulate(p, tb, T, 0.0, x0)
    np.testing.assert_allclose(tr.phi, 0.2, atol=1e-14)
    np.testing.assert_allclose(tr.gamma, 0.1, atol=1e-14)


def test_stop_detection() -> None:
    """Constant roll moment M on a body with no damping: phi = phi0 + M t^2 / (2 a),
    a = I_Mx - C_pdd. The first grid time with phi >= phi_limit is the stop index;
    from there phi is clamped to the stop and the rates are zero."""
    M = 0.01
    p = ModelParams(C_pd=0.0, C_gd=0.0, D_pd=0.0, D_gd=0.0, C_F=0.0, D_F=0.0)
    tb = StaticTables.from_function(lambda ph, g, c: (M + 0 * ph, 0 * g), [-1.0, 1.0],
                                    [-1.0, 1.0], [0.0])
    t = np.arange(1001) * 1e-3
    tr = simulate(p, tb, t, 0.0, initial_state(p, tb, 0.0, 0.0))
    a = p.I_Mx - p.C_pdd
    expected = int(np.argmax(M * t**2 / (2 * a) >= p.phi_limit))
    assert tr.stop_index == expected
    assert np.all(tr.phi[expected:] == p.phi_limit)
    assert np.all(tr.phi_d[expected:] == 0.0) and np.all(tr.phi_dd[expected:] == 0.0)
    np.testing.assert_allclose(tr.phi[:expected], M * t[:expected] ** 2 / (2 * a), rtol=1e-12)
    # gamma stop, negative side
    tb2 = StaticTables.from_function(lambda ph, g, c: (0 * ph, -M + 0 * g), [-1.0, 1.0],
                                     [-1.0, 1.0], [0.0])
    tr2 = simulate(p, tb2, t, 0.0, initial_state(p, tb2, 0.0, 0.0))
    assert tr2.stop_index > 0
    assert np.all(tr2.gamma[tr2.stop_index:] == -p.gamma_limit)
    # already at the stop
    tr3 = simulate(p, tb, t, 0.0, initial_state(p, tb, 2.0, 0.0))
    assert tr3.stop_index == 0 and np.all(tr3.phi == p.phi_limit)
    # no stop
    assert simulate(p, tb, t[:100], 0.0, initial_state(p, tb, 0.0, 0.0)).stop_index == -1


def test_energy() -> None:
    """No aerodynamics (zero table, zero damping): with the suspension cancelled the
    equations are Lagrange's for T = 1/2 a phi_d^2 + 1/2 J(phi) gamma_d^2, a = I_Mx -
    C_pdd, J = I_My sin^2 + I_Mz cos^2 - D_gdd (I_Mxz = 0). Without friction T is
    conserved; with C_F, D_F > 0 it decreases monotonically."""
    p0 = ModelParams(C_pd=0.0, C_gd=0.0, D_pd=0.0, D_gd=0.0, C_F=0.0, D_F=0.0, I_Mxz=0.0,
                     phi_limit=10.0, gamma_limit=10.0)
    tb = StaticTables.from_function(lambda ph, g, c: (0 * ph, 0 * g), [-2.0, 2.0],
                                    [-1.0, 1.0], [0.0])
    t = np.arange(1001) * 1e-3
    x0 = initial_state(p0, tb, 0.3, 0.0, 2.0, 0.3)

    def energy(p, tr):
        J = p.I_My * np.sin(tr.phi) ** 2 + p.I_Mz * np.cos(tr.phi) ** 2 - p.D_gdd
        return 0.5 * (p.I_Mx - p.C_pdd) * tr.phi_d**2 + 0.5 * J * tr.gamma_d**2

    tr = simulate(p0, tb, t, 0.0, x0)
    assert tr.stop_index == -1
    e = energy(p0, tr)
    assert np.ptp(e) < 1e-8 * e[0]
    assert np.ptp(tr.phi) > 1.0  # it really rolled
    p1 = p0.replace(C_F=1.1e-3, D_F=8.5e-3)
    e1 = energy(p1, simulate(p1, tb, t, 0.0, x0))
    assert np.all(np.diff(e1) <= 1e-15) and e1[-1] < 0.9 * e1[0]


def test_locked_step_response() -> None:
    """Locked at constant attitude (rates 0), blowing c1 from t0 with the increment lag
    starting at 0: tau_l zeta1' + zeta1 = F1(c1) gives zeta1 = F1 (1 - exp(-t/tau_l)),
    and lambda1 stays at M^AS, so M_phi_A = M^AS + F1 (1 - exp(-t/tau_l)); the same for
    M_gamma_A with tau_n."""
    p = PAPER_TABLE1
    tb = _linear_tables()
    c1 = 0.02
    tr = simulate_locked(p, tb, T, 0.1, -0.05, c1, x0=initial_state(p, tb, 0.1, -0.05, cmu0=0.0))
    mas1, mas2 = tb.M_AS(0.1, -0.05)
    f1, f2 = LIN.C_B * c1, LIN.D_B * c1
    np.testing.assert_allclose(tr.M_phi_A, mas1 + f1 * (1 - np.exp(-T / p.tau_l)),
                               rtol=0, atol=1e-7 * abs(f1))
    np.testing.assert_allclose(tr.M_gamma_A, mas2 + f2 * (1 - np.exp(-T / p.tau_n)),
                               rtol=0, atol=1e-7 * abs(f2))
    assert np.all(tr.phi == 0.1) and np.all(tr.phi_d == 0.0) and tr.stop_index == -1


def test_locked_inputs_reused_for_many_parameter_sets() -> None:
    """Inputs prepared once (locked_inputs) and integrated for several parameter sets and
    effects give each set's own simulate_locked to the last digit: the integration
    leaves the prepared attitude, rates and initial state as they were."""
    from ftbsysid.model import Effects
    from ftbsysid.model.simulate import locked_inputs, simulate_locked_inputs

    tb = _linear_tables()
    phi = 0.2 * np.sin(2 * np.pi * 2.0 * T)
    cmu = np.where(T > 0.5, 0.02, 0.0)
    inputs = locked_inputs(tb, T, phi, -0.05, cmu)
    kept = [a.copy() for a in (inputs.t, inputs.cmu, inputs.prescribed, inputs.x0)]
    runs = [(PAPER_TABLE1, None), (PAPER_TABLE1.replace(tau_l=0.08, C_pd=-0.002), None),
            (PAPER_TABLE1, Effects(T_d=0.01))]
    outs = []
    for params, eff in runs:
        tr = simulate_locked_inputs(params, tb, inputs, effects=eff)
        ref = simulate_locked(params, tb, T, phi, -0.05, cmu, effects=eff)
        assert np.array_equal(tr.M_phi_A, ref.M_phi_A) and np.array_equal(tr.M_gamma_A, ref.M_gamma_A)
        outs.append(tr.M_phi_A)
    assert not np.array_equal(outs[0], outs[1]) and not np.array_equal(outs[0], outs[2])
    assert all(np.array_equal(a, b) for a, b in zip(kept, (inputs.t, inputs.cmu, inputs.prescribed, inputs.x0)))


def test_locked_prescribed_motion() -> None:
    """Prescribed phi = A sin(w t): rates from finite differences enter the damping and
    apparent-mass terms; lambda1 is the lag of M^AS(phi(t)): for this linear table
    tau lambda1' + lambda1 = C_phi A sin(w t) has the steady solution
    C_phi A (sin(w t) - w tau cos(w t)) / (1 + (w tau)^2) (plus a decaying transient).
    Within a step the prescribed attitude is linearly interpolated, an O((w h)^2 / 8) =
    2e-5 relative error in the midpoint stages, hence the 1e-4 tolerance."""
    p = PAPER_TABLE1
    tb = _linear_tables()
    A, w = 0.2, 2 * np.pi * 2.0
    phi = A * np.sin(w * T)
    tr = simulate_locked(p, tb, T, phi, 0.0, 0.0)
    np.testing.assert_allclose(tr.phi_d[1:-1], A * w * np.cos(w * T[1:-1]), rtol=0,
                               atol=1e-4 * A * w)
    wt = w * p.tau_phi
    steady = LIN.C_phi * A * (np.sin(w * T) - wt * np.cos(w * T)) / (1 + wt**2)
    late = T > 0.5
    np.testing.assert_allclose(tr.lambda1[late], steady[late], rtol=0, atol=1e-4 * abs(LIN.C_phi) * A)
    np.testing.assert_allclose(
        tr.M_phi_A, tr.lambda1 + tr.zeta1 + p.C_pd * tr.phi_d + p.C_pdd * tr.phi_dd, atol=1e-15)


def test_simulate_many_and_raw_identical() -> None:
    p = PAPER_TABLE1
    tb = _linear_tables()
    runs = [(T, 0.0, initial_state(p, tb, 0.05, 0.0)),
            (T[:500], 1e-3 * np.sin(T[:500]), initial_state(p, tb, -0.02, 0.01, 0.1))]
    many = simulate_many(p, tb, runs)
    for (t, c, x0), tr in zip(runs, many):
        one = simulate(p, tb, t, c, x0)
        np.testing.assert_array_equal(one.phi, tr.phi)
        np.testing.assert_array_equal(one.M_gamma_A, tr.M_gamma_A)
        assert one.stop_index == tr.stop_index
    # batched parameter vectors (finite-difference Jacobian use)
    t_cat, c_cat, off, x0s = concat_runs(runs)
    th = np.vstack([pack_params(p), pack_params(p.replace(C_pd=-0.5e-3))])
    out = np.empty((2, t_cat.size, 12))
    stops = np.empty((2, 2), dtype=np.int64)
    simulate_many_raw(th, tb.packed(), t_cat, c_cat, off, x0s, NO_EFFECTS_ARRAY, out, stops)
    np.testing.assert_array_equal(out[0, :T.size, 0], many[0].phi)
    pert = simulate(p.replace(C_pd=-0.5e-3), tb, *runs[1])
    np.testing.assert_array_equal(out[1, T.size:, 0], pert.phi)
    # raw entry point
    out1 = np.empty((T.size, 12))
    stop = simulate_raw(pack_params(p), tb.packed(), T, np.zeros(T.size),
                        np.concatenate([runs[0][2], [0.0, 0.0]]), NO_EFFECTS_ARRAY, out1)
    np.testing.assert_array_equal(out1[:, 0], many[0].phi)
    assert stop == many[0].stop_index


def test_packed_order_and_frame() -> None:
    assert PACKED_NAMES[: len(FREE_FIT_NAMES)] == FREE_FIT_NAMES
    assert PACKED_NAMES[8:10] == ("tau_l", "tau_n")
    p = PAPER_TABLE1.replace(C_pd=-1e-3, tau_n=0.03)
    assert unpack_params(pack_params(p)) == p
    tb = _linear_tables()
    tr = simulate(pack_params(p), tb, T[:10], 0.0, initial_state(p, tb, 0.01, 0.0))
    df = tr.to_frame()
    assert isinstance(tr, Trajectory)
    for col in ("t", "phi", "gamma_dd", "M_phi_A", "zeta2", "cmu"):
        assert col in df.columns
    assert df.attrs["stop_index"] == -1


def test_grid_validation() -> None:
    p = PAPER_TABLE1
    tb = _linear_tables()
    x0 = initial_state(p, tb, 0.0, 0.0)
    with pytest.raises(ValueError, match="uniform"):
        simulate(p, tb, np.array([0.0, 0.001, 0.003]), 0.0, x0)
    with pytest.raises(ValueError, match="samples"):
        simulate(p, tb, T, np.zeros(5), x0)
