"""Tidy runs and campaigns from ``ftb-daq`` v1 files.

``Run.data`` columns (pandas DataFrame, one row per acquisition sample, SI, radians):

=================  =========  ===============================================================
column             unit       meaning
=================  =========  ===============================================================
``t``              s          acquisition clock (``/daq/t``; the clock of setpoints and events)
``phi``            rad        roll angle, positive right wing down (``/daq/pot_phi``)
``gamma``          rad        second angle ("yaw"), positive nose right (``/suspension``)
``phi_d``          rad/s      Savitzky-Golay derivative of phi (cubic, 51 ms)
``gamma_d``        rad/s      Savitzky-Golay derivative of gamma (cubic, 51 ms)
``phi_dd``         rad/s^2    Savitzky-Golay second derivative of phi (quartic, 101 ms)
``gamma_dd``       rad/s^2    from the two accelerometers, ``(a0 - a1) / (r0 - r1)``
``M_phi``          N m        aerodynamic roll moment about P', ``= Mx``
``M_gamma``        N m        aerodynamic moment about the gamma axis, ``My sin phi + Mz cos phi``
``C_l``            1          ``Mx / (q S b)``; NaN when q = 0 (wind_off runs)
``C_n``            1          ``Mz / (q S b)``; NaN when q = 0
``cmu``            1          ``cmu_right - cmu_left`` (signed, + = starboard blowing)
``cmu_right``      1          measured C_mu of the starboard slot (>= 0)
``cmu_left``       1          measured C_mu of the port slot (>= 0)
``cmu_command``    1          commanded C_mu, signed (zero-order hold of ``/blowing/command``)
``Fx, Fy, Fz``     N          aerodynamic force at the balance, body axes, after the tare
``Mx, My, Mz``     N m        aerodynamic moment about P', body axes, after tare and
                              inertial correction
``motor_torque``   N m        torque sensor on the gamma axle
``hold``           int        index into ``meta.holds`` of the hold the sample is in, -1 outside
=================  =========  ===============================================================

Loads: see :mod:`ftbsysid.ingest.units` (tare, transfer to P', inertial correction).
"""

from __future__ import annotations

import glob
import math
import os
import warnings
from dataclasses import dataclass, field
from typing import Any, Iterable, Iterator

import numpy as np
import pandas as pd

from ftbsysid._util import jsonable

from . import segment as seg
from .clocks import ClockAlignment
from .errors import BadRunFile, IngestWarning
from .clocks import align_transitions
from .reader import RunHeader, open_run
from .segment import Event, Hold
from .units import CHUNK, CONVERTED, Tare, aero_loads, convert_slice, plan, rig_tare

COLUMNS: tuple[str, ...] = (
    "t", "phi", "gamma", "phi_d", "gamma_d", "phi_dd", "gamma_dd", "M_phi", "M_gamma",
    "C_l", "C_n", "cmu", "cmu_right", "cmu_left", "cmu_command", "Fx", "Fy", "Fz", "Mx",
    "My", "Mz", "motor_torque", "hold",
)
STOP_GUARD_S = 0.020  # the free segment ends this much before the stop event
ALPHA_MATCH = math.radians(0.1)
_N_BLOCKS = 10


