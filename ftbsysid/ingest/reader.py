"""Open an ``ftb-daq`` v1 file and validate it against the contract (daq-format.md).

:func:`open_run` validates a file and gives its :class:`RunHeader` (everything but the
time series); :func:`read_raw` returns a :class:`RawRun`: every field of the file that the toolkit
uses, checked, in *file* units (volts, degrees, each computer's own clock). Conversion to
engineering units and to one time base is done by :mod:`ftbsysid.ingest.units` and
:mod:`ftbsysid.ingest.clocks`.

What is checked (anything else in the file is ignored):

* root attributes ``format == "ftb-daq"``, ``format_version == 1`` (any int-like number),
  ``run_id``, ``kind`` (one of :data:`KINDS`), ``started_utc``, ``alpha_deg``;
  ``operator_notes`` optional. String attributes may be ``str``, ``bytes`` or numpy
  arrays of either; bytes are decoded as UTF-8.
* ``/conditions``: ``U_mps``, ``rho_kgm3``, ``q_Pa``, ``T_K``, ``p_Pa`` (all five are
  required: the contract lists them and every sample has them), finite, physically
  possible.
* ``/rig``: every constant of the table, finite, scalars or (3,) vectors; inertias,
  masses, lengths and stop limits must be positive, and no constant beyond a generous
  bound for its unit (:data:`RIG_MAGNITUDE`: a unit or typing error).
* ``/daq``, ``/suspension``, ``/blowing``: ``rate_hz > 0``, datasets present with the
  right shapes, real numeric dtypes, equal lengths within a group, ``t`` finite and
  strictly increasing, channels finite, ``sync`` integer or bool with values in {0, 1},
  and the calibration attributes (finite, and bounded likewise).

The time series are validated in one pass of slices of :data:`SCAN_CHUNK` samples
(:func:`scan_stream`), which keeps only what is small whatever the run's length: the sync
transitions, the median interval, the gaps, the extremes of the ADC channels.

Gaps
    An interval longer than ``GAP_FACTOR`` (1.5) median intervals is a gap (dropped
    samples); it is reported and what depends on the missing samples is masked.
Clipping
    An ADC channel (the balance bridges, the potentiometers, the accelerometers) is
    clipped at its maximum (minimum) when at least ``CLIP_MIN_SAMPLES`` (5) samples sit
    exactly at it and at least ``CLIP_PILEUP`` (3) times as many as at the next lower
    (higher) value: an unclipped noisy signal thins out towards its extremes, a
    saturated one piles up at the limit code. Not applied to a channel that stays on
    one value for more than half of its samples away from the extremes (noise below one
    code: the pile-up says nothing there), and a constant channel is never clipped.
* ``/setpoints``: required for ``static``, ``step`` and ``wind_off``; six 1-D datasets
  of equal length, finite, ``t_end > t_start``.
* ``/events``: ``t`` and ``label`` of equal length; labels ``str`` or ``bytes``;
  unknown labels are dropped with an :class:`IngestWarning`. The contract makes
  ``/events`` optional only for ``static`` and ``wind_off``; we nevertheless accept its
  absence for the other kinds (with a warning) because events can be detected from the
  data (:mod:`ftbsysid.ingest.segment`).
"""

from __future__ import annotations

import math
import os
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

from .errors import BadRunFile, IngestWarning

FORMAT = "ftb-daq"
FORMAT_VERSION = 1
KINDS: tuple[str, ...] = ("static", "step", "free", "closed_loop", "wind_off")
EVENT_LABELS: tuple[str, ...] = ("release", "step", "stop")
BALANCE_CHANNELS: tuple[str, ...] = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
CONDITIONS: tuple[str, ...] = ("U_mps", "rho_kgm3", "q_Pa", "T_K", "p_Pa")

