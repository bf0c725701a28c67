"""Reading and writing a static database (HDF5, format ``ftbsysid.static/1``)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ftbsysid.util import atomic_path
from ftbsysid.fits.gp import GP, Hyper
from ftbsysid.fits.result import jsonable
from ftbsysid.fits.static.common import CHANNELS, StaticFitError
from ftbsysid.fits.static.database import StaticDatabase
from ftbsysid.fits.static.modes import TableMode
from ftbsysid.model.tables import StaticTables


def save_static_database(db: StaticDatabase, path: str | os.PathLike[str]) -> Path:
    """Write ``db`` to HDF5 atomically (temporary file + rename); returns the path."""
    import h5py

    p = Path(path)
    with atomic_path(p) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["format"] = "ftbsysid.static/1"
        t = f.create_group("tables")
        for k in ("phi", "gamma", "cmu", "M_phi", "M_gamma"):
            t.create_dataset(k, data=getattr(db.tables, k))
        ch, S = db._stacks
        m = f.create_group("modes")
        m.create_dataset("delta", data=S, compression="gzip")
        m.create_dataset("channel", data=ch)
        m.create_dataset("level", data=np.array([x.level for x in db.modes], float))
        m.create_dataset("variance", data=np.array([x.variance for x in db.modes], float))
        g = f.create_group("gp0")
        g.attrs["dims"] = np.array(db.gp0_dims, int)
        for c, gp in db.gp0.items():
            gc = g.create_group(c)
            for k in ("X", "y", "noise", "center", "span"):
                gc.create_dataset(k, data=np.asarray(getattr(gp, k), float))
            gc.attrs["ls"] = np.asarray(gp.hyper.ls, float)
            gc.attrs["s2"] = float(gp.hyper.s2)
            gc.attrs["nugget"] = float(gp.hyper.nugget)
        s = f.create_group("node_std")
        for c in CHANNELS:
            s.create_dataset(c, data=db.node_std[c])
        h = f.create_group("holds")
        for c in db.holds.columns:
            v = db.holds[c].to_numpy()
            if v.dtype == object:
                h.create_dataset(c, data=np.array([str(x) for x in v], dtype="S"))
            else:
                h.create_dataset(c, data=v)
        h.attrs["columns"] = json.dumps(list(db.holds.columns))
        f.attrs["summary"] = json.dumps(jsonable({
            "levels": list(db.levels), "equilibrium": dict(db.equilibrium),
            "derivatives": dict(db.derivatives), "blowing": dict(db.blowing),
            "hyperparameters": dict(db.hyperparameters),
            "warnings": list(db.warnings), "C_mu0": db.C_mu0,
            "amplitude": db.amplitude}), allow_nan=False)
    return p


def _nan_none(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _nan_none(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_nan_none(x) for x in v]
    return float("nan") if v is None else v


def load_static_database(path: str | os.PathLike[str]) -> StaticDatabase:
    """Read a database written by :meth:`StaticDatabase.save_hdf5`."""
    import h5py

    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != "ftbsysid.static/1":
            raise StaticFitError(f"{path}: not an ftbsysid static database")
        t = f["tables"]
        tables = StaticTables(*(t[k][()] for k in ("phi", "gamma", "cmu", "M_phi", "M_gamma")))
        S = f["modes/delta"][()]
        ch = f["modes/channel"][()]
        lev = f["modes/level"][()]
        var = f["modes/variance"][()]
        modes = tuple(TableMode(CHANNELS[int(c)], float(l), S[k], float(v))
                      for k, (c, l, v) in enumerate(zip(ch, lev, var)))
        node_std = {c: f["node_std"][c][()] for c in CHANNELS}
        gp0: dict[str, GP] = {}
        dims: tuple[int, ...] = (0, 1)
        if "gp0" in f:
            dims = tuple(int(v) for v in f["gp0"].attrs["dims"])
            for c in f["gp0"]:
                gc = f["gp0"][c]
                hyp = Hyper(tuple(float(v) for v in gc.attrs["ls"]), float(gc.attrs["s2"]),
                            float(gc.attrs["nugget"]))
                X = gc["X"][()]
                gp0[c] = GP(X.reshape(X.shape[0], len(dims)), gc["y"][()], gc["noise"][()], hyp,
                            gc["center"][()], gc["span"][()])
        cols = json.loads(f["holds"].attrs["columns"])
        data = {}
        for c in cols:
            v = f["holds"][c][()]
            data[c] = [x.decode() for x in v] if v.dtype.kind == "S" else v
        holds = pd.DataFrame(data, columns=cols)
        summ = json.loads(f.attrs["summary"])
    levels = tuple(summ["levels"])
    for lv in levels:
        lv["dims"] = tuple(lv["dims"])
    eq = _nan_none(summ["equilibrium"])
    return StaticDatabase(tables=tables, modes=modes, node_std=node_std, holds=holds,
                          levels=levels, equilibrium=eq,
                          derivatives=_nan_none(summ["derivatives"]),
                          blowing=_nan_none(summ["blowing"]),
                          hyperparameters=summ["hyperparameters"],
                          warnings=tuple(summ["warnings"]), C_mu0=float(summ["C_mu0"]),
                          amplitude=float(summ["amplitude"]), gp0=gp0, gp0_dims=dims)
