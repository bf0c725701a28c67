"""How visible an unmodelled effect is in a campaign, and the magnitude that makes it so.

An effect's size in its own unit says little about whether any estimator could see it:
a Coulomb torque of 1e-3 N m is plain in a slow free run and lost in a fast one. The
visibility of an effect in a campaign is therefore measured on that campaign: the same
runs (same seed, same release attitudes) are simulated without noise with and without
the effect, and in each measured channel the rms of the difference (the effect's
signature) over the runs where it is not zero is divided by that channel's per-sample
noise as the sensor chain makes it. The visibility is the largest of these ratios; the
channel is where the effect acts most.

A free run diverges from its release, so any change, however small, shifts the whole
motion in time; what an estimator cannot explain is only what no release state explains.
For free runs the signature is therefore taken after the release state (phi, gamma and
their rates) of the model without the effect has been refitted to the run with it.

Channels and their noise (:class:`~ftbsysid.datasets.spec.SensorSpec`): phi and gamma,
the potentiometer noise; gamma_dd, the accelerometer noise over the accelerometers' radii
combined in least squares; M_phi and M_gamma, the balance's roll and yaw moment noise.

:func:`magnitude_for_visibility` finds the magnitude that gives a wanted visibility by
bisection on a log scale of the effect's strength: every magnitude field of the
registry's typical values scaled by one factor ``k`` (a natural frequency, whose effect
vanishes as it grows, is divided by ``k`` instead).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from scipy.optimize import least_squares

from ftbsysid.datasets.campaign.physics import physics, truth_tables
from ftbsysid.datasets.campaign.scripts import plan_scripts
from ftbsysid.datasets.campaign.sense import Instruments
from ftbsysid.datasets.spec import DEG, BadSpec, CampaignSpec
from ftbsysid.model import initial_state, simulate
from ftbsysid.model.effects import EFFECTS, Effects, apply_sensor_effects

#: Measured channels of the signature, in reporting order.
CHANNELS = ("phi", "gamma", "gamma_dd", "M_phi", "M_gamma")

#: Magnitude fields whose effect vanishes as they grow (strength k divides them).
INVERSE_FIELDS = frozenset({"blowing_wn"})

#: Relative tolerance of the bisection on the visibility.
VISIBILITY_RTOL = 0.03


class VisibilityUnreachable(BadSpec):
    """No magnitude within the search range gives the asked visibility."""


@dataclass(frozen=True)
class Visibility:
    """An effect's signature over the noise, per channel.

    Attributes
    ----------
    by_channel : dict
        Channel -> rms signature / per-sample noise [-].
    channel : str
        Where it is largest.
    value : float
        That largest ratio: the effect's visibility [-].
    runs : tuple of str
        The runs in which the signature is not zero.
    """

    by_channel: Mapping[str, float]
    channel: str
    value: float
    runs: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"visibility": self.value, "channel": self.channel,
                "by_channel": dict(self.by_channel), "runs": list(self.runs)}


def channel_noise(spec: CampaignSpec, accel_radius: np.ndarray) -> dict[str, float]:
    """Per-sample noise of each signature channel [rad, rad/s^2, N m]."""
    s = spec.sensors
    return {"phi": s.noise_pot_deg * DEG, "gamma": s.noise_pot_deg * DEG,
            "gamma_dd": s.noise_accel / float(np.sqrt(np.sum(np.asarray(accel_radius) ** 2))),
            "M_phi": float(s.noise_M[0]), "M_gamma": float(s.noise_M[2])}


def _channels(phys: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The signature channels of a run as its sensors see them (sensor effects included)."""
    return {"phi": phys.get("phi_meas", phys["phi"]), "gamma": phys.get("gamma_meas", phys["gamma"]),
            "gamma_dd": phys.get("gamma_dd_meas", phys["gamma_dd"]),
            "M_phi": phys["M_phi"], "M_gamma": phys["M_gamma"]}


#: Scales of the refitted release state: phi, gamma [rad], their rates [rad/s].
_X0_SCALE = np.array([1e-3, 1e-3, 1e-2, 1e-2])


