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
from ftbsysid.fits.static.region import LevelSurface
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
            _write_gp(g.create_group(c), gp)
        sg = f.create_group("surfaces")
        for k, srf in db.surfaces.items():
            gk = sg.create_group(str(k))
            gk.attrs["cmu"] = float(srf.cmu)
            gk.attrs["dims"] = np.array(srf.dims, int)
            gk.create_dataset("X", data=np.asarray(srf.X, float))
            for c, gp in srf.gps.items():
                _write_gp(gk.create_group(c), gp)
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


def _write_gp(gc: Any, gp: GP) -> None:
    """One GP's data and hyperparameters into the HDF5 group ``gc``."""
    for k in ("X", "y", "noise", "center", "span"):
        gc.create_dataset(k, data=np.asarray(getattr(gp, k), float))
    h = gp.hyper
    gc.attrs["ls"] = np.asarray(h.ls, float)
    gc.attrs["s2"] = float(h.s2)
    gc.attrs["nugget"] = float(h.nugget)
    if h.kind != "matern":
        gc.attrs["kind"] = h.kind
        gc.attrs["s2_cross"] = float(h.s2_cross)
        gc.attrs["axes"] = np.asarray(h.axes, float)
        gc.attrs["width"] = np.asarray(h.width, float)


def _read_gp(gc: Any, n_dims: int) -> GP:
    """The GP :func:`_write_gp` wrote."""
    a = gc.attrs
    kind = str(a.get("kind", "matern"))
    extra = ((kind, float(a["s2_cross"]), tuple(float(v) for v in a["axes"]), tuple(float(v) for v in a["width"]))
             if kind != "matern" else ())
    hyp = Hyper(tuple(float(v) for v in a["ls"]), float(a["s2"]), float(a["nugget"]), *extra)
    X = gc["X"][()]
    return GP(X.reshape(X.shape[0], n_dims), gc["y"][()], gc["noise"][()], hyp, gc["center"][()], gc["span"][()])


def _read_surfaces(f: Any) -> dict[int, LevelSurface]:
    """The blown levels' increment GPs (none in files of older versions)."""
    out: dict[int, LevelSurface] = {}
    for key in f.get("surfaces", {}):
        gk = f["surfaces"][key]
        dims = tuple(int(v) for v in gk.attrs["dims"])
        gps = {c: _read_gp(gk[c], len(dims)) for c in CHANNELS if c in gk}
        out[int(key)] = LevelSurface(int(key), float(gk.attrs["cmu"]), dims, gk["X"][()], gps)
    return out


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
                gp0[c] = _read_gp(f["gp0"][c], len(dims))
        surfaces = _read_surfaces(f)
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
                          amplitude=float(summ["amplitude"]), gp0=gp0, gp0_dims=dims, surfaces=surfaces)