#: Rig constants and what they must satisfy: "pos" > 0, "nonneg" >= 0, "any" finite,
#: "vec3" finite (3,) vector.
RIG_CONSTANTS: dict[str, str] = {
    "S_ref_m2": "pos",
    "b_m": "pos",
    "d_m": "pos",
    "I_Mx_kgm2": "pos",
    "I_My_kgm2": "pos",
    "I_Mz_kgm2": "pos",
    "I_Mxz_kgm2": "any",
    "I_A_kgm2": "pos",
    "k_G_Nm": "any",
    "k_T_Nm": "any",
    "C_F_Nms": "nonneg",
    "D_F_Nms": "nonneg",
    "model_mass_kg": "pos",
    "cg_from_balance_m": "vec3",
    "balance_from_pivot_m": "vec3",
    "phi_limit_deg": "limit",
    "gamma_limit_deg": "limit",
}

#: Generous upper bounds on |rig constant| by unit (any wind-tunnel model is far inside
#: them); beyond them a value is a typing or unit error and the loads would be nonsense.
RIG_MAGNITUDE: dict[str, float] = {
    "m2": 1e3, "m": 1e2, "kgm2": 1e4, "kg": 1e5, "Nm": 1e6, "Nms": 1e6,
}

#: Bounds on the test conditions (SI): nothing on Earth's tunnels comes near them.
CONDITION_MAGNITUDE: dict[str, float] = {"U_mps": 1e4, "rho_kgm3": 1e3, "q_Pa": 1e9,
                                         "T_K": 1e4, "p_Pa": 1e9}
#: Bound on a zero offset [V]: far beyond any ADC's range.
VOLTS_MAGNITUDE = 1e3

SETPOINT_FIELDS: tuple[str, ...] = (
    "t_start", "t_end", "phi_deg", "gamma_deg", "cmu_right", "cmu_left",
)
SETPOINTS_REQUIRED_FOR = ("static", "step", "wind_off")
EVENTS_OPTIONAL_FOR = ("static", "wind_off")


@dataclass(frozen=True)
class RawStream:
    """One computer's group, in file units on its own clock.

    Attributes
    ----------
    name : str
        ``"daq"``, ``"suspension"`` or ``"blowing"``.
    rate_hz : float
        Nominal sample rate from the file [Hz].
    t : numpy.ndarray
        (n,) sample times on this computer's clock [s], float64.
    sync : numpy.ndarray
        (n,) sync line, uint8 in {0, 1}.
    channels : dict
        Name to float64 array (volts, or the unit in the dataset name).
    attrs : dict
        Channel name to its calibration attributes (numbers / float arrays).
    """

    name: str
    rate_hz: float
    t: np.ndarray
    sync: np.ndarray
    channels: dict[str, np.ndarray]
    attrs: dict[str, dict[str, Any]]


@dataclass(frozen=True)
class RawRun:
    """A validated file, in file units (see the module docstring)."""

    path: str
    run_id: str
    kind: str
    started_utc: str
    alpha_deg: float
    operator_notes: str
    conditions: dict[str, float]
    rig: dict[str, Any]
    daq: RawStream
    suspension: RawStream
    blowing: RawStream
    setpoints: dict[str, np.ndarray] | None
    events: tuple[tuple[str, float], ...] | None
    warnings: tuple[str, ...] = field(default=())


# --------------------------------------------------------------------------- helpers


def decode_str(value: Any) -> str | None:
    """Decode a string attribute stored as str, bytes or a (size-1) numpy array of them.

    Returns None when the value is not string-like.
    """
    if isinstance(value, np.ndarray):
        if value.size != 1:
            return None
        value = value.reshape(-1)[0]
    if isinstance(value, (bytes, np.bytes_)):
        try:
            return bytes(value).decode("utf-8")
        except UnicodeDecodeError:
            return None
    if isinstance(value, (str, np.str_)):
        return str(value)
    return None


def decode_str_list(value: Any) -> list[str] | None:
    """Decode a list of strings (array of str/bytes objects, fixed-length S/U arrays)."""
    arr = np.asarray(value)
    if arr.ndim == 0:
        s = decode_str(arr.item())
        return None if s is None else [s]
    out = []
    for v in arr.reshape(-1):
        s = decode_str(v)
        if s is None:
            return None
        out.append(s)
    return out


