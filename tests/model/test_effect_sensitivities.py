"""Forward sensitivities of the model with the effects that have no history switched on.

Truths: (1) with an effect on, the sensitivity pass simulates what the plain simulator
(:func:`simulate_many_raw`) does with that effect, bit for bit; (2) its columns (the
parameters', the effect fields' own and the initial conditions') are the derivatives of
that discrete solution, so central differences of the simulated outputs converge to
them; (3) the effects with a history (delays, dead time, second-order blowing) are
refused rather than differentiated wrongly.
"""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.model import PACKED_NAMES, PAPER_TABLE1, StaticTables, concat_runs, initial_state, pack_params
from ftbsysid.model import simulate_many_raw
from ftbsysid.model.effects import EFFECTS, KERNEL_FIELDS, Effects
from ftbsysid.model.sensitivity import (
    SENS_EFFECT_FIELDS,
    effect_vary_code,
    sensitivities_supported,
    simulate_sens_raw,
)

H = 1e-3
#: the parameters the sensitivities know (as in test_sensitivities)
VARY = ("C_pd", "C_gd", "C_pdd", "D_pd", "D_gd", "D_gdd", "tau_phi", "tau_gamma", "tau_l", "tau_n",
        "C_F", "D_F", "I_Mx", "I_My", "I_Mz", "I_Mxz")
COLS = np.arange(12, dtype=np.int64)

#: One case per effect: its fields at a typical size, with the shapes that make the runs
#: reach it (the tubing from |phi| = 0.1 rad; the bends on the narrow table below, whose
#: axes the runs leave).
CASES = {
    "coulomb_friction_roll": {"coulomb_roll": 1e-3},
    "coulomb_friction_gamma": {"coulomb_gamma": 5e-3},
    "tubing_stiffness_roll": {"tubing_k_roll": 0.03, "tubing_phi_t": 0.1},
    "cancellation_inertia": {"dI_A": 1.5e-3},
    "cancellation_gravity": {"dk_G": 0.033},
    "blowing_dependent_damping": {"dC_pd_dcmu": -0.02, "dD_gd_dcmu": -0.05},
    "aero_hysteresis": {"hysteresis_phi": 0.5, "hysteresis_gamma": 0.7},
    "static_extrapolation": {"bend_phi": -0.2, "bend_gamma": -1.0},
}


def _field(p, g, c):
    """A smooth nonlinear static field with attitude-dependent blowing increments."""
    m1 = -0.025 * p + 0.022 * g - 0.03 * p**2 * g + 0.02 * np.sin(3 * p) * g + (0.28 + 0.5 * g) * c
    m2 = -0.143 * p + 0.143 * g + 0.05 * p**2 - 0.3 * g**2 * p + (5.05 - 2.0 * p) * c
    return m1, m2


@pytest.fixture(scope="module")
def tables() -> StaticTables:
    """Axes to |phi| = 0.2 rad and |gamma| = 0.1 rad: the runs below leave them, so the
    static bends act."""
    return StaticTables.from_function(_field, np.radians(np.arange(-12, 12.1, 2.0)),
                                      np.radians(np.arange(-6, 6.1, 2.0)), [-0.02, -0.01, 0.0, 0.01, 0.02])


@pytest.fixture(scope="module")
def case(tables):
    """Three runs: one reaches the gamma stop, one has a blowing step and a ramp, one
    starts moving while blowing; I_Mxz non-zero so the coupled 2 x 2 solve is
    exercised."""
    p = PAPER_TABLE1.replace(I_Mxz=1.5e-4)
    t = np.arange(1201) * H
    cmu = np.where(t > 0.2, 0.004, 0.0) + np.where(t > 0.35, 1e-3 * np.sin(20 * (t - 0.35)), 0.0)
    runs = [(t, 0.0, initial_state(p, tables, 0.3, 0.05, 0.5, 0.2)),
            (t[:520], cmu[:520], initial_state(p, tables, -0.05, 0.02, 0.1, 0.0)),
            (t[:400], 0.005, initial_state(p, tables, 0.02, -0.03, -0.2, 0.1, cmu0=0.005))]
    return (p, *concat_runs(runs))


def _run(th, tables, t_cat, c_cat, off, x0s, eff, vary=(), ic=False):
    n = t_cat.size
    out = np.empty((n, 12))
    v = np.array(vary, np.int64)
    sout = np.empty((n, COLS.size, v.size + (4 if ic else 0)))
    stops = np.empty(len(off) - 1, np.int64)
    simulate_sens_raw(th, tables.packed(), t_cat, c_cat, off, x0s, v, COLS, out, sout, stops,
                      initial_conditions=ic, effects=eff)
    return out, sout, stops


