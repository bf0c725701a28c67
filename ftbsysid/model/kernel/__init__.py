"""Compiled core of the simulator: table interpolation, right-hand side, RK4, sensitivities.

Everything here takes plain arrays so numba compiles it once (``cache=True``); the public
wrappers are ``ftbsysid.model.tables`` and ``ftbsysid.model.simulate``. Modules, in
dependency order: :mod:`.layout` (indices of the parameter, effect, state and output
arrays, the run modes), :mod:`.interp` (the tables' interpolant and its gradient),
:mod:`.rhs` (the right-hand side, the inputs, the stops), :mod:`.integrate` (RK4 on the
grid, one run or a batch), :mod:`.stage_sens` (the sensitivities' derivative at one stage)
and :mod:`.sensitivities` (forward sensitivities through the RK4 steps, long steps).

numba's cache checks only the file of the function it compiled, and a caller's cached
code contains its compiled callees: after editing one module here, delete the
package's ``__pycache__`` (and that of any compiled caller elsewhere) so that no caller
keeps the old callee.
"""

from __future__ import annotations

from .layout import (
    E_BEND_GAMMA, E_BEND_PHI, E_BLOW_DAMPING, E_BLOW_WN, E_COULOMB_GAMMA, E_COULOMB_ROLL,
    E_COULOMB_VSCALE, E_DCPD, E_DDGD, E_DI_A, E_DK_G, E_HYST_GAMMA, E_HYST_PHI, E_HYST_V,
    E_TAU_C, E_TUBING_K_ROLL, E_TUBING_PHI_T, E_T_D, MODE_FREE, MODE_PRESCRIBED,
    MODE_STOPPED, N_EFFECTS, N_OUT, N_PARAMS, N_STATE, P_C_F, P_C_GD, P_C_PD, P_C_PDD,
    P_D_F, P_D_GD, P_D_GDD, P_D_PD, P_GAMMA_LIMIT, P_I_A, P_I_MX, P_I_MXZ, P_I_MY, P_I_MZ,
    P_K_G, P_K_T, P_PHI_LIMIT, P_TAU_GAMMA, P_TAU_L, P_TAU_N, P_TAU_PHI, V_EFFECT,
)
from .interp import (
    cmu_weights, eval_points, eval_table, hermite_basis, hermite_patch, hermite_patch3,
    mode_values, table_grad,
)
from .rhs import (
    at_stop, attitude, input_at, rhs, rhs_free, 
)
from .integrate import (
    history_at, rk4_update, simulate_batch, simulate_into, stage_point, store_row,
)
from .stage_sens import sens_stage
from .sensitivities import (
    clamp_sens, hermite_weights, simulate_sens_batch, simulate_sens_into, store_sens,
)

__all__ = [
    "E_BEND_GAMMA", "E_BEND_PHI", "E_BLOW_DAMPING", "E_BLOW_WN", "E_COULOMB_GAMMA",
    "E_COULOMB_ROLL", "E_COULOMB_VSCALE", "E_DCPD", "E_DDGD", "E_DI_A", "E_DK_G",
    "E_HYST_GAMMA", "E_HYST_PHI", "E_HYST_V", "E_TAU_C", "E_TUBING_K_ROLL",
    "E_TUBING_PHI_T", "E_T_D", "MODE_FREE", "MODE_PRESCRIBED", "MODE_STOPPED", "N_EFFECTS",
    "N_OUT", "N_PARAMS", "N_STATE", "P_C_F", "P_C_GD", "P_C_PD", "P_C_PDD", "P_D_F",
    "P_D_GD", "P_D_GDD", "P_D_PD", "P_GAMMA_LIMIT", "P_I_A", "P_I_MX", "P_I_MXZ", "P_I_MY",
    "P_I_MZ", "P_K_G", "P_K_T", "P_PHI_LIMIT", "P_TAU_GAMMA", "P_TAU_L", "P_TAU_N",
    "P_TAU_PHI", "V_EFFECT", "cmu_weights", "eval_points", "eval_table", "hermite_basis",
    "hermite_patch", "hermite_patch3", "mode_values", "table_grad", "at_stop", "attitude", "input_at",
    "rhs", "rhs_free", "history_at", "rk4_update", "simulate_batch",
    "simulate_into", "stage_point", "store_row", "clamp_sens", "hermite_weights",
    "sens_stage", "simulate_sens_batch", "simulate_sens_into", "store_sens",
]
