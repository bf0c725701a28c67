"""Switchable unmodelled effects, for sim-to-real diagnosis.

The nominal model of ``model.md`` is the simulator with every effect off. A diagnosis
switches effects on one at a time (``Effects.only(name)``) and re-runs the *same*
compiled simulator: the dynamics-side values travel to the kernel as one flat float
array (``Effects.kernel_array``), the measurement-side ones are applied afterwards by
:func:`apply_sensor_effects`.

Every field defaults to "off". A few fields are *shape* parameters of an effect (a
velocity scale, a threshold angle, a damping ratio); they have physical, non-zero
defaults but do nothing while the magnitude field of their effect is zero. The kernel
tests each magnitude against zero before doing any work, and any term it does add is
an exact ``+ 0.0`` when off, so an all-off ``Effects()`` gives bit-identical results to
``effects=None``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.signal import lfilter

# Indices of the dynamics-side fields in the kernel array. Module-level ints are
# compile-time constants for numba.
I_COULOMB_ROLL = 0
I_COULOMB_GAMMA = 1
I_COULOMB_VSCALE = 2
I_TUBING_K_ROLL = 3
I_TUBING_PHI_T = 4
I_DI_A = 5
I_DK_G = 6
I_TAU_C = 7
I_T_D = 8
I_BLOW_WN = 9
I_BLOW_DAMPING = 10
I_DCPD_DCMU = 11
I_DDGD_DCMU = 12
I_HYST_PHI = 13
I_HYST_GAMMA = 14
I_HYST_VSCALE = 15
I_BEND_PHI = 16
I_BEND_GAMMA = 17
N_KERNEL_EFFECTS = 18

#: Dynamics-side fields in kernel-array order.
KERNEL_FIELDS: tuple[str, ...] = (
    "coulomb_roll",
    "coulomb_gamma",
    "coulomb_velocity_scale",
    "tubing_k_roll",
    "tubing_phi_t",
    "dI_A",
    "dk_G",
    "tau_c",
    "T_d",
    "blowing_wn",
    "blowing_damping",
    "dC_pd_dcmu",
    "dD_gd_dcmu",
    "hysteresis_phi",
    "hysteresis_gamma",
    "hysteresis_velocity_scale",
    "bend_phi",
    "bend_gamma",
)

#: Measurement-side fields (not seen by the kernel).
SENSOR_FIELDS: tuple[str, ...] = ("sensor_lag", "accel_scale")


@dataclass(frozen=True)
class Effects:
    """Values of the unmodelled effects; all off by default.

    Attributes
    ----------
    coulomb_roll : float
        Coulomb torque of the phi bearing [N m]; applied as
        ``-coulomb_roll * tanh(phi_d / coulomb_velocity_scale)``.
    coulomb_gamma : float
        Coulomb torque of the gamma bearing [N m], same smoothed sign with gamma_d.
    coulomb_velocity_scale : float
        Velocity over which the smoothed sign goes from 0 to 76 % [rad/s] (shape
        parameter, default 0.01 rad/s; small enough to look like a sign at the rig's
        rates of 0.1 to 5 rad/s, large enough for a 1 ms RK4 step).
    tubing_k_roll : float
        Stiffness of the air tubing beyond ``tubing_phi_t`` [N m/rad]: the moment
        ``-tubing_k_roll * (|phi| - tubing_phi_t) * sign(phi)`` acts for
        ``|phi| > tubing_phi_t``.
    tubing_phi_t : float
        Threshold of the tubing moment [rad] (shape parameter, default 40 deg, where
        model.md says the tubing stops being negligible).
    dI_A : float
        Residual suspension inertia [kg m^2]: the motor cancels ``I_A - dI_A``.
    dk_G : float
        Residual suspension gravity [N m]: ``-dk_G sin(gamma)`` is left over.
    tau_c : float
        Delay of the motor's cancellation command [s]: the motor uses gamma and
        gamma_dd from ``t - tau_c`` (history on the simulation grid, linearly
        interpolated; before the release the model was held: gamma(t0), gamma_dd = 0).
        Delays shorter than the grid step are effectively rounded up to it.
    T_d : float
        Dead time of the blowing input [s]: the model sees ``cmu(t - T_d)`` (linear
        interpolation of the given input; ``cmu[0]`` before the start).
    blowing_wn : float
        If > 0, zeta1 and zeta2 follow a second-order response
        ``z'' + 2 blowing_damping wn z' + wn^2 z = wn^2 F`` instead of the first-order
        lags tau_l, tau_n [rad/s]. Static gain unchanged.
    blowing_damping : float
        Damping ratio of that response [-] (shape parameter, default 0.7).
    dC_pd_dcmu, dD_gd_dcmu : float
        Change of C_pd and D_gd per unit ``|cmu|`` [N m s]: the damping becomes
        ``C_pd + dC_pd_dcmu |cmu|``, ``D_gd + dD_gd_dcmu |cmu|``.
    hysteresis_phi, hysteresis_gamma : float
        Aerodynamic hysteresis as a direction-dependent lag [-]: tau_phi is multiplied
        by ``1 + hysteresis_phi * s(-phi_d)`` with ``s`` a smoothed step
        ``0.5 (1 + tanh(-phi_d / hysteresis_velocity_scale))``, i.e. by
        ``1 + hysteresis_phi`` while phi decreases and by 1 while it increases; the same
        for tau_gamma with gamma_d. The smoothing keeps the right-hand side continuous
        so RK4 keeps its order.
    hysteresis_velocity_scale : float
        Velocity scale of that smoothed step [rad/s] (shape parameter, default 0.02).
    bend_phi, bend_gamma : float
        Static extrapolation error [N m/rad^2]: beyond the tables' covered range the
        true static moments bend away from the linear continuation. With
        ``e_phi = phi - clip(phi, phi_axis[0], phi_axis[-1])`` (signed excess),
        ``bend_phi * e_phi * |e_phi|`` is added to M_phi^AS; the same with gamma for
        M_gamma^AS. Positive values steepen the static slope outward (destabilising
        for a restoring moment of negative slope only if negative; the sign is free).
    sensor_lag : float
        First-order lag of the potentiometer readings phi and gamma [s].
    accel_scale : float
        Relative scale error of the gamma_dd accelerometer [-]: measured
        ``(1 + accel_scale) * gamma_dd``.
    """

    coulomb_roll: float = 0.0
    coulomb_gamma: float = 0.0
    coulomb_velocity_scale: float = 0.01
    tubing_k_roll: float = 0.0
    tubing_phi_t: float = math.radians(40.0)
    dI_A: float = 0.0
    dk_G: float = 0.0
    tau_c: float = 0.0
    T_d: float = 0.0
    blowing_wn: float = 0.0
    blowing_damping: float = 0.7
    dC_pd_dcmu: float = 0.0
    dD_gd_dcmu: float = 0.0
    hysteresis_phi: float = 0.0
    hysteresis_gamma: float = 0.0
    hysteresis_velocity_scale: float = 0.02
    bend_phi: float = 0.0
    bend_gamma: float = 0.0
    sensor_lag: float = 0.0
    accel_scale: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = float(getattr(self, f.name))
            if not math.isfinite(v):
                raise ValueError(f"effect field {f.name} must be finite, got {v}")
            object.__setattr__(self, f.name, v)
        for name in ("tau_c", "T_d", "blowing_wn", "sensor_lag"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        for name in ("coulomb_velocity_scale", "hysteresis_velocity_scale", "blowing_damping"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")

    @property
    def on_sensors(self) -> bool:
        """Any sensor-side effect on (``SENSOR_FIELDS``): the readings differ from the truth."""
        return any(getattr(self, f) != 0.0 for f in SENSOR_FIELDS)

    def kernel_array(self) -> np.ndarray:
        """Dynamics-side values as the flat float64 array the kernel reads."""
        return np.array([getattr(self, n) for n in KERNEL_FIELDS], dtype=np.float64)

    def active(self) -> tuple[str, ...]:
        """Names (keys of :data:`EFFECTS`) of the effects that are switched on."""
        out = []
        for name, spec in EFFECTS.items():
            if any(getattr(self, f) != 0.0 for f in spec.magnitude_fields):
                out.append(name)
        return tuple(out)

    def replace(self, **changes: float) -> "Effects":
        """Copy with some fields changed (unknown names raise ``TypeError``)."""
        return replace(self, **changes)

    @classmethod
    def only(cls, name: str, **values: float) -> "Effects":
        """All off except the effect ``name``, at its typical values unless given.

        Parameters
        ----------
        name : str
            A key of :data:`EFFECTS`.
        **values : float
            Field values overriding the typical ones; only fields of that effect.
        """
        spec = EFFECTS[name]
        bad = set(values) - set(spec.fields)
        if bad:
            raise KeyError(f"fields {sorted(bad)} do not belong to effect {name!r}")
        vals = dict(spec.typical)
        vals.update(values)
        return cls(**vals)

    def to_dict(self) -> dict[str, float]:
        """Mapping field name -> value (units as documented per attribute)."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Effects":
        """Inverse of :meth:`to_dict`; keys that are not fields are ignored."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in d.items() if k in names})


@dataclass(frozen=True)
class EffectSpec:
    """Registry entry of one effect.

    Attributes
    ----------
    name : str
        Stable name.
    fields : tuple of str
        ``Effects`` fields the effect sets (magnitude first, then shape parameters).
    magnitude_fields : tuple of str
        The fields that switch it on when non-zero.
    ranges : tuple of (str, float, float)
        Realistic range of each magnitude field, in that field's unit.
    typical : tuple of (str, float)
        A typical "on" value per magnitude field (used by ``Effects.only``).
    side : str
        ``"dynamics"`` (in the kernel) or ``"sensor"`` (``apply_sensor_effects``).
    description : str
        One line.
    """

    name: str
    fields: tuple[str, ...]
    magnitude_fields: tuple[str, ...]
    ranges: tuple[tuple[str, float, float], ...]
    typical: tuple[tuple[str, float], ...]
    side: str
    description: str


def _spec(name: str, fields_: Sequence[str], magnitude: Sequence[str],
          ranges: Sequence[tuple[str, float, float]], typical: Sequence[tuple[str, float]],
          side: str, description: str) -> EffectSpec:
    """Registry entry with every sequence frozen to a tuple."""
    return EffectSpec(name, tuple(fields_), tuple(magnitude), tuple(ranges), tuple(typical),
                      side, description)


#: Registry of the effects by stable name.
EFFECTS: dict[str, EffectSpec] = {
    s.name: s
    for s in (
        _spec("coulomb_friction_roll", ["coulomb_roll", "coulomb_velocity_scale"],
              ["coulomb_roll"], [("coulomb_roll", 0.0, 3e-3)], [("coulomb_roll", 1e-3)],
              "dynamics", "Coulomb torque in the phi bearing [N m], smoothed sign"),
        _spec("coulomb_friction_gamma", ["coulomb_gamma", "coulomb_velocity_scale"],
              ["coulomb_gamma"], [("coulomb_gamma", 0.0, 2e-2)], [("coulomb_gamma", 5e-3)],
              "dynamics", "Coulomb torque in the gamma bearing [N m], smoothed sign"),
        _spec("tubing_stiffness_roll", ["tubing_k_roll", "tubing_phi_t"], ["tubing_k_roll"],
              [("tubing_k_roll", 0.0, 0.1)], [("tubing_k_roll", 0.03)],
              "dynamics", "restoring moment of the air tubing beyond |phi| > phi_t"),
        _spec("cancellation_inertia", ["dI_A"], ["dI_A"], [("dI_A", -3e-3, 3e-3)],
              [("dI_A", 1.5e-3)], "dynamics",
              "motor cancels I_A - dI_A of the suspension inertia"),
        _spec("cancellation_gravity", ["dk_G"], ["dk_G"], [("dk_G", -0.1, 0.1)],
              [("dk_G", 0.033)], "dynamics",
              "residual suspension gravity -dk_G sin(gamma)"),
        _spec("cancellation_delay", ["tau_c"], ["tau_c"], [("tau_c", 0.0, 5e-3)],
              [("tau_c", 2e-3)], "dynamics",
              "motor cancellation uses gamma, gamma_dd delayed by tau_c"),
        _spec("blowing_dead_time", ["T_d"], ["T_d"], [("T_d", 0.0, 0.02)], [("T_d", 5e-3)],
              "dynamics", "blowing input delayed by T_d"),
        _spec("blowing_second_order", ["blowing_wn", "blowing_damping"], ["blowing_wn"],
              [("blowing_wn", 20.0, 200.0)], [("blowing_wn", 50.0)], "dynamics",
              "blowing increments through a second-order response (same static gain)"),
        _spec("blowing_dependent_damping", ["dC_pd_dcmu", "dD_gd_dcmu"],
              ["dC_pd_dcmu", "dD_gd_dcmu"],
              [("dC_pd_dcmu", -0.05, 0.05), ("dD_gd_dcmu", -0.2, 0.2)],
              [("dC_pd_dcmu", -0.02), ("dD_gd_dcmu", -0.05)], "dynamics",
              "C_pd and D_gd change linearly with |cmu|"),
        _spec("aero_hysteresis",
              ["hysteresis_phi", "hysteresis_gamma", "hysteresis_velocity_scale"],
              ["hysteresis_phi", "hysteresis_gamma"],
              [("hysteresis_phi", -0.5, 1.0), ("hysteresis_gamma", -0.5, 1.0)],
              [("hysteresis_phi", 0.5), ("hysteresis_gamma", 0.5)], "dynamics",
              "lags tau_phi, tau_gamma longer (or shorter) while the attitude decreases"),
        _spec("static_extrapolation", ["bend_phi", "bend_gamma"], ["bend_phi", "bend_gamma"],
              [("bend_phi", -0.5, 0.5), ("bend_gamma", -2.0, 2.0)],
              [("bend_phi", -0.2), ("bend_gamma", -1.0)], "dynamics",
              "static moments bend quadratically beyond the tables' covered range"),
        _spec("sensor_lag", ["sensor_lag"], ["sensor_lag"], [("sensor_lag", 0.0, 5e-3)],
              [("sensor_lag", 2e-3)], "sensor",
              "first-order lag of the phi and gamma potentiometer readings"),
        _spec("accel_scale", ["accel_scale"], ["accel_scale"], [("accel_scale", -0.05, 0.05)],
              [("accel_scale", 0.02)], "sensor",
              "relative scale error of the gamma_dd accelerometer"),
    )
}

# Registry and dataclass must agree; fail at import otherwise.
_all_fields = {f.name for f in fields(Effects)}
assert set(KERNEL_FIELDS) | set(SENSOR_FIELDS) == _all_fields
assert len(KERNEL_FIELDS) == N_KERNEL_EFFECTS
assert all(set(s.fields) <= _all_fields for s in EFFECTS.values())

#: The all-off kernel array (what ``effects=None`` means).
NO_EFFECTS_ARRAY = Effects().kernel_array()


def _first_order_lag(t: np.ndarray, u: np.ndarray, tau: float) -> np.ndarray:
    """Exact response of ``tau y' + y = u`` to the piecewise-linear ``u``, ``y(t0)=u0``.

    On a uniform step h, with ``a = exp(-h/tau)``, integrating over one step gives
    ``y1 = a y0 + (1 - a) u0 + (1 - tau (1 - a)/h) (u1 - u0)``, a two-tap IIR filter.
    """
    h = float(t[1] - t[0])
    a = math.exp(-h / tau)
    b0 = 1.0 - tau * (1.0 - a) / h
    b1 = (1.0 - a) - b0
    # Start in the steady state of the first sample: lfilter gives y0 = b0 u0 + zi,
    # and b0 + b1 = 1 - a, so zi = (b1 + a) u0 makes y0 = u0.
    zi = np.array([(b1 + a) * u[0]])
    y, _ = lfilter([b0, b1], [1.0, -a], u, zi=zi)
    return y


def apply_sensor_effects(
    effects: Effects | None,
    t: np.ndarray,
    phi: np.ndarray,
    gamma: np.ndarray,
    gamma_dd: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Turn true signals into what the sensors report.

    Parameters
    ----------
    effects : Effects or None
        Uses ``sensor_lag`` [s] and ``accel_scale`` [-]; ``None`` means all off.
    t : ndarray
        Uniform time grid [s].
    phi, gamma : ndarray
        True attitude [rad].
    gamma_dd : ndarray
        True gamma acceleration [rad/s^2].

    Returns
    -------
    phi_m, gamma_m, gamma_dd_m : ndarray
        Potentiometer readings (first-order lag, starting in the steady state of the
        first sample) [rad] and accelerometer reading [rad/s^2]. Copies of the inputs
        when the effects are off.
    """
    t = np.asarray(t, dtype=float)
    phi_m = np.array(phi, dtype=float)
    gamma_m = np.array(gamma, dtype=float)
    gdd_m = np.array(gamma_dd, dtype=float)
    if effects is None:
        return phi_m, gamma_m, gdd_m
    if effects.sensor_lag > 0.0:
        phi_m = _first_order_lag(t, phi_m, effects.sensor_lag)
        gamma_m = _first_order_lag(t, gamma_m, effects.sensor_lag)
    if effects.accel_scale != 0.0:
        gdd_m = (1.0 + effects.accel_scale) * gdd_m
    return phi_m, gamma_m, gdd_m
