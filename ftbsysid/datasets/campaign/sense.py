"""The sensor chain of the rig: the physics of a run sampled by its three computers.

The acquisition computer (balance, roll potentiometer) keeps the reference clock; the
suspension computer (gamma potentiometer, accelerometers, motor torque) and the blowing
computer (flow meters) run on their own drifting clocks, tied to it by a shared sync
line. :func:`sense` returns the run file's content and the truth on the acquisition
samples. The random draws happen in one fixed order (clocks, sync, daq, suspension,
blowing, conditions), so that a seed gives the same campaign.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ftbsysid.datasets.sensors import (
    Clock,
    calibration_matrix,
    inertia_tensor,
    quantise,
    sync_level,
    sync_transitions,
    transmitted_loads,
)
from ftbsysid.datasets.spec import DEG, CampaignSpec, RigSpec, SensorSpec
from ftbsysid.datasets.writer import RunFile

from .scripts import Script

#: Balance calibration diagonal (loads per volt): N/V for forces, N m/V for moments.
_CAL_DIAG = np.array([2.2, 1.0, 1.9, 0.05, 0.2, 0.09])
#: A group of a run file: its attributes and its datasets.
Group = tuple[dict[str, Any], dict[str, Any]]


@dataclass(frozen=True)
class Instruments:
    """Constants of the instruments, fixed for a campaign (a test day)."""

    calibration: np.ndarray
    zero_base: np.ndarray
    pot_phi: tuple[float, float]  # deg_per_volt, zero volts
    pot_gamma: tuple[float, float]
    accel_gain: np.ndarray
    accel_zero: np.ndarray
    accel_radius: np.ndarray

    @classmethod
    def draw(cls, rng: np.random.Generator) -> "Instruments":
        """The instruments of one test day, drawn from ``rng``."""
        return cls(
            calibration=calibration_matrix(_CAL_DIAG, 0.03, rng),
            zero_base=rng.uniform(-1.0, 2.0, 6),
            pot_phi=(float(rng.choice([-1, 1]) * rng.uniform(12.0, 16.0)), float(rng.uniform(-0.3, 0.3))),
            pot_gamma=(float(rng.choice([-1, 1]) * rng.uniform(4.0, 6.0)), float(rng.uniform(-0.3, 0.3))),
            accel_gain=rng.uniform(1.8, 2.2, 2),
            accel_zero=rng.uniform(-0.15, 0.15, 2),
            accel_radius=np.array([rng.uniform(0.12, 0.16), -rng.uniform(0.03, 0.06)]),
        )


@dataclass(frozen=True, eq=False)
class _Timing:
    """Sample times of the three computers and the sync line of one run."""

    t_daq: np.ndarray
    clocks: dict[str, Clock]
    t_own: dict[str, np.ndarray]  # on each computer's own clock
    t_acq: dict[str, np.ndarray]  # the same samples on the acquisition clock
    trans: np.ndarray
    sync0: int

    def sync(self, t: np.ndarray) -> np.ndarray:
        return sync_level(t, self.trans, self.sync0)


def _at(t_acq: np.ndarray, phys: dict[str, np.ndarray], key: str) -> np.ndarray:
    """A physics history (1-D, or 2-D by columns) interpolated onto ``t_acq``."""
    y = phys[key]
    if y.ndim == 1:
        return np.interp(t_acq, phys["t"], y)
    return np.stack([np.interp(t_acq, phys["t"], y[:, j]) for j in range(y.shape[1])], axis=-1)


def _first_order(t: np.ndarray, u: np.ndarray, tau: float) -> np.ndarray:
    """Exact discretisation of a first-order lag for piecewise-constant input."""
    if tau <= 0.0:
        return u.copy()
    y = np.empty_like(u)
    y[0] = u[0]
    a = np.exp(-np.diff(t) / tau)
    for k in range(1, u.size):
        y[k] = a[k - 1] * y[k - 1] + (1.0 - a[k - 1]) * u[k - 1]
    return y


def _timing(phys: dict[str, np.ndarray], s: SensorSpec, rng: np.random.Generator) -> _Timing:
    """The computers' sample times, all inside the simulated interval."""
    t_lo, t_hi = float(phys["t"][0]), float(phys["t"][-1])
    # the other computers record a little longer than the acquisition computer: a margin
    # keeps all of them inside the physics
    margin = 0.05
    t_daq = (t_lo + margin + rng.uniform(0, 1.0 / s.rate_daq)
             + np.arange(int((t_hi - t_lo - 2 * margin) * s.rate_daq) - 1) / s.rate_daq)
    clocks = {
        name: Clock(
            offset=float(rng.uniform(-s.clock_offset_max, s.clock_offset_max)),
            drift_ppm=float(rng.uniform(-s.clock_drift_max, s.clock_drift_max)),
            rate=rate,
        )
        for name, rate in (("suspension", s.rate_suspension), ("blowing", s.rate_blowing))
    }
    t_own = {name: c.sample_times(float(t_daq[0]), float(t_daq[-1]), rng) for name, c in clocks.items()}
    t_acq = {name: clocks[name].to_acq(t_own[name]) for name in clocks}
    lo = min(float(t_daq[0]), *(float(v[0]) for v in t_acq.values()))
    hi = max(float(t_daq[-1]), *(float(v[-1]) for v in t_acq.values()))
    if lo < t_lo or hi > t_hi:
        raise AssertionError("sensor sample times outside the simulated interval")
    trans = sync_transitions(lo - 0.2, hi + 0.2, s.sync_min, s.sync_max, rng)
    return _Timing(t_daq, clocks, t_own, t_acq, trans, int(rng.integers(0, 2)))


