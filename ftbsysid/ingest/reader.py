"""Open an ``ftb-daq`` v1 file and validate it against the contract (daq-format.md).

:func:`read_raw` returns a :class:`RawRun`: every field of the file that the toolkit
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
  masses, lengths and stop limits must be positive.
* ``/daq``, ``/suspension``, ``/blowing``: ``rate_hz > 0``, datasets present with the
  right shapes, real numeric dtypes, equal lengths within a group, ``t`` finite and
  strictly increasing, channels finite, ``sync`` integer or bool with values in {0, 1},
  and the calibration attributes.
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
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Mapping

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

    def num_attr(self, obj, name: str, where: str, shape: tuple[int, ...] = ()) -> Any:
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

    def numeric(self, g, name: str, where: str, ncols: int | None = None,
                finite: bool = True) -> np.ndarray:
        d = self.dataset(g, name, where)
        fld = f"{where}/{name}"
        if d.dtype.kind not in "iuf":
            raise self.fail(fld, f"expected real numbers, got dtype {d.dtype}")
        want_ndim = 1 if ncols is None else 2
        if d.ndim != want_ndim or (ncols is not None and d.shape[1] != ncols):
            exp = "(n,)" if ncols is None else f"(n, {ncols})"
            raise self.fail(fld, f"expected shape {exp}, got {d.shape}")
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
    alpha = c.num_attr(h, "alpha_deg", "")
    notes = c.str_attr(h, "operator_notes", "", optional=True) or ""
    return dict(run_id=run_id, kind=kind, started_utc=started, alpha_deg=alpha,
                operator_notes=notes)


def _read_conditions(c: _Checker, h: h5py.File, kind: str) -> dict[str, float]:
    g = c.group(h, "conditions")
    cond = {k: c.num_attr(g, k, "/conditions") for k in CONDITIONS}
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
        rig[name] = x
    # The inertia tensor must be positive definite in the x-z plane.
    if rig["I_Mx_kgm2"] * rig["I_Mz_kgm2"] <= rig["I_Mxz_kgm2"] ** 2:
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


def _read_stream(c: _Checker, h: h5py.File, name: str,
                 spec: Mapping[str, int | None]) -> tuple[RawStream, h5py.Group]:
    where = f"/{name}"
    g = c.group(h, name)
    rate = c.num_attr(g, "rate_hz", where)
    if not rate > 0:
        raise c.fail(f"{where}@rate_hz", f"must be > 0, got {rate!r}")
    t = c.numeric(g, "t", where)
    if t.size < 2:
        raise c.fail(f"{where}/t", f"too short ({t.size} samples)")
    dt = np.diff(t)
    if not np.all(dt > 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise c.fail(f"{where}/t", f"time not strictly increasing at sample {i + 1} "
                     f"({t[i]!r} then {t[i + 1]!r})")
    med = float(np.median(dt))
    if abs(med * rate - 1.0) > 0.01:
        c.warn(f"{where}@rate_hz", f"rate_hz={rate:g} but the median sample interval "
               f"is {med * 1e3:.4g} ms; using the time stamps")
    chans = {k: c.numeric(g, k, where, ncols=n) for k, n in spec.items()}
    sync = _read_sync(c, g, where)
    n = t.size
    for k, arr in [*chans.items(), ("sync", sync)]:
        if arr.shape[0] != n:
            raise c.fail(f"{where}/{k}", f"length {arr.shape[0]} differs from {where}/t "
                         f"length {n}")
    return RawStream(name, rate, t, sync, chans, {}), g


def _read_daq(c: _Checker, h: h5py.File) -> RawStream:
    s, g = _read_stream(c, h, "daq", {"balance": 6, "pot_phi": None})
    b = g["balance"]
    w = "/daq/balance"
    chans = c.attr(b, "channels", w)
    names = decode_str_list(chans)
    if names is None or tuple(n.strip() for n in names) != BALANCE_CHANNELS:
        raise c.fail(f"{w}@channels", f"expected {list(BALANCE_CHANNELS)}, got {names!r}")
    cal = c.num_attr(b, "calibration", w, shape=(6, 6))
    if np.linalg.matrix_rank(cal) < 6:
        c.warn(f"{w}@calibration", "calibration matrix is singular")
    z = c.num_attr(b, "zero_volts", w, shape=(6,))
    p = g["pot_phi"]
    dpv = c.num_attr(p, "deg_per_volt", "/daq/pot_phi")
    if dpv == 0:
        raise c.fail("/daq/pot_phi@deg_per_volt", "must not be 0")
    zp = c.num_attr(p, "zero_volts", "/daq/pot_phi")
    s.attrs.update(balance=dict(calibration=cal, zero_volts=z),
                   pot_phi=dict(deg_per_volt=dpv, zero_volts=zp))
    return s


def _read_suspension(c: _Checker, h: h5py.File) -> RawStream:
    s, g = _read_stream(c, h, "suspension",
                        {"pot_gamma": None, "accel": 2, "motor_torque_Nm": None})
    p = g["pot_gamma"]
    w = "/suspension/pot_gamma"
    dpv = c.num_attr(p, "deg_per_volt", w)
    if dpv == 0:
        raise c.fail(f"{w}@deg_per_volt", "must not be 0")
    zp = c.num_attr(p, "zero_volts", w)
    a = g["accel"]
    w = "/suspension/accel"
    k = c.num_attr(a, "mps2_per_volt", w, shape=(2,))
    if np.any(k == 0):
        raise c.fail(f"{w}@mps2_per_volt", "must not be 0")
    za = c.num_attr(a, "zero_volts", w, shape=(2,))
    r = c.num_attr(a, "radius_m", w, shape=(2,))
    if abs(r[0] - r[1]) < 1e-6:
        raise c.fail(f"{w}@radius_m", f"the two radii must differ, got {r.tolist()}")
    s.attrs.update(pot_gamma=dict(deg_per_volt=dpv, zero_volts=zp),
                   accel=dict(mps2_per_volt=k, zero_volts=za, radius_m=r))
    return s


def _read_blowing(c: _Checker, h: h5py.File) -> RawStream:
    s, _ = _read_stream(c, h, "blowing", {"cmu_right": None, "cmu_left": None, "command": None})
    for k in ("cmu_right", "cmu_left"):
        lo = float(np.min(s.channels[k]))
        if lo < -1e-3:  # flow-meter noise around 0 is fine, a real negative is not
            c.warn(f"/blowing/{k}", f"negative values (min {lo:.3g}); C_mu per slot is >= 0")
    return s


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


def read_raw(path: "str | os.PathLike[str]") -> RawRun:
    """Read and validate one run file.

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
    path = os.fspath(path)
    c = _Checker(path)
    h = _open(path)
    try:
        try:
            root = _read_root(c, h)
            cond = _read_conditions(c, h, root["kind"])
            rig = _read_rig(c, h)
            daq = _read_daq(c, h)
            sus = _read_suspension(c, h)
            blo = _read_blowing(c, h)
            sp = _read_setpoints(c, h, root["kind"])
            ev = _read_events(c, h, root["kind"])
        except BadRunFile:
            raise
        except (OSError, KeyError, RuntimeError) as exc:
            # h5py raises these for damaged objects inside a file whose superblock is fine.
            raise BadRunFile(path, "file", f"corrupt HDF5 content: {exc}") from exc
    finally:
        h.close()
    return RawRun(path=path, conditions=cond, rig=rig, daq=daq, suspension=sus, blowing=blo,
                  setpoints=sp, events=ev, warnings=tuple(c.warnings), **root)
