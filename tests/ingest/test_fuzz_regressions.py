"""Explicit cases of the fuzzing's rule (test_fuzz.py): a damaged file ends in BadRunFile
(or a handled run), never in another exception or in numbers that are silently wrong.

Each is built programmatically from a sample run log.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from ingest_helpers import replace

from ftbsysid.ingest import BadRunFile, ClockSyncError, IngestWarning, load


def _load(p):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IngestWarning)
        warnings.simplefilter("error", RuntimeWarning)
        return load(p)


def test_huge_product_of_inertia_is_refused_not_overflowed(copy_sample):
    # the positive-definiteness check must not overflow on an absurd I_Mxz
    def f(h):
        h["rig"].attrs["I_Mxz_kgm2"] = 1e300
    with pytest.raises(BadRunFile) as ei:
        _load(copy_sample("run_0001.h5", f))
    assert ei.value.field == "/rig@I_Mxz_kgm2" and "absurd" in ei.value.reason


@pytest.mark.parametrize("name,value", [("I_Mx_kgm2", 1e300), ("model_mass_kg", 1e12),
                                        ("cg_from_balance_m", np.array([0.0, 1e200, 0.0]))])
def test_absurdly_large_rig_constants(copy_sample, name, value):
    # positive and finite is not enough: such constants would give loads of 1e300 N m
    def f(h):
        h["rig"].attrs[name] = value
    with pytest.raises(BadRunFile) as ei:
        _load(copy_sample("run_0001.h5", f))
    assert ei.value.field == f"/rig@{name}"


@pytest.mark.parametrize("obj,attr", [("suspension/pot_gamma", "deg_per_volt"),
                                      ("daq/pot_phi", "zero_volts"),
                                      ("conditions", "q_Pa")])
def test_absurd_calibration_is_refused_not_overflowed(copy_sample, obj, attr):
    # the conversion must not overflow into an attitude of inf rad
    def f(h):
        h[obj].attrs[attr] = 1e308
    with pytest.raises(BadRunFile) as ei:
        _load(copy_sample("run_0002.h5", f))
    assert ei.value.field == f"/{obj}@{attr}"


def test_clock_jump_late_in_the_run_is_refused(copy_sample):
    # 85 % of the transitions still pair, and the last 15 % of the suspension data
    # would sit 20 ms off behind a mere 'gap' warning
    def f(h):
        t = h["suspension/t"][()]
        t[int(0.85 * t.size):] += 0.02
        replace(h, "suspension/t", t)
    with pytest.raises(ClockSyncError) as ei:
        _load(copy_sample("run_0002.h5", f))
    assert ei.value.field == "/suspension/sync" and "jumped" in ei.value.reason


def test_dropped_samples_are_not_a_clock_jump(copy_sample):
    # the jump check must not refuse a plain gap: 0.3 s of suspension samples lost
    def f(h):
        n = h["suspension/t"].shape[0]
        keep = np.r_[0:n // 2, n // 2 + 600:n]
        for k in ("t", "pot_gamma", "accel", "motor_torque_Nm", "sync"):
            replace(h, f"suspension/{k}", h[f"suspension/{k}"][()][keep])
    run = _load(copy_sample("run_0002.h5", f))
    assert any("/suspension/t" in w and "gap" in w for w in run.meta.warnings)
    g = run.data["gamma"].to_numpy()
    nan = ~np.isfinite(g)
    # about 0.3 s of acquisition samples (1 kHz) have no gamma, the rest do
    assert 250 <= nan.sum() <= 320
    assert np.isfinite(run.data["phi"]).all()


def test_clipped_attitude_in_free_run_without_events(copy_sample):
    # event detection on a clipped (NaN-masked) attitude must not fail or be fooled
    def f(h):
        del h["events"]
        x = h["daq/pot_phi"][()]
        x[1200:1260] = np.float32(10 - 20 / 65536)
        replace(h, "daq/pot_phi", x)
    run = _load(copy_sample("run_0002.h5", f))
    assert run.meta.masked["/daq/pot_phi"]["n"] == 60
    assert run.meta.events[0].label == "release"
    assert np.isnan(run.data["phi"]).sum() == 60


def test_gap_in_acquisition_masks_derivatives_only_near_it(copy_sample):
    # the Savitzky-Golay derivatives must not bridge a 50 ms hole as if it were not there
    def f(h):
        n = h["daq/t"].shape[0]
        keep = np.r_[0:1000, 1050:n]
        for k in ("t", "balance", "pot_phi", "sync"):
            replace(h, f"daq/{k}", h[f"daq/{k}"][()][keep])
    run = _load(copy_sample("run_0002.h5", f))
    d = run.data
    bad = ~np.isfinite(d["phi_d"].to_numpy())
    t = d["t"].to_numpy()
    gap_at = t[np.argmax(np.diff(t))]
    assert bad.any() and np.all(np.abs(t[bad] - gap_at) < 0.12)
    assert np.isfinite(d["phi"]).all()
