"""Small helpers shared by every layer: atomic output, JSON input and safe terminal text."""

from __future__ import annotations

import math
import os
import re
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np

#: Threads of BLAS and LAPACK inside the toolkit's computations (environment variable
#: ``FTBSYSID_BLAS_THREADS``; 0 leaves the libraries' own setting). One by default: the
#: matrices here are small, and a multi-threaded OpenBLAS on cores that are busy (with
#: the simulator, a second worker or other work) spins its threads against them, which
#: makes even tiny solves slow.
BLAS_THREADS_VARIABLE = "FTBSYSID_BLAS_THREADS"


def blas_threads() -> int:
    """The BLAS thread limit (:data:`BLAS_THREADS_VARIABLE`; 0: no limit)."""
    try:
        return max(0, int(os.environ.get(BLAS_THREADS_VARIABLE, "1")))
    except ValueError:
        return 1


_controller: list[Any] = []  # [ThreadpoolController, modules loaded when it looked]


@contextmanager
def blas_limited() -> Iterator[None]:
    """Run the enclosed BLAS and LAPACK calls on :func:`blas_threads` threads (one by
    default); a no-op when the limit is 0. The libraries are looked up again whenever a
    module was imported since the last look (a library comes with its extension module:
    scipy's own OpenBLAS is limited too), and not otherwise, for the look-up scans every
    loaded library and costs more than a small solve."""
    n = blas_threads()
    if n == 0:
        yield
        return
    from threadpoolctl import ThreadpoolController

    if not _controller or _controller[1] != len(sys.modules):
        _controller[:] = [ThreadpoolController(), len(sys.modules)]
    with _controller[0].limit(limits=n, user_api="blas"):
        yield


def limit_worker_blas() -> None:
    """Ask processes started from now on (local workers) for the same BLAS limit, through
    the variables the BLAS libraries read when they load; a variable the user set wins."""
    n = blas_threads()
    if n:
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, str(n))


#: The first bytes of every HDF5 file (at offset 0, 512, 1024, ... after a user block).
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: What marks an HTML report of this toolkit: every report has this title.
HTML_MARKER = "<title>ftbsysid report"
#: The ``schema`` (JSON) or ``format`` (HDF5) of every document this toolkit writes starts so.
TOOLKIT_PREFIX = "ftbsysid"


def _escape(ch: str) -> str:
    """One character as a visible escape (``\x1b``, ``\u202e``, ``\U000e0001``)."""
    o = ord(ch)
    return f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}" if o < 0x10000 else f"\\U{o:08x}"


#: Characters that may be unprintable: controls but tab and newline, and
#: anything beyond ASCII (checked one by one with ``str.isprintable``).
_MAYBE_UNSAFE = re.compile("[\x00-\x08\x0b-\x1f\x7f-\U0010ffff]")


def _sub_unprintable(s: str, keep: str, esc: Any = None) -> str:
    esc = esc or _escape

    def one(m: Any) -> str:
        ch = m.group()
        return ch if ch.isprintable() or ch in keep else esc(ch)

    return _MAYBE_UNSAFE.sub(one, s)


def safe_field(s: str) -> str:
    r"""Text from a file (a run id, notes) made safe to print inside a line: every
    character that is not printable (controls, newlines and tabs included, bidi overrides
    such as U+202E, other format and separator characters) shown as an escape, since it
    could move the cursor, split a table row or reverse what follows it."""
    s = str(s)
    if s.isprintable():
        return s
    return "".join(ch if ch.isprintable() else _escape(ch) for ch in s)


def safe_text(s: str) -> str:
    """Text made safe for a terminal: as :func:`safe_field`, but newlines and tabs are kept
    (the layout of a block of lines); a file's own text is escaped with
    :func:`safe_field` before it is put in a block."""
    return _sub_unprintable(str(s), "\n\t")


def _json_escape(ch: str) -> str:
    o = ord(ch)
    if o < 0x10000:
        return "\\u%04x" % o
    o -= 0x10000
    return "\\u%04x\\u%04x" % (0xD800 + (o >> 10), 0xDC00 + (o & 0x3FF))


def safe_json_text(s: str) -> str:
    r"""JSON text for a terminal: ``json.dumps(ensure_ascii=False)`` leaves C1 controls
    (``\x9b`` is a one-byte CSI), bidi overrides and other unprintable characters raw
    inside strings; write them as ``\u`` escapes, which keeps the JSON valid and its
    content the same (json escapes the C0 controls itself; the newlines outside strings
    are the layout)."""
    return _sub_unprintable(str(s), "\n", _json_escape)


