"""Runs that tell two unmodelled effects apart (``design --discriminate A,B``).

A candidate free run is simulated at the current estimate once with effect A and once
with effect B (each at its fitted magnitude from a gap document, else its typical one,
:data:`ftbsysid.model.effects.EFFECTS`). Its value is the expected chi-square
difference between the two predictions that no refit of the run's own initial
conditions and the dynamic parameters can absorb: the whitened difference with its
projection on the run's sensitivities removed, squared and summed.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.design.information import BadDesignInput, Setting, candidate_run
from ftbsysid.model.effects import EFFECTS, Effects


def parse_pair(text: str) -> tuple[str, str]:
    """``A,B`` -> two distinct effect names of the registry (BadDesignInput naming
    ``--discriminate`` otherwise)."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2 or not all(parts):
        raise BadDesignInput(f"--discriminate: expected two effect names A,B, got {text!r}")
    for p in parts:
        if p not in EFFECTS:
            raise BadDesignInput(f"--discriminate: unknown effect {p!r} (expected one of {', '.join(EFFECTS)})")
    if parts[0] == parts[1]:
        raise BadDesignInput(f"--discriminate: the two effects must differ, got {parts[0]!r} twice")
    for p in parts:
        if EFFECTS[p].side != "dynamics":
            raise BadDesignInput(f"--discriminate: {p!r} acts on the sensors, not the motion: a new run's motion "
                                 "cannot separate it (compare it with `ftbsysid gap`)")
    return parts[0], parts[1]


def effect_arrays(pair: Sequence[str], fitted: Mapping[str, Mapping[str, float]] | None = None) -> list[np.ndarray]:
    """The kernel arrays of the two effects: fitted field values where given, else typical."""
    out = []
    for name in pair:
        vals = dict((fitted or {}).get(name, {}))
        vals = {k: float(v) for k, v in vals.items() if k in EFFECTS[name].fields}
        out.append(Effects.only(name, **vals).kernel_array())
    return out


def fitted_magnitudes(gap_doc: Mapping[str, Any] | None) -> dict[str, dict[str, float]]:
    """Effect name -> fitted field values found in a gap document (its candidates'
    ``fields``/``values``/``parameters`` mappings of Effects fields); empty if none."""
    out: dict[str, dict[str, float]] = {}
    if not gap_doc:
        return out
    cands = gap_doc.get("candidates", gap_doc.get("extra", {}).get("candidates", []))
    items = cands.items() if isinstance(cands, Mapping) else ((c.get("name"), c) for c in cands if isinstance(c, Mapping))
    for name, c in items:
        if name not in EFFECTS or not isinstance(c, Mapping):
            continue
        for key in ("fields", "values", "parameters", "fitted"):
            v = c.get(key)
            if isinstance(v, Mapping):
                vals = {}
                for f, x in v.items():
                    x = x.get("value") if isinstance(x, Mapping) else x
                    if f in EFFECTS[name].fields and isinstance(x, (int, float)):
                        vals[f] = float(x)
                if vals:
                    out[name] = vals
                    break
    return out


def discrimination(setting: Setting, phi0: float, gamma0: float, cmu: float, arrays: Sequence[np.ndarray],
                   run_id: str = "candidate") -> float:
    """Expected chi-square difference of a free run released at (phi0, gamma0) [rad] with
    blowing ``cmu`` between the two effects (arrays from :func:`effect_arrays`) [-]."""
    da, ic = candidate_run(setting, run_id, phi0, gamma0, cmu, eff=arrays[0])
    db, _ = candidate_run(setting, run_id, phi0, gamma0, cmu, eff=arrays[1])
    n = min(da.t.size, db.t.size)
    diff = ((da.y[:n] - db.y[:n]) / setting.sigma).ravel()
    d0 = type(da)(**{**da.__dict__, "t": da.t[:n], "y": da.y[:n], "cmu": da.cmu[:n]})
    prob = setting.problem([d0], modes=())
    x = np.concatenate([setting.theta[setting.vary], ic, [0.0]])
    S = prob.sensitivities(x, np.full(prob.n_x, 1e-6))
    J = (S * prob.w[:, :, None]).reshape(-1, prob.n_x)
    coef, *_ = np.linalg.lstsq(J, diff, rcond=None)
    r = diff - J @ coef
    return float(r @ r)
