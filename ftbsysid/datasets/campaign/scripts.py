"""The run plan of a test day: what each run does, on its fine simulation grid.

A :class:`Script` is the physical course of one run as the operator planned it (locked
holds and moves, blowing steps, releases); :func:`plan_scripts` lists the runs of a
campaign in the order they are flown.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftbsysid.datasets.spec import DEG, BadSpec, CampaignSpec

#: Fine grid of the simulation, as a multiple of the acquisition rate.
OVERSAMPLE = 4


@dataclass(frozen=True)
class Hold:
    """A locked attitude with held blowing, on the acquisition clock."""

    t_start: float
    t_end: float
    phi_set: float
    gamma_set: float
    cmu: float


@dataclass
class Script:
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
    controller: dict[str, Any] | None = None  # closed_loop runs: the controller flown (set by physics)


def smoothstep(x: np.ndarray) -> np.ndarray:
    """The quintic ramp from 0 to 1 on [0, 1] with zero slope and curvature at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def locked_script(
    run_id: str,
    kind: str,
    setpoints: list[tuple[float, float, float]],
    spec: CampaignSpec,
    rng: np.random.Generator,
    t0: float,
    hold_s: list[float] | None = None,
) -> Script:
    """Holds joined by smooth moves; attitude in rad, C_mu changed at the start of each move.

    ``hold_s`` gives each hold its own duration [s] (default: the plan's ``hold_s``).
    """
    plan, dt = spec.plan, 1.0 / (spec.sensors.rate_daq * OVERSAMPLE)
    lock = spec.sensors.lock_error_deg * DEG
    pre = 0.5
    holds_s = [plan.hold_s] * len(setpoints) if hold_s is None else [float(h) for h in hold_s]
    duration = (pre + len(setpoints) * (plan.move_s + plan.hold_s) + 0.3 if hold_s is None
                else pre + len(setpoints) * plan.move_s + sum(holds_s) + 0.3)
    t = t0 + np.arange(int(round(duration / dt)) + 1) * dt
    phi = np.zeros_like(t)
    gamma = np.zeros_like(t)
    cmu = np.zeros_like(t)
    holds: list[Hold] = []
    prev = (0.0, 0.0)
    tc = t0 + pre
    for (phi_set, gamma_set, c), h_s in zip(setpoints, holds_s):
        actual = (phi_set + rng.normal(0.0, lock), gamma_set + rng.normal(0.0, lock))
        m = t >= tc
        s = smoothstep((t[m] - tc) / plan.move_s)
        phi[m] = prev[0] + (actual[0] - prev[0]) * s
        gamma[m] = prev[1] + (actual[1] - prev[1]) * s
        cmu[m] = c
        holds.append(Hold(tc + plan.move_s, tc + plan.move_s + h_s, phi_set, gamma_set, c))
        prev = actual
        tc += plan.move_s + h_s
    return Script(run_id, kind, t, cmu, phi, gamma, holds)


def step_script(
    run_id: str, before: float, after: float, spec: CampaignSpec, rng: np.random.Generator, t0: float,
    attitude_deg: tuple[float, float] | None = None,
) -> Script:
    """A locked attitude (default: the plan's ``step_attitude_deg``) [deg], the blowing
    stepped from ``before`` to ``after`` at a jittered time."""
    plan, dt = spec.plan, 1.0 / (spec.sensors.rate_daq * OVERSAMPLE)
    lock = spec.sensors.lock_error_deg * DEG
    n = int(round((plan.step_pre_s + plan.step_post_s) / dt)) + 1
    t = t0 + np.arange(n) * dt
    t_step = t0 + plan.step_pre_s + rng.uniform(-0.02, 0.02)
    phi_set, gamma_set = (a * DEG for a in (plan.step_attitude_deg if attitude_deg is None else attitude_deg))
    phi = np.full_like(t, phi_set + rng.normal(0.0, lock))
    gamma = np.full_like(t, gamma_set + rng.normal(0.0, lock))
    cmu = np.where(t >= t_step, after, before)
    hold = Hold(float(t[0]), float(t[-1]), phi_set, gamma_set, before)
    return Script(run_id, "step", t, cmu, phi, gamma, [hold], [("step", float(t_step))])


def free_script(
    run_id: str, phi0: float, gamma0: float, c: float, spec: CampaignSpec, rng: np.random.Generator, t0: float
) -> Script:
    """Held at (phi0, gamma0) [rad], released at a jittered time, blowing ``c`` held throughout."""
    plan, dt = spec.plan, 1.0 / (spec.sensors.rate_daq * OVERSAMPLE)
    n = int(round((plan.free_pre_s + plan.free_max_s) / dt)) + 1
    t = t0 + np.arange(n) * dt
    t_rel = t0 + plan.free_pre_s + rng.uniform(0.0, 0.01)
    return Script(
        run_id, "free", t, np.full_like(t, c), release=float(t_rel), x_release=(phi0, gamma0)
    )


