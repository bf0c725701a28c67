"""What a synthetic campaign is made of: the rig, the sensor chain and the run plan.

A campaign is fully described by a :class:`CampaignSpec` and a seed. The defaults are the
paper's rig (Table 1, Section II) and a test day of the kind the paper describes; a JSON
parameter file (``--params``) overrides any field, e.g.::

    {"model": {"tau_l": 0.05, "D_gd": -3e-3},
     "aero": {"D_gamma": 0.12},
     "sensors": {"noise_M": [0.0011, 0.002, 0.007]},
     "plan": {"n_free": 4}}

Two keys name a whole set of values: ``{"aero": {"family": "stress"}}`` takes the stress
family of truths (:mod:`ftbsysid.datasets.stress`), whose shapes are drawn from the
campaign's seed (the fields given beside ``family`` are kept; ``"draw": false`` keeps
every field as given, which is how ``truth.json`` records a drawn truth), and
``{"plan": {"preset": "tunnel-day"}}`` starts the plan from a named preset
(:data:`ftbsysid.datasets.presets.PLAN_PRESETS`) before the other plan fields apply.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ftbsysid.util import read_json_object
from ftbsysid.datasets.aero import AeroTruth
from ftbsysid.datasets.presets import PLAN_PRESETS
from ftbsysid.datasets.stress import StressAeroTruth, draw_stress_truth
from ftbsysid.model.effects import Effects
from ftbsysid.model.params import ModelParams

DEG = math.pi / 180.0


class BadSpec(ValueError):
    """A campaign parameter file or override that cannot be used."""


@dataclass(frozen=True)
class RigSpec:
    """Geometry and constants of the rig that the model parameters do not hold.

    Attributes
    ----------
    S_ref, b, d : float
        Wing area [m^2], span [m], fuselage diameter [m].
    mass : float
        Mass of the part carried by the balance [kg].
    cg_from_pivot : tuple of float
        Centre of gravity of that part from P', body axes [m] (on the roll axis).
    balance_from_pivot : tuple of float
        Balance moment centre from P', body axes [m].
    alpha : float
        Angle of attack [rad].
    U, rho, T, p : float
        Freestream speed [m/s], density [kg/m^3], temperature [K], pressure [Pa].
    """

    S_ref: float = 0.0138
    b: float = 0.142
    d: float = 0.0244
    mass: float = 0.41
    cg_from_pivot: tuple[float, float, float] = (0.0227, 0.0, 0.0)
    balance_from_pivot: tuple[float, float, float] = (0.0352, -0.0012, -0.0021)
    alpha: float = 45.0 * DEG
    U: float = 19.5
    rho: float = 1.19
    T: float = 294.0
    p: float = 100900.0

    @property
    def q(self) -> float:
        """Dynamic pressure [Pa]."""
        return 0.5 * self.rho * self.U**2


@dataclass(frozen=True)
class SensorSpec:
    """The measurement chain.

    Attributes
    ----------
    rate_daq, rate_suspension, rate_blowing : float
        Nominal sample rates of the three computers [Hz].
    clock_offset_max : float
        Offsets of the suspension and blowing clocks are drawn in +- this [s].
    clock_drift_max : float
        Drifts are drawn in +- this [ppm].
    sync_min, sync_max : float
        Interval between sync transitions [s].
    noise_F : tuple of float
        Per-sample noise of the balance forces [N].
    noise_M : tuple of float
        Per-sample noise of the balance moments [N m] (paper: C_l +-0.0025, C_n +-0.016).
    crosstalk : float
        Relative size of the off-diagonal calibration terms [-].
    adc_bits, adc_range : int, float
        Quantisation of every analogue channel [bits], full scale +- [V].
    noise_pot_deg : float
        Potentiometer noise [deg].
    noise_accel : float
        Accelerometer noise [m/s^2].
    noise_torque : float
        Torque-sensor noise [N m].
    noise_cmu : float
        Flow-meter noise [-] (readings are clipped at zero).
    valve_tau : float
        Lag of the measured C_mu behind the command (flow-meter and valve) [s].
    lock_error_deg : float
        Standard deviation of the locked attitude about its set point [deg].
    """

    rate_daq: float = 1000.0
    rate_suspension: float = 2000.0
    rate_blowing: float = 500.0
    clock_offset_max: float = 3.0
    clock_drift_max: float = 100.0
    sync_min: float = 0.010
    sync_max: float = 0.100
    noise_F: tuple[float, float, float] = (0.02, 0.02, 0.04)
    noise_M: tuple[float, float, float] = (0.0011, 0.002, 0.007)
    crosstalk: float = 0.03
    adc_bits: int = 16
    adc_range: float = 10.0
    noise_pot_deg: float = 0.02
    noise_accel: float = 0.02
    noise_torque: float = 0.002
    noise_cmu: float = 1e-4
    valve_tau: float = 0.005
    lock_error_deg: float = 0.2


@dataclass(frozen=True)
class PlanSpec:
    """Which runs a campaign holds.

    Attributes
    ----------
    phi_sweep_deg : tuple of float
        Set points of the phi sweeps (gamma = 0) [deg].
    gamma_sweep_deg : tuple of float
        Set points of the gamma sweep (phi = 0) [deg].
    grid_phi_deg, grid_gamma_deg : tuple of float
        Off-axis grid of holds [deg].
    phi_sweep_cmu : tuple of float
        Signed C_mu of each static phi sweep (one run each) [-].
    gamma_sweep_cmu : tuple of float
        Signed C_mu of each static gamma sweep [-].
    cmu_sweep : tuple of float
        C_mu set points of the blowing sweeps [-].
    cmu_sweep_phi_deg : tuple of float
        Roll angles at which a blowing sweep is made (gamma = 0) [deg].
    grid_cmu : tuple of float
        C_mu of the off-axis grids [-].
    hold_s, move_s : float
        Duration of a hold and of the move between holds [s].
    step_cmu : tuple of tuple of float
        (C_mu before, C_mu after) of each step run [-].
    step_attitude_deg : tuple of float
        (phi, gamma) where the step runs are locked [deg].
    step_repeats : int
        How often each step is repeated.
    step_pre_s, step_post_s : float
        Recording before and after the step [s].
    n_free : int
        Number of free runs.
    free_init_deg : float
        Initial attitudes of the free runs are drawn within +- this of equilibrium [deg].
    free_cmu : tuple of float
        Fixed blowing of the free runs, cycled over the runs [-].
    free_release_deg : tuple of (float, float)
        (phi, gamma) release attitudes of further free runs, +-1 deg so that repeats
        differ [deg] (e.g. beyond 40 deg of roll, where the tubing moment acts); their
        blowing continues the cycle of ``free_cmu``.
    free_pre_s, free_max_s, free_post_s : float
        Locked time before release, longest free motion, recording after the stop [s].
    n_closed_loop : int
        Number of closed_loop runs (0: none, the default).
    closed_loop_init_deg : tuple of float
        (phi, gamma) release attitude of the closed_loop runs [deg] (paper Fig. 13).
    closed_loop_s : float
        Controlled time after release [s].
    closed_loop_gain : str
        ``"lqr"``: LQR with the default weights (``ftbsysid.model.closed_loop.LQRWeights``) on the truth's
        linearisation; ``"paper"``: the paper's K (Eq. 22).
    closed_loop_rate_hz : float
        Controller sample rate [Hz].
    closed_loop_cmu0, closed_loop_cmu_max : float
        Blowing bias C_mu0 of Eq. 13 and blowing limit [-].
    added_holds : tuple of (float, float, float, float)
        Further static holds (phi [deg], gamma [deg], C_mu [-], duration [s]), flown
        after every other run in one static run (and a wind_off run at their attitudes),
        from a random stream of their own so that the other runs stay as without them
        (``datasets make --plan-add``).
    added_free : tuple of (float, float, float)
        Further free runs released at (phi [deg], gamma [deg]) with blowing C_mu [-],
        flown after those holds.
    added_steps : tuple of (float, float, float, float)
        Further step runs locked at (phi [deg], gamma [deg]), blowing stepped from
        C_mu_from to C_mu_to [-], flown last.
    """

    phi_sweep_deg: tuple[float, ...] = tuple(float(x) for x in range(-30, 31, 5))
    gamma_sweep_deg: tuple[float, ...] = tuple(float(x) for x in range(-25, 26, 5))
    grid_phi_deg: tuple[float, ...] = (-30.0, -15.0, 15.0, 30.0)
    grid_gamma_deg: tuple[float, ...] = (-20.0, -10.0, 10.0, 20.0)
    phi_sweep_cmu: tuple[float, ...] = (0.0, 0.01, -0.01, 0.02, -0.02)
    gamma_sweep_cmu: tuple[float, ...] = (0.0,)
    cmu_sweep: tuple[float, ...] = (
        -0.06, -0.04, -0.03, -0.02, -0.015, -0.01, -0.0075, -0.005, -0.0025, 0.0,
        0.0025, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.03, 0.04, 0.06,
    )
    cmu_sweep_phi_deg: tuple[float, ...] = (-10.0, 0.0, 10.0)
    grid_cmu: tuple[float, ...] = (0.0,)
    hold_s: float = 1.0
    move_s: float = 0.65
    step_cmu: tuple[tuple[float, float], ...] = ((0.0, 0.02), (0.0, -0.02), (-0.01, 0.01))
    step_attitude_deg: tuple[float, float] = (0.0, 0.0)
    step_repeats: int = 3
    step_pre_s: float = 0.5
    step_post_s: float = 1.5
    n_free: int = 6
    free_init_deg: float = 3.0
    free_cmu: tuple[float, ...] = (0.0,)
    free_release_deg: tuple[tuple[float, float], ...] = ()
    free_pre_s: float = 0.5
    free_max_s: float = 4.0
    free_post_s: float = 0.3
    n_closed_loop: int = 0
    closed_loop_init_deg: tuple[float, float] = (38.0, 14.0)
    closed_loop_s: float = 4.0
    closed_loop_gain: str = "lqr"
    closed_loop_rate_hz: float = 200.0
    closed_loop_cmu0: float = 0.01
    closed_loop_cmu_max: float = 0.08
    added_holds: tuple[tuple[float, float, float, float], ...] = ()
    added_free: tuple[tuple[float, float, float], ...] = ()
    added_steps: tuple[tuple[float, float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if any(len(a) != 2 for a in self.free_release_deg):
            raise ValueError("free_release_deg: each release attitude is a (phi, gamma) pair [deg]")
        for name, n in (("added_holds", 4), ("added_free", 3), ("added_steps", 4)):
            if any(len(a) != n for a in getattr(self, name)):
                raise ValueError(f"{name}: each entry has {n} numbers")
        if any(h[3] <= 0 for h in self.added_holds):
            raise ValueError("added_holds: a hold's duration must be > 0 s")


@dataclass(frozen=True)
class CampaignSpec:
    """Everything that defines a synthetic campaign but the seed."""

    model: ModelParams = field(default_factory=ModelParams)
    aero: AeroTruth | StressAeroTruth = field(default_factory=AeroTruth)
    rig: RigSpec = field(default_factory=RigSpec)
    sensors: SensorSpec = field(default_factory=SensorSpec)
    plan: PlanSpec = field(default_factory=PlanSpec)
    #: Unmodelled effects in the truth (all off by default; ``{"effects": {"T_d": 0.005}}``).
    effects: Effects = field(default_factory=Effects)
    #: Stress shapes still to be drawn from the seed: the aero fields given, kept as they
    #: are (None: the aero section is final).
    aero_keep: tuple[str, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe sections (model, aero, rig, sensors, plan, effects), read back by ``from_dict``."""
        return {
            "model": self.model.to_dict(),
            "aero": self._aero_dict(),
            "rig": _plain(dataclasses.asdict(self.rig)),
            "sensors": _plain(dataclasses.asdict(self.sensors)),
            "plan": _plain(dataclasses.asdict(self.plan)),
            "effects": self.effects.to_dict(),
        }

    def _aero_dict(self) -> dict[str, Any]:
        d = self.aero.to_dict()
        if self.aero_keep is not None:  # what reproduces the draw: the family and the kept fields
            return {"family": "stress", **{k: d[k] for k in self.aero_keep}}
        if isinstance(self.aero, StressAeroTruth):
            d["draw"] = False
        return d

    def resolved(self, seed: int) -> "CampaignSpec":
        """The spec with any stress shapes drawn from ``seed`` (a stream of its own, so the
        campaign's other draws are those of the same seed without it)."""
        if self.aero_keep is None:
            return self
        drawn = draw_stress_truth(np.random.default_rng((int(seed), 0x5E55)), base=self.aero)
        kept = {k: getattr(self.aero, k) for k in self.aero_keep}
        return dataclasses.replace(self, aero=dataclasses.replace(drawn, **kept), aero_keep=None)

    def updated(self, overrides: Mapping[str, Any], source: str = "overrides") -> "CampaignSpec":
        """Return a copy with the sections of ``overrides`` applied (see module doc)."""
        known = set(SECTIONS)
        changes: dict[str, Any] = {}
        spec = self
        for section, values in overrides.items():
            if section not in known:
                raise BadSpec(f"{source}: unknown section {section!r} (expected one of {sorted(known)})")
            if not isinstance(values, Mapping):
                raise BadSpec(f"{source}: section {section!r} must be an object")
            if section == "aero":
                spec = spec._with_family(values, source)
                values = {k: v for k, v in values.items() if k not in ("family", "draw")}
            elif section == "plan" and "preset" in values:
                values = _with_preset(values, source)
            current = getattr(spec, section)
            names = {f.name: f for f in fields(current)}
            upd: dict[str, Any] = {}
            for k, v in values.items():
                if k not in names:
                    raise BadSpec(f"{source}: {section}.{k}: unknown field")
                upd[k] = _coerce(getattr(current, k), v, f"{source}: {section}.{k}")
            try:
                changes[section] = dataclasses.replace(current, **upd)
            except ValueError as e:  # a section's own validation (e.g. effects: T_d >= 0)
                raise BadSpec(f"{source}: {section}: {e}") from None
            if section == "aero" and spec.aero_keep is not None:
                changes["aero_keep"] = tuple(dict.fromkeys(spec.aero_keep + tuple(upd)))
        return dataclasses.replace(spec, **changes)

    def chosen(self, family: str | None = None, plan_preset: str | None = None) -> "CampaignSpec":
        """The spec with a family of truths and a plan preset chosen by name (None: as is)."""
        spec = self
        if family is not None:
            spec = spec.updated({"aero": {"family": family}}, source="--family")
        if plan_preset is not None:
            spec = spec.updated({"plan": {"preset": plan_preset}}, source="--plan-preset")
        return spec

    def _with_family(self, values: Mapping[str, Any], source: str) -> "CampaignSpec":
        """Switch the aero family if the section names one; a stress family is drawn unless
        ``"draw": false``."""
        family = values.get("family")
        if family is None:
            return self
        if family not in AERO_FAMILIES:
            raise BadSpec(f"{source}: aero.family: unknown family {family!r} (expected one of {sorted(AERO_FAMILIES)})")
        cls = AERO_FAMILIES[family]
        aero = self.aero if isinstance(self.aero, cls) else cls()
        draw = values.get("draw", True)
        if not isinstance(draw, bool):
            raise BadSpec(f"{source}: aero.draw: expected true or false")
        keep = () if (cls is StressAeroTruth and draw) else None
        return dataclasses.replace(self, aero=aero, aero_keep=keep)

    @classmethod
    def from_file(cls, path: str | Path) -> "CampaignSpec":
        """Read a JSON parameter file (see the module docstring)."""
        overrides = read_json_object(path, "parameter file", BadSpec)
        return cls().updated(overrides, source=str(Path(path)))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CampaignSpec":
        """The defaults updated with the sections of ``d`` (see ``updated``)."""
        return cls().updated(d, source="spec")


