"""Synthetic campaigns: a test day of the rig, written in the ``ftb-daq`` v1 format.

:func:`make_campaign` simulates every run with the one model simulator
(:mod:`ftbsysid.model.simulate`), passes it through the sensor chain
(:mod:`ftbsysid.datasets.sensors`) and writes one file per run. The truth goes beside the
run files, never inside them: ``truth.json`` (the spec, the seed, clocks and events of
each run, and derived quantities such as the equilibrium and the linearised gains) and
``truth/<run_id>.npz`` (true histories on the acquisition samples).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ftbsysid._util import atomic_write_bytes, atomic_write_text
from ftbsysid.datasets.sensors import (
    Clock,
    calibration_matrix,
    inertia_tensor,
    quantise,
    sync_level,
    sync_transitions,
    transmitted_loads,
)
from ftbsysid.datasets.spec import DEG, CampaignSpec
from ftbsysid.datasets.writer import RunFile, write_run

#: Fine grid of the simulation, as a multiple of the acquisition rate.
OVERSAMPLE = 4
#: Balance calibration diagonal (loads per volt): N/V for forces, N m/V for moments.
_CAL_DIAG = np.array([2.2, 1.0, 1.9, 0.05, 0.2, 0.09])


class CampaignExists(FileExistsError):
    """The output folder already holds run files and overwriting was not asked for."""


@dataclass(frozen=True)
class Hold:
    """A locked attitude with held blowing, on the acquisition clock."""

    t_start: float
    t_end: float
    phi_set: float
    gamma_set: float
    cmu: float


@dataclass
class _Script:
    """The physical course of one run on the fine grid (acquisition clock)."""

    run_id: str
    kind: str
    t: np.ndarray
    cmu_cmd: np.ndarray
    phi: np.ndarray | None = None  # prescribed attitude (locked runs)
    gamma: np.ndarray | None = None
    holds: list[Hold] = field(default_factory=list)
    events: list[tuple[str, float]] = field(default_factory=list)
    release: float | None = None
    x_release: tuple[float, float] | None = None
    notes: str = ""
    control_seed: int = 0  # closed_loop runs: seed of the controller's measurement noise
    controller: dict[str, Any] | None = None  # closed_loop runs: filled by _physics


@dataclass(frozen=True)
class CampaignInfo:
    """What :func:`make_campaign` wrote.

    Attributes
    ----------
    folder : Path
    files : tuple of Path
        One per run, in run order.
    kinds : dict
        run_id -> kind.
    truth_path : Path
        ``truth.json``.
    """

    folder: Path
    files: tuple[Path, ...]
    kinds: dict[str, str]
    truth_path: Path


# ---------------------------------------------------------------------------------------
# run scripts
# ---------------------------------------------------------------------------------------
def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _locked_script(
    run_id: str,
    kind: str,
    setpoints: list[tuple[float, float, float]],
    spec: CampaignSpec,
    rng: np.random.Generator,
    t0: float,
) -> _Script:
    """Holds joined by smooth moves; attitude in rad, C_mu changed at the start of each move."""
    plan, dt = spec.plan, 1.0 / (spec.sensors.rate_daq * OVERSAMPLE)
    lock = spec.sensors.lock_error_deg * DEG
    pre = 0.5
    duration = pre + len(setpoints) * (plan.move_s + plan.hold_s) + 0.3
    t = t0 + np.arange(int(round(duration / dt)) + 1) * dt
    phi = np.zeros_like(t)
    gamma = np.zeros_like(t)
    cmu = np.zeros_like(t)
    holds: list[Hold] = []
    prev = (0.0, 0.0)
    tc = t0 + pre
    for phi_set, gamma_set, c in setpoints:
        actual = (phi_set + rng.normal(0.0, lock), gamma_set + rng.normal(0.0, lock))
        m = t >= tc
        s = _smoothstep((t[m] - tc) / plan.move_s)
        phi[m] = prev[0] + (actual[0] - prev[0]) * s
        gamma[m] = prev[1] + (actual[1] - prev[1]) * s
        cmu[m] = c
        holds.append(Hold(tc + plan.move_s, tc + plan.move_s + plan.hold_s, phi_set, gamma_set, c))
        prev = actual
        tc += plan.move_s + plan.hold_s
    return _Script(run_id, kind, t, cmu, phi, gamma, holds)


def _step_script(
    run_id: str, before: float, after: float, spec: CampaignSpec, rng: np.random.Generator, t0: float
) -> _Script:
    plan, dt = spec.plan, 1.0 / (spec.sensors.rate_daq * OVERSAMPLE)
    lock = spec.sensors.lock_error_deg * DEG
    n = int(round((plan.step_pre_s + plan.step_post_s) / dt)) + 1
    t = t0 + np.arange(n) * dt
    t_step = t0 + plan.step_pre_s + rng.uniform(-0.02, 0.02)
    phi_set, gamma_set = (a * DEG for a in plan.step_attitude_deg)
    phi = np.full_like(t, phi_set + rng.normal(0.0, lock))
    gamma = np.full_like(t, gamma_set + rng.normal(0.0, lock))
    cmu = np.where(t >= t_step, after, before)
    hold = Hold(float(t[0]), float(t[-1]), phi_set, gamma_set, before)
    return _Script(run_id, "step", t, cmu, phi, gamma, [hold], [("step", float(t_step))])


def _free_script(
    run_id: str, phi0: float, gamma0: float, c: float, spec: CampaignSpec, rng: np.random.Generator, t0: float
) -> _Script:
    plan, dt = spec.plan, 1.0 / (spec.sensors.rate_daq * OVERSAMPLE)
    n = int(round((plan.free_pre_s + plan.free_max_s) / dt)) + 1
    t = t0 + np.arange(n) * dt
    t_rel = t0 + plan.free_pre_s + rng.uniform(0.0, 0.01)
    return _Script(
        run_id, "free", t, np.full_like(t, c), release=float(t_rel), x_release=(phi0, gamma0)
    )


def _closed_loop_script(
    run_id: str, phi0: float, gamma0: float, spec: CampaignSpec, rng: np.random.Generator, t0: float
) -> _Script:
    """Like a free run, blowing commanded by the controller from the release on."""
    from ftbsysid.datasets.spec import BadSpec

    plan, dt = spec.plan, 1.0 / (spec.sensors.rate_daq * OVERSAMPLE)
    if plan.closed_loop_gain not in ("lqr", "paper"):
        raise BadSpec(f"plan.closed_loop_gain: expected 'lqr' or 'paper', got {plan.closed_loop_gain!r}")
    if not (plan.closed_loop_s > 0 and plan.closed_loop_rate_hz > 0 and 0 <= plan.closed_loop_cmu0 < plan.closed_loop_cmu_max):
        raise BadSpec("plan.closed_loop_*: need closed_loop_s > 0, closed_loop_rate_hz > 0 and "
                      "0 <= closed_loop_cmu0 < closed_loop_cmu_max")
    n = int(round((plan.free_pre_s + plan.closed_loop_s) / dt)) + 1
    t = t0 + np.arange(n) * dt
    t_rel = t0 + plan.free_pre_s + rng.uniform(0.0, 0.01)
    return _Script(run_id, "closed_loop", t, np.zeros_like(t), release=float(t_rel), x_release=(phi0, gamma0),
                   control_seed=int(rng.integers(0, 2**31)))


def _plan_scripts(spec: CampaignSpec, rng: np.random.Generator) -> list[_Script]:
    """The run list of a test day: wind_off, static sweeps, steps, free runs."""
    p = spec.plan
    d = DEG
    phi_sw = [(a * d, 0.0) for a in p.phi_sweep_deg]
    gam_sw = [(0.0, a * d) for a in p.gamma_sweep_deg]
    grid = [(a * d, g * d) for a in p.grid_phi_deg for g in p.grid_gamma_deg]
    scripts: list[_Script] = []
    counter = iter(range(1, 10_000))

    def rid() -> str:
        return f"run_{next(counter):04d}"

    def t0() -> float:
        return float(rng.uniform(-1.0, 3.0))

    wind_off_points = [(a, g, 0.0) for a, g in phi_sw + gam_sw + grid]
    if wind_off_points:
        scripts.append(_locked_script(rid(), "wind_off", wind_off_points, spec, rng, t0()))
    static_sets: list[list[tuple[float, float, float]]] = []
    static_sets += [[(a, g, c) for a, g in phi_sw] for c in p.phi_sweep_cmu]
    static_sets += [[(a, g, c) for a, g in gam_sw] for c in p.gamma_sweep_cmu]
    static_sets += [[(ph * d, 0.0, c) for c in p.cmu_sweep] for ph in p.cmu_sweep_phi_deg]
    static_sets += [[(a, g, c) for a, g in grid] for c in p.grid_cmu]
    for pts in static_sets:
        if pts:
            scripts.append(_locked_script(rid(), "static", pts, spec, rng, t0()))
    for _ in range(p.step_repeats):
        for before, after in p.step_cmu:
            scripts.append(_step_script(rid(), before, after, spec, rng, t0()))
    for i in range(p.n_free):
        phi0 = spec.aero.phi_E + rng.uniform(-p.free_init_deg, p.free_init_deg) * d
        gamma0 = spec.aero.gamma_E + rng.uniform(-p.free_init_deg, p.free_init_deg) * d
        c = p.free_cmu[i % len(p.free_cmu)] if p.free_cmu else 0.0
        scripts.append(_free_script(rid(), phi0, gamma0, c, spec, rng, t0()))
    for j, (ph, ga) in enumerate(p.free_release_deg):
        phi0 = (ph + rng.uniform(-1.0, 1.0)) * d
        gamma0 = (ga + rng.uniform(-1.0, 1.0)) * d
        c = p.free_cmu[(p.n_free + j) % len(p.free_cmu)] if p.free_cmu else 0.0
        scripts.append(_free_script(rid(), phi0, gamma0, c, spec, rng, t0()))
    for _ in range(p.n_closed_loop):
        # about the paper's release (Fig. 13), +-1 deg so that the runs differ
        phi0 = (p.closed_loop_init_deg[0] + rng.uniform(-1.0, 1.0)) * d
        gamma0 = (p.closed_loop_init_deg[1] + rng.uniform(-1.0, 1.0)) * d
        scripts.append(_closed_loop_script(rid(), phi0, gamma0, spec, rng, t0()))
    return scripts


# ---------------------------------------------------------------------------------------
# physics of one run on the fine grid
# ---------------------------------------------------------------------------------------
def _deriv(y: np.ndarray, dt: float) -> np.ndarray:
    return np.gradient(y, dt)


def _physics(script: _Script, spec: CampaignSpec, tables: Any, effects: Any) -> dict[str, np.ndarray]:
    """True attitude, rates, aerodynamic moments and forces of a run on its fine grid."""
    from ftbsysid.model import initial_state, simulate, simulate_locked

    m, t = spec.model, script.t
    dt = float(t[1] - t[0])
    wind = script.kind != "wind_off"
    cmu = script.cmu_cmd
    stop_t: float | None = None
    if script.phi is not None:
        phi, gamma = script.phi, script.gamma
        phi_d, gamma_d = _deriv(phi, dt), _deriv(gamma, dt)
        phi_dd, gamma_dd = _deriv(phi_d, dt), _deriv(gamma_d, dt)
        if wind:
            tr = simulate_locked(m, tables, t, phi, gamma, cmu, effects=effects)
            M_phi, M_gamma = tr.M_phi_A, tr.M_gamma_A
        else:
            M_phi = M_gamma = np.zeros_like(t)
    else:
        assert script.release is not None and script.x_release is not None
        i_rel = int(np.searchsorted(t, script.release))
        phi0, gamma0 = script.x_release
        if script.kind == "closed_loop":
            from ftbsysid.control.closed_loop import synthetic_closed_loop

            tr, script.controller = synthetic_closed_loop(spec, tables, effects, t[i_rel:], phi0, gamma0,
                                                          script.control_seed)
            cmu = np.concatenate([cmu[:i_rel], tr.cmu])
        else:
            x0 = initial_state(m, tables, phi0, gamma0, cmu0=float(cmu[0]))
            tr = simulate(m, tables, t[i_rel:], cmu[i_rel:], x0, effects=effects)
        n_pre = i_rel
        phi = np.concatenate([np.full(n_pre, phi0), tr.phi])
        gamma = np.concatenate([np.full(n_pre, gamma0), tr.gamma])
        phi_d = np.concatenate([np.zeros(n_pre), tr.phi_d])
        gamma_d = np.concatenate([np.zeros(n_pre), tr.gamma_d])
        phi_dd = np.concatenate([np.zeros(n_pre), tr.phi_dd])
        gamma_dd = np.concatenate([np.zeros(n_pre), tr.gamma_dd])
        M_phi = np.concatenate([np.full(n_pre, tr.M_phi_A[0]), tr.M_phi_A])
        M_gamma = np.concatenate([np.full(n_pre, tr.M_gamma_A[0]), tr.M_gamma_A])
        script.events = [("release", float(script.release))]
        if tr.stop_index >= 0:
            stop_t = float(tr.t[tr.stop_index])
            script.events.append(("stop", stop_t))
            # record a little after the stop, then end the run
            keep = t <= stop_t + spec.plan.free_post_s
            t, cmu = t[keep], cmu[keep]
            phi, gamma, phi_d, gamma_d = phi[keep], gamma[keep], phi_d[keep], gamma_d[keep]
            phi_dd, gamma_dd, M_phi, M_gamma = phi_dd[keep], gamma_dd[keep], M_phi[keep], M_gamma[keep]
    a = spec.aero
    if wind:
        _, M_y, _ = a.moments(phi, gamma, cmu)
        cph = np.cos(phi)
        # split M_gamma into body y and z: M_gamma = M_y sin(phi) + M_z cos(phi)
        M_z = (M_gamma - M_y * np.sin(phi)) / np.where(np.abs(cph) < 0.05, np.sign(cph + 1e-12) * 0.05, cph)
        M_aero = np.stack([M_phi, M_y, M_z], axis=-1)
        F_aero = a.forces(phi, gamma, cmu)
    else:
        M_aero = np.zeros((t.size, 3))
        F_aero = np.zeros((t.size, 3))
    out = dict(
        t=t, phi=phi, gamma=gamma, phi_d=phi_d, gamma_d=gamma_d, phi_dd=phi_dd, gamma_dd=gamma_dd,
        M_phi=M_phi, M_gamma=M_gamma, M_aero=M_aero, F_aero=F_aero, cmu_cmd=cmu,
    )
    if effects is not None and effects.on_sensors:
        # what the sensors report (potentiometer lag, accelerometer scale): only the
        # readings change, the physics (balance loads, motor torque) stays true
        from ftbsysid.model.effects import apply_sensor_effects

        out["phi_meas"], out["gamma_meas"], out["gamma_dd_meas"] = apply_sensor_effects(
            effects, t, phi, gamma, gamma_dd)
    return out


# ---------------------------------------------------------------------------------------
# sensors and file
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Instruments:
    """Constants of the instruments, fixed for a campaign (a test day)."""

    calibration: np.ndarray
    zero_base: np.ndarray
    pot_phi: tuple[float, float]  # deg_per_volt, zero volts
    pot_gamma: tuple[float, float]
    accel_gain: np.ndarray
    accel_zero: np.ndarray
    accel_radius: np.ndarray

    @classmethod
    def draw(cls, rng: np.random.Generator) -> "_Instruments":
        return cls(
            calibration=calibration_matrix(_CAL_DIAG, 0.03, rng),
            zero_base=rng.uniform(-1.0, 2.0, 6),
            pot_phi=(float(rng.choice([-1, 1]) * rng.uniform(12.0, 16.0)), float(rng.uniform(-0.3, 0.3))),
            pot_gamma=(float(rng.choice([-1, 1]) * rng.uniform(4.0, 6.0)), float(rng.uniform(-0.3, 0.3))),
            accel_gain=rng.uniform(1.8, 2.2, 2),
            accel_zero=rng.uniform(-0.15, 0.15, 2),
            accel_radius=np.array([rng.uniform(0.12, 0.16), -rng.uniform(0.03, 0.06)]),
        )


def _at(t_acq: np.ndarray, phys: dict[str, np.ndarray], key: str) -> np.ndarray:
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


def _sense(
    script: _Script,
    phys: dict[str, np.ndarray],
    spec: CampaignSpec,
    inst: _Instruments,
    rng: np.random.Generator,
    started: str,
) -> tuple[RunFile, dict[str, Any], dict[str, np.ndarray]]:
    """Sample the physics with the three computers and build the file content."""
    s, rig, m = spec.sensors, spec.rig, spec.model
    t_lo, t_hi = float(phys["t"][0]), float(phys["t"][-1])
    # acquisition computer: its own clock is the reference
    # the other computers record a little longer than the acquisition computer: keep a
    # margin so that the physics covers all of them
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
    # the physics must cover every sample: extend by holding the end values
    lo = min(float(t_daq[0]), *(float(v[0]) for v in t_acq.values()))
    hi = max(float(t_daq[-1]), *(float(v[-1]) for v in t_acq.values()))
    if lo < t_lo or hi > t_hi:
        raise AssertionError("sensor sample times outside the simulated interval")
    trans = sync_transitions(lo - 0.2, hi + 0.2, s.sync_min, s.sync_max, rng)
    sync0 = int(rng.integers(0, 2))

    # --- daq: balance, roll potentiometer
    phi = _at(t_daq, phys, "phi")
    kw = {k: _at(t_daq, phys, k) for k in ("phi_d", "phi_dd", "gamma_d", "gamma_dd")}
    cg = np.asarray(rig.cg_from_pivot, float)
    r_b = np.asarray(rig.balance_from_pivot, float)
    F, M_P = transmitted_loads(
        F_aero=_at(t_daq, phys, "F_aero"), M_aero=_at(t_daq, phys, "M_aero"), phi=phi,
        inertia=inertia_tensor(m.I_Mx, m.I_My, m.I_Mz, m.I_Mxz), mass=rig.mass, cg=cg, alpha=rig.alpha, **kw,
    )
    M_B = M_P - np.cross(r_b, F)
    loads = np.concatenate([F, M_B], axis=1)
    loads += rng.normal(0.0, 1.0, loads.shape) * np.array([*s.noise_F, *s.noise_M])
    zero = inst.zero_base + rng.normal(0.0, 0.002, 6)
    volts = zero + np.linalg.solve(inst.calibration, loads.T).T
    balance = quantise(volts, s.adc_bits, s.adc_range)
    dpv, z = inst.pot_phi
    phi_pot = _at(t_daq, phys, "phi_meas") if "phi_meas" in phys else phi
    pot_phi = quantise(np.degrees(phi_pot + rng.normal(0.0, s.noise_pot_deg * DEG, phi.size)) / dpv + z, s.adc_bits, s.adc_range)

    # --- suspension: gamma potentiometer, accelerometers, motor torque
    ts = t_acq["suspension"]
    gamma = _at(ts, phys, "gamma")
    gdd = _at(ts, phys, "gamma_dd")
    dgv, zg = inst.pot_gamma
    gamma_pot = _at(ts, phys, "gamma_meas") if "gamma_meas" in phys else gamma
    gdd_acc = _at(ts, phys, "gamma_dd_meas") if "gamma_dd_meas" in phys else gdd
    pot_gamma = quantise(np.degrees(gamma_pot + rng.normal(0.0, s.noise_pot_deg * DEG, ts.size)) / dgv + zg, s.adc_bits, s.adc_range)
    acc = inst.accel_radius[None, :] * gdd_acc[:, None] + rng.normal(0.0, s.noise_accel, (ts.size, 2))
    accel = quantise(acc / inst.accel_gain + inst.accel_zero, s.adc_bits, s.adc_range)
    torque = (m.I_A * gdd + m.k_G * np.sin(gamma) + m.k_T * gamma + rng.normal(0.0, s.noise_torque, ts.size)).astype(np.float32)

    # --- blowing: flow meters lag the command
    tb = t_acq["blowing"]
    cmd = np.interp(tb, phys["t"], phys["cmu_cmd"])
    actual = _first_order(tb, cmd, s.valve_tau)
    right = np.clip(np.maximum(actual, 0.0) + rng.normal(0.0, s.noise_cmu, tb.size), 0.0, None)
    left = np.clip(np.maximum(-actual, 0.0) + rng.normal(0.0, s.noise_cmu, tb.size), 0.0, None)

    q_meas = rig.q * (1.0 + rng.normal(0.0, 0.001)) if script.kind != "wind_off" else 0.0
    cond = {
        "U_mps": rig.U * (1.0 + rng.normal(0.0, 0.0005)) if script.kind != "wind_off" else 0.0,
        "rho_kgm3": rig.rho,
        "q_Pa": q_meas,
        "T_K": rig.T + rng.normal(0.0, 0.3),
        "p_Pa": rig.p + rng.normal(0.0, 20.0),
    }
    rig_attrs = {
        "S_ref_m2": rig.S_ref, "b_m": rig.b, "d_m": rig.d,
        "I_Mx_kgm2": m.I_Mx, "I_My_kgm2": m.I_My, "I_Mz_kgm2": m.I_Mz, "I_Mxz_kgm2": m.I_Mxz,
        "I_A_kgm2": m.I_A, "k_G_Nm": m.k_G, "k_T_Nm": m.k_T, "C_F_Nms": m.C_F, "D_F_Nms": m.D_F,
        "model_mass_kg": rig.mass,
        "cg_from_balance_m": cg - r_b,
        "balance_from_pivot_m": r_b,
        "phi_limit_deg": math.degrees(m.phi_limit), "gamma_limit_deg": math.degrees(m.gamma_limit),
    }
    root = {
        "format": "ftb-daq", "format_version": 1, "run_id": script.run_id, "kind": script.kind,
        "started_utc": started, "alpha_deg": math.degrees(rig.alpha),
    }
    if script.notes:
        root["operator_notes"] = script.notes
    groups: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
        "daq": ({"rate_hz": s.rate_daq}, {
            "t": t_daq,
            "balance": (balance, {"channels": ["Fx", "Fy", "Fz", "Mx", "My", "Mz"],
                                  "calibration": inst.calibration, "zero_volts": zero}),
            "pot_phi": (pot_phi, {"deg_per_volt": dpv, "zero_volts": z}),
            "sync": sync_level(t_daq, trans, sync0),
        }),
        "suspension": ({"rate_hz": s.rate_suspension}, {
            "t": t_own["suspension"],
            "pot_gamma": (pot_gamma, {"deg_per_volt": dgv, "zero_volts": zg}),
            "accel": (accel, {"mps2_per_volt": inst.accel_gain, "zero_volts": inst.accel_zero,
                              "radius_m": inst.accel_radius}),
            "motor_torque_Nm": torque,
            "sync": sync_level(ts, trans, sync0),
        }),
        "blowing": ({"rate_hz": s.rate_blowing}, {
            "t": t_own["blowing"],
            "cmu_right": right.astype(np.float32),
            "cmu_left": left.astype(np.float32),
            "command": cmd.astype(np.float32),
            "sync": sync_level(tb, trans, sync0),
        }),
    }
    if script.holds:
        h = script.holds
        groups["setpoints"] = ({}, {
            "t_start": np.array([x.t_start for x in h]), "t_end": np.array([x.t_end for x in h]),
            "phi_deg": np.degrees([x.phi_set for x in h]), "gamma_deg": np.degrees([x.gamma_set for x in h]),
            "cmu_right": np.array([max(x.cmu, 0.0) for x in h]), "cmu_left": np.array([max(-x.cmu, 0.0) for x in h]),
        })
    # a stop in the last margin of the simulated motion came after the logs had ended:
    # the daq never logged it (truth.json keeps it)
    logged = [e for e in script.events if e[1] <= float(t_daq[-1])]
    if logged:
        groups["events"] = ({}, {
            "t": np.array([e[1] for e in logged]),
            "label": np.array([e[0] for e in logged], dtype=object),
        })
    run = RunFile(root=root, conditions=cond, rig=rig_attrs, groups=groups)

    # truth on the acquisition samples, SI and radians
    qsb = rig.q * rig.S_ref * rig.b
    M_aero_d = _at(t_daq, phys, "M_aero")
    truth_series = {
        "t": t_daq, "phi": phi, "gamma": _at(t_daq, phys, "gamma"), **kw,
        "M_phi": _at(t_daq, phys, "M_phi"), "M_gamma": _at(t_daq, phys, "M_gamma"),
        "C_l": M_aero_d[:, 0] / qsb if script.kind != "wind_off" else np.zeros_like(phi),
        "C_n": M_aero_d[:, 2] / qsb if script.kind != "wind_off" else np.zeros_like(phi),
        "cmu_command": _at(t_daq, phys, "cmu_cmd"),
    }
    truth_run = {
        "run_id": script.run_id, "kind": script.kind,
        "clocks": {k: {"offset_s": c.offset, "drift_ppm": c.drift_ppm} for k, c in clocks.items()},
        "events": [{"label": e[0], "t": e[1]} for e in script.events],
        "holds": [vars(x) for x in script.holds],
    }
    if script.x_release is not None:
        truth_run["release_attitude"] = {"phi": script.x_release[0], "gamma": script.x_release[1]}
    if script.controller is not None:
        truth_run["controller"] = script.controller
    return run, truth_run, truth_series


# ---------------------------------------------------------------------------------------
# the campaign
# ---------------------------------------------------------------------------------------
def _symmetric_axis(half: float) -> np.ndarray:
    """Nodes every 1 deg (fewer at the ends if ``half`` is not whole) on [-half, half] [rad]."""
    h = round(math.degrees(half), 9)
    inner = np.arange(-math.floor(h), math.floor(h) + 0.01, 1.0)
    nodes = np.concatenate([[-h], inner, [h]]) if h > math.floor(h) else inner
    return np.radians(nodes)


def truth_tables(spec: CampaignSpec):
    """The true static tables (a fine grid of the analytic truth) the simulator consumes."""
    from ftbsysid.model import StaticTables

    a = spec.aero
    # 1 deg nodes over the truth's table range; beyond it the simulator extrapolates
    phi_ax = _symmetric_axis(a.table_phi_max)
    gam_ax = _symmetric_axis(a.table_gamma_max)
    c = np.concatenate([np.linspace(-0.08, -0.02, 7)[:-1], np.linspace(-0.02, 0.02, 81), np.linspace(0.02, 0.08, 7)[1:]])
    return StaticTables.from_function(spec.aero.gamma_moment, phi_ax, gam_ax, c)


def _derived_truth(spec: CampaignSpec, tables: Any) -> dict[str, Any]:
    """Equilibrium, static derivatives and linearised gains of the truth, for tests."""
    out: dict[str, Any] = {}
    try:
        from ftbsysid.model import linearise

        lm = linearise(spec.model, tables, C_mu0=0.01, amplitude=0.01)
        out["equilibrium"] = {"phi": float(lm.x_E[2]), "gamma": float(lm.x_E[3])}
        out["linear"] = lm.blowing.to_dict()
        ev = np.linalg.eigvals(lm.A)
        out["eigenvalues"] = [[float(e.real), float(e.imag)] for e in ev]
        out["max_real_eigenvalue"] = float(ev.real.max())
    except Exception as e:  # derived truth is a convenience; the campaign is still valid
        out["error"] = f"{type(e).__name__}: {e}"
    return out


def make_campaign(
    outdir: str | Path,
    seed: int = 0,
    spec: CampaignSpec | None = None,
    *,
    overwrite: bool = False,
    truth_series: bool = True,
    progress: Callable[[int, int, str], None] | None = None,
) -> CampaignInfo:
    """Simulate a test day and write it as ``ftb-daq`` v1 files.

    Parameters
    ----------
    outdir : path
        Folder to write into (created). Files already there are never replaced unless
        ``overwrite``.
    seed : int
        Seed of every random draw (sensors, clocks, initial attitudes).
    spec : CampaignSpec, optional
        The truth and the run plan; default: the paper's values and a full test day.
    truth_series : bool
        Also write ``truth/<run_id>.npz`` with the true histories on the acquisition samples.
    progress : callable, optional
        Called as ``progress(i, n, run_id)`` after each run.

    Returns
    -------
    CampaignInfo
    """
    spec = spec or CampaignSpec()
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    if not overwrite and (any(out.glob("*.h5")) or (out / "truth.json").exists()):
        raise CampaignExists(f"{out}: already holds a campaign (use overwrite to replace it)")
    rng = np.random.default_rng(seed)
    tables = truth_tables(spec)
    effects = getattr(spec, "effects", None)
    inst = _Instruments.draw(rng)
    scripts = _plan_scripts(spec, rng)
    files: list[Path] = []
    runs_truth: list[dict[str, Any]] = []
    start = np.datetime64("2026-03-02T09:00:00", "ms")
    if scripts and scripts[-1].kind == "free":
        scripts[-1].notes = "released by hand; <b>check</b> stop & \"limit\" switch ✓"
    for i, sc in enumerate(scripts):
        phys = _physics(sc, spec, tables, effects)
        started = str(start + np.timedelta64(int(i * 180_000 + rng.integers(0, 60_000)), "ms")) + "+00:00"
        run, truth_run, series = _sense(sc, phys, spec, inst, rng, started)
        path = write_run(out / f"{sc.run_id}.h5", run)
        truth_run["file"] = path.name
        truth_run["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
        runs_truth.append(truth_run)
        if truth_series:
            (out / "truth").mkdir(exist_ok=True)
            _atomic_npz(out / "truth" / f"{sc.run_id}.npz", series)
        files.append(path)
        if progress is not None:
            progress(i + 1, len(scripts), sc.run_id)
    truth = {
        "generator": "ftbsysid.datasets",
        "seed": seed,
        "spec": spec.to_dict(),
        "derived": _derived_truth(spec, tables),
        "runs": runs_truth,
    }
    truth_path = atomic_write_text(out / "truth.json", json.dumps(truth, indent=1))
    return CampaignInfo(out, tuple(files), {r["run_id"]: r["kind"] for r in runs_truth}, truth_path)


def _atomic_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


@dataclass(frozen=True)
class Truth:
    """The truth of a campaign written by :func:`make_campaign`."""

    folder: Path
    seed: int
    spec: CampaignSpec
    derived: dict[str, Any]
    runs: dict[str, dict[str, Any]]

    def series(self, run_id: str) -> dict[str, np.ndarray]:
        """True histories of a run on its acquisition samples."""
        with np.load(self.folder / "truth" / f"{run_id}.npz") as z:
            return {k: z[k] for k in z.files}

    def tables(self):
        return truth_tables(self.spec)


def load_truth(folder: str | Path) -> Truth:
    """Read ``truth.json`` of a synthetic campaign."""
    folder = Path(folder)
    d = json.loads((folder / "truth.json").read_text(encoding="utf-8"))
    return Truth(
        folder=folder,
        seed=int(d["seed"]),
        spec=CampaignSpec.from_dict(d["spec"]),
        derived=d.get("derived", {}),
        runs={r["run_id"]: r for r in d["runs"]},
    )
