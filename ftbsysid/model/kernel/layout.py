"""Layout of the arrays the compiled kernel reads and writes.

Module-level integers are compile-time constants for numba, so the kernels index their
plain arrays by these names at no cost.

Parameter vector ``th`` (``N_PARAMS``): indices ``P_*``, in ``params.PACKED_NAMES``
order (``simulate.py`` checks the two agree at import).

Effects vector ``eff`` (``effects.N_KERNEL_EFFECTS``): indices ``E_*``, the
dynamics-side fields of ``Effects.kernel_array()``.

Sensitivity columns ``vary`` (``kernel.simulate_sens_batch``): packed parameter
indices, or ``V_EFFECT + E_*`` for an effect field.

Internal state ``x`` (``N_STATE``): phi, gamma, phi_d, gamma_d, lambda1, lambda2, zeta1,
zeta2, zeta1_d, zeta2_d; the last two are used only by the second-order blowing effect.

Auxiliaries ``aux`` (4) of one right-hand-side evaluation: phi_dd, gamma_dd, M_phi_A,
M_gamma_A.

Output rows ``out`` (``N_OUT`` columns): phi, gamma, phi_d, gamma_d, phi_dd, gamma_dd,
lambda1, lambda2, zeta1, zeta2, M_phi_A, M_gamma_A.

Packed tables (``StaticTables.packed``): axes ``pax`` (phi), ``gax`` (gamma), ``cax``
(cmu), node data ``coef`` of shape (n_phi, n_gamma, n_cmu, 2, 4) holding, for moment q
(0 = M_phi, 1 = M_gamma), the value, d/dphi, d/dgamma and d2/dphi dgamma at each node,
and ``k0`` the index of cmu = 0.

Modes of a run: ``MODE_FREE`` (free motion), ``MODE_PRESCRIBED`` (attitude given, lags
integrated) and ``MODE_STOPPED`` (attitude frozen at a mechanical stop).
"""

from __future__ import annotations

from .. import effects as _e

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
N_EFFECTS = _e.N_KERNEL_EFFECTS

#: A sensitivity column of the kernel array's effect field e is ``vary`` code
#: ``V_EFFECT + e`` (codes below it are packed parameter indices).
V_EFFECT = 64