class _Checker:
    """Raise :class:`BadRunFile` for one file; collect warnings."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.warnings: list[str] = []

    def fail(self, fld: str, reason: str) -> "BadRunFile":
        return BadRunFile(self.path, fld, reason)

    def warn(self, fld: str, reason: str) -> None:
        msg = f"{os.path.basename(self.path)}: {fld}: {reason}"
        self.warnings.append(msg)
        warnings.warn(msg, IngestWarning, stacklevel=3)

    # --- attributes
    def attr(self, obj: h5py.HLObject, name: str, where: str, optional: bool = False) -> Any:
        if name not in obj.attrs:
            if optional:
                return None
            raise self.fail(f"{where}@{name}", "missing attribute")
        try:
            return obj.attrs[name]
        except Exception as exc:  # unreadable attribute types (e.g. odd HDF5 types)
            raise self.fail(f"{where}@{name}", f"cannot read attribute ({exc})") from exc

    def str_attr(self, obj, name: str, where: str, optional: bool = False) -> str | None:
        v = self.attr(obj, name, where, optional)
        if v is None:
            return None
        s = decode_str(v)
        if s is None:
            raise self.fail(f"{where}@{name}", f"expected a UTF-8 string, got {type(v).__name__}")
        return s

    def num_attr(self, obj, name: str, where: str, shape: tuple[int, ...] = (),
                 big: float | None = None) -> Any:
        """A finite real number (or array of ``shape``); with ``big``, |value| <= big
        (calibrations beyond any instrument's are unit or typing errors, and would
        overflow the conversion)."""
        v = self._num_attr(obj, name, where, shape)
        if big is not None and np.max(np.abs(v)) > big:
            raise self.fail(f"{where}@{name}", f"physically absurd value "
                            f"{v if np.ndim(v) == 0 else np.asarray(v).tolist()!r} "
                            f"(|value| must be <= {big:g})")
        return v

    def _num_attr(self, obj, name: str, where: str, shape: tuple[int, ...] = ()) -> Any:
        v = self.attr(obj, name, where)
        fld = f"{where}@{name}"
        arr = np.asarray(v)
        if arr.dtype.kind not in "iufb":
            raise self.fail(fld, f"expected a real number, got dtype {arr.dtype}")
        if shape == ():
            if arr.size != 1:
                raise self.fail(fld, f"expected a scalar, got shape {arr.shape}")
            x = float(arr.reshape(-1)[0])
            if not math.isfinite(x):
                raise self.fail(fld, f"not finite ({x})")
            return x
        if arr.shape != shape:
            raise self.fail(fld, f"expected shape {shape}, got {arr.shape}")
        arr = arr.astype(np.float64)
        if not np.all(np.isfinite(arr)):
            raise self.fail(fld, "contains NaN or Inf")
        return arr

    # --- groups and datasets
    def group(self, h: h5py.File, name: str) -> h5py.Group:
        if name not in h:
            raise self.fail(f"/{name}", "missing group")
        obj = h[name]
        if not isinstance(obj, h5py.Group):
            raise self.fail(f"/{name}", "expected a group")
        return obj

    def dataset(self, g: h5py.Group, name: str, where: str) -> h5py.Dataset:
        fld = f"{where}/{name}"
        if name not in g:
            raise self.fail(fld, "missing dataset")
        d = g[name]
        if not isinstance(d, h5py.Dataset):
            raise self.fail(fld, "expected a dataset")
        return d

    def numeric_ds(self, g, name: str, where: str, ncols: int | None = None) -> h5py.Dataset:
        """A real numeric dataset of shape (n,) or (n, ncols); no data read."""
        d = self.dataset(g, name, where)
        fld = f"{where}/{name}"
        if d.dtype.kind not in "iuf":
            raise self.fail(fld, f"expected real numbers, got dtype {d.dtype}")
        want_ndim = 1 if ncols is None else 2
        if d.ndim != want_ndim or (ncols is not None and d.shape[1] != ncols):
            exp = "(n,)" if ncols is None else f"(n, {ncols})"
            raise self.fail(fld, f"expected shape {exp}, got {d.shape}")
        return d

    def numeric(self, g, name: str, where: str, ncols: int | None = None,
                finite: bool = True) -> np.ndarray:
        d = self.numeric_ds(g, name, where, ncols)
        fld = f"{where}/{name}"
        try:
            arr = np.asarray(d[()], dtype=np.float64)
        except Exception as exc:  # truncated file: the header is there, the data not
            raise self.fail(fld, f"cannot read data ({exc})") from exc
        if finite and not np.all(np.isfinite(arr)):
            bad = ~np.isfinite(arr)
            i = int(np.flatnonzero(bad.reshape(len(arr), -1).any(axis=1))[0])
            kind = "NaN" if np.isnan(arr).any() else "Inf"
            raise self.fail(fld, f"contains {kind} (first at sample {i})")
        return arr


# --------------------------------------------------------------------------- parts


def _read_root(c: _Checker, h: h5py.File) -> dict[str, Any]:
    fmt = c.str_attr(h, "format", "")
    if fmt != FORMAT:
        raise c.fail("@format", f"expected {FORMAT!r}, got {fmt!r}: not an ftb-daq run log")
    v = np.asarray(c.attr(h, "format_version", ""))
    if v.size != 1 or v.dtype.kind not in "iuf":
        raise c.fail("@format_version", f"expected an integer, got {v!r}")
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


def _read_conditions(c: _Checker, h: h5py.File, kind: str) -> dict[str, float]:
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


def _read_rig(c: _Checker, h: h5py.File) -> dict[str, Any]:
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


def _read_sync(c: _Checker, g: h5py.Group, where: str) -> np.ndarray:
    d = c.dataset(g, "sync", where)
    fld = f"{where}/sync"
    if d.dtype.kind not in "iub":
        raise c.fail(fld, f"expected an integer or bool line, got dtype {d.dtype}")
    if d.ndim != 1:
        raise c.fail(fld, f"expected shape (n,), got {d.shape}")
    try:
        s = np.asarray(d[()])
    except Exception as exc:
        raise c.fail(fld, f"cannot read data ({exc})") from exc
    if s.size and not np.all((s == 0) | (s == 1)):
        bad = s[(s != 0) & (s != 1)][0]
        raise c.fail(fld, f"values must be 0 or 1, found {bad!r}")
    return s.astype(np.uint8)


#: Samples read at a time by the validation pass (bounded memory on long runs).
SCAN_CHUNK = 1 << 18
#: A sample interval longer than this many median intervals is a gap (dropped samples).
GAP_FACTOR = 1.5
#: Clipping: at least this many samples exactly at a channel's extreme ...
CLIP_MIN_SAMPLES = 5
#: ... and this many times more than at the next value inside the range.
CLIP_PILEUP = 3.0

#: ADC channels checked for clipping: stream -> (dataset, column or None, label).
ADC_CHANNELS: dict[str, tuple[tuple[str, int | None, str], ...]] = {
    "daq": tuple(("balance", j, f"/daq/balance[{n}]") for j, n in enumerate(BALANCE_CHANNELS))
    + (("pot_phi", None, "/daq/pot_phi"),),
    "suspension": (("pot_gamma", None, "/suspension/pot_gamma"),
                   ("accel", 0, "/suspension/accel[0]"), ("accel", 1, "/suspension/accel[1]")),
    "blowing": (),
}


class _Extremes:
    """Top two and bottom two distinct values of a channel with their counts, mergeable
    over chunks (exact: a global top-two value is a top-two value of every chunk that
    holds it), plus how many first differences are zero away from the extremes."""

    def __init__(self) -> None:
        self.top: dict[float, list[int]] = {}   # value -> [count, zero diffs at it]
        self.bot: dict[float, list[int]] = {}
        self.n_diff = 0
        self.n_zero = 0

    def add(self, x: np.ndarray) -> None:
        if x.size == 0:
            return
        d0 = np.diff(x) == 0
        self.n_diff += d0.size
        self.n_zero += int(d0.sum())
        for store, sign in ((self.top, 1.0), (self.bot, -1.0)):
            y = sign * x
            v1 = float(y.max())
            at1 = y == v1
            vals = [(v1, at1)]
            rest = y[~at1]
            if rest.size:
                v2 = float(rest.max())
                vals.append((v2, y == v2))
            for v, at in vals:
                e = store.setdefault(sign * v, [0, 0])
                e[0] += int(at.sum())
                e[1] += int((d0 & at[1:]).sum())
            keep = sorted(store, key=lambda k: -sign * k)[:2]
            for k in list(store):
                if k not in keep:
                    del store[k]

    def limit(self, which: str) -> tuple[float, int] | None:
        """(value, count) when the channel piles up at its max ("hi") or min ("lo")."""
        store, sign = (self.top, 1.0) if which == "hi" else (self.bot, -1.0)
        if len(store) < 2:  # a constant channel is stuck, not clipped
            return None
        (v1, (n1, z1)), (v2, (n2, z2)) = sorted(store.items(), key=lambda kv: -sign * kv[0])
        other = self.top if which == "lo" else self.bot
        z_other = max(other.values(), key=lambda e: e[0])[1] if other else 0
        flat_elsewhere = self.n_zero - z1 - z_other
        moving = self.n_diff - z1 - z_other
        # A noise-free (quantised, slowly varying) channel stays on one code for long
        # stretches anyway: the pile-up says nothing there.
        if moving <= 0 or flat_elsewhere > 0.5 * moving:
            return None
        if n1 >= CLIP_MIN_SAMPLES and n1 >= CLIP_PILEUP * n2:
            return v1, n1
        return None


@dataclass(frozen=True)
class StreamInfo:
    """What the validation pass learnt about one computer's group (small, any run length).

    Attributes
    ----------
    name : str
    rate_hz : float
        Nominal rate from the file [Hz].
    n : int
        Number of samples.
    t_first, t_last : float
        First and last sample time, own clock [s].
    dt : float
        Median sample interval [s] (median of the per-chunk medians).
    trans_t, trans_rising : numpy.ndarray
        Sync transitions (midpoints, own clock [s]) and their polarity.
    gaps : numpy.ndarray
        Indices i with ``t[i+1] - t[i] > GAP_FACTOR * dt``.
    gap_dt : numpy.ndarray
        Their lengths [s].
    clip : dict
        ADC channel label -> ``{"hi": value or None, "lo": value or None, "n": count}``
        for channels that pile up at an extreme (clipped at the ADC limit).
    """

    name: str
    rate_hz: float
    n: int
    t_first: float
    t_last: float
    dt: float
    trans_t: np.ndarray
    trans_rising: np.ndarray
    gaps: np.ndarray
    gap_dt: np.ndarray
    clip: dict[str, dict[str, Any]]
    minima: dict[str, float] = field(default_factory=dict)


def _stream_header(c: _Checker, h: h5py.File, name: str,
                   spec: Mapping[str, int | None]) -> tuple[h5py.Group, float, int]:
    """Group, rate and length of a stream; dtypes, shapes and lengths checked, no data read."""
    where = f"/{name}"
    g = c.group(h, name)
    rate = c.num_attr(g, "rate_hz", where, big=1e7)
    if not rate > 0:
        raise c.fail(f"{where}@rate_hz", f"must be > 0, got {rate!r}")
    t = c.numeric_ds(g, "t", where)
    n = t.shape[0]
    if n < 2:
        raise c.fail(f"{where}/t", f"too short ({n} samples)")
    for k, nc in spec.items():
        d = c.numeric_ds(g, k, where, ncols=nc)
        if d.shape[0] != n:
            raise c.fail(f"{where}/{k}", f"length {d.shape[0]} differs from {where}/t length {n}")
    d = c.dataset(g, "sync", where)
    if d.dtype.kind not in "iub":
        raise c.fail(f"{where}/sync", f"expected an integer or bool line, got dtype {d.dtype}")
    if d.ndim != 1:
        raise c.fail(f"{where}/sync", f"expected shape (n,), got {d.shape}")
    if d.shape[0] != n:
        raise c.fail(f"{where}/sync", f"length {d.shape[0]} differs from {where}/t length {n}")
    return g, rate, n


def read_slice(c: _Checker, d: h5py.Dataset, fld: str, a: int, b: int) -> np.ndarray:
    """Samples a..b of a dataset as float64 (BadRunFile when the data cannot be read)."""
    try:
        return np.asarray(d[a:b], dtype=np.float64)
    except Exception as exc:  # truncated file: the header is there, the data not
        raise c.fail(fld, f"cannot read data ({exc})") from exc


def scan_stream(c: _Checker, g: h5py.Group, name: str, rate: float, n: int,
                spec: Mapping[str, int | None], chunk: int = SCAN_CHUNK) -> StreamInfo:
    """One pass over a stream in chunks: validate the data, keep what is small.

    Checks ``t`` finite and strictly increasing, every channel finite, ``sync`` in {0, 1};
    collects the sync transitions, the gaps, the median interval and the extremes of the
    ADC channels (clipping).
    """
    where = f"/{name}"
    dt_med, tr_t, tr_r, gaps = [], [], [], []
    ext = {lab: _Extremes() for _, _, lab in ADC_CHANNELS[name]}
    mins = {k: float("inf") for k in spec}
    prev_t: float | None = None
    prev_s: int | None = None
    t_first = t_last = float("nan")
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        t = read_slice(c, g["t"], f"{where}/t", a, b)
        if not np.all(np.isfinite(t)):
            i = a + int(np.flatnonzero(~np.isfinite(t))[0])
            raise c.fail(f"{where}/t", f"contains {'NaN' if np.isnan(t).any() else 'Inf'} "
                         f"(first at sample {i})")
        tt = t if prev_t is None else np.concatenate([[prev_t], t])
        dt = np.diff(tt)
        if not np.all(dt > 0):
            i = int(np.flatnonzero(dt <= 0)[0])
            i0 = a + i - (0 if prev_t is None else 1)
            raise c.fail(f"{where}/t", f"time not strictly increasing at sample {i0 + 1} "
                         f"({tt[i]!r} then {tt[i + 1]!r})")
        if a == 0:
            t_first = float(t[0])
        t_last = float(t[-1])
        if dt.size:
            dt_med.append((float(np.median(dt)), dt.size))
        for k in spec:
            x = read_slice(c, g[k], f"{where}/{k}", a, b)
            if not np.all(np.isfinite(x)):
                bad = ~np.isfinite(x)
                i = a + int(np.flatnonzero(bad.reshape(len(x), -1).any(axis=1))[0])
                kind = "NaN" if np.isnan(x).any() else "Inf"
                raise c.fail(f"{where}/{k}", f"contains {kind} (first at sample {i})")
            if x.size:
                mins[k] = min(mins[k], float(x.min()))
            for ds, col, lab in ADC_CHANNELS[name]:
                if ds == k:
                    ext[lab].add(x if col is None else x[:, col])
        try:
            s = np.asarray(g["sync"][a:b])
        except Exception as exc:
            raise c.fail(f"{where}/sync", f"cannot read data ({exc})") from exc
        if s.size and not np.all((s == 0) | (s == 1)):
            bad = s[(s != 0) & (s != 1)][0]
            raise c.fail(f"{where}/sync", f"values must be 0 or 1, found {bad!r}")
        s = s.astype(np.int8)
        ss = s if prev_s is None else np.concatenate([[prev_s], s]).astype(np.int8)
        i = np.flatnonzero(np.diff(ss) != 0)
        tr_t.append(0.5 * (tt[i] + tt[i + 1]))
        tr_r.append(ss[i + 1] == 1)
        if dt.size:
            # Candidates only (the global median is known at the end); a chunk whose
            # median is 10 % off the run's would mean a changing rate anyway.
            k = np.flatnonzero(dt > 0.9 * GAP_FACTOR * dt_med[-1][0])
            gaps.append((k + a - (0 if prev_t is None else 1), dt[k]))
        prev_t, prev_s = float(t[-1]), int(s[-1])
    # The median of the per-chunk medians: one value however the run is read later.
    vals = np.array([m for m, _ in dt_med])
    med = float(np.median(vals)) if vals.size else float("nan")
    gi, gd = [], []
    for idx, dts in gaps:
        k = dts > GAP_FACTOR * med
        gi.append(idx[k])
        gd.append(dts[k])
    gi_a = np.concatenate(gi).astype(np.int64) if gi else np.zeros(0, np.int64)
    gd_a = np.concatenate(gd) if gd else np.zeros(0)
    if abs(med * rate - 1.0) > 0.01:
        c.warn(f"{where}@rate_hz", f"rate_hz={rate:g} but the median sample interval "
               f"is {med * 1e3:.4g} ms; using the time stamps")
    if gi_a.size:
        j = int(np.argmax(gd_a))
        c.warn(f"{where}/t", f"{gi_a.size} gap(s) in time (dropped samples; largest "
               f"{gd_a[j] * 1e3:.4g} ms after t={float(g['t'][int(gi_a[j])]):.4f} s): "
               "samples that depend on them are masked (NaN)")
    clip: dict[str, dict[str, Any]] = {}
    for lab, e in ext.items():
        hi, lo = e.limit("hi"), e.limit("lo")
        if hi or lo:
            clip[lab] = {"hi": hi[0] if hi else None, "lo": lo[0] if lo else None,
                         "n": (hi[1] if hi else 0) + (lo[1] if lo else 0)}
    return StreamInfo(name, rate, n, t_first, t_last, med,
                      np.concatenate(tr_t) if tr_t else np.zeros(0),
                      np.concatenate(tr_r) if tr_r else np.zeros(0, bool), gi_a, gd_a, clip,
                      mins)


def _read_stream(c: _Checker, h: h5py.File, name: str,
                 spec: Mapping[str, int | None]) -> tuple[StreamInfo, h5py.Group]:
    g, rate, n = _stream_header(c, h, name, spec)
    return scan_stream(c, g, name, rate, n, spec), g


def _daq_attrs(c: _Checker, g: h5py.Group) -> dict[str, dict[str, Any]]:
    b = g["balance"]
    w = "/daq/balance"
    chans = c.attr(b, "channels", w)
    names = decode_str_list(chans)
    if names is None or tuple(n.strip() for n in names) != BALANCE_CHANNELS:
        raise c.fail(f"{w}@channels", f"expected {list(BALANCE_CHANNELS)}, got {names!r}")
    cal = c.num_attr(b, "calibration", w, shape=(6, 6), big=1e9)
    if np.linalg.matrix_rank(cal) < 6:
        c.warn(f"{w}@calibration", "calibration matrix is singular")
    z = c.num_attr(b, "zero_volts", w, shape=(6,), big=VOLTS_MAGNITUDE)
    p = g["pot_phi"]
    dpv = c.num_attr(p, "deg_per_volt", "/daq/pot_phi", big=1e4)
    if dpv == 0:
        raise c.fail("/daq/pot_phi@deg_per_volt", "must not be 0")
    zp = c.num_attr(p, "zero_volts", "/daq/pot_phi", big=VOLTS_MAGNITUDE)
    return dict(balance=dict(calibration=cal, zero_volts=z),
                pot_phi=dict(deg_per_volt=dpv, zero_volts=zp))


def _suspension_attrs(c: _Checker, g: h5py.Group) -> dict[str, dict[str, Any]]:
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


STREAM_SPECS: dict[str, dict[str, int | None]] = {
    "daq": {"balance": 6, "pot_phi": None},
    "suspension": {"pot_gamma": None, "accel": 2, "motor_torque_Nm": None},
    "blowing": {"cmu_right": None, "cmu_left": None, "command": None},
}


def _read_setpoints(c: _Checker, h: h5py.File, kind: str) -> dict[str, np.ndarray] | None:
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


def _read_events(c: _Checker, h: h5py.File, kind: str) -> tuple[tuple[str, float], ...] | None:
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


# --------------------------------------------------------------------------- entry


@dataclass(frozen=True)
class RunHeader:
    """A validated file without its time series (any run length; see :func:`open_run`).

    Attributes as :class:`RawRun`, plus ``streams`` (name -> :class:`StreamInfo`) and
    ``cal`` (name -> calibration attributes of the stream's channels).
    """

    path: str
    run_id: str
    kind: str
    started_utc: str
    alpha_deg: float
    operator_notes: str
    conditions: dict[str, float]
    rig: dict[str, Any]
    streams: dict[str, StreamInfo]
    cal: dict[str, dict[str, Any]]
    setpoints: dict[str, np.ndarray] | None
    events: tuple[tuple[str, float], ...] | None
    warnings: tuple[str, ...] = field(default=())


def _open(path: str) -> h5py.File:
    if not os.path.exists(path):
        raise BadRunFile(path, "file", "no such file")
    if os.path.isdir(path):
        raise BadRunFile(path, "file", "is a directory")
    size = os.path.getsize(path)
    if size == 0:
        raise BadRunFile(path, "file", "empty file (0 bytes)")
    try:
        if not h5py.is_hdf5(path):
            raise BadRunFile(path, "file", f"not an HDF5 file ({size} bytes)")
        return h5py.File(path, "r")
    except BadRunFile:
        raise
    except Exception as exc:
        raise BadRunFile(path, "file", f"cannot open as HDF5 (truncated or corrupt?): "
                         f"{exc}") from exc


def _header(c: _Checker, h: h5py.File, path: str) -> RunHeader:
    root = _read_root(c, h)
    cond = _read_conditions(c, h, root["kind"])
    rig = _read_rig(c, h)
    streams: dict[str, StreamInfo] = {}
    cal: dict[str, dict[str, Any]] = {}
    for name, spec in STREAM_SPECS.items():
        g, rate, n = _stream_header(c, h, name, spec)
        if name == "daq":
            cal[name] = _daq_attrs(c, g)
        elif name == "suspension":
            cal[name] = _suspension_attrs(c, g)
        else:
            cal[name] = {}
        streams[name] = scan_stream(c, g, name, rate, n, spec)
    for k in ("cmu_right", "cmu_left"):
        lo = streams["blowing"].minima.get(k, 0.0)
        if lo < -1e-3:  # flow-meter noise around 0 is fine, a real negative is not
            c.warn(f"/blowing/{k}", f"negative values (min {lo:.3g}); C_mu per slot is >= 0")
    sp = _read_setpoints(c, h, root["kind"])
    ev = _read_events(c, h, root["kind"])
    return RunHeader(path=path, conditions=cond, rig=rig, streams=streams, cal=cal,
                     setpoints=sp, events=ev, warnings=tuple(c.warnings), **root)


@contextmanager
def open_run(path: "str | os.PathLike[str]") -> Iterator[tuple[h5py.File, RunHeader, _Checker]]:
    """Open and validate a run file without loading its time series.

    Yields ``(h5py.File, RunHeader, checker)``; the data are read afterwards in slices
    (:mod:`ftbsysid.ingest.units`), so a long run needs memory for one slice only.

    Raises
    ------
    BadRunFile
        As :func:`read_raw`.
    """
    path = os.fspath(path)
    c = _Checker(path)
    h = _open(path)
    try:
        try:
            hdr = _header(c, h, path)
        except BadRunFile:
            raise
        except (OSError, KeyError, RuntimeError, TypeError, ValueError) as exc:
            # h5py raises these for damaged objects inside a file whose superblock is fine.
            raise BadRunFile(path, "file", f"corrupt HDF5 content: {exc}") from exc
        yield h, hdr, c
    finally:
        h.close()


def read_raw(path: "str | os.PathLike[str]") -> RawRun:
    """Read and validate one run file, with every time series in memory.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.h5`` file.

    Returns
    -------
    RawRun
        The file's contents in file units.

    Raises
    ------
    BadRunFile
        If the file is not a valid ``ftb-daq`` v1 run log; the message names the file
        and the field.
    """
    with open_run(path) as (h, hdr, c):
        def stream(name: str) -> RawStream:
            g, info = h[name], hdr.streams[name]
            chans = {k: read_slice(c, g[k], f"/{name}/{k}", 0, info.n) for k in STREAM_SPECS[name]}
            return RawStream(name, info.rate_hz, read_slice(c, g["t"], f"/{name}/t", 0, info.n),
                             np.asarray(g["sync"][()]).astype(np.uint8), chans,
                             dict(hdr.cal[name]))
        daq, sus, blo = stream("daq"), stream("suspension"), stream("blowing")
    return RawRun(path=hdr.path, run_id=hdr.run_id, kind=hdr.kind, started_utc=hdr.started_utc,
                  alpha_deg=hdr.alpha_deg, operator_notes=hdr.operator_notes,
                  conditions=hdr.conditions, rig=hdr.rig, daq=daq, suspension=sus, blowing=blo,
                  setpoints=hdr.setpoints, events=hdr.events, warnings=hdr.warnings)
