"""Tests of the switchable unmodelled effects (ftbsysid.model.effects).

Each effect is checked against a hand derivation in a situation where it acts alone,
and "off" is checked to be bit-identical to no effects.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftbsysid.model import (
    EFFECTS,
    PAPER_TABLE1,
    PAPER_TABLE2,
    Effects,
    ModelParams,
    StaticTables,
    apply_sensor_effects,
    initial_state,
    simulate,
    simulate_locked,
)

LIN = PAPER_TABLE2
T = np.arange(1001) * 1e-3
P = PAPER_TABLE1
TB = StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi, LIN.D_gamma, LIN.C_B, LIN.D_B)
ZERO = StaticTables.from_function(lambda p, g, c: (0 * p, 0 * g), [-2.0, 2.0], [-1.0, 1.0],
                                  [0.0])


def _const_moment(m1: float, m2: float) -> StaticTables:
    return StaticTables.from_function(lambda p, g, c: (m1 + 0 * p, m2 + 0 * g), [-2.0, 2.0],
                                      [-1.0, 1.0], [0.0])


def _free(effects=None, tables=TB, x0=None, cmu=None, p=P):
    x0 = initial_state(p, tables, 0.05, 0.02, 0.2, -0.1) if x0 is None else x0
    cmu = 1e-3 * np.sin(2 * np.pi * 2 * T) if cmu is None else cmu
    return simulate(p, tables, T, cmu, x0, effects)


STABLE_NAMES = {
    "coulomb_friction_roll", "coulomb_friction_gamma", "tubing_stiffness_roll",
    "cancellation_inertia", "cancellation_gravity", "cancellation_delay",
    "blowing_dead_time", "blowing_second_order", "blowing_dependent_damping",
    "aero_hysteresis", "static_extrapolation", "sensor_lag", "accel_scale",
}


def test_registry() -> None:
    assert set(EFFECTS) == STABLE_NAMES
    for name, spec in EFFECTS.items():
        e = Effects.only(name)
        assert e.active() == (name,)
        for f, lo, hi in spec.ranges:
            assert lo <= getattr(e, f) <= hi
    assert Effects().active() == ()


def test_off_is_bit_identical() -> None:
    """None, Effects(), and every effect with zero magnitude but changed shape
    parameters give exactly the same trajectory."""
    ref = _free(None)
    off = [Effects(), Effects(coulomb_velocity_scale=0.5, tubing_phi_t=0.1,
                              blowing_damping=0.3, hysteresis_velocity_scale=1.0)]
    for e in off:
        tr = _free(e)
        for name in ("phi", "gamma", "gamma_dd", "M_phi_A", "zeta2"):
            np.testing.assert_array_equal(getattr(tr, name), getattr(ref, name))
    # and every single effect, switched on, does change the free run or the sensors
    for name, spec in EFFECTS.items():
        if spec.side == "dynamics":
            tr = _free(Effects.only(name), x0=initial_state(P, TB, 0.75, 0.02, 0.2, -0.1)
                       if name == "tubing_stiffness_roll" else None,
                       tables=StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi,
                                                  LIN.D_gamma, LIN.C_B, LIN.D_B,
                                                  phi=[-0.02, 0.02], gamma=[-0.01, 0.01])
                       if name == "static_extrapolation" else TB)
            assert not np.array_equal(tr.phi, ref.phi), name


def test_coulomb_roll() -> None:
    """No aerodynamics, start at phi_d0 = 2 rad/s: the Coulomb torque adds a decelerating
    -T_c tanh(phi_d / v) to the viscous C_F; at t0, tanh(2/0.01) = 1 so
    phi_dd(0) = -(C_F phi_d0 + T_c) / a; and the roll travel gets shorter."""
    p = ModelParams(C_pd=0.0, C_gd=0.0, D_pd=0.0, D_gd=0.0)
    x0 = initial_state(p, ZERO, 0.0, 0.0, 2.0, 0.0)
    e = Effects.only("coulomb_friction_roll", coulomb_roll=2e-3)
    tr0 = _free(None, ZERO, x0, 0.0, p)
    tr1 = _free(e, ZERO, x0, 0.0, p)
    a = p.I_Mx - p.C_pdd
    np.testing.assert_allclose(tr1.phi_dd[0], -(p.C_F * 2.0 + 2e-3) / a, rtol=1e-12)
    assert tr1.phi[-1] < tr0.phi[-1]


def test_coulomb_gamma() -> None:
    """Same for gamma: gamma_dd(0) = -(D_F gamma_d0 + T_c) / (I_Mz - D_gdd) at phi = 0."""
    p = ModelParams(C_pd=0.0, C_gd=0.0, D_pd=0.0, D_gd=0.0)
    x0 = initial_state(p, ZERO, 0.0, 0.0, 0.0, 0.3)
    e = Effects.only("coulomb_friction_gamma", coulomb_gamma=5e-3)
    tr0 = _free(None, ZERO, x0, 0.0, p)
    tr1 = _free(e, ZERO, x0, 0.0, p)
    np.testing.assert_allclose(tr1.gamma_dd[0], -(p.D_F * 0.3 + 5e-3) / (p.I_Mz - p.D_gdd),
                               rtol=1e-12)
    assert tr1.gamma[-1] < tr0.gamma[-1]


def test_tubing_stiffness() -> None:
    """At phi0 = 50 deg at rest with no aerodynamics the tubing gives
    phi_dd(0) = -k (50 deg - 40 deg) / a; below 40 deg it does nothing."""
    k = 0.05
    e = Effects.only("tubing_stiffness_roll", tubing_k_roll=k)
    tr = _free(e, ZERO, initial_state(P, ZERO, math.radians(50), 0.0), 0.0)
    np.testing.assert_allclose(tr.phi_dd[0], -k * math.radians(10) / (P.I_Mx - P.C_pdd),
                               rtol=1e-12)
    tr_neg = _free(e, ZERO, initial_state(P, ZERO, -math.radians(50), 0.0), 0.0)
    np.testing.assert_allclose(tr_neg.phi_dd[0], -tr.phi_dd[0], rtol=1e-12)
    inside = _free(e, ZERO, initial_state(P, ZERO, math.radians(30), 0.0), 0.0)
    assert np.all(inside.phi_dd == 0.0)


def test_cancellation_inertia() -> None:
    """Constant gamma moment M at phi = 0, at rest: the motor leaves dI_A uncancelled,
    so gamma_dd(0) = M / (I_Mz - D_gdd + dI_A) instead of M / (I_Mz - D_gdd)."""
    M, dI = 0.01, 2e-3
    tb = _const_moment(0.0, M)
    x0 = initial_state(P, tb, 0.0, 0.0)
    tr = _free(Effects.only("cancellation_inertia", dI_A=dI), tb, x0, 0.0)
    tr0 = _free(None, tb, x0, 0.0)
    np.testing.assert_allclose(tr.gamma_dd[0], M / (P.I_Mz - P.D_gdd + dI), rtol=1e-12)
    np.testing.assert_allclose(tr0.gamma_dd[0], M / (P.I_Mz - P.D_gdd), rtol=1e-12)


def test_cancellation_gravity() -> None:
    """At gamma0 = 0.2 rad at rest with no aerodynamics, the residual gravity gives
    gamma_dd(0) = -dk_G sin(0.2) / (I_Mz - D_gdd) (restoring for dk_G > 0)."""
    dk = 0.05
    tr = _free(Effects.only("cancellation_gravity", dk_G=dk), ZERO,
               initial_state(P, ZERO, 0.0, 0.2), 0.0)
    np.testing.assert_allclose(tr.gamma_dd[0], -dk * math.sin(0.2) / (P.I_Mz - P.D_gdd),
                               rtol=1e-12)


def test_cancellation_delay() -> None:
    """Constant gamma moment M from rest, cancellation delayed by tau_c: before the
    release the model was held (gamma_dd = 0), so at t0 the motor does not yet supply
    I_A gamma_dd and gamma_dd(0) = M / (I_A + I_Mz - D_gdd), about 37 times less than
    without delay; the gamma travel over the run is therefore smaller. Gravity is
    exactly cancelled at rest (gamma delayed = gamma)."""
    M = 0.01
    tb = _const_moment(0.0, M)
    x0 = initial_state(P, tb, 0.0, 0.0)
    tr = _free(Effects.only("cancellation_delay", tau_c=3e-3), tb, x0, 0.0)
    tr0 = _free(None, tb, x0, 0.0)
    np.testing.assert_allclose(tr.gamma_dd[0], M / (P.I_A + P.I_Mz - P.D_gdd), rtol=1e-12)
    assert 0 < tr.gamma[100] < tr0.gamma[100]
    assert tr.stop_index == -1 or tr.stop_index > tr0.stop_index


def _locked_step(effects=None, t_step=0.1, c1=0.02):
    cmu = np.where(T >= t_step - 1e-12, c1, 0.0)
    return simulate_locked(P, TB, T, 0.0, 0.0, cmu, effects)


def test_blowing_dead_time() -> None:
    """A dead time of k grid steps shifts the locked step response by k samples."""
    k = 7
    tr0 = _locked_step()
    tr1 = _locked_step(Effects.only("blowing_dead_time", T_d=k * 1e-3))
    np.testing.assert_allclose(tr1.M_phi_A[k:], tr0.M_phi_A[:-k], rtol=0, atol=1e-13)
    np.testing.assert_allclose(tr1.M_gamma_A[k:], tr0.M_gamma_A[:-k], rtol=0, atol=1e-12)


def test_blowing_second_order() -> None:
    """zeta'' + 2 z wn zeta' + wn^2 zeta = wn^2 F: the step response (from rest, step at
    t0) is F [1 - exp(-z wn t)(cos(wd t) + z / sqrt(1 - z^2) sin(wd t))],
    wd = wn sqrt(1 - z^2); same static gain as the first-order lag."""
    wn, z = 60.0, 0.5
    c1 = 0.02
    tr = simulate_locked(P, TB, T, 0.0, 0.0, c1,
                         Effects.only("blowing_second_order", blowing_wn=wn, blowing_damping=z),
                         x0=initial_state(P, TB, 0.0, 0.0, cmu0=0.0))
    wd = wn * math.sqrt(1 - z * z)
    s = 1 - np.exp(-z * wn * T) * (np.cos(wd * T) + z / math.sqrt(1 - z * z) * np.sin(wd * T))
    np.testing.assert_allclose(tr.zeta1, LIN.C_B * c1 * s, rtol=0, atol=1e-7 * LIN.C_B * c1)
    np.testing.assert_allclose(tr.zeta2, LIN.D_B * c1 * s, rtol=0, atol=1e-7 * LIN.D_B * c1)
    assert tr.zeta1.max() > LIN.C_B * c1  # z < 0.707: overshoot the first order never has


def test_blowing_dependent_damping() -> None:
    """Locked, phi = 0.5 t (rate exactly 0.5 rad/s), constant cmu: the lags do not see
    the rate, so M_phi_A changes by exactly dC_pd/d|cmu| |cmu| phi_d and M_gamma_A by
    dD_gd/d|cmu| |cmu| gamma_d (gamma_d = 0.2 rad/s here)."""
    c = -0.03
    e = Effects.only("blowing_dependent_damping", dC_pd_dcmu=-0.02, dD_gd_dcmu=-0.05)
    args = (P, TB, T, 0.5 * T, 0.2 * T, c)
    tr0 = simulate_locked(*args)
    tr1 = simulate_locked(*args, effects=e)
    np.testing.assert_allclose(tr1.M_phi_A - tr0.M_phi_A, -0.02 * 0.03 * 0.5, atol=1e-15)
    np.testing.assert_allclose(tr1.M_gamma_A - tr0.M_gamma_A, -0.05 * 0.03 * 0.2, atol=1e-15)


def test_aero_hysteresis() -> None:
    """Locked ramp phi = r t: tau l' + l = C_phi r t settles to l = C_phi r (t - tau), a
    lag offset l - M^AS = -C_phi r tau. While phi decreases (r < 0) the hysteresis makes
    tau -> tau (1 + h) (the smoothed switch is saturated: tanh(0.5/0.02) = 1 - 4e-22),
    while it increases the offset is unchanged."""
    h = 0.6
    e = Effects.only("aero_hysteresis", hysteresis_phi=h, hysteresis_gamma=0.0)
    for r, factor in ((-0.5, 1 + h), (0.5, 1.0)):
        tr = simulate_locked(P, TB, T, r * T, 0.0, 0.0, e)
        off = tr.lambda1[-1] - LIN.C_phi * r * T[-1]
        np.testing.assert_allclose(off, -LIN.C_phi * r * P.tau_phi * factor, rtol=1e-6)


def test_static_extrapolation() -> None:
    """Table covering |phi| <= 20 deg, locked at phi = 30 deg: the lag settles at the
    linear continuation plus bend * (10 deg)^2; inside the table nothing changes."""
    tb = StaticTables.linear(LIN.C_phi, LIN.C_gamma, LIN.D_phi, LIN.D_gamma,
                             phi=np.radians([-20.0, 0.0, 20.0]), gamma=np.radians([-10, 0, 10.0]))
    b = -0.2
    e = Effects.only("static_extrapolation", bend_phi=b, bend_gamma=0.0)
    x0 = initial_state(P, tb, math.radians(30), 0.0)
    tr = simulate_locked(P, tb, T, math.radians(30), 0.0, 0.0, e, x0=x0)
    lin_val = LIN.C_phi * math.radians(30)
    np.testing.assert_allclose(tr.lambda1[-1], lin_val + b * math.radians(10) ** 2, rtol=1e-9)
    tr_in = simulate_locked(P, tb, T, math.radians(15), 0.0, 0.0, e)
    np.testing.assert_array_equal(tr_in.lambda1, simulate_locked(P, tb, T, math.radians(15),
                                                                 0.0, 0.0).lambda1)


def test_sensor_effects() -> None:
    """Potentiometer lag on a ramp u = s t from y(0) = 0: the exact solution of
    tau y' + y = u is s (t - tau (1 - exp(-t/tau))); the filter is exact for
    piecewise-linear input. Accelerometer: (1 + eps) gamma_dd. Off: unchanged."""
    tau, s, eps = 3e-3, 0.7, 0.02
    e = Effects(sensor_lag=tau, accel_scale=eps)
    gdd = np.cos(T)
    pm, gm, am = apply_sensor_effects(e, T, s * T, -s * T, gdd)
    exact = s * (T - tau * (1 - np.exp(-T / tau)))
    np.testing.assert_allclose(pm, exact, rtol=0, atol=1e-13)
    np.testing.assert_allclose(gm, -exact, rtol=0, atol=1e-13)
    np.testing.assert_allclose(am, (1 + eps) * gdd, rtol=1e-15)
    for eff in (None, Effects()):
        out = apply_sensor_effects(eff, T, s * T, -s * T, gdd)
        np.testing.assert_array_equal(out[0], s * T)
        np.testing.assert_array_equal(out[2], gdd)


def test_validation() -> None:
    with pytest.raises(ValueError):
        Effects(tau_c=-1e-3)
    with pytest.raises(KeyError):
        Effects.only("coulomb_friction_roll", dk_G=1.0)
