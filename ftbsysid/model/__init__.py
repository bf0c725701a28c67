"""ftbsysid.model: the physics of the FTB roll-yaw rig.

Parameters (``ModelParams``, ``LinearBlowing``), static tables (``StaticTables``),
switchable unmodelled effects (``Effects``, ``EFFECTS``), the one compiled simulator
(``simulate``, ``simulate_locked``, ``simulate_many``, ``simulate_raw``) and the
linearisation (``linear_matrices``, ``linearise``).
"""

from .effects import EFFECTS, EffectSpec, Effects, apply_sensor_effects
from .linearise import (
    LinearModel,
    NoEquilibriumError,
    describing_function,
    describing_function_gain,
    find_equilibrium,
    linear_matrices,
    linearise,
    numerical_jacobian,
    static_derivatives,
)
from .params import (
    FREE_FIT_NAMES,
    PACKED_NAMES,
    PAPER_TABLE1,
    PAPER_TABLE2,
    STEP_FIT_NAMES,
    UNITS,
    LinearBlowing,
    ModelParams,
    pack_params,
    unpack_params,
)
from .simulate import (
    OUT_COLUMNS,
    STATE_NAMES,
    Trajectory,
    concat_runs,
    initial_state,
    simulate,
    simulate_locked,
    simulate_many,
    simulate_many_raw,
    simulate_raw,
    state_derivative,
)
from .tables import PackedTables, StaticTables

__all__ = [
    "EFFECTS", "EffectSpec", "Effects", "apply_sensor_effects",
    "LinearModel", "NoEquilibriumError", "describing_function", "describing_function_gain",
    "find_equilibrium", "linear_matrices", "linearise", "numerical_jacobian",
    "static_derivatives",
    "FREE_FIT_NAMES", "PACKED_NAMES", "PAPER_TABLE1", "PAPER_TABLE2", "STEP_FIT_NAMES",
    "UNITS", "LinearBlowing", "ModelParams", "pack_params", "unpack_params",
    "OUT_COLUMNS", "STATE_NAMES", "Trajectory", "concat_runs", "initial_state", "simulate",
    "simulate_locked", "simulate_many", "simulate_many_raw", "simulate_raw",
    "state_derivative",
    "PackedTables", "StaticTables",
]
