"""Write one run in the ``ftb-daq`` v1 layout (daq-format.md), atomically."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from ftbsysid.util import atomic_path


@dataclass
class RunFile:
    """The content of one run log, already in the file's units.

    ``groups`` maps a group name (``daq``, ``suspension``, ``blowing``, ``setpoints``,
    ``events``) to ``(attrs, datasets)``, where ``datasets`` maps a name to an array or to
    ``(array, attrs)``. ``root`` and ``conditions``/``rig`` are attribute dicts.
    """

    root: dict[str, Any]
    conditions: dict[str, float]
    rig: dict[str, Any]
    groups: dict[str, tuple[dict[str, Any], dict[str, Any]]] = field(default_factory=dict)


def _set_attrs(obj: h5py.HLObject, attrs: Mapping[str, Any]) -> None:
    for k, v in attrs.items():
        if isinstance(v, str):
            obj.attrs[k] = v  # h5py stores str as variable-length UTF-8
        elif isinstance(v, (list, tuple)) and v and isinstance(v[0], str):
            obj.attrs.create(k, np.array(v, dtype=object), dtype=h5py.string_dtype())
        else:
            obj.attrs[k] = v


def write_run(path: str | Path, run: RunFile) -> Path:
    """Write ``run`` to ``path`` through a temporary file and a rename.

    An existing file at ``path`` is replaced only once the new one is complete.
    """
    path = Path(path)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        _set_attrs(f, run.root)
        _set_attrs(f.create_group("conditions"), run.conditions)
        _set_attrs(f.create_group("rig"), run.rig)
        for gname, (gattrs, dsets) in run.groups.items():
            g = f.create_group(gname)
            _set_attrs(g, gattrs)
            for dname, value in dsets.items():
                arr, dattrs = value if isinstance(value, tuple) else (value, {})
                if arr.dtype.kind in "OU":
                    ds = g.create_dataset(dname, data=np.asarray(arr, dtype=object), dtype=h5py.string_dtype())
                else:
                    ds = g.create_dataset(dname, data=arr)
                _set_attrs(ds, dattrs)
    return path
