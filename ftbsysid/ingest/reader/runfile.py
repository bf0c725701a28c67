"""Opening a run file: the validated header (:func:`open_run`) and the whole file in memory
(:func:`read_raw`)."""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Iterator

import h5py
import numpy as np

from ..errors import BadRunFile
from .checker import Checker
from .contract import BALANCE_CHANNELS, SATURATED_FRACTION, STREAM_SPECS
from .header import (daq_calibration, read_conditions, read_events, read_rig, read_root,
                     read_setpoints, suspension_calibration)
from .scan import StreamInfo, read_slice, scan_stream, stream_header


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


def open_file(path: str) -> h5py.File:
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


def check_balance(c: Checker, info: StreamInfo, cal: np.ndarray) -> None:
    """Refuse a balance the loads cannot come from: every bridge constant (a dead balance),
    or one bridge the calibration uses that is constant (dead) or at the ADC limit for
    more than :data:`SATURATED_FRACTION` of the run (saturated)."""
    labels = [f"/daq/balance[{n}]" for n in BALANCE_CHANNELS]
    if all(lab in info.constant for lab in labels):
        volts = ", ".join(f"{info.constant[lab]:+.4g}" for lab in labels)
        raise c.fail("/daq/balance", f"dead balance: all six bridges constant over the run "
                     f"({volts} V)")
    for j, lab in enumerate(labels):
        if not np.any(cal[:, j]):
            continue  # the loads do not use this bridge
        if lab in info.constant:
            raise c.fail(lab, f"dead bridge: constant at {info.constant[lab]:+.6g} V over all "
                         f"{info.n} samples, and the loads need it")
        n = int(info.clip.get(lab, {}).get("n", 0))
        if n > SATURATED_FRACTION * info.n:
            raise c.fail(lab, f"saturated: {n} of {info.n} samples at the ADC limit "
                         f"(more than {SATURATED_FRACTION:.0%}), and the loads need it")


def read_header(c: Checker, h: h5py.File, path: str) -> RunHeader:
    root = read_root(c, h)
    cond = read_conditions(c, h, root["kind"])
    rig = read_rig(c, h)
    streams: dict[str, StreamInfo] = {}
    cal: dict[str, dict[str, Any]] = {}
    for name, spec in STREAM_SPECS.items():
        g, rate, n = stream_header(c, h, name, spec)
        if name == "daq":
            cal[name] = daq_calibration(c, g)
        elif name == "suspension":
            cal[name] = suspension_calibration(c, g)
        else:
            cal[name] = {}
        streams[name] = scan_stream(c, g, name, rate, n, spec)
    check_balance(c, streams["daq"], cal["daq"]["balance"]["calibration"])
    for k in ("cmu_right", "cmu_left"):
        lo = streams["blowing"].minima.get(k, 0.0)
        if lo < -1e-3:  # flow-meter noise around 0 is fine, a real negative is not
            c.warn(f"/blowing/{k}", f"negative values (min {lo:.3g}); C_mu per slot is >= 0")
    sp = read_setpoints(c, h, root["kind"])
    ev = read_events(c, h, root["kind"])
    return RunHeader(path=path, conditions=cond, rig=rig, streams=streams, cal=cal,
                     setpoints=sp, events=ev, warnings=tuple(c.warnings), **root)


@contextmanager
def open_run(path: "str | os.PathLike[str]") -> Iterator[tuple[h5py.File, RunHeader, Checker]]:
    """Open and validate a run file without loading its time series.

    Yields ``(h5py.File, RunHeader, checker)``; the data are read afterwards in slices
    (:mod:`ftbsysid.ingest.units`), so a long run needs memory for one slice only.

    Raises
    ------
    BadRunFile
        As :func:`read_raw`.
    """
    path = os.fspath(path)
    c = Checker(path)
    h = open_file(path)
    try:
        try:
            hdr = read_header(c, h, path)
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