def closed_loop_script(
    run_id: str, phi0: float, gamma0: float, spec: CampaignSpec, rng: np.random.Generator, t0: float
) -> Script:
    """Like a free run, blowing commanded by the controller from the release on."""
    plan, dt = spec.plan, 1.0 / (spec.sensors.rate_daq * OVERSAMPLE)
    if plan.closed_loop_gain not in ("lqr", "paper"):
        raise BadSpec(f"plan.closed_loop_gain: expected 'lqr' or 'paper', got {plan.closed_loop_gain!r}")
    if not (plan.closed_loop_s > 0 and plan.closed_loop_rate_hz > 0 and 0 <= plan.closed_loop_cmu0 < plan.closed_loop_cmu_max):
        raise BadSpec("plan.closed_loop_*: need closed_loop_s > 0, closed_loop_rate_hz > 0 and "
                      "0 <= closed_loop_cmu0 < closed_loop_cmu_max")
    n = int(round((plan.free_pre_s + plan.closed_loop_s) / dt)) + 1
    t = t0 + np.arange(n) * dt
    t_rel = t0 + plan.free_pre_s + rng.uniform(0.0, 0.01)
    return Script(run_id, "closed_loop", t, np.zeros_like(t), release=float(t_rel), x_release=(phi0, gamma0),
                   control_seed=int(rng.integers(0, 2**31)))


def plan_scripts(spec: CampaignSpec, rng: np.random.Generator) -> list[Script]:
    """The run list of a test day: wind_off, static sweeps, steps, free runs."""
    p = spec.plan
    d = DEG
    phi_sw = [(a * d, 0.0) for a in p.phi_sweep_deg]
    gam_sw = [(0.0, a * d) for a in p.gamma_sweep_deg]
    grid = [(a * d, g * d) for a in p.grid_phi_deg for g in p.grid_gamma_deg]
    scripts: list[Script] = []
    counter = iter(range(1, 10_000))

    def rid() -> str:
        return f"run_{next(counter):04d}"

    def t0() -> float:
        return float(rng.uniform(-1.0, 3.0))

    wind_off_points = [(a, g, 0.0) for a, g in phi_sw + gam_sw + grid]
    if wind_off_points:
        scripts.append(locked_script(rid(), "wind_off", wind_off_points, spec, rng, t0()))
    static_sets: list[list[tuple[float, float, float]]] = []
    static_sets += [[(a, g, c) for a, g in phi_sw] for c in p.phi_sweep_cmu]
    static_sets += [[(a, g, c) for a, g in gam_sw] for c in p.gamma_sweep_cmu]
    static_sets += [[(ph * d, 0.0, c) for c in p.cmu_sweep] for ph in p.cmu_sweep_phi_deg]
    static_sets += [[(a, g, c) for a, g in grid] for c in p.grid_cmu]
    for pts in static_sets:
        if pts:
            scripts.append(locked_script(rid(), "static", pts, spec, rng, t0()))
    for _ in range(p.step_repeats):
        for before, after in p.step_cmu:
            scripts.append(step_script(rid(), before, after, spec, rng, t0()))
    for i in range(p.n_free):
        phi0 = spec.aero.phi_E + rng.uniform(-p.free_init_deg, p.free_init_deg) * d
        gamma0 = spec.aero.gamma_E + rng.uniform(-p.free_init_deg, p.free_init_deg) * d
        c = p.free_cmu[i % len(p.free_cmu)] if p.free_cmu else 0.0
        scripts.append(free_script(rid(), phi0, gamma0, c, spec, rng, t0()))
    for j, (ph, ga) in enumerate(p.free_release_deg):
        phi0 = (ph + rng.uniform(-1.0, 1.0)) * d
        gamma0 = (ga + rng.uniform(-1.0, 1.0)) * d
        c = p.free_cmu[(p.n_free + j) % len(p.free_cmu)] if p.free_cmu else 0.0
        scripts.append(free_script(rid(), phi0, gamma0, c, spec, rng, t0()))
    for _ in range(p.n_closed_loop):
        # about the paper's release (Fig. 13), +-1 deg so that the runs differ
        phi0 = (p.closed_loop_init_deg[0] + rng.uniform(-1.0, 1.0)) * d
        gamma0 = (p.closed_loop_init_deg[1] + rng.uniform(-1.0, 1.0)) * d
        scripts.append(closed_loop_script(rid(), phi0, gamma0, spec, rng, t0()))
    return scripts