#: The sections of a parameter file, in the order of :class:`CampaignSpec`.
SECTIONS = ("model", "aero", "rig", "sensors", "plan", "effects")

#: The families of static truths, by the name ``aero.family`` takes.
AERO_FAMILIES: Mapping[str, type] = {"default": AeroTruth, "stress": StressAeroTruth}


def _with_preset(values: Mapping[str, Any], source: str) -> dict[str, Any]:
    """A plan section with its named preset filled in under the fields given beside it."""
    name = values["preset"]
    if name not in PLAN_PRESETS:
        raise BadSpec(f"{source}: plan.preset: unknown preset {name!r} (expected one of {sorted(PLAN_PRESETS)})")
    rest = {k: v for k, v in values.items() if k != "preset"}
    return {**PLAN_PRESETS[name], **rest}


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return [_plain(v) for v in x]
    return x


def _coerce(current: Any, value: Any, where: str) -> Any:
    """Give ``value`` the type of ``current`` (floats, ints, nested tuples)."""
    try:
        if isinstance(current, bool):
            return bool(value)
        if isinstance(current, int):
            if float(value) != int(value):
                raise ValueError("not an integer")
            return int(value)
        if isinstance(current, float):
            v = float(value)
            if not math.isfinite(v):
                raise ValueError("not finite")
            return v
        if isinstance(current, tuple):
            if not isinstance(value, (list, tuple)):
                raise ValueError("expected a list")
            # an empty default gives no element type: a list of lists is a tuple of pairs
            proto = current[0] if current else ((0.0,) if value and isinstance(value[0], (list, tuple)) else 0.0)
            return tuple(_coerce(proto, v, where) for v in value)
    except (TypeError, ValueError) as e:
        raise BadSpec(f"{where}: {e}") from None
    return value