def _check(S_j, fd, y, h, label) -> None:
    """Each output column of an exact sensitivity against its central difference: within
    1e-6 of the column's largest value (the exact derivative of the same discrete map
    agrees to ~1e-8; a missing or wrong term of the right-hand side's derivative is
    wrong by order 1), plus the differences' round-off, 1e-14 of the output's size over
    the step (a column the field barely moves, such as the blowing lags', is that
    round-off)."""
    scale = np.abs(fd).max(axis=0)
    err = np.abs(S_j - fd).max(axis=0)
    tol = 1e-6 * scale + 1e-14 * np.abs(y).max(axis=0) / h + 1e-300
    assert np.all(err <= tol), (label, err / np.maximum(scale, 1e-300))


@pytest.mark.parametrize("name", sorted(CASES))
def test_effect_sensitivities_match_central_differences(tables, case, name: str) -> None:
    """With the effect on: its simulation is the plain simulator's, and every column (the
    parameters, the effect's own fields, the initial conditions) agrees with central
    differences of that simulation. The steps leave every stop index unchanged."""
    p, t_cat, c_cat, off, x0s = case
    th = pack_params(p)
    values = CASES[name]
    eff = Effects(**values).kernel_array()
    fields = EFFECTS[name].magnitude_fields
    codes = [PACKED_NAMES.index(k) for k in VARY] + [effect_vary_code(f) for f in fields]
    out, S, stops = _run(th, tables, t_cat, c_cat, off, x0s, eff, vary=codes, ic=True)
    ref = np.empty((1, t_cat.size, 12))
    rstops = np.empty((1, 3), np.int64)
    simulate_many_raw(th[None].copy(), tables.packed(), t_cat, c_cat, off, x0s, eff, ref, rstops)
    np.testing.assert_array_equal(out, ref[0])
    # run 0 reaches the gamma stop, but where the bend's or the tubing's restoring moment
    # holds it off
    assert (stops[0] > 0) == (name not in ("static_extrapolation", "tubing_stiffness_roll"))

    def moved(theta, e):
        y, _, st = _run(theta, tables, t_cat, c_cat, off, x0s, e)
        assert np.array_equal(st, stops)
        return y

    for j, k in enumerate(VARY):
        i = PACKED_NAMES.index(k)
        h = 1e-6 * max(abs(th[i]), 1e-4)
        tp, tm = th.copy(), th.copy()
        tp[i] += h
        tm[i] -= h
        _check(S[:, :, j], (moved(tp, eff) - moved(tm, eff)) / (2 * h), out, h, (name, k))
    for q, f in enumerate(fields):
        i = KERNEL_FIELDS.index(f)
        h = 1e-6 * abs(values[f])
        ep, em = eff.copy(), eff.copy()
        ep[i] += h
        em[i] -= h
        fd = (moved(th, ep) - moved(th, em)) / (2 * h)
        assert np.abs(fd[:, :2]).max() > 0, f  # the field does move the attitude here
        _check(S[:, :, len(VARY) + q], fd, out, h, (name, f))
    n_v = len(codes)
    for r in range(3):
        a, b = off[r], off[r + 1]
        for k in range(4):
            ys = []
            for sgn in (1.0, -1.0):
                x = x0s.copy()
                icr = x[r, :4].copy()
                icr[k] += sgn * 1e-6
                x[r, :8] = initial_state(p, tables, *icr, cmu0=c_cat[a])
                ys.append(_run(th, tables, t_cat, c_cat, off, x, eff)[0][a:b])
            _check(S[a:b, :, n_v + k], (ys[0] - ys[1]) / 2e-6, out[a:b], 1e-6, (name, r, k))


def test_effects_with_a_history_are_refused(tables, case) -> None:
    """The delays, the dead time and the second-order blowing are not modelled by the
    sensitivities: the pass refuses them, and no field of theirs has a column."""
    p, t_cat, c_cat, off, x0s = case
    th = pack_params(p)
    for values in ({"tau_c": 0.002}, {"T_d": 0.005}, {"blowing_wn": 50.0}):
        eff = Effects(**values).kernel_array()
        assert not sensitivities_supported(eff)
        with pytest.raises(ValueError, match="delay"):
            _run(th, tables, t_cat, c_cat, off, x0s, eff)
    for f in ("tau_c", "T_d", "blowing_wn", "sensor_lag"):
        assert f not in SENS_EFFECT_FIELDS
        with pytest.raises(ValueError, match=f):
            effect_vary_code(f)
    assert sensitivities_supported(Effects(coulomb_roll=1e-3, hysteresis_phi=0.5).kernel_array())
