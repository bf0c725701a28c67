"""The small parts of a run file: root attributes, conditions, rig constants, calibrations,
setpoints and events (everything but the time series)."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Any

import h5py
import numpy as np

from .checker import Checker, decode_str_list
from .contract import (BALANCE_CHANNELS, CALIBRATION_COND_MAX, CONDITION_MAGNITUDE, CONDITIONS, EVENT_LABELS,
                       EVENTS_OPTIONAL_FOR, FORMAT, FORMAT_VERSION, KINDS, RIG_CONSTANTS,
                       RIG_MAGNITUDE, SETPOINT_FIELDS, SETPOINTS_REQUIRED_FOR, VOLTS_MAGNITUDE)


def read_root(c: Checker, h: h5py.File) -> dict[str, Any]:
    fmt = c.str_attr(h, "format", "")
    if fmt != FORMAT:
        raise c.fail("@format", f"expected {FORMAT!r}, got {fmt!r}: not an ftb-daq run log")
    v = np.asarray(c.attr(h, "format_version", ""))
    if v.size != 1 or v.dtype.kind not in "iuf":
        raise c.fail("@format_version", f"expected an integer, got {v.tolist()!r}")
    vf = float(v.reshape(-1)[0])
    if not math.isfinite(vf) or vf != int(vf):
        raise c.fail("@format_version", f"expected an integer, got {vf!r}")
    if int(vf) != FORMAT_VERSION:
        raise c.fail("@format_version", f"version {int(vf)} is not supported (only {FORMAT_VERSION})")
    run_id = c.str_attr(h, "run_id", "")
    if not run_id or not run_id.strip():
        raise c.fail("@run_id", "empty")
    kind = c.str_attr(h, "kind", "")
    if kind not in KINDS:
        raise c.fail("@kind", f"unknown kind {kind!r} (expected one of {', '.join(KINDS)})")
    started = c.str_attr(h, "started_utc", "")
    try:
        datetime.fromisoformat(started.strip().replace("Z", "+00:00"))
    except ValueError:
        # Some valid ISO 8601 forms are not understood by fromisoformat: keep the text.
        c.warn("@started_utc", f"cannot parse {started!r} as ISO 8601; kept as text")
    alpha = c.num_attr(h, "alpha_deg", "", big=360.0)
    notes = c.str_attr(h, "operator_notes", "", optional=True) or ""
    return dict(run_id=run_id, kind=kind, started_utc=started, alpha_deg=alpha,
                operator_notes=notes)


def read_conditions(c: Checker, h: h5py.File, kind: str) -> dict[str, float]:
    g = c.group(h, "conditions")
    cond = {k: c.num_attr(g, k, "/conditions", big=CONDITION_MAGNITUDE[k]) for k in CONDITIONS}
    for k in ("rho_kgm3", "T_K", "p_Pa"):
        if cond[k] <= 0:
            raise c.fail(f"/conditions@{k}", f"must be > 0, got {cond[k]!r}")
    for k in ("U_mps", "q_Pa"):
        if cond[k] < 0:
            raise c.fail(f"/conditions@{k}", f"must be >= 0, got {cond[k]!r}")
    if kind == "wind_off" and (cond["q_Pa"] != 0 or cond["U_mps"] != 0):
        c.warn("/conditions@q_Pa", f"wind_off run with q_Pa={cond['q_Pa']:g}, "
               f"U_mps={cond['U_mps']:g} (expected 0)")
    elif kind != "wind_off" and cond["q_Pa"] == 0:
        c.warn("/conditions@q_Pa", f"{kind} run with q_Pa = 0: coefficients will be NaN")
    return cond


def read_rig(c: Checker, h: h5py.File) -> dict[str, Any]:
    g = c.group(h, "rig")
    rig: dict[str, Any] = {}
    for name, rule in RIG_CONSTANTS.items():
        fld = f"/rig@{name}"
        if rule == "vec3":
            rig[name] = c.num_attr(g, name, "/rig", shape=(3,))
            continue
        x = c.num_attr(g, name, "/rig")
        if rule == "pos" and not x > 0:
            raise c.fail(fld, f"physically absurd value {x!r} (must be > 0)")
        if rule == "nonneg" and x < 0:
            raise c.fail(fld, f"physically absurd value {x!r} (must be >= 0)")
        if rule == "limit" and not 0 < x <= 180:
            raise c.fail(fld, f"physically absurd stop limit {x!r} deg (must be in (0, 180])")
        big = RIG_MAGNITUDE.get(name.rsplit("_", 1)[-1])
        if big is not None and abs(x) > big:
            raise c.fail(fld, f"physically absurd value {x!r} (|value| must be <= {big:g} "
                         "for a wind-tunnel rig)")
        rig[name] = x
    for name in ("cg_from_balance_m", "balance_from_pivot_m"):
        if np.max(np.abs(rig[name])) > RIG_MAGNITUDE["m"]:
            raise c.fail(f"/rig@{name}", f"physically absurd value {rig[name].tolist()} "
                         f"(components must be <= {RIG_MAGNITUDE['m']:g} m)")
    # The inertia tensor must be positive definite in the x-z plane (written without a
    # square, which overflows for absurd values).
    if abs(rig["I_Mxz_kgm2"]) >= math.sqrt(rig["I_Mx_kgm2"]) * math.sqrt(rig["I_Mz_kgm2"]):
        raise c.fail("/rig@I_Mxz_kgm2", "inertia tensor not positive definite "
                     "(I_Mx * I_Mz <= I_Mxz^2)")
    return rig

def daq_calibration(c: Checker, g: h5py.Group) -> dict[str, dict[str, Any]]:
    b = g["balance"]
    w = "/daq/balance"
    chans = c.attr(b, "channels", w)
    names = decode_str_list(chans)
    if names is None or tuple(n.strip() for n in names) != BALANCE_CHANNELS:
        raise c.fail(f"{w}@channels", f"expected {list(BALANCE_CHANNELS)}, got {names!r}")
    cal = c.num_attr(b, "calibration", w, shape=(6, 6), big=1e9)
    check_calibration(c, cal, f"{w}@calibration")
    z = c.num_attr(b, "zero_volts", w, shape=(6,), big=VOLTS_MAGNITUDE)
    p = g["pot_phi"]
    dpv = c.num_attr(p, "deg_per_volt", "/daq/pot_phi", big=1e4)
    if dpv == 0:
        raise c.fail("/daq/pot_phi@deg_per_volt", "must not be 0")
    zp = c.num_attr(p, "zero_volts", "/daq/pot_phi", big=VOLTS_MAGNITUDE)
    return dict(balance=dict(calibration=cal, zero_volts=z),
                pot_phi=dict(deg_per_volt=dpv, zero_volts=zp))


def check_calibration(c: Checker, cal: np.ndarray, fld: str) -> None:
    """Refuse a balance calibration that cannot give loads: all zero, singular (rank < 6)
    or ill-conditioned (condition number above :data:`CALIBRATION_COND_MAX`)."""
    if not np.any(cal):
        raise c.fail(fld, "all zero: the balance loads would all be 0")
    rank = int(np.linalg.matrix_rank(cal))
    if rank < 6:
        raise c.fail(fld, f"singular (rank {rank} < 6): some loads cannot be measured")
    cond = float(np.linalg.cond(cal))
    if not cond <= CALIBRATION_COND_MAX:
        raise c.fail(fld, f"ill-conditioned (condition number {cond:.3g} > "
                     f"{CALIBRATION_COND_MAX:g}): the loads would be noise")


def suspension_calibration(c: Checker, g: h5py.Group) -> dict[str, dict[str, Any]]:
    p = g["pot_gamma"]
    w = "/suspension/pot_gamma"
    dpv = c.num_attr(p, "deg_per_volt", w, big=1e4)
    if dpv == 0:
        raise c.fail(f"{w}@deg_per_volt", "must not be 0")
    zp = c.num_attr(p, "zero_volts", w, big=VOLTS_MAGNITUDE)
    a = g["accel"]
    w = "/suspension/accel"
    k = c.num_attr(a, "mps2_per_volt", w, shape=(2,), big=1e6)
    if np.any(k == 0):
        raise c.fail(f"{w}@mps2_per_volt", "must not be 0")
    za = c.num_attr(a, "zero_volts", w, shape=(2,), big=VOLTS_MAGNITUDE)
    r = c.num_attr(a, "radius_m", w, shape=(2,), big=1e2)
    if abs(r[0] - r[1]) < 1e-6:
        raise c.fail(f"{w}@radius_m", f"the two radii must differ, got {r.tolist()}")
    return dict(pot_gamma=dict(deg_per_volt=dpv, zero_volts=zp),
                accel=dict(mps2_per_volt=k, zero_volts=za, radius_m=r))

def read_setpoints(c: Checker, h: h5py.File, kind: str) -> dict[str, np.ndarray] | None:
    if "setpoints" not in h:
        if kind in SETPOINTS_REQUIRED_FOR:
            raise c.fail("/setpoints", f"missing group (required for {kind} runs)")
        return None
    g = c.group(h, "setpoints")
    sp = {k: c.numeric(g, k, "/setpoints") for k in SETPOINT_FIELDS}
    n = sp["t_start"].size
    for k, v in sp.items():
        if v.size != n:
            raise c.fail(f"/setpoints/{k}", f"length {v.size} differs from /setpoints/t_start "
                         f"length {n}")
    if n == 0 and kind in SETPOINTS_REQUIRED_FOR:
        raise c.fail("/setpoints/t_start", "no holds")
    bad = np.flatnonzero(~(sp["t_end"] > sp["t_start"]))
    if bad.size:
        raise c.fail("/setpoints/t_end", f"t_end <= t_start for hold {int(bad[0])}")
    return sp


def read_events(c: Checker, h: h5py.File, kind: str) -> tuple[tuple[str, float], ...] | None:
    if "events" not in h:
        if kind not in EVENTS_OPTIONAL_FOR:
            c.warn("/events", f"missing group in a {kind} run; events will be detected "
                   "from the data")
        return None
    g = c.group(h, "events")
    t = c.numeric(g, "t", "/events")
    d = c.dataset(g, "label", "/events")
    try:
        raw = d[()]
    except Exception as exc:
        raise c.fail("/events/label", f"cannot read data ({exc})") from exc
    labels = decode_str_list(raw)
    if labels is None:
        raise c.fail("/events/label", f"expected UTF-8 strings, got dtype {d.dtype}")
    if len(labels) != t.size:
        raise c.fail("/events/label", f"length {len(labels)} differs from /events/t length "
                     f"{t.size}")
    out = []
    for lab, ti in zip(labels, t):
        lab = lab.strip()
        if lab not in EVENT_LABELS:
            c.warn("/events/label", f"unknown event label {lab!r} at t={ti:g} s ignored")
            continue
        out.append((lab, float(ti)))
    return tuple(sorted(out, key=lambda e: e[1]))

