"""Building a run from its file: conversion slice by slice (:func:`prepare`), then the tare
and the loads (:func:`finish`); the two steps are apart because a campaign's tare comes from
its prepared wind_off runs."""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np
import pandas as pd

from .. import segment as seg
from ..clocks import ClockAlignment, align_transitions
from ..errors import BadRunFile, IngestWarning
from ..reader import RunHeader, open_run
from ..segment import Event, Hold
from ..units import CHUNK, CONVERTED, Tare, aero_loads, convert_slice, plan, rig_tare
from .records import COLUMNS, Run, RunMeta

#: A wind_off tare applies to runs within this angle of attack of its own [rad].
ALPHA_MATCH = math.radians(0.1)


@dataclass(frozen=True, eq=False)
class Prepared:
    """A run converted to engineering units, before the weight tare (:func:`prepare`).

    Attributes
    ----------
    raw : RunHeader
        The validated file header.
    clocks : dict
        ``"suspension"``, ``"blowing"`` -> :class:`ClockAlignment`.
    cols : dict
        The converted columns (:data:`ftbsysid.ingest.units.CONVERTED`), SI and radians.
    balance : numpy.ndarray
        (N, 6) zeroed loads at the balance centre before the tare [N, N m].
    holds, events : tuple
        The run's holds and events (given or detected).
    rig : dict
        Rig constants, the stops in radians (:func:`si_rig`).
    hold_loads : tuple
        Per hold, the mean of ``balance`` over its analysis window.
    warnings : tuple of str
        Everything odd noticed so far.
    masked : dict
        Clipped ADC channels, as :attr:`RunMeta.masked`.
    """

    raw: RunHeader
    clocks: dict[str, ClockAlignment]
    cols: dict[str, np.ndarray]
    balance: np.ndarray
    holds: tuple[Hold, ...]
    events: tuple[Event, ...]
    rig: dict[str, Any]
    hold_loads: tuple[tuple[float, ...], ...]
    warnings: tuple[str, ...]
    masked: dict[str, dict[str, Any]]


def si_rig(rig: dict[str, Any]) -> dict[str, Any]:
    """The rig constants with the stop limits ``*_limit_deg`` as ``*_limit`` [rad]."""
    out: dict[str, Any] = {}
    for k, v in rig.items():
        if k.endswith("_limit_deg"):
            out[k[: -len("_deg")]] = math.radians(v)
        else:
            out[k] = v
    return out


def _bridged(x: np.ndarray) -> np.ndarray:
    """x with masked (NaN) samples bridged linearly: event detection looks for edges and
    onsets, which a few masked samples must not hide or fake."""
    bad = ~np.isfinite(x)
    if not bad.any() or bad.all():
        return np.where(bad, 0.0, x) if bad.all() else x
    i = np.arange(x.size)
    out = x.copy()
    out[bad] = np.interp(i[bad], i[~bad], x[~bad])
    return out


def _events(raw: RunHeader, cols: dict[str, np.ndarray], rig: dict[str, Any],
            warn: list[str]) -> tuple[Event, ...]:
    t = cols["t"]
    given = [Event(lab, ti, "given") for lab, ti in (raw.events or ())]
    for e in given:
        if not (t[0] <= e.t <= t[-1]):
            _warn(warn, raw.path, "/events/t", f"event {e.label!r} at {e.t:.4f} s is outside "
                  f"the data ({t[0]:.4f}..{t[-1]:.4f} s)")
    have = {e.label for e in given}
    out = list(given)
    c = {k: _bridged(cols[k]) for k in ("phi", "gamma", "gamma_dd", "phi_d", "gamma_d",
                                        "cmu_command")}
    if raw.kind in ("free", "closed_loop"):
        tr = next((e.t for e in given if e.label == "release"), None)
        if tr is None:
            tr = seg.detect_release(t, c["phi"], c["gamma"], c["gamma_dd"])
            if tr is None:
                raise BadRunFile(raw.path, "/events", f"{raw.kind} run without a 'release' "
                                 "event, and the data show no motion")
            out.append(Event("release", tr, "detected"))
        if "stop" not in have:
            ts = seg.detect_stop(t, c["phi"], c["gamma"], c["phi_d"], c["gamma_d"],
                                 rig["phi_limit"], rig["gamma_limit"], tr,
                                 allow_arrest=not given)
            if ts is not None:
                out.append(Event("stop", ts, "detected"))
    if raw.kind == "step" and "step" not in have:
        ts = seg.detect_step(t, c["cmu_command"])
        if ts is None:
            _warn(warn, raw.path, "/blowing/command", "step run without a step event and the "
                  "command never changes")
        else:
            out.append(Event("step", ts, "detected"))
    return tuple(sorted(out, key=lambda e: e.t))


