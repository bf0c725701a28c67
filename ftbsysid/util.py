"""Small helpers shared by every layer: atomic output, JSON input and safe terminal text."""

from __future__ import annotations

import math
import os
import re
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np

# C0/C1 controls (ESC starts terminal sequences) except tab and newline
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")


def safe_text(s: str) -> str:
    """Text from a file made safe for a terminal: control characters shown as escapes."""
    return _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", s)


def safe_json_text(s: str) -> str:
    r"""JSON text for a terminal: ``json.dumps(ensure_ascii=False)`` leaves C1 controls
    (``\x9b`` is a one-byte CSI) raw inside strings; write them as ``\u`` escapes,
    which keeps the JSON valid (json escapes the C0 controls itself)."""
    return _CONTROL.sub(lambda m: "\\u%04x" % ord(m.group()), s)


class OutputIsInput(ValueError):
    """An output path that would replace one of the command's inputs, or is a folder."""


def check_outputs(outputs: Iterable["str | os.PathLike[str] | None"],
                  inputs: Iterable["str | os.PathLike[str]"]) -> None:
    """Refuse outputs that are inputs (same file, also through links) or folders.

    Raises
    ------
    OutputIsInput
        Naming the output.
    """
    ins = [os.path.realpath(p) for p in inputs]
    for o in outputs:
        if o is None:
            continue
        r = os.path.realpath(o)
        if os.path.isdir(r):
            raise OutputIsInput(f"{o}: is a folder; give a file name for the output")
        if not os.path.exists(r):
            continue
        for i in ins:
            if r == i or (os.path.exists(i) and os.path.samefile(r, i)):
                raise OutputIsInput(f"{o}: is an input of this command ({i}); not overwritten")


def _mode_for(p: Path) -> int:
    """Permissions of the final file: the old file's, else what ``open`` would give
    (mkstemp makes 0600 files, which would hide a report from the rest of the team)."""
    try:
        return p.stat().st_mode & 0o7777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


def _commit(tmp: str, p: Path) -> None:
    """Make the complete temporary file durable, then rename it over ``p`` (atomic)."""
    os.chmod(tmp, _mode_for(p))
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, p)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    An existing file is replaced only once the new one is complete; an interrupted write
    (an exception, Ctrl-C) leaves no partial file behind and the old file as it was.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        _commit(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """UTF-8 text variant of :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that needs a file name (h5py); it
    replaces ``path`` only when the block ends without an exception (Ctrl-C included).

    Close the writer inside the block (``with atomic_path(p) as tmp, h5py.File(tmp, "w")``
    does, in that order)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        _commit(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_json_object(path: str | os.PathLike[str], what: str, error: type[Exception]) -> dict[str, Any]:
    """The JSON object held by file ``path`` (a ``what``: "parameter file"); a missing
    or unreadable file, or one that holds no JSON object, raises ``error`` with one line
    naming the file."""
    import json

    p = Path(path)
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{p}: no such {what}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise error(f"{p}: not a readable JSON {what} ({e})") from None
    if not isinstance(d, dict):
        raise error(f"{p}: the {what} must hold a JSON object")
    return d


def json_float(x: Any) -> Any:
    """JSON-safe float (NaN and Inf become null)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def jsonable(v: Any) -> Any:
    """Convert numpy scalars/arrays and nested containers to JSON-safe values."""
    if isinstance(v, Mapping):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return json_float(v)
    if isinstance(v, complex):
        return {"re": json_float(v.real), "im": json_float(v.imag)}
    if hasattr(v, "to_dict"):
        return jsonable(v.to_dict())
    return v