def _free_channels(sc: Any, spec: CampaignSpec, tables: Any, effects: Effects, dx: np.ndarray,
                   n: int) -> dict[str, np.ndarray]:
    """The model's channels after a free run's release from its planned state plus ``dx``."""
    i_rel = int(np.searchsorted(sc.t, sc.release))
    t, cmu = sc.t[i_rel:i_rel + n], sc.cmu_cmd[i_rel:i_rel + n]
    phi0, gamma0 = sc.x_release
    x0 = initial_state(spec.model, tables, phi0 + dx[0], gamma0 + dx[1], dx[2], dx[3], cmu0=float(cmu[0]))
    tr = simulate(spec.model, tables, t, cmu, x0, effects=effects)
    out = {"phi": tr.phi, "gamma": tr.gamma, "gamma_dd": tr.gamma_dd, "M_phi": tr.M_phi_A,
           "M_gamma": tr.M_gamma_A}
    if effects is not None and effects.on_sensors:
        out["phi"], out["gamma"], out["gamma_dd"] = apply_sensor_effects(effects, t, tr.phi, tr.gamma,
                                                                         tr.gamma_dd)
    return out


def _free_signature(sc: Any, camp: "_Campaign", other: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A free run's signature left once the release state is refitted (module docstring)."""
    i_rel = int(np.searchsorted(sc.t, sc.release))
    target = {c: other[c][i_rel:] for c in CHANNELS}
    n = min(v.size for v in target.values())
    w = np.array([1.0 / camp.noise[c] for c in CHANNELS])

    def residual(z: np.ndarray) -> np.ndarray:
        model = _free_channels(sc, camp.spec, camp.tables, camp.spec.effects, z * _X0_SCALE, n)
        m = min(n, min(v.size for v in model.values()))
        r = np.zeros((len(CHANNELS), n))
        for i, c in enumerate(CHANNELS):
            r[i, :m] = (model[c][:m] - target[c][:m]) * w[i]
            r[i, m:] = (model[c][m - 1] - target[c][m:]) * w[i]  # a stop reached earlier
        return r.ravel()

    sol = least_squares(residual, np.zeros(4), method="lm", max_nfev=200)
    r = sol.fun.reshape(len(CHANNELS), n) / w[:, None]
    return {c: r[i] for i, c in enumerate(CHANNELS)}


class _Campaign:
    """The runs of a campaign planned once, simulated on demand without noise."""

    def __init__(self, spec: CampaignSpec, seed: int) -> None:
        self.spec = spec.resolved(seed)
        rng = np.random.default_rng(seed)  # the draws of make_campaign, in its order
        self.tables = truth_tables(self.spec)
        inst = Instruments.draw(rng)
        self.scripts = [sc for sc in plan_scripts(self.spec, rng) if sc.kind != "wind_off"]
        self.noise = channel_noise(self.spec, inst.accel_radius)
        self._base = [_channels(physics(sc, self.spec, self.tables, self.spec.effects))
                      for sc in self.scripts]

    def visibility(self, effects: Effects, only: tuple[str, ...] | None = None) -> Visibility:
        """The signature of ``effects`` over the noise (``only``: in these runs alone)."""
        sq = {c: 0.0 for c in CHANNELS}
        n = {c: 0 for c in CHANNELS}
        runs = []
        for sc, base in zip(self.scripts, self._base):
            if only is not None and sc.run_id not in only:
                continue
            other = _channels(physics(sc, self.spec, self.tables, effects))
            seen = False
            if sc.kind == "free" and any(np.any(other[c][:base[c].size] != base[c][:other[c].size])
                                         for c in CHANNELS):
                diff = _free_signature(sc, self, other)
            else:
                diff = {c: other[c][:min(base[c].size, other[c].size)]
                        - base[c][:min(base[c].size, other[c].size)] for c in CHANNELS}
            for c in CHANNELS:
                d = diff[c]
                m = d.size
                if np.any(d != 0.0):
                    sq[c] += float(np.sum(d * d))
                    n[c] += m
                    seen = True
            if seen:
                runs.append(sc.run_id)
        ratio = {c: (math.sqrt(sq[c] / n[c]) / self.noise[c] if n[c] else 0.0) for c in CHANNELS}
        best = max(CHANNELS, key=lambda c: ratio[c])
        return Visibility(ratio, best, ratio[best], tuple(runs))


def scaled_effects(name: str, k: float, base: Effects) -> Effects:
    """The campaign's effects with effect ``name`` at strength ``k`` times its typical size."""
    spec = EFFECTS[name]
    typical = dict(spec.typical)
    vals = {f: (typical[f] / k if f in INVERSE_FIELDS else typical[f] * k) for f in spec.magnitude_fields}
    return base.replace(**vals)


def effect_visibility(spec: CampaignSpec, seed: int, effects: Effects) -> Visibility:
    """The visibility of ``effects`` against ``spec.effects`` in the campaign of ``seed``.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign without the effect (its own effects stay in both simulations).
    seed : int
        The campaign's seed (release attitudes and instruments).
    effects : Effects
        The effects with the one to measure switched on.
    """
    return _Campaign(spec, seed).visibility(effects)


def magnitude_for_visibility(spec: CampaignSpec, seed: int, name: str, target: float,
                             rtol: float = VISIBILITY_RTOL) -> tuple[Effects, Visibility]:
    """The effect ``name`` at the magnitude whose visibility in the campaign is ``target``.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign without the effect.
    seed : int
        Its seed.
    name : str
        A key of :data:`ftbsysid.model.effects.EFFECTS`.
    target : float
        The wanted visibility (rms signature over per-sample noise) [-].
    rtol : float
        Relative tolerance on the visibility.

    Returns
    -------
    effects, visibility : Effects, Visibility

    Raises
    ------
    BadSpec
        Unknown effect or a target that is not positive.
    VisibilityUnreachable
        The visibility stays below ``target`` at 100 times the typical magnitude.
    """
    if name not in EFFECTS:
        raise BadSpec(f"--effects: unknown effect {name!r} (expected one of {sorted(EFFECTS)})")
    if not (math.isfinite(target) and target > 0.0):
        raise BadSpec(f"--visibility: expected a positive number, got {target:g}")
    camp = _Campaign(spec, seed)
    lo, hi = math.log(1e-4), math.log(1.0)
    v_hi = camp.visibility(scaled_effects(name, 1.0, spec.effects))
    while v_hi.value < target:  # widen the bracket upwards
        lo, hi = hi, hi + math.log(10.0)
        if hi > math.log(100.0) + 1e-9:
            raise VisibilityUnreachable(f"{name}: visibility {v_hi.value:.3g} at 100 x its typical "
                                        f"magnitude, below the asked {target:g}")
        v_hi = camp.visibility(scaled_effects(name, math.exp(hi), spec.effects))
    # the runs an effect acts in do not depend on its size: simulate only those
    only = v_hi.runs
    best = (math.exp(hi), v_hi)
    for _ in range(40):
        if abs(best[1].value - target) <= rtol * target:
            break
        mid = 0.5 * (lo + hi)
        v = camp.visibility(scaled_effects(name, math.exp(mid), spec.effects), only)
        lo, hi = (mid, hi) if v.value < target else (lo, mid)
        if abs(v.value - target) < abs(best[1].value - target):
            best = (math.exp(mid), v)
    return scaled_effects(name, best[0], spec.effects), best[1]


def with_effects(spec: CampaignSpec, seed: int, effects: str | None,
                 visibility: float | None) -> tuple[CampaignSpec, dict[str, Any]]:
    """The spec with the ``--effects`` text applied, at a visibility if one is asked.

    Parameters
    ----------
    spec : CampaignSpec
    seed : int
        The campaign's seed (the visibility is measured on its runs).
    effects : str or None
        ``NAME[=VALUE],...`` (:func:`ftbsysid.datasets.effects_text.parse_effects`).
    visibility : float or None
        With it, ``effects`` must name exactly one registry effect, without a value; its
        magnitude is found by :func:`magnitude_for_visibility`.

    Returns
    -------
    spec, extra : CampaignSpec, dict
        ``extra`` is ``{"visibility": ...}`` for the truth file, or empty.
    """
    from ftbsysid.datasets.effects_text import parse_effects

    if visibility is None:
        return (spec.updated({"effects": parse_effects(effects)}, source="--effects") if effects else spec), {}
    names = [x.strip() for x in (effects or "").split(",") if x.strip()]
    if len(names) != 1 or names[0] not in EFFECTS:
        raise BadSpec(f"--visibility: --effects must name exactly one effect of the registry without a value "
                      f"({', '.join(EFFECTS)}), got {effects!r}")
    eff, vis = magnitude_for_visibility(spec, seed, names[0], visibility)
    fields = {f: getattr(eff, f) for f in EFFECTS[names[0]].magnitude_fields}
    return spec.updated({"effects": fields}, source="--visibility"), {
        "visibility": {"effect": names[0], "asked": float(visibility), "magnitude": fields, **vis.to_dict()}}