def _warn(warn: list[str], path: str, fld: str, reason: str) -> None:
    msg = f"{os.path.basename(path)}: {fld}: {reason}"
    warn.append(msg)
    warnings.warn(msg, IngestWarning, stacklevel=3)


def align_clocks(hdr: RunHeader) -> dict[str, ClockAlignment]:
    """The suspension and blowing clocks aligned to the acquisition clock by their sync lines."""
    d = hdr.streams["daq"]
    return {name: align_transitions(d.trans_t, d.trans_rising, o.trans_t, o.trans_rising,
                                    d.dt, o.dt, path=hdr.path, field=f"/{name}/sync")
            for name, o in ((n, hdr.streams[n]) for n in ("suspension", "blowing"))}


def _masked_summary(hdr: RunHeader, found: dict[str, dict[str, Any]],
                    warn: list[str]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name in ("daq", "suspension"):
        for lab, c in hdr.streams[name].clip.items():
            f = found.get(lab, {})
            t0, t1 = f.get("t_first"), f.get("t_last")
            out[lab] = {"reason": "clipped at the ADC limit", "n": int(c["n"]),
                        "limit_low": c["lo"], "limit_high": c["hi"],
                        "t_first": t0, "t_last": t1}
            lims = " and ".join(f"{v:+.6g} V" for v in (c["lo"], c["hi"]) if v is not None)
            span = f" (t {t0:.3f}..{t1:.3f} s)" if t0 is not None else " (outside the kept interval)"
            _warn(warn, hdr.path, lab, f"{int(c['n'])} samples at the ADC limit {lims}{span}: "
                  "clipped; masked (NaN) with every column computed from them")
    return out


def prepare(path: "str | os.PathLike[str]", chunk: int = CHUNK) -> Prepared:
    """Validate a run file and convert it slice by slice, everything but the tare.

    Parameters
    ----------
    path : str or os.PathLike
        An ``ftb-daq`` v1 file.
    chunk : int
        Acquisition samples converted at a time (the values do not depend on it).

    Raises
    ------
    BadRunFile
        As :func:`~ftbsysid.ingest.load`.
    """
    with open_run(path) as (h, raw, _c):
        warn = list(raw.warnings)
        clocks = align_clocks(raw)
        p = plan(h, raw, clocks, warn)
        n = p.k1 - p.k0
        cols = {k: np.empty(n) for k in CONVERTED}
        balance = np.empty((n, 6))
        found: dict[str, dict[str, Any]] = {}
        for a, b in p.slices(chunk):
            part, L = convert_slice(h, raw, clocks, p, a, b, found)
            for k, v in part.items():
                cols[k][a - p.k0:b - p.k0] = v
            balance[a - p.k0:b - p.k0] = L
    masked = _masked_summary(raw, found, warn)
    rig = si_rig(raw.rig)
    holds = seg.make_holds(raw.setpoints, cols["t"], cols["phi"], cols["gamma"])
    loads = []
    for hd in holds:
        a, b = seg.hold_window(hd.t_start, hd.t_end)
        m = (cols["t"] >= a) & (cols["t"] <= b)
        ok = m & np.all(np.isfinite(balance), axis=1)
        if not ok.any():
            _warn(warn, raw.path, "/setpoints/t_start", f"hold at {hd.t_start:.3f}..{hd.t_end:.3f}"
                  " s has no " + ("usable " if m.any() else "") + "data")
            loads.append(tuple([float("nan")] * 6))
        else:
            loads.append(tuple(float(x) for x in balance[ok].mean(axis=0)))
    events = _events(raw, cols, rig, warn)
    return Prepared(raw, clocks, cols, balance, holds, events, rig, tuple(loads), tuple(warn),
                     masked)


def finish(p: Prepared, tare: Tare | None) -> Run:
    """The :class:`Run` of a prepared file: tare, loads about P', coefficients, holds.

    A tare for another angle of attack is refused with a warning (rig-constant tare)."""
    raw, cols = p.raw, p.cols
    warn = list(p.warnings)
    alpha = math.radians(raw.alpha_deg)
    if tare is not None and abs(tare.alpha - alpha) > ALPHA_MATCH:
        _warn(warn, raw.path, "@alpha_deg", f"the wind_off tare is for alpha = "
              f"{math.degrees(tare.alpha):.2f} deg, this run is at {raw.alpha_deg:.2f} deg: "
              "using the rig-constant tare")
        tare = None
    n = cols["t"].size
    loads: dict[str, np.ndarray] = {}
    src = tare_loads(tare, {k: v[:1] for k, v in cols.items()}, alpha, p.rig)[1]
    # slice by slice: the tare and the inertial correction need (n, 3) temporaries each
    for a in range(0, n, CHUNK):
        sl = {k: v[a:a + CHUNK] for k, v in cols.items()}
        part = aero_loads(sl, p.balance[a:a + CHUNK], tare_loads(tare, sl, alpha, p.rig)[0], p.rig,
                          raw.conditions["q_Pa"])
        for k, v in part.items():
            loads.setdefault(k, np.empty(n))[a:a + CHUNK] = v
    hold = seg.hold_index(cols["t"], p.holds)
    allc = {**cols, **loads, "hold": hold}
    # in COLUMNS order at once: a reindex afterwards would copy the whole frame again
    data = pd.DataFrame({k: allc[k] for k in COLUMNS}, copy=False)
    meta = RunMeta(
        path=raw.path, run_id=raw.run_id, kind=raw.kind, started_utc=raw.started_utc,
        alpha=alpha, operator_notes=raw.operator_notes, conditions=dict(raw.conditions),
        rig=p.rig, events=p.events, holds=p.holds, clocks=dict(p.clocks), tare=src,
        warnings=tuple(warn),
        rates_hz={k: raw.streams[k].rate_hz for k in ("daq", "suspension", "blowing")},
        balance_hold_loads=p.hold_loads, masked=p.masked,
    )
    return Run(meta, data)


def tare_loads(tare: Tare | None, cols: dict[str, np.ndarray], alpha: float,
          rig: dict[str, Any]) -> tuple[np.ndarray, str]:
    """(N, 6) weight tare at the columns' attitudes [N, N m] and where it comes from."""
    if tare is None:
        return rig_tare(cols["phi"], alpha, rig), "rig constants (model_mass_kg, cg_from_balance_m)"
    return tare(cols["phi"], cols["gamma"]), tare.describe()


def tare_from_prepared(preps: Iterable[Prepared]) -> Tare:
    """The :class:`Tare` of prepared wind_off runs (their holds with finite loads).

    Raises
    ------
    ValueError
        When no hold is usable.
    """
    preps = list(preps)
    phi, gam, loads, ids = [], [], [], []
    for p in preps:
        for h, l6 in zip(p.holds, p.hold_loads):
            if np.all(np.isfinite(l6)) and np.isfinite(h.phi_mean):
                phi.append(h.phi_mean)
                gam.append(h.gamma_mean)
                loads.append(l6)
        ids.append(p.raw.run_id)
    if not phi:
        raise ValueError("wind_off runs without usable holds cannot give a tare")
    return Tare(np.array(phi), np.array(gam), np.array(loads, float),
                math.radians(preps[0].raw.alpha_deg), dict(preps[0].rig), tuple(ids))

