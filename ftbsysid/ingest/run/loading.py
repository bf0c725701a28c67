"""Entry points: one run (:func:`load`), a long run slice by slice (:func:`iter_chunks`) and
a folder (:func:`load_campaign`)."""

from __future__ import annotations

import glob
import hashlib
import math
import os
from typing import Iterator

import numpy as np
import pandas as pd

from .. import segment as seg
from ..errors import BadRunFile
from ..reader import open_run
from ..units import Tare, aero_loads, convert_slice, plan
from .build import (ALPHA_MATCH, Prepared, align_clocks, finish, prepare, si_rig, tare_loads,
                    tare_from_prepared)
from .records import COLUMNS, Campaign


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
        clocks = align_clocks(raw)
        p = plan(h, raw, clocks, warn)
        rig = si_rig(raw.rig)
        alpha = math.radians(raw.alpha_deg)
        if tare is not None and abs(tare.alpha - alpha) > ALPHA_MATCH:
            tare = None
        holds = seg.make_holds(raw.setpoints, np.zeros(0), np.zeros(0), np.zeros(0))
        chunk = max(16, int(round(seconds / p.dt)))
        for a, b in p.slices(chunk):
            cols, L = convert_slice(h, raw, clocks, p, a, b)
            tare6, _ = tare_loads(tare, cols, alpha, rig)
            loads = aero_loads(cols, L, tare6, rig, raw.conditions["q_Pa"])
            allc = {**cols, **loads, "hold": seg.hold_index(cols["t"], holds)}
            yield pd.DataFrame({k: allc[k] for k in COLUMNS}, copy=False)



class Duplicates:
    """Files that repeat an earlier one, by content (sha256) or by ``run_id``: a run counted
    twice would shrink every sigma as if it were new data, so only the first is kept."""

    def __init__(self) -> None:
        self.digests: dict[str, str] = {}
        self.ids: dict[str, str] = {}
        self.seen: set[str] = set()

    def same_content(self, path: "str | os.PathLike[str]") -> str | None:
        """The refusal reason when ``path`` holds the bytes of an earlier file, else None
        (and ``path`` is remembered)."""
        p = os.fspath(path)
        real = os.path.realpath(p)
        if real in self.seen:
            return f"{p}: file: given twice (a duplicate run)"
        self.seen.add(real)
        h = hashlib.sha256()
        try:
            with open(p, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
        except OSError as exc:
            return f"{p}: file: cannot read ({exc.strerror or exc})"
        first = self.digests.setdefault(h.hexdigest(), p)
        if first != p:
            return f"{p}: file: same content as {first} (a duplicate run)"
        return None

    def same_run_id(self, path: "str | os.PathLike[str]", run_id: str) -> str | None:
        """The refusal reason when an earlier file has this ``run_id``, else None."""
        p = os.fspath(path)
        first = self.ids.setdefault(run_id, p)
        if first != p:
            return f"{p}: @run_id: {run_id!r} is also the run_id of {first} (a duplicate run)"
        return None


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
    return finish(prepare(path), tare)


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
    preps: list[Prepared] = []
    bad: list[tuple[str, str]] = []
    dup = Duplicates()
    for f in files:
        why = dup.same_content(f)
        if why is None:
            try:
                p = prepare(f)
            except BadRunFile as exc:
                why = str(exc)
            else:
                why = dup.same_run_id(f, p.raw.run_id)
                if why is None:
                    preps.append(p)
        if why is not None:
            bad.append((f, why))
    tares: dict[float, Tare] = {}
    by_alpha: dict[float, list[Prepared]] = {}
    for p in preps:
        if p.raw.kind == "wind_off":
            by_alpha.setdefault(round(math.radians(p.raw.alpha_deg), 6), []).append(p)
    for a, ps in by_alpha.items():
        try:
            tares[a] = tare_from_prepared(ps)
        except ValueError as exc:
            for p in ps:
                bad.append((p.raw.path, f"{p.raw.path}: /setpoints: {exc}"))
    runs = []
    for p in preps:
        a = math.radians(p.raw.alpha_deg)
        tare = next((t for k, t in tares.items() if abs(k - a) <= ALPHA_MATCH), None)
        runs.append(finish(p, tare))
    main = None
    if tares:
        counts = {k: sum(abs(k - r.meta.alpha) <= ALPHA_MATCH for r in runs) for k in tares}
        main = tares[max(counts, key=counts.get)]
    return Campaign(tuple(runs), tuple(bad), main, tares)