def safe_html(text: str) -> str:
    r"""A rendered HTML page with every unprintable character but newline, tab and carriage
    return shown as a visible escape (``\u202e``): HTML escaping leaves bidi overrides
    and controls from a file's text active, and a character reference would too."""
    return _sub_unprintable(text, "\n\t\r")


class BadOutput(ValueError):
    """An output path the command must not write: under a file, in a folder it cannot
    write, a folder itself, or an existing file that this toolkit did not write."""


class OutputIsInput(BadOutput):
    """An output path that would replace one of the command's inputs, or is a folder."""


def _hdf5_reason(path: str) -> str | None:
    """Why an existing HDF5 file must not be replaced (None: one this toolkit wrote)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            fmt = f.attrs.get("format", "")
            fmt = fmt.decode("utf-8", "replace") if isinstance(fmt, bytes) else str(fmt)
            if fmt.startswith(TOOLKIT_PREFIX):
                return None
            if fmt == "ftb-daq" or any(g in f for g in ("daq", "suspension", "blowing")):
                return "is an HDF5 run log (ftb-daq)"
    except Exception:  # noqa: BLE001 - a damaged HDF5 file is still not ours to replace
        return "is an HDF5 file that cannot be read"
    return "is an HDF5 file this toolkit did not write"


def _is_toolkit_json(doc: Any) -> bool:
    """A document with ``"schema": "ftbsysid..."``, or one made of such documents (the
    ``report --json`` document holds the static, step and free ones)."""
    def ours(d: Any) -> bool:
        return isinstance(d, Mapping) and str(d.get("schema", "")).startswith(TOOLKIT_PREFIX)

    return isinstance(doc, Mapping) and (ours(doc) or any(ours(v) for v in doc.values()))


def existing_output_reason(path: "str | os.PathLike[str]") -> str | None:
    """Why the existing file ``path`` must not be replaced by an output, or None when it
    may be: empty, or written by this toolkit (JSON with ``"schema": "ftbsysid..."``, an
    HDF5 file with ``format`` ``"ftbsysid..."``, an HTML page titled ``ftbsysid report``)."""
    import json

    p = os.fspath(path)
    try:
        size = os.path.getsize(p)
        if size == 0:
            return None
        with open(p, "rb") as f:
            head = f.read(1 << 16)
    except OSError as e:
        return f"cannot be read ({e.strerror or e})"
    if HDF5_SIGNATURE in head[:8] or _hdf5_at_offsets(p, size):
        return _hdf5_reason(p)
    text = head.decode("utf-8", "replace")
    if HTML_MARKER in text[:4096]:
        return None
    if text.lstrip().startswith("{"):
        try:
            with open(p, "rb") as f:
                if _is_toolkit_json(json.loads(f.read().decode("utf-8"))):
                    return None
        except (OSError, ValueError):
            pass
    return "exists and was not written by ftbsysid"


def _hdf5_at_offsets(path: str, size: int) -> bool:
    """The HDF5 signature after a user block (offsets 512, 1024, 2048, ...)."""
    off = 512
    with open(path, "rb") as f:
        while off + 8 <= size and off <= 1 << 20:
            f.seek(off)
            if f.read(8) == HDF5_SIGNATURE:
                return True
            off *= 2
    return False


def _writable_folder(o: Any, r: str) -> None:
    """Refuse an output whose folder is a file or cannot be written (the nearest existing
    ancestor of a folder still to be made)."""
    anc = os.path.dirname(r) or "."
    while not os.path.lexists(anc):
        anc = os.path.dirname(anc)
    if not os.path.isdir(anc):
        raise BadOutput(f"{o}: {anc} is a file, not a folder; give an output path in a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise BadOutput(f"{o}: folder {anc} is not writable")


def check_outputs(outputs: Iterable["str | os.PathLike[str] | None"],
                  inputs: Iterable["str | os.PathLike[str]"]) -> None:
    """Refuse outputs that cannot or must not be written, before any work is done.

    An output is refused when it is a folder, when its folder is a file or is not
    writable, when it is given twice, when it is one of the inputs (same file, also
    through links), and when it exists but this toolkit did not write it (an HDF5 run
    log above all; :func:`existing_output_reason`).

    Raises
    ------
    BadOutput
        Naming the output and why (:class:`OutputIsInput` for an input or a folder).
    """
    ins = [os.path.realpath(p) for p in inputs]
    seen: set[str] = set()
    for o in outputs:
        if o is None:
            continue
        r = os.path.realpath(o)
        if r in seen:
            raise BadOutput(f"{o}: given twice as an output")
        seen.add(r)
        if os.path.isdir(r):
            raise OutputIsInput(f"{o}: is a folder; give a file name for the output")
        _writable_folder(o, r)
        if not os.path.exists(r):
            continue
        for i in ins:
            if r == i or (os.path.exists(i) and os.path.samefile(r, i)):
                raise OutputIsInput(f"{o}: is an input of this command ({i}); not overwritten")
        why = existing_output_reason(r)
        if why is not None:
            raise BadOutput(f"{o}: {why}; not overwritten (remove it or choose another name)")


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


def _temp_beside(p: Path) -> tuple[int, str]:
    """A new temporary file in the folder of ``p`` (made if missing); a folder that cannot
    be made or written is reported by its own name, not the temporary file's."""
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        return tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    except OSError as e:
        raise BadOutput(f"{p}: cannot write in folder {p.parent} ({e.strerror or e})") from None


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    An existing file is replaced only once the new one is complete; an interrupted write
    (an exception, Ctrl-C) leaves no partial file behind and the old file as it was.
    """
    p = Path(path)
    fd, tmp = _temp_beside(p)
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
    fd, tmp = _temp_beside(p)
    os.close(fd)
    try:
        yield Path(tmp)
        _commit(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class BadInputFile(ValueError):
    """A side input (a fit document, a static database, a parameter file) that cannot be
    used; the message is one line, ``PATH: FIELD: reason``, as for a run file."""


def read_text(path: str | os.PathLike[str], what: str, error: type[Exception]) -> str:
    """The UTF-8 text of file ``path`` (a ``what``: "parameter file"); a missing file, a
    folder, an unreadable file, an HDF5 file or bytes that are not UTF-8 raise ``error``
    with one line ``PATH: file: reason``."""
    p = Path(path)
    if not p.exists():
        raise error(f"{p}: file: no such {what}")
    if p.is_dir():
        raise error(f"{p}: file: is a folder, not a {what}")
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise error(f"{p}: file: cannot read the {what} ({e.strerror or e})") from None
    if raw[:8] == HDF5_SIGNATURE:
        raise error(f"{p}: file: not a readable JSON {what} (an HDF5 file)")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise error(f"{p}: file: not a readable JSON {what} (not UTF-8 text)") from None


def read_json_object(path: str | os.PathLike[str], what: str, error: type[Exception]) -> dict[str, Any]:
    """The JSON object held by file ``path`` (a ``what``: "parameter file"); a missing
    file, a folder, an HDF5 file, text that is not UTF-8 JSON, or JSON that is not an
    object raises ``error`` with one line ``PATH: FIELD: reason``."""
    import json

    p = Path(path)
    text = read_text(p, what, error)
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{p}: file: not a readable JSON {what} ({e.msg} at line {e.lineno})") from None
    except RecursionError:
        raise error(f"{p}: file: not a readable JSON {what} (nested too deeply)") from None
    if not isinstance(d, dict):
        raise error(f"{p}: (json): the {what} must hold a JSON object, got {_json_kind(d)}")
    return d


def _json_kind(v: Any) -> str:
    """How a JSON value is named in a message."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    return {dict: "an object", list: "a list", str: "a string"}.get(type(v), "a number")


def json_number(v: Any, where: str, error: type[Exception], positive: bool = False) -> float:
    """``v`` as a finite float (``{"value": x}`` is read as ``x``); anything else raises
    ``error`` with one line naming ``where`` (``PATH: parameters.tau_l``)."""
    if isinstance(v, Mapping):
        if "value" not in v:
            raise error(f"{where}: expected a number or an object with 'value'")
        where, v = f"{where}.value", v["value"]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise error(f"{where}: expected a number, got {_json_kind(v)}")
    try:
        x = float(v)
    except OverflowError:
        raise error(f"{where}: not finite (an integer of {len(str(v))} digits)") from None
    if not math.isfinite(x):
        raise error(f"{where}: not finite ({x})")
    if positive and not x > 0:
        raise error(f"{where}: must be > 0, got {x:g}")
    return x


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


