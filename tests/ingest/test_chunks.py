"""Reading a run in slices: same numbers as reading it whole, memory independent of length.

The slices are read with a halo wide enough for every filter (Savitzky-Golay windows, the
suspension boxcar, the interpolation), so the values may not depend on where the run is
cut: compared exactly (to rounding) across slice sizes that cut through holds, clipped
stretches and gaps.
"""

from __future__ import annotations

import importlib.util
import tracemalloc
import warnings

import numpy as np
import pandas as pd
import pytest
from ingest_helpers import REPO, replace

from ftbsysid.ingest import IngestWarning, iter_chunks, load, reader
from ftbsysid.ingest.run import finish, prepare


def _quiet():
    w = warnings.catch_warnings()
    w.__enter__()
    warnings.simplefilter("ignore", IngestWarning)
    return w


def _same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    assert list(a.columns) == list(b.columns) and len(a) == len(b)
    for c in a.columns:
        x, y = a[c].to_numpy(float), b[c].to_numpy(float)
        assert np.array_equal(np.isnan(x), np.isnan(y)), c
        ok = ~np.isnan(x)
        np.testing.assert_allclose(x[ok], y[ok], rtol=1e-12, atol=1e-12, err_msg=c)


@pytest.fixture
def hostile(copy_sample):
    """The free sample with a saturated bridge and pot, and 40 ms of acquisition lost."""
    def f(h):
        b = h["daq/balance"][()]
        b[700:900, 2] = np.float32(10 - 20 / 65536)
        replace(h, "daq/balance", b)
        g = h["suspension/pot_gamma"][()]
        g[3000:3100] = np.float32(-10.0)
        replace(h, "suspension/pot_gamma", g)
        n = h["daq/t"].shape[0]
        keep = np.r_[0:1500, 1540:n]
        for k in ("t", "balance", "pot_phi", "sync"):
            replace(h, f"daq/{k}", h[f"daq/{k}"][()][keep])
    return copy_sample("run_0002.h5", f)


@pytest.mark.parametrize("name", ["sample", "hostile"])
@pytest.mark.parametrize("chunk", [97, 256, 1000])
def test_slices_give_the_same_run(copy_sample, hostile, name, chunk):
    path = hostile if name == "hostile" else copy_sample("run_0001.h5")
    w = _quiet()
    whole = load(path)
    sliced = finish(prepare(path, chunk=chunk), None)
    w.__exit__(None, None, None)
    _same(whole.data, sliced.data)
    assert whole.meta.masked == sliced.meta.masked
    if name == "hostile":
        assert set(whole.meta.masked) == {"/daq/balance[Fz]", "/suspension/pot_gamma"}
        assert whole.meta.masked["/daq/balance[Fz]"]["n"] == 200


def test_iter_chunks_is_the_loaded_run_in_pieces(hostile):
    w = _quiet()
    whole = load(hostile)
    parts = list(iter_chunks(hostile, seconds=0.25))
    w.__exit__(None, None, None)
    assert len(parts) > 5
    _same(whole.data.reset_index(drop=True), pd.concat(parts, ignore_index=True))


def _writer():
    spec = importlib.util.spec_from_file_location("bench_read_large",
                                                  REPO / "benchmarks" / "bench_read_large.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.write_long_run


def _peak(path) -> tuple[int, int]:
    tracemalloc.start()
    rows = sum(len(df) for df in iter_chunks(path, seconds=2.0))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak, rows


def test_memory_does_not_grow_with_the_run(tmp_path, monkeypatch):
    """A run four times longer needs no more memory to read in slices.

    With slices of 2 s and a validation pass of 8192 samples, both runs are many slices
    long: a reader that kept anything proportional to the run (a time axis, the sync
    line, clock votes over all transitions) would peak about 4 x higher on the long one.
    """
    from ftbsysid.ingest import clocks

    # the clock vote is bounded by its offset window (600 s): shrink it to these runs
    monkeypatch.setattr(clocks, "MAX_OFFSET_S", 5.0)
    monkeypatch.setattr(reader, "SCAN_CHUNK", 8192)
    monkeypatch.setattr(reader.scan_stream, "__defaults__", (8192,))
    write = _writer()
    short, long_ = write(tmp_path / "short.h5", 0.5), write(tmp_path / "long.h5", 2.0)
    w = _quiet()
    p_short, n_short = _peak(short)
    p_long, n_long = _peak(long_)
    n_loaded = len(load(long_).data)
    w.__exit__(None, None, None)
    assert n_long > 3.9 * n_short
    assert p_long < 1.25 * p_short, (p_short, p_long)
    assert n_long == n_loaded  # and the slices hold what load() gives
