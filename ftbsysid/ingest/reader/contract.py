"""The ``ftb-daq`` v1 contract (daq-format.md) as data: kinds, labels, rig constants and bounds.

Every bound here is far outside any real rig or tunnel, so a value beyond it is a typing or
unit error in the file and not a measurement.
"""

from __future__ import annotations

FORMAT = "ftb-daq"
FORMAT_VERSION = 1
KINDS: tuple[str, ...] = ("static", "step", "free", "closed_loop", "wind_off")
EVENT_LABELS: tuple[str, ...] = ("release", "step", "stop")
BALANCE_CHANNELS: tuple[str, ...] = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
CONDITIONS: tuple[str, ...] = ("U_mps", "rho_kgm3", "q_Pa", "T_K", "p_Pa")

#: Rig constants and what they must satisfy: "pos" > 0, "nonneg" >= 0, "any" finite,
#: "vec3" finite (3,) vector.
RIG_CONSTANTS: dict[str, str] = {
    "S_ref_m2": "pos",
    "b_m": "pos",
    "d_m": "pos",
    "I_Mx_kgm2": "pos",
    "I_My_kgm2": "pos",
    "I_Mz_kgm2": "pos",
    "I_Mxz_kgm2": "any",
    "I_A_kgm2": "pos",
    "k_G_Nm": "any",
    "k_T_Nm": "any",
    "C_F_Nms": "nonneg",
    "D_F_Nms": "nonneg",
    "model_mass_kg": "pos",
    "cg_from_balance_m": "vec3",
    "balance_from_pivot_m": "vec3",
    "phi_limit_deg": "limit",
    "gamma_limit_deg": "limit",
}

#: Generous upper bounds on |rig constant| by unit (any wind-tunnel model is far inside
#: them); beyond them a value is a typing or unit error and the loads would be nonsense.
RIG_MAGNITUDE: dict[str, float] = {
    "m2": 1e3, "m": 1e2, "kgm2": 1e4, "kg": 1e5, "Nm": 1e6, "Nms": 1e6,
}

#: Bounds on the test conditions (SI): nothing on Earth's tunnels comes near them.
CONDITION_MAGNITUDE: dict[str, float] = {"U_mps": 1e4, "rho_kgm3": 1e3, "q_Pa": 1e9,
                                         "T_K": 1e4, "p_Pa": 1e9}
#: Bound on a zero offset [V]: far beyond any ADC's range.
VOLTS_MAGNITUDE = 1e3
#: Largest condition number of ``/daq/balance@calibration`` accepted: a calibration mixes
#: N/V and N m/V and is conditioned at 10 to 1000; beyond 1e6 a load is a small difference
#: of large bridge combinations, and the float32 bridge readings (7 digits) would leave it
#: with less than one significant digit.
CALIBRATION_COND_MAX = 1e6
#: A balance bridge with more than this fraction of its samples at the ADC limit is
#: saturated: the loads would be masked (NaN) over most of the run.
SATURATED_FRACTION = 0.5

SETPOINT_FIELDS: tuple[str, ...] = (
    "t_start", "t_end", "phi_deg", "gamma_deg", "cmu_right", "cmu_left",
)
SETPOINTS_REQUIRED_FOR = ("static", "step", "wind_off")
EVENTS_OPTIONAL_FOR = ("static", "wind_off")

#: Datasets of each computer's group besides ``t`` and ``sync``: name -> columns (None: 1-D).
STREAM_SPECS: dict[str, dict[str, int | None]] = {
    "daq": {"balance": 6, "pot_phi": None},
    "suspension": {"pot_gamma": None, "accel": 2, "motor_torque_Nm": None},
    "blowing": {"cmu_right": None, "cmu_left": None, "command": None},
}

#: Samples read at a time by the validation pass (bounded memory on long runs).
SCAN_CHUNK = 1 << 18
#: A sample interval longer than this many median intervals is a gap (dropped samples).
GAP_FACTOR = 1.5
#: Clipping: at least this many samples exactly at a channel's extreme ...
CLIP_MIN_SAMPLES = 5
#: ... and this many times more than at the next value inside the range.
CLIP_PILEUP = 3.0

#: ADC channels checked for clipping: stream -> (dataset, column or None, label).
ADC_CHANNELS: dict[str, tuple[tuple[str, int | None, str], ...]] = {
    "daq": tuple(("balance", j, f"/daq/balance[{n}]") for j, n in enumerate(BALANCE_CHANNELS))
    + (("pot_phi", None, "/daq/pot_phi"),),
    "suspension": (("pot_gamma", None, "/suspension/pot_gamma"),
                   ("accel", 0, "/suspension/accel[0]"), ("accel", 1, "/suspension/accel[1]")),
    "blowing": (),
}
