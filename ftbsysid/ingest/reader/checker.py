"""Field-by-field checks of an open HDF5 run file: each failure names the file and the field."""

from __future__ import annotations

import math
import os
import warnings
from typing import Any

import h5py
import numpy as np

from ..errors import BadRunFile, IngestWarning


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


class Checker:
    """Raise :class:`BadRunFile` for one file; collect warnings."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.warnings: list[str] = []

    def fail(self, fld: str, reason: str) -> "BadRunFile":
        """The error to raise for field ``fld`` of this file."""
        return BadRunFile(self.path, fld, reason)

    def warn(self, fld: str, reason: str) -> None:
        """Record a warning on field ``fld`` and emit it as an :class:`IngestWarning`."""
        msg = f"{os.path.basename(self.path)}: {fld}: {reason}"
        self.warnings.append(msg)
        warnings.warn(msg, IngestWarning, stacklevel=3)

    def attr(self, obj: h5py.HLObject, name: str, where: str, optional: bool = False) -> Any:
        """Attribute ``name`` of ``obj`` (None when absent and ``optional``)."""
        if name not in obj.attrs:
            if optional:
                return None
            raise self.fail(f"{where}@{name}", "missing attribute")
        try:
            return obj.attrs[name]
        except Exception as exc:  # unreadable attribute types (e.g. odd HDF5 types)
            raise self.fail(f"{where}@{name}", f"cannot read attribute ({exc})") from exc

    def str_attr(self, obj, name: str, where: str, optional: bool = False) -> str | None:
        """A string attribute, decoded (str, bytes or an array of one)."""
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

    def group(self, h: h5py.File, name: str) -> h5py.Group:
        """Group ``/name`` of the file."""
        if name not in h:
            raise self.fail(f"/{name}", "missing group")
        obj = h[name]
        if not isinstance(obj, h5py.Group):
            raise self.fail(f"/{name}", "expected a group")
        return obj

    def dataset(self, g: h5py.Group, name: str, where: str) -> h5py.Dataset:
        """Dataset ``name`` of group ``g`` (no data read)."""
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
        """The whole dataset as float64, checked finite unless ``finite`` is False."""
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
