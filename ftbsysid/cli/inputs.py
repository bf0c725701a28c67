"""Side inputs of the commands (``--blowing``, ``--static``, ``--fit``) and option values,
checked before any work with the same one-line errors as the run files
(``PATH: FIELD: reason``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from ftbsysid.util import HDF5_SIGNATURE, BadInputFile, json_number, read_json_object, read_text


class BadOption(ValueError):
    """An option value out of its range or not understood (exit 2)."""


def check_counts(*checks: tuple[str, float, float]) -> None:
    """Refuse option values below their minimum: ``(name, value, minimum)`` each.

    Raises
    ------
    BadOption
        ``--starts must be >= 1, got 0``.
    """
    for name, value, lo in checks:
        if not value >= lo:
            raise BadOption(f"{name} must be >= {lo:g}, got {value:g}")


def parse_outputs(text: str, known: Sequence[str]) -> list[str]:
    """The comma-separated output channels of ``--outputs``, each one of ``known``.

    Raises
    ------
    BadOption
        When the list is empty, names an unknown channel or names one twice.
    """
    names = [o.strip() for o in text.split(",") if o.strip()]
    if not names:
        raise BadOption(f"--outputs: no output named in {text!r}; choose from {', '.join(known)}")
    unknown = [o for o in names if o not in known]
    if unknown:
        raise BadOption(f"--outputs: unknown output {unknown[0]!r}; choose from {', '.join(known)}")
    if len(set(names)) != len(names):
        raise BadOption(f"--outputs: an output is named twice in {text!r}")
    return names


def _parameters(doc: Mapping[str, Any], p: Path) -> Mapping[str, Any]:
    src = doc.get("parameters", doc)
    if not isinstance(src, Mapping):
        raise BadInputFile(f"{p}: parameters: expected an object, got {type(src).__name__}")
    return src


def read_lags(path: Path) -> dict[str, Any]:
    """The fit document of ``--blowing``: tau_l and/or tau_n as positive numbers [s]
    (under ``parameters`` or at the top, plain or as ``{"value": x}``).

    Raises
    ------
    BadInputFile
        Naming the file and the field.
    """
    doc = read_json_object(path, "fit document (--blowing)", BadInputFile)
    src = _parameters(doc, path)
    where = "parameters." if "parameters" in doc else ""
    found = [k for k in ("tau_l", "tau_n") if k in src]
    if not found:
        raise BadInputFile(f"{path}: {where.rstrip('.') or '(json)'}: no tau_l or tau_n "
                           "(give the --json of fit-step)")
    for k in found:
        x = json_number(src[k], f"{path}: {where}{k}", BadInputFile, positive=True)
        if x > 10.0:
            raise BadInputFile(f"{path}: {where}{k}: physically absurd lag {x:g} s (must be <= 10 s)")
    return doc


def read_fit_document(path: Path, what: str) -> dict[str, Any]:
    """A fit document (``--fit``): an object whose ``parameters`` (or itself) maps names
    to numbers, nulls or ``{"value": number or null}``.

    Raises
    ------
    BadInputFile
        Naming the file and the field.
    """
    doc = read_json_object(path, what, BadInputFile)
    where = "parameters." if "parameters" in doc else ""
    for k, v in _parameters(doc, path).items():
        val = v.get("value") if isinstance(v, Mapping) else v
        if val is None or (not where and not isinstance(v, Mapping)):
            continue  # a null estimate; at the top, only {"value": ...} entries are parameters
        json_number(v, f"{path}: {where}{k}", BadInputFile)
    return doc


def check_text_file(path: Path, what: str) -> None:
    """Refuse a file argument that cannot be a JSON document before it is parsed: a folder,
    an HDF5 file, bytes that are not UTF-8 (a missing file is left to the reader)."""
    if path.exists():
        read_text(path, what, BadInputFile)


def check_static_file(path: Path) -> None:
    """Refuse a ``--static`` that is not a static database (``ftbsysid static -o``):
    missing, a folder, not HDF5 (a JSON file), a run log or another HDF5 file.

    Raises
    ------
    BadInputFile
        Naming the file and the field.
    """
    import h5py

    if not path.exists():
        raise BadInputFile(f"{path}: file: no such static database (--static)")
    if path.is_dir():
        raise BadInputFile(f"{path}: file: is a folder, not a static database (--static)")
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as e:
        raise BadInputFile(f"{path}: file: cannot read ({e.strerror or e})") from None
    if head != HDF5_SIGNATURE and not h5py.is_hdf5(os.fspath(path)):
        raise BadInputFile(f"{path}: file: not an HDF5 file; --static takes the database of "
                           "'ftbsysid static -o'")
    try:
        with h5py.File(path, "r") as f:
            fmt = f.attrs.get("format", "")
    except (OSError, ValueError) as e:
        raise BadInputFile(f"{path}: file: cannot open as HDF5 ({e})") from None
    fmt = fmt.decode("utf-8", "replace") if isinstance(fmt, bytes) else str(fmt)
    if fmt == "ftb-daq":
        raise BadInputFile(f"{path}: @format: a run log, not a static database (--static)")
    if fmt != "ftbsysid.static/1":
        raise BadInputFile(f"{path}: @format: expected 'ftbsysid.static/1', got {fmt!r}: "
                           "not a static database")


def load_static(path: Path) -> Any:
    """The static database of ``--static``, checked (:func:`check_static_file`); a damaged
    one is one line too."""
    from ftbsysid.fits.static import load_static_database

    check_static_file(path)
    try:
        return load_static_database(path)
    except (OSError, KeyError, ValueError, TypeError, IndexError) as e:
        raise BadInputFile(f"{path}: file: damaged static database ({type(e).__name__}: {e})") from None
