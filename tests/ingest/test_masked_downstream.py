"""Masked (clipped) samples downstream: hold statistics and the step fit skip them, the
free fit refuses clearly; a gap in a free segment is refused rather than fitted as if
the samples were uniform.

The clipped values are 10 V on a balance bridge: through the calibration they are loads
of several N m, so a statistic that used them would be off by orders of magnitude more
than its standard error.
"""

from __future__ import annotations

import warnings

import h5py
import numpy as np
import pytest
from ingest_helpers import mutated, replace

from ftbsysid.ingest import IngestWarning, load

LIMIT = np.float32(10 - 20 / 65536)


def _kind_file(folder, kind):
    for p in sorted(folder.glob("*.h5")):
        with h5py.File(p, "r") as f:
            k = f.attrs["kind"]
        if (k.decode() if isinstance(k, bytes) else str(k)) == kind:
            return p
    raise AssertionError(kind)


def _load(p):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IngestWarning)
        return load(p)


def _clip_daq(src, dst, col, t0, t1, channel="balance"):
    with h5py.File(src, "r") as h:
        t = h["daq/t"][()]
    i = np.flatnonzero((t >= t0) & (t < t1))

    def f(h):
        x = h[f"daq/{channel}"][()]
        if col is None:
            x[i] = LIMIT
        else:
            x[i, col] = LIMIT
        replace(h, f"daq/{channel}", x)
    return mutated(src, dst, f), i.size


def test_hold_means_skip_clipped_samples(small_campaign, tmp_path):
    src = _kind_file(small_campaign, "static")
    clean = _load(src)
    h = clean.meta.holds[2]
    a = h.t_start + 0.3 * (h.t_end - h.t_start)
    bad, n = _clip_daq(src, tmp_path / "clip.h5", 5, a, a + 0.1)  # Mz bridge, 100 ms
    run = _load(bad)
    assert run.meta.masked["/daq/balance[Mz]"]["n"] == n
    m0, m1 = clean.hold_means().iloc[2], run.hold_means().iloc[2]
    for c in ("M_phi", "M_gamma"):
        assert np.isfinite(m1[c])
        assert abs(m1[c] - m0[c]) < 4 * m0[f"{c}_se"] + 1e-12, (c, m0[c], m1[c], m0[f"{c}_se"])
    # the other holds are untouched
    np.testing.assert_allclose(run.hold_means().drop(index=2)["M_phi"],
                               clean.hold_means().drop(index=2)["M_phi"], rtol=1e-12)


def test_step_fit_skips_clipped_samples(small_campaign, tmp_path):
    from ftbsysid.fits.step import StepFit

    src = _kind_file(small_campaign, "step")
    clean = _load(src)
    ts = clean.meta.event("step")
    bad, n = _clip_daq(src, tmp_path / "clip.h5", 3, ts + 0.2, ts + 0.25)  # Mx, after the step
    run = _load(bad)
    assert np.isnan(run.data["M_phi"]).sum() >= n
    d = StepFit().prepare(run)
    arrays = [v for v in vars(d).values() if isinstance(v, np.ndarray) and v.dtype.kind == "f"]
    assert arrays and all(np.all(np.isfinite(v)) for v in arrays)


def test_free_fit_refuses_masked_attitude_clearly(small_campaign, tmp_path):
    from ftbsysid.fits.free import FreeFitError, prepare_free_runs

    src = _kind_file(small_campaign, "free")
    clean = _load(src)
    tr = clean.meta.event("release")
    bad, n = _clip_daq(src, tmp_path / "clip.h5", None, tr + 0.1, tr + 0.15, channel="pot_phi")
    run = _load(bad)
    with pytest.raises(FreeFitError, match="masked") as ei:
        prepare_free_runs([run])
    assert str(bad) in str(ei.value) and "\n" not in str(ei.value)
    prepare_free_runs([clean])  # the clean run is accepted


def test_free_fit_refuses_a_gap(small_campaign, tmp_path):
    from ftbsysid.fits.free import FreeFitError, prepare_free_runs

    src = _kind_file(small_campaign, "free")
    clean = _load(src)
    tr = clean.meta.event("release")
    t = clean.data["t"].to_numpy()
    i0 = int(np.searchsorted(t, tr + 0.2))

    def f(h):
        td = h["daq/t"][()]
        j = int(np.searchsorted(td, t[i0]))
        keep = np.r_[0:j, j + 30:td.size]
        for k in ("t", "balance", "pot_phi", "sync"):
            replace(h, f"daq/{k}", h[f"daq/{k}"][()][keep])
    run = _load(mutated(src, tmp_path / "gap.h5", f))
    with pytest.raises(FreeFitError, match="gap"):
        prepare_free_runs([run])
