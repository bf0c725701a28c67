"""The forward sensitivities of the compiled simulator: which effects they model, and the
one call that simulates the free runs with them.

The sensitivities are the derivatives of the discrete RK4 solution (each stage
differentiated), so they agree with finite differences of
:func:`ftbsysid.model.simulate.simulate_many_raw` to the differences' own error and
replace them in Jacobians. They model the effects without a history (friction, tubing,
the cancellation's inertia and gravity residuals, the blowing-dependent damping, the
hysteresis, the bends); a delay, a dead time or the second-order blowing needs the
state's past or extra states, and is refused.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import kernel
from .effects import KERNEL_FIELDS, NO_EFFECTS_ARRAY
from .tables import PackedTables
from .threads import run_order, run_pieces

__all__ = ["SENS_EFFECT_FIELDS", "dead_time_inert", "dynamic_effects_off", "effect_vary_code",
           "sensitivities_supported", "simulate_sens_raw"]


#: Entries of ``Effects.kernel_array()`` that switch on an effect with a history (the
#: cancellation's delay, the blowing's dead time, the second-order blowing): the forward
#: sensitivities do not model them.
_HISTORY_MAGNITUDES = np.array([kernel.E_TAU_C, kernel.E_T_D, kernel.E_BLOW_WN])

#: The effect fields the forward sensitivities differentiate by (``simulate_sens_raw``'s
#: ``vary`` as ``kernel.V_EFFECT`` + the field's index): the magnitudes of the effects
#: without a history.
SENS_EFFECT_FIELDS = ("coulomb_roll", "coulomb_gamma", "tubing_k_roll", "dI_A", "dk_G", "dC_pd_dcmu",
                      "dD_gd_dcmu", "hysteresis_phi", "hysteresis_gamma", "bend_phi", "bend_gamma")


_SENS_MAGNITUDES = np.array([KERNEL_FIELDS.index(f) for f in SENS_EFFECT_FIELDS])


def dynamic_effects_off(eff: np.ndarray) -> bool:
    """True when ``eff`` (an ``Effects.kernel_array()``) switches no dynamic effect on
    (the sensors' effects are applied outside the kernel)."""
    e = np.asarray(eff)
    return not (np.any(e[_HISTORY_MAGNITUDES] != 0.0) or np.any(e[_SENS_MAGNITUDES] != 0.0))


def sensitivities_supported(eff: np.ndarray) -> bool:
    """True when :func:`simulate_sens_raw` models ``eff`` (an ``Effects.kernel_array()``):
    no effect with a history (delay, dead time, second-order blowing) switched on."""
    return not np.any(np.asarray(eff)[_HISTORY_MAGNITUDES] != 0.0)


def dead_time_inert(cmu_cat: np.ndarray, offsets: np.ndarray) -> bool:
    """True when every run's blowing input is constant, so that a blowing dead time
    changes nothing in them.

    The dead time only delays the input, and the kernel holds the input at its first
    value before a run starts: on a constant input the runs' simulation and
    sensitivities are those without it, and its own column is zero.

    Parameters
    ----------
    cmu_cat : ndarray
        The runs' concatenated blowing inputs [-].
    offsets : ndarray
        Run r is ``cmu_cat[offsets[r]:offsets[r + 1]]``.
    """
    c = np.asarray(cmu_cat)
    return all(bool(np.all(c[a:b] == c[a])) for a, b in zip(offsets[:-1], offsets[1:]) if b > a)


def effect_vary_code(field: str) -> int:
    """``simulate_sens_raw``'s ``vary`` code of effect field ``field`` (one of
    :data:`SENS_EFFECT_FIELDS`)."""
    if field not in SENS_EFFECT_FIELDS:
        raise ValueError(f"the forward sensitivities do not differentiate by the effect field {field!r}")
    return kernel.V_EFFECT + KERNEL_FIELDS.index(field)


def simulate_sens_raw(
    theta: np.ndarray,
    packed: PackedTables,
    t_cat: np.ndarray,
    cmu_cat: np.ndarray,
    offsets: np.ndarray,
    x0s: np.ndarray,
    vary: np.ndarray,
    cols: np.ndarray,
    out: np.ndarray,
    sout: np.ndarray,
    stops: np.ndarray,
    kmax: int = 1,
    initial_conditions: bool = True,
    mode_coef: np.ndarray | None = None,
    cmu0: np.ndarray | None = None,
    effects: np.ndarray | None = None,
) -> None:
    """Free runs with their forward sensitivities, in one compiled call.

    The sensitivities are the exact derivatives of the discrete (RK4) solution, so
    they agree with finite differences of :func:`simulate_many_raw` to the truncation
    error of the differences, and replace them in Jacobians.

    Parameters
    ----------
    theta : ndarray
        (21,) packed parameters.
    packed, t_cat, cmu_cat, offsets, x0s
        As for :func:`simulate_many_raw` (one parameter vector).
    vary : ndarray
        int64 packed indices of the parameters to differentiate by (columns 0..n_g-1),
        or :func:`effect_vary_code` of an effect field.
    cols : ndarray
        int64 output columns (``OUT_COLUMNS`` indices) whose sensitivities are wanted.
    out : ndarray
        (N_total, 12) outputs.
    sout : ndarray
        (N_total, len(cols), n_g + n_m + 4) (or n_g + n_m without initial conditions):
        d out / d column; columns n_g..n_g+n_m-1 are the coefficients of the table
        modes ``mode_coef``, the last four each run's own phi0, gamma0, phi_d0, gamma_d0
        with the lags steady at the initial attitude (as :func:`initial_state`).
    stops : ndarray
        int64 (n_runs,) stop indices.
    kmax : int
        Longest RK4 step in grid intervals (1: the grid, as :func:`simulate_raw`; more:
        see ``kernel.simulate_sens_into`` for where long steps are taken and how the
        rows inside them are filled).
    mode_coef : ndarray, optional
        (n_m, *packed.coef.shape) packed node data of table modes on the table's axes
        (``StaticTables.packed().coef`` of each) [N m]: the table of the simulation is
        ``packed`` plus z_k times mode k, and its columns are d / d z_k at z = the
        current one (a mode is linear in its coefficient). None: no mode columns.
    cmu0 : ndarray, optional
        (n_runs,) blowing at which each run's lags start steady [-]; None: the first
        sample's.
    effects : ndarray, optional
        ``Effects.kernel_array()`` of the model; None: no effects. Only effects without
        a history (:func:`sensitivities_supported`), and then only on the sample grid
        (``kmax`` 1: the long steps are sized for the nominal model's rates).
    """
    eff = NO_EFFECTS_ARRAY if effects is None else np.ascontiguousarray(effects, dtype=float)
    if not sensitivities_supported(eff):
        raise ValueError("the forward sensitivities do not model a delay, a dead time or a second-order blowing")
    if kmax > 1 and not dynamic_effects_off(eff):
        raise ValueError("long RK4 steps (kmax > 1) are for the model without effects")
    if mode_coef is None:
        mode_coef = np.zeros((0, *np.shape(packed.coef)))
    if cmu0 is None:
        cmu0 = np.asarray(cmu_cat, float)[np.asarray(offsets)[:-1]]
    mode_coef = np.ascontiguousarray(mode_coef, dtype=float)
    cmu0 = np.ascontiguousarray(cmu0, dtype=float)
    n_ic = 4 if initial_conditions else 0

    def piece(r: int) -> Any:
        a, b = offsets[r], offsets[r + 1]
        return lambda: kernel.simulate_sens_batch(theta, packed.phi, packed.gamma, packed.cmu, packed.coef,
                                                  packed.k0, eff, t_cat[a:b], cmu_cat[a:b], offsets[r:r + 2] - a,
                                                  x0s[r:r + 1], int(kmax), vary, n_ic, cols, out[a:b], sout[a:b],
                                                  stops[r:r + 1], mode_coef, cmu0[r:r + 1])

    run_pieces([piece(r) for r in run_order(offsets)], t_cat.shape[0])
