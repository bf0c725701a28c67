"""The compiled kernel's array layout and its small building blocks.

Truths: the index constants of ``kernel.layout`` name the entries of the packed
parameter vector and of the effects array; the input and history interpolation, the
stop clamp and the Hermite weights follow their documented rules.
"""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.model import PACKED_NAMES, kernel
from ftbsysid.model.effects import KERNEL_FIELDS, N_KERNEL_EFFECTS

#: layout constant -> the packed parameter it must index
PARAMS = {
    "P_C_PD": "C_pd", "P_C_GD": "C_gd", "P_C_PDD": "C_pdd", "P_D_PD": "D_pd", "P_D_GD": "D_gd",
    "P_D_GDD": "D_gdd", "P_TAU_PHI": "tau_phi", "P_TAU_GAMMA": "tau_gamma", "P_TAU_L": "tau_l",
    "P_TAU_N": "tau_n", "P_C_F": "C_F", "P_D_F": "D_F", "P_I_MX": "I_Mx", "P_I_MY": "I_My",
    "P_I_MZ": "I_Mz", "P_I_MXZ": "I_Mxz", "P_I_A": "I_A", "P_K_G": "k_G", "P_K_T": "k_T",
    "P_PHI_LIMIT": "phi_limit", "P_GAMMA_LIMIT": "gamma_limit",
}
#: layout constant -> the Effects field it must index
EFFECTS = {
    "E_COULOMB_ROLL": "coulomb_roll", "E_COULOMB_GAMMA": "coulomb_gamma",
    "E_COULOMB_VSCALE": "coulomb_velocity_scale", "E_TUBING_K_ROLL": "tubing_k_roll",
    "E_TUBING_PHI_T": "tubing_phi_t", "E_DI_A": "dI_A", "E_DK_G": "dk_G", "E_TAU_C": "tau_c",
    "E_T_D": "T_d", "E_BLOW_WN": "blowing_wn", "E_BLOW_DAMPING": "blowing_damping",
    "E_DCPD": "dC_pd_dcmu", "E_DDGD": "dD_gd_dcmu", "E_HYST_PHI": "hysteresis_phi",
    "E_HYST_GAMMA": "hysteresis_gamma", "E_HYST_V": "hysteresis_velocity_scale",
    "E_BEND_PHI": "bend_phi", "E_BEND_GAMMA": "bend_gamma",
}


def test_layout_indexes_the_packed_parameters_and_effects() -> None:
    assert kernel.N_PARAMS == len(PACKED_NAMES) == len(PARAMS)
    for const, name in PARAMS.items():
        assert PACKED_NAMES[getattr(kernel, const)] == name, const
    assert kernel.N_EFFECTS == N_KERNEL_EFFECTS == len(EFFECTS)
    for const, name in EFFECTS.items():
        assert KERNEL_FIELDS[getattr(kernel, const)] == name, const
    assert len({kernel.MODE_FREE, kernel.MODE_PRESCRIBED, kernel.MODE_STOPPED}) == 3


def test_input_at_holds_then_interpolates_then_clamps() -> None:
    u = np.array([1.0, 3.0, 7.0])
    assert kernel.input_at(u, 0.0, 0.5, -1.0) == 1.0  # u[0] before the start
    assert kernel.input_at(u, 0.0, 0.5, 0.25) == pytest.approx(2.0)
    assert kernel.input_at(u, 0.0, 0.5, 0.875) == pytest.approx(6.0)
    assert kernel.input_at(u, 0.0, 0.5, 5.0) == 7.0


def test_history_at_reads_only_the_rows_already_written() -> None:
    out = np.zeros((4, kernel.N_OUT))
    out[:, 1] = [0.0, 2.0, 4.0, 99.0]
    assert kernel.history_at(out, 1, -5.0, 0.0, 1.0, -0.1, 2) == -5.0  # before the start
    assert kernel.history_at(out, 1, -5.0, 0.0, 1.0, 1.5, 2) == pytest.approx(3.0)
    assert kernel.history_at(out, 1, -5.0, 0.0, 1.0, 2.7, 2) == 4.0  # row 3 not yet written
    assert kernel.history_at(out, 1, -5.0, 0.0, 1.0, 0.5, -1) == -5.0  # nothing written


def test_at_stop_clamps_the_coordinate_and_zeroes_both_rates() -> None:
    x = np.array([0.1, -0.7, 1.0, -2.0, 5.0, 6.0, 0.0, 0.0, 0.0, 0.0])
    assert not kernel.at_stop(x.copy(), 1.0, 1.0)
    assert kernel.at_stop(x, 1.0, 0.5)
    np.testing.assert_array_equal(x[:4], [0.1, -0.5, 0.0, 0.0])
    np.testing.assert_array_equal(x[4:6], [5.0, 6.0])


def test_hermite_weights_interpolate_a_cubic_exactly() -> None:
    hs = 0.3
    f = np.polynomial.Polynomial([0.2, -1.0, 0.5, 2.0])
    df = f.deriv()
    for u in (0.0, 0.25, 0.5, 0.9, 1.0):
        w00, w01, w10, w11 = kernel.hermite_weights(u, hs)
        v = w00 * f(0.0) + w01 * f(hs) + w10 * df(0.0) + w11 * df(hs)
        assert v == pytest.approx(f(u * hs), abs=1e-14)
