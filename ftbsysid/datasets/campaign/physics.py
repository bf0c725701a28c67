"""The true physics of one run on its fine grid: attitude, rates, aerodynamic loads.

Every run goes through the one model simulator (:mod:`ftbsysid.model.simulate`): locked
runs with the attitude prescribed, released runs free from their release (closed_loop runs
with the truth's controller, :mod:`.controller`). The aerodynamic forces and the body-axis
moments the balance feels come from the analytic truth (:class:`~ftbsysid.datasets.AeroTruth`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ftbsysid.datasets.spec import CampaignSpec
from ftbsysid.model import StaticTables, initial_state, simulate, simulate_locked
from ftbsysid.model.effects import apply_sensor_effects

from .controller import synthetic_closed_loop
from .scripts import Script

def _symmetric_axis(half: float) -> np.ndarray:
    """Nodes every 1 deg (fewer at the ends if ``half`` is not whole) on [-half, half] [rad]."""
    h = round(math.degrees(half), 9)
    inner = np.arange(-math.floor(h), math.floor(h) + 0.01, 1.0)
    nodes = np.concatenate([[-h], inner, [h]]) if h > math.floor(h) else inner
    return np.radians(nodes)


def truth_tables(spec: CampaignSpec) -> StaticTables:
    """The true static tables (a fine grid of the analytic truth) the simulator consumes.

    The nodes are 1 deg apart over the truth's table range (beyond it the simulator
    extrapolates) and dense in C_mu about zero, where the blowing characteristic bends.
    """
    a = spec.aero
    phi_ax = _symmetric_axis(a.table_phi_max)
    gam_ax = _symmetric_axis(a.table_gamma_max)
    c = np.concatenate([np.linspace(-0.08, -0.02, 7)[:-1], np.linspace(-0.02, 0.02, 81), np.linspace(0.02, 0.08, 7)[1:]])
    return StaticTables.from_function(spec.aero.gamma_moment, phi_ax, gam_ax, c)


def _locked(script: Script, spec: CampaignSpec, tables: StaticTables, effects: Any) -> dict[str, np.ndarray]:
    """A locked run: the prescribed attitude, its derivatives and the moments it meets."""
    t, cmu = script.t, script.cmu_cmd
    dt = float(t[1] - t[0])
    phi, gamma = script.phi, script.gamma
    phi_d, gamma_d = np.gradient(phi, dt), np.gradient(gamma, dt)
    phi_dd, gamma_dd = np.gradient(phi_d, dt), np.gradient(gamma_d, dt)
    if script.kind != "wind_off":
        tr = simulate_locked(spec.model, tables, t, phi, gamma, cmu, effects=effects)
        M_phi, M_gamma = tr.M_phi_A, tr.M_gamma_A
    else:
        M_phi = M_gamma = np.zeros_like(t)
    return dict(t=t, cmu_cmd=cmu, phi=phi, gamma=gamma, phi_d=phi_d, gamma_d=gamma_d, phi_dd=phi_dd,
                gamma_dd=gamma_dd, M_phi=M_phi, M_gamma=M_gamma)


def _released(script: Script, spec: CampaignSpec, tables: StaticTables, effects: Any) -> dict[str, np.ndarray]:
    """A free or closed_loop run: held until the release, free after; cut short after a stop.

    Sets the script's events (and its controller for a closed_loop run).
    """
    assert script.release is not None and script.x_release is not None
    t, cmu = script.t, script.cmu_cmd
    i_rel = int(np.searchsorted(t, script.release))
    phi0, gamma0 = script.x_release
    if script.kind == "closed_loop":
        tr, script.controller = synthetic_closed_loop(spec, tables, effects, t[i_rel:], phi0, gamma0,
                                                      script.control_seed)
        cmu = np.concatenate([cmu[:i_rel], tr.cmu])
    else:
        x0 = initial_state(spec.model, tables, phi0, gamma0, cmu0=float(cmu[0]))
        tr = simulate(spec.model, tables, t[i_rel:], cmu[i_rel:], x0, effects=effects)
    n_pre = i_rel
    out = dict(t=t, cmu_cmd=cmu,
               phi=np.concatenate([np.full(n_pre, phi0), tr.phi]),
               gamma=np.concatenate([np.full(n_pre, gamma0), tr.gamma]),
               phi_d=np.concatenate([np.zeros(n_pre), tr.phi_d]),
               gamma_d=np.concatenate([np.zeros(n_pre), tr.gamma_d]),
               phi_dd=np.concatenate([np.zeros(n_pre), tr.phi_dd]),
               gamma_dd=np.concatenate([np.zeros(n_pre), tr.gamma_dd]),
               M_phi=np.concatenate([np.full(n_pre, tr.M_phi_A[0]), tr.M_phi_A]),
               M_gamma=np.concatenate([np.full(n_pre, tr.M_gamma_A[0]), tr.M_gamma_A]))
    script.events = [("release", float(script.release))]
    if tr.stop_index >= 0:
        stop_t = float(tr.t[tr.stop_index])
        script.events.append(("stop", stop_t))
        # the recording goes on a little after the stop, then the run ends
        keep = t <= stop_t + spec.plan.free_post_s
        out = {k: v[keep] for k, v in out.items()}
    return out


def physics(script: Script, spec: CampaignSpec, tables: StaticTables, effects: Any) -> dict[str, np.ndarray]:
    """True attitude, rates, aerodynamic moments and forces of a run on its fine grid [SI].

    With sensor effects, ``phi_meas``, ``gamma_meas`` and ``gamma_dd_meas`` hold what the
    sensors report; the physics (balance loads, motor torque) stays true.
    """
    out = (_locked if script.phi is not None else _released)(script, spec, tables, effects)
    t, phi, gamma, cmu = out["t"], out["phi"], out["gamma"], out["cmu_cmd"]
    a = spec.aero
    if script.kind != "wind_off":
        _, M_y, _ = a.moments(phi, gamma, cmu)
        cph = np.cos(phi)
        # M_gamma = M_y sin(phi) + M_z cos(phi) splits into body y and z
        M_z = (out["M_gamma"] - M_y * np.sin(phi)) / np.where(np.abs(cph) < 0.05, np.sign(cph + 1e-12) * 0.05, cph)
        out["M_aero"] = np.stack([out["M_phi"], M_y, M_z], axis=-1)
        out["F_aero"] = a.forces(phi, gamma, cmu)
    else:
        out["M_aero"] = np.zeros((t.size, 3))
        out["F_aero"] = np.zeros((t.size, 3))
    if effects is not None and effects.on_sensors:
        out["phi_meas"], out["gamma_meas"], out["gamma_dd_meas"] = apply_sensor_effects(
            effects, t, phi, gamma, out["gamma_dd"])
    return out