@dataclass(frozen=True)
class RunMeta:
    """Everything about a run except the time series (SI, radians).

    Attributes
    ----------
    path : str
        The file.
    run_id, kind, started_utc : str
        From the root attributes.
    alpha : float
        Nominal angle of attack [rad].
    operator_notes : str
        Free text ('' when absent).
    conditions : dict
        ``U_mps, rho_kgm3, q_Pa, T_K, p_Pa`` as in the file (SI).
    rig : dict
        Rig constants with the file's SI names; the stops as ``phi_limit`` and
        ``gamma_limit`` [rad]; vectors as float arrays.
    events : tuple of Event
        ``(label, t, source)``, sorted by time; source ``"given"`` or ``"detected"``.
    holds : tuple of Hold
        One per row of ``/setpoints`` (empty for free runs without setpoints).
    clocks : dict
        ``"suspension"``, ``"blowing"`` -> :class:`ClockAlignment` to the acquisition clock.
    tare : str
        Where the weight tare came from.
    warnings : tuple of str
        Everything odd noticed while reading.
    rates_hz : dict
        Nominal ``rate_hz`` of each computer.
    balance_hold_loads : tuple
        Per hold, mean zeroed loads at the balance centre before the tare
        (Fx, Fy, Fz [N], Mx, My, Mz [N m]); what a :class:`Tare` is built from.
    masked : dict
        ADC channel (``/daq/balance[Mz]``, ``/daq/pot_phi``, ``/suspension/pot_gamma``,
        ``/suspension/accel[0]`` ...) -> ``{"reason", "n", "limit_low", "limit_high",
        "t_first", "t_last"}`` for every channel clipped at an ADC limit: those samples
        are NaN in ``data`` and so is every column computed from them.
    """

    path: str
    run_id: str
    kind: str
    started_utc: str
    alpha: float
    operator_notes: str
    conditions: dict[str, float]
    rig: dict[str, Any]
    events: tuple[Event, ...]
    holds: tuple[Hold, ...]
    clocks: dict[str, ClockAlignment]
    tare: str
    warnings: tuple[str, ...]
    rates_hz: dict[str, float] = field(default_factory=dict)
    balance_hold_loads: tuple[tuple[float, ...], ...] = ()
    masked: dict[str, dict[str, Any]] = field(default_factory=dict)

    def event(self, label: str) -> float | None:
        """Time of the first event with this label [s], or None."""
        for e in self.events:
            if e.label == label:
                return e.t
        return None

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict (NaN/Inf become None)."""
        return jsonable({
            "path": self.path, "run_id": self.run_id, "kind": self.kind,
            "started_utc": self.started_utc, "alpha": self.alpha,
            "operator_notes": self.operator_notes, "conditions": self.conditions,
            "rig": self.rig,
            "events": [{"label": e.label, "t": e.t, "source": e.source} for e in self.events],
            "holds": [h.to_dict() for h in self.holds],
            "clocks": {k: v.to_dict() for k, v in self.clocks.items()},
            "tare": self.tare, "warnings": list(self.warnings), "rates_hz": self.rates_hz,
            "masked": self.masked,
        })


def _block_se(x: np.ndarray) -> float:
    """Standard error of the mean from block means (robust to correlated noise)."""
    x = x[np.isfinite(x)]
    if x.size < 2 * _N_BLOCKS:
        return float(np.std(x, ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")
    blocks = np.array_split(x, _N_BLOCKS)
    means = np.array([b.mean() for b in blocks])
    return float(np.std(means, ddof=1) / np.sqrt(_N_BLOCKS))


@dataclass(frozen=True, eq=False)
class Run:
    """One run: metadata and the time series on the acquisition clock.

    Attributes
    ----------
    meta : RunMeta
    data : pandas.DataFrame
        Columns in :data:`COLUMNS` (module docstring).
    """

    meta: RunMeta
    data: pd.DataFrame

    @property
    def kind(self) -> str:
        return self.meta.kind

    @property
    def run_id(self) -> str:
        return self.meta.run_id

    @property
    def duration(self) -> float:
        """Length of the (trimmed) run [s]."""
        t = self.data["t"].to_numpy()
        return float(t[-1] - t[0]) if t.size else 0.0

    def _between(self, t0: float | None, t1: float | None) -> pd.DataFrame:
        t = self.data["t"]
        m = np.ones(len(t), bool)
        if t0 is not None:
            m &= (t >= t0).to_numpy()
        if t1 is not None:
            m &= (t < t1).to_numpy()
        return self.data.loc[m].copy()

    def segment(self, name: str) -> pd.DataFrame:
        """A piece of the run.

        Parameters
        ----------
        name : str
            ``"free"`` (release to 20 ms before the stop, or to the end), ``"locked"``
            (before release), ``"after_stop"``, ``"pre_step"``, ``"post_step"``, or
            ``"hold<i>"`` / ``"hold:<i>"`` (analysis window of hold i).

        Raises
        ------
        KeyError
            Unknown name, or the event it needs is absent.
        """
        ev = self.meta.event
        if name == "free":
            tr = ev("release")
            if tr is None:
                raise KeyError(f"{self.run_id}: no release event: no free segment")
            ts = ev("stop")
            return self._between(tr, None if ts is None else ts - STOP_GUARD_S)
        if name in ("locked", "after_stop", "pre_step", "post_step"):
            lab = {"locked": "release", "after_stop": "stop", "pre_step": "step",
                   "post_step": "step"}[name]
            te = ev(lab)
            if te is None:
                raise KeyError(f"{self.run_id}: no {lab} event")
            return self._between(None, te) if name in ("locked", "pre_step") else \
                self._between(te, None)
        if name.startswith("hold"):
            i = int(name[4:].lstrip(":"))
            h = self.meta.holds[i]
            a, b = seg.hold_window(h.t_start, h.t_end)
            d = self.data
            return d.loc[((d["t"] >= a) & (d["t"] <= b)).to_numpy()].copy()
        raise KeyError(f"unknown segment {name!r}")

    def free_segment(self) -> pd.DataFrame:
        """Free motion: from release to just (20 ms) before the stop."""
        return self.segment("free")

    def hold_means(self) -> pd.DataFrame:
        """Per-hold means and standard errors over the middle of each hold.

        The window skips the first 20 % (settling) and the last 10 % of each hold
        (:func:`ftbsysid.ingest.segment.hold_window`). Standard errors come from the
        spread of 10 block means, which stays honest when the noise is correlated.

        Returns
        -------
        pandas.DataFrame
            One row per hold: ``hold, t_start, t_end, phi_set, gamma_set, cmu_right_set,
            cmu_left_set, n`` and, for ``M_phi, M_gamma, C_l, C_n, phi, gamma, cmu``,
            the mean ``<name>`` and its standard error ``<name>_se``.
        """
        rows = []
        for i, h in enumerate(self.meta.holds):
            w = self.segment(f"hold{i}")
            r: dict[str, Any] = dict(hold=i, t_start=h.t_start, t_end=h.t_end,
                                     phi_set=h.phi_set, gamma_set=h.gamma_set,
                                     cmu_right_set=h.cmu_right, cmu_left_set=h.cmu_left,
                                     n=len(w))
            for c in ("M_phi", "M_gamma", "C_l", "C_n", "phi", "gamma", "cmu"):
                x = w[c].to_numpy(float)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    r[c] = float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")
                r[f"{c}_se"] = _block_se(x)
            rows.append(r)
        cols = ["hold", "t_start", "t_end", "phi_set", "gamma_set", "cmu_right_set",
                "cmu_left_set", "n"] + [f"{c}{s}" for c in ("M_phi", "M_gamma", "C_l", "C_n",
                                                             "phi", "gamma", "cmu")
                                        for s in ("", "_se")]
        return pd.DataFrame(rows, columns=cols)


@dataclass(frozen=True, eq=False)
class Campaign:
    """All runs of a folder.

    Attributes
    ----------
    runs : tuple of Run
        Every run read, in file-name order.
    bad : tuple of (str, str)
        ``(path, reason)`` of every file refused.
    tare : Tare or None
        The wind_off tare (the one for the most common angle of attack if several).
    tares : dict
        Angle of attack [rad, rounded to 1e-6] -> Tare.
    """

    runs: tuple[Run, ...]
    bad: tuple[tuple[str, str], ...]
    tare: Tare | None
    tares: dict[float, Tare] = field(default_factory=dict)

    def of_kind(self, kind: str) -> list[Run]:
        return [r for r in self.runs if r.kind == kind]

    @property
    def static(self) -> list[Run]:
        return self.of_kind("static")

    @property
    def wind_off(self) -> list[Run]:
        return self.of_kind("wind_off")

    @property
    def step(self) -> list[Run]:
        return self.of_kind("step")

    @property
    def free(self) -> list[Run]:
        return self.of_kind("free")

    @property
    def closed_loop(self) -> list[Run]:
        return self.of_kind("closed_loop")


# --------------------------------------------------------------------------- building


@dataclass(frozen=True, eq=False)
class _Prepared:
    raw: RunHeader
    clocks: dict[str, ClockAlignment]
    cols: dict[str, np.ndarray]
    balance: np.ndarray  # (N, 6) zeroed loads at the balance centre, before tare
    holds: tuple[Hold, ...]
    events: tuple[Event, ...]
    rig: dict[str, Any]
    hold_loads: tuple[tuple[float, ...], ...]
    warnings: tuple[str, ...]
    masked: dict[str, dict[str, Any]]


def _si_rig(rig: dict[str, Any]) -> dict[str, Any]:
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


def _align(hdr: RunHeader) -> dict[str, ClockAlignment]:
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


def _prepare(path: "str | os.PathLike[str]", chunk: int = CHUNK) -> _Prepared:
    with open_run(path) as (h, raw, _c):
        warn = list(raw.warnings)
        clocks = _align(raw)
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
    rig = _si_rig(raw.rig)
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
    return _Prepared(raw, clocks, cols, balance, holds, events, rig, tuple(loads), tuple(warn),
                     masked)


def _finish(p: _Prepared, tare: Tare | None) -> Run:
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
    src = _tare6(tare, {k: v[:1] for k, v in cols.items()}, alpha, p.rig)[1]
    # slice by slice: the tare and the inertial correction need (n, 3) temporaries each
    for a in range(0, n, CHUNK):
        sl = {k: v[a:a + CHUNK] for k, v in cols.items()}
        part = aero_loads(sl, p.balance[a:a + CHUNK], _tare6(tare, sl, alpha, p.rig)[0], p.rig,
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


def _tare6(tare: Tare | None, cols: dict[str, np.ndarray], alpha: float,
           rig: dict[str, Any]) -> tuple[np.ndarray, str]:
    if tare is None:
        return rig_tare(cols["phi"], alpha, rig), "rig constants (model_mass_kg, cg_from_balance_m)"
    return tare(cols["phi"], cols["gamma"]), tare.describe()


def iter_chunks(path: "str | os.PathLike[str]", seconds: float = 60.0,
                tare: Tare | None = None) -> Iterator[pd.DataFrame]:
    """Read a run slice by slice, with memory for one slice whatever the run's length.

    Parameters
    ----------
    path : str or os.PathLike
        An ``ftb-daq`` v1 file.
    seconds : float
        Length of a slice [s] (of acquisition samples at the file's rate).
    tare : Tare, optional
        As :func:`load`; None uses the rig-constant tare.

    Yields
    ------
    pandas.DataFrame
        Consecutive pieces of :attr:`Run.data` (same columns and values as :func:`load`
        would give; ``hold`` from ``/setpoints``). Events and hold statistics need the
        whole run: use :func:`load` for them.

    Raises
    ------
    BadRunFile
        As :func:`load`; the file is validated before the first slice is yielded.
    """
    with open_run(path) as (h, raw, _c):
        warn = list(raw.warnings)
        clocks = _align(raw)
        p = plan(h, raw, clocks, warn)
        rig = _si_rig(raw.rig)
        alpha = math.radians(raw.alpha_deg)
        if tare is not None and abs(tare.alpha - alpha) > ALPHA_MATCH:
            tare = None
        holds = seg.make_holds(raw.setpoints, np.zeros(0), np.zeros(0), np.zeros(0))
        chunk = max(16, int(round(seconds / p.dt)))
        for a, b in p.slices(chunk):
            cols, L = convert_slice(h, raw, clocks, p, a, b)
            tare6, _ = _tare6(tare, cols, alpha, rig)
            loads = aero_loads(cols, L, tare6, rig, raw.conditions["q_Pa"])
            allc = {**cols, **loads, "hold": seg.hold_index(cols["t"], holds)}
            yield pd.DataFrame({k: allc[k] for k in COLUMNS}, copy=False)


def _tare_from_prepared(preps: Iterable[_Prepared]) -> Tare:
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


def load(path: "str | os.PathLike[str]", tare: Tare | None = None) -> Run:
    """Read one run file.

    Parameters
    ----------
    path : str or os.PathLike
        An ``ftb-daq`` v1 file.
    tare : Tare, optional
        Weight tare from wind_off runs at the same angle of attack; when None (or for
        another alpha) the tare comes from the rig constants.

    Returns
    -------
    Run

    Raises
    ------
    BadRunFile
        The file does not follow the contract (``ClockSyncError`` for the sync lines).
    """
    return _finish(_prepare(path), tare)


def load_campaign(folder: "str | os.PathLike[str]") -> Campaign:
    """Read every ``*.h5`` / ``*.hdf5`` of a folder.

    The kind of each run comes from its ``kind`` attribute, never from the file name.
    The wind_off runs of each angle of attack give a :class:`Tare` that is applied to
    every run at that angle (wind_off runs included); runs at an angle without wind_off
    data use the rig-constant tare. A refused file goes to ``bad`` with its reason and
    the rest is processed.
    """
    folder = os.fspath(folder)
    files = sorted(set(glob.glob(os.path.join(folder, "*.h5")) +
                       glob.glob(os.path.join(folder, "*.hdf5"))))
    preps: list[_Prepared] = []
    bad: list[tuple[str, str]] = []
    for f in files:
        try:
            preps.append(_prepare(f))
        except BadRunFile as exc:
            bad.append((f, str(exc)))
    tares: dict[float, Tare] = {}
    by_alpha: dict[float, list[_Prepared]] = {}
    for p in preps:
        if p.raw.kind == "wind_off":
            by_alpha.setdefault(round(math.radians(p.raw.alpha_deg), 6), []).append(p)
    for a, ps in by_alpha.items():
        try:
            tares[a] = _tare_from_prepared(ps)
        except ValueError as exc:
            for p in ps:
                bad.append((p.raw.path, f"{p.raw.path}: /setpoints: {exc}"))
    runs = []
    for p in preps:
        a = math.radians(p.raw.alpha_deg)
        tare = next((t for k, t in tares.items() if abs(k - a) <= ALPHA_MATCH), None)
        runs.append(_finish(p, tare))
    main = None
    if tares:
        counts = {k: sum(abs(k - r.meta.alpha) <= ALPHA_MATCH for r in runs) for k in tares}
        main = tares[max(counts, key=counts.get)]
    return Campaign(tuple(runs), tuple(bad), main, tares)


# --------------------------------------------------------------------------- inspect


def inspect_run(run: Run) -> dict[str, Any]:
    """Summary of a run for ``ftbsysid inspect`` (JSON-safe)."""
    m = run.meta
    t = run.data["t"].to_numpy()
    d: dict[str, Any] = {
        "run_id": m.run_id, "path": m.path, "kind": m.kind, "started_utc": m.started_utc,
        "alpha_deg": math.degrees(m.alpha), "q_Pa": m.conditions.get("q_Pa"),
        "U_mps": m.conditions.get("U_mps"), "operator_notes": m.operator_notes,
        "t_start_s": float(t[0]) if t.size else None,
        "t_end_s": float(t[-1]) if t.size else None,
        "duration_s": run.duration, "n_samples": int(t.size),
        "rates_hz": dict(m.rates_hz),
        "clocks": {k: {"offset_s": c.offset_s, "drift_ppm": c.drift_ppm,
                       "residual_rms_ms": c.residual_rms_s * 1e3,
                       "residual_max_ms": c.residual_max_s * 1e3, "n_matched": c.n_matched}
                   for k, c in m.clocks.items()},
        "events": [{"label": e.label, "t_s": e.t, "source": e.source} for e in m.events],
        "holds": [{"t_start_s": h.t_start, "t_end_s": h.t_end,
                   "phi_set_deg": math.degrees(h.phi_set),
                   "gamma_set_deg": math.degrees(h.gamma_set),
                   "phi_mean_deg": math.degrees(h.phi_mean),
                   "gamma_mean_deg": math.degrees(h.gamma_mean),
                   "cmu_right": h.cmu_right, "cmu_left": h.cmu_left} for h in m.holds],
        "tare": m.tare, "masked": m.masked, "warnings": list(m.warnings),
    }
    return jsonable(d)


def format_inspect(d: dict[str, Any]) -> str:
    """Plain-text rendering of :func:`inspect_run`'s dict."""
    f = lambda x, p=4: "n/a" if x is None else f"{x:.{p}f}"  # noqa: E731
    lines = [
        f"run {d['run_id']} ({d['kind']})  {d['path']}",
        f"  started {d['started_utc']}  alpha {f(d['alpha_deg'], 2)} deg  "
        f"q {f(d['q_Pa'], 1)} Pa  U {f(d['U_mps'], 2)} m/s",
        f"  t {f(d['t_start_s'])} .. {f(d['t_end_s'])} s  ({f(d['duration_s'], 3)} s, "
        f"{d['n_samples']} samples)",
        "  rates " + ", ".join(f"{k} {v:g} Hz" for k, v in d["rates_hz"].items()),
    ]
    if d.get("operator_notes"):
        lines.append(f"  notes: {d['operator_notes']}")
    lines.append("  clocks (t_acq = offset + (1 + drift) t):")
    for k, c in d["clocks"].items():
        lines.append(f"    {k:<11} offset {c['offset_s']:+.6f} s  drift {c['drift_ppm']:+7.1f} ppm"
                     f"  residual rms {c['residual_rms_ms']:.3f} ms max "
                     f"{c['residual_max_ms']:.3f} ms  ({c['n_matched']} transitions)")
    if d["events"]:
        lines.append("  events:")
        lines += [f"    {e['label']:<8} {e['t_s']:.4f} s  ({e['source']})" for e in d["events"]]
    if d["holds"]:
        lines.append(f"  holds ({len(d['holds'])}):")
        for i, h in enumerate(d["holds"]):
            lines.append(f"    {i:3d}  {h['t_start_s']:9.3f}..{h['t_end_s']:9.3f} s  "
                         f"phi {h['phi_set_deg']:+7.2f} (meas {f(h['phi_mean_deg'], 2)}) deg  "
                         f"gamma {h['gamma_set_deg']:+7.2f} (meas {f(h['gamma_mean_deg'], 2)}) "
                         f"deg  cmu R {h['cmu_right']:.4f} L {h['cmu_left']:.4f}")
    lines.append(f"  tare: {d['tare']}")
    if d["warnings"]:
        lines.append("  warnings:")
        lines += [f"    {w}" for w in d["warnings"]]
    return "\n".join(lines)


def inspect_path(path: "str | os.PathLike[str]") -> dict[str, Any]:
    """Inspect a run file or a campaign folder: ``{"runs": [...], "bad": [...]}``.

    A folder is read with :func:`load_campaign` (so each run gets the campaign's tare);
    its refused files are listed under ``bad`` with their reasons. A single file that
    cannot be read raises :class:`BadRunFile`.
    """
    p = os.fspath(path)
    if os.path.isdir(p):
        camp = load_campaign(p)
        runs = [inspect_run(r) for r in camp.runs]
        bad = [{"path": f, "reason": why} for f, why in camp.bad]
        if not runs and not bad:
            raise BadRunFile(p, "(folder)", "holds no *.h5 or *.hdf5 run file")
    elif os.path.exists(p):
        runs, bad = [inspect_run(load(p))], []
    else:
        raise BadRunFile(p, "(path)", "no such file or folder")
    return {"path": p, "runs": runs, "bad": bad}


def format_inspect_doc(doc: dict[str, Any]) -> str:
    """Text of :func:`inspect_path`'s document; file text is made terminal-safe."""
    from ftbsysid._util import safe_text

    parts = [format_inspect(r) for r in doc["runs"]]
    if doc["bad"]:
        parts.append("refused files:\n" + "\n".join(f"  {b['reason']}" for b in doc["bad"]))
    kinds: dict[str, int] = {}
    for r in doc["runs"]:
        kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
    summary = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items()))
    parts.append(f"{len(doc['runs'])} run(s) read ({summary or 'none'}), {len(doc['bad'])} refused")
    return safe_text("\n\n".join(parts))