def _daq(tm: _Timing, phys: dict[str, np.ndarray], spec: CampaignSpec, inst: Instruments,
         rng: np.random.Generator) -> tuple[Group, dict[str, np.ndarray]]:
    """The acquisition computer's group (balance, roll potentiometer) and the true kinematics it saw."""
    s, rig, m, t_daq = spec.sensors, spec.rig, spec.model, tm.t_daq
    phi = _at(t_daq, phys, "phi")
    kw = {k: _at(t_daq, phys, k) for k in ("phi_d", "phi_dd", "gamma_d", "gamma_dd")}
    r_b = np.asarray(rig.balance_from_pivot, float)
    F, M_P = transmitted_loads(
        F_aero=_at(t_daq, phys, "F_aero"), M_aero=_at(t_daq, phys, "M_aero"), phi=phi,
        inertia=inertia_tensor(m.I_Mx, m.I_My, m.I_Mz, m.I_Mxz), mass=rig.mass,
        cg=np.asarray(rig.cg_from_pivot, float), alpha=rig.alpha, **kw,
    )
    M_B = M_P - np.cross(r_b, F)
    loads = np.concatenate([F, M_B], axis=1)
    loads += rng.normal(0.0, 1.0, loads.shape) * np.array([*s.noise_F, *s.noise_M])
    zero = inst.zero_base + rng.normal(0.0, 0.002, 6)
    volts = zero + np.linalg.solve(inst.calibration, loads.T).T
    balance = quantise(volts, s.adc_bits, s.adc_range)
    dpv, z = inst.pot_phi
    phi_pot = _at(t_daq, phys, "phi_meas") if "phi_meas" in phys else phi
    pot_phi = quantise(np.degrees(phi_pot + rng.normal(0.0, s.noise_pot_deg * DEG, phi.size)) / dpv + z,
                       s.adc_bits, s.adc_range)
    group = ({"rate_hz": s.rate_daq}, {
        "t": t_daq,
        "balance": (balance, {"channels": ["Fx", "Fy", "Fz", "Mx", "My", "Mz"],
                              "calibration": inst.calibration, "zero_volts": zero}),
        "pot_phi": (pot_phi, {"deg_per_volt": dpv, "zero_volts": z}),
        "sync": tm.sync(t_daq),
    })
    return group, {"phi": phi, **kw}


def _suspension(tm: _Timing, phys: dict[str, np.ndarray], spec: CampaignSpec, inst: Instruments,
                rng: np.random.Generator) -> Group:
    """The suspension computer's group: gamma potentiometer, accelerometers, motor torque."""
    s, m = spec.sensors, spec.model
    ts = tm.t_acq["suspension"]
    gamma = _at(ts, phys, "gamma")
    gdd = _at(ts, phys, "gamma_dd")
    dgv, zg = inst.pot_gamma
    gamma_pot = _at(ts, phys, "gamma_meas") if "gamma_meas" in phys else gamma
    gdd_acc = _at(ts, phys, "gamma_dd_meas") if "gamma_dd_meas" in phys else gdd
    pot_gamma = quantise(np.degrees(gamma_pot + rng.normal(0.0, s.noise_pot_deg * DEG, ts.size)) / dgv + zg,
                         s.adc_bits, s.adc_range)
    acc = inst.accel_radius[None, :] * gdd_acc[:, None] + rng.normal(0.0, s.noise_accel, (ts.size, 2))
    accel = quantise(acc / inst.accel_gain + inst.accel_zero, s.adc_bits, s.adc_range)
    torque = (m.I_A * gdd + m.k_G * np.sin(gamma) + m.k_T * gamma
              + rng.normal(0.0, s.noise_torque, ts.size)).astype(np.float32)
    return ({"rate_hz": s.rate_suspension}, {
        "t": tm.t_own["suspension"],
        "pot_gamma": (pot_gamma, {"deg_per_volt": dgv, "zero_volts": zg}),
        "accel": (accel, {"mps2_per_volt": inst.accel_gain, "zero_volts": inst.accel_zero,
                          "radius_m": inst.accel_radius}),
        "motor_torque_Nm": torque,
        "sync": tm.sync(ts),
    })


def _blowing(tm: _Timing, phys: dict[str, np.ndarray], s: SensorSpec, rng: np.random.Generator) -> Group:
    """The blowing computer's group: the command and the flow meters, which lag it."""
    tb = tm.t_acq["blowing"]
    cmd = np.interp(tb, phys["t"], phys["cmu_cmd"])
    actual = _first_order(tb, cmd, s.valve_tau)
    right = np.clip(np.maximum(actual, 0.0) + rng.normal(0.0, s.noise_cmu, tb.size), 0.0, None)
    left = np.clip(np.maximum(-actual, 0.0) + rng.normal(0.0, s.noise_cmu, tb.size), 0.0, None)
    return ({"rate_hz": s.rate_blowing}, {
        "t": tm.t_own["blowing"],
        "cmu_right": right.astype(np.float32),
        "cmu_left": left.astype(np.float32),
        "command": cmd.astype(np.float32),
        "sync": tm.sync(tb),
    })


def _conditions(kind: str, rig: RigSpec, rng: np.random.Generator) -> dict[str, float]:
    """The tunnel conditions as measured (no wind on a wind_off run)."""
    q_meas = rig.q * (1.0 + rng.normal(0.0, 0.001)) if kind != "wind_off" else 0.0
    return {
        "U_mps": rig.U * (1.0 + rng.normal(0.0, 0.0005)) if kind != "wind_off" else 0.0,
        "rho_kgm3": rig.rho,
        "q_Pa": q_meas,
        "T_K": rig.T + rng.normal(0.0, 0.3),
        "p_Pa": rig.p + rng.normal(0.0, 20.0),
    }


def _rig_attrs(spec: CampaignSpec) -> dict[str, Any]:
    """The rig constants a run file records (model geometry, inertias, balance position)."""
    rig, m = spec.rig, spec.model
    r_b = np.asarray(rig.balance_from_pivot, float)
    return {
        "S_ref_m2": rig.S_ref, "b_m": rig.b, "d_m": rig.d,
        "I_Mx_kgm2": m.I_Mx, "I_My_kgm2": m.I_My, "I_Mz_kgm2": m.I_Mz, "I_Mxz_kgm2": m.I_Mxz,
        "I_A_kgm2": m.I_A, "k_G_Nm": m.k_G, "k_T_Nm": m.k_T, "C_F_Nms": m.C_F, "D_F_Nms": m.D_F,
        "model_mass_kg": rig.mass,
        "cg_from_balance_m": np.asarray(rig.cg_from_pivot, float) - r_b,
        "balance_from_pivot_m": r_b,
        "phi_limit_deg": math.degrees(m.phi_limit), "gamma_limit_deg": math.degrees(m.gamma_limit),
    }


def _plan_groups(script: Script, t_end: float) -> dict[str, Group]:
    """The setpoints and the logged events of a run (those up to the end of the daq log)."""
    groups: dict[str, Group] = {}
    if script.holds:
        h = script.holds
        groups["setpoints"] = ({}, {
            "t_start": np.array([x.t_start for x in h]), "t_end": np.array([x.t_end for x in h]),
            "phi_deg": np.degrees([x.phi_set for x in h]), "gamma_deg": np.degrees([x.gamma_set for x in h]),
            "cmu_right": np.array([max(x.cmu, 0.0) for x in h]), "cmu_left": np.array([max(-x.cmu, 0.0) for x in h]),
        })
    # a stop in the last margin of the simulated motion came after the logs had ended, so
    # the daq never logged it (truth.json keeps it)
    logged = [e for e in script.events if e[1] <= t_end]
    if logged:
        groups["events"] = ({}, {
            "t": np.array([e[1] for e in logged]),
            "label": np.array([e[0] for e in logged], dtype=object),
        })
    return groups


def _truth(script: Script, phys: dict[str, np.ndarray], spec: CampaignSpec, tm: _Timing,
           kin: dict[str, np.ndarray]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The run's entry of truth.json and its true histories on the acquisition samples [SI, rad]."""
    rig, t_daq, phi = spec.rig, tm.t_daq, kin["phi"]
    qsb = rig.q * rig.S_ref * rig.b
    M_aero_d = _at(t_daq, phys, "M_aero")
    series = {
        "t": t_daq, "phi": phi, "gamma": _at(t_daq, phys, "gamma"),
        **{k: kin[k] for k in ("phi_d", "phi_dd", "gamma_d", "gamma_dd")},
        "M_phi": _at(t_daq, phys, "M_phi"), "M_gamma": _at(t_daq, phys, "M_gamma"),
        "C_l": M_aero_d[:, 0] / qsb if script.kind != "wind_off" else np.zeros_like(phi),
        "C_n": M_aero_d[:, 2] / qsb if script.kind != "wind_off" else np.zeros_like(phi),
        "cmu_command": _at(t_daq, phys, "cmu_cmd"),
    }
    run = {
        "run_id": script.run_id, "kind": script.kind,
        "clocks": {k: {"offset_s": c.offset, "drift_ppm": c.drift_ppm} for k, c in tm.clocks.items()},
        "events": [{"label": e[0], "t": e[1]} for e in script.events],
        "holds": [vars(x) for x in script.holds],
    }
    if script.x_release is not None:
        run["release_attitude"] = {"phi": script.x_release[0], "gamma": script.x_release[1]}
    if script.controller is not None:
        run["controller"] = script.controller
    return run, series


def sense(script: Script, phys: dict[str, np.ndarray], spec: CampaignSpec, inst: Instruments,
          rng: np.random.Generator, started: str) -> tuple[RunFile, dict[str, Any], dict[str, np.ndarray]]:
    """Sample the physics with the three computers and build the file content.

    Returns
    -------
    RunFile
        The run file's content.
    dict
        The run's entry of truth.json.
    dict
        True histories on the acquisition samples [SI, rad].
    """
    tm = _timing(phys, spec.sensors, rng)
    daq, kin = _daq(tm, phys, spec, inst, rng)
    groups = {"daq": daq, "suspension": _suspension(tm, phys, spec, inst, rng),
              "blowing": _blowing(tm, phys, spec.sensors, rng)}
    cond = _conditions(script.kind, spec.rig, rng)
    groups.update(_plan_groups(script, float(tm.t_daq[-1])))
    root = {
        "format": "ftb-daq", "format_version": 1, "run_id": script.run_id, "kind": script.kind,
        "started_utc": started, "alpha_deg": math.degrees(spec.rig.alpha),
    }
    if script.notes:
        root["operator_notes"] = script.notes
    run = RunFile(root=root, conditions=cond, rig=_rig_attrs(spec), groups=groups)
    truth_run, series = _truth(script, phys, spec, tm, kin)
    return run, truth_run, series
