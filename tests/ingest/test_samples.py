"""The five sample run logs (written by an independent simulator) load as promised."""

from __future__ import annotations

import json
import math
import os
import shutil
import warnings

import numpy as np
import pytest

from ftbsysid.ingest import (COLUMNS, IngestWarning, format_inspect, inspect_run,
                             load, load_campaign)

from ingest_helpers import sample

KINDS = {"run_0001": "step", "run_0002": "free", "run_0003": "static", "run_0004": "step",
         "run_0005": "wind_off"}


def quiet_load(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IngestWarning)
        return load(path, **kw)


def test_all_load_with_right_kinds(campaign):
    assert campaign.bad == ()
    assert {r.run_id: r.kind for r in campaign.runs} == KINDS
    assert len(campaign.step) == 2 and len(campaign.free) == 1
    assert len(campaign.static) == 1 and len(campaign.wind_off) == 1
    assert campaign.closed_loop == []
    assert campaign.tare is not None
    for r in campaign.runs:
        assert tuple(r.data.columns) == COLUMNS
        assert np.all(np.diff(r.data["t"]) > 0)
        assert r.data["hold"].dtype.kind == "i"
        json.dumps(r.meta.to_dict())
        json.dumps(inspect_run(r))


def test_clocks_align(campaign):
    for r in campaign.runs:
        for name, c in r.meta.clocks.items():
            slow = 1.0 / min(r.meta.rates_hz["daq"], r.meta.rates_hz[name])
            print(f"{r.run_id} {name:<10} offset {c.offset_s:+.6f} s drift {c.drift_ppm:+7.1f} "
                  f"ppm rms {c.residual_rms_s * 1e3:.3f} ms max {c.residual_max_s * 1e3:.3f} ms "
                  f"n {c.n_matched}")
            assert c.residual_rms_s < 0.5 * slow
            assert c.residual_max_s < 1.25 * slow
            assert c.n_matched >= 30
            assert abs(c.offset_s) < 10


def test_strings_decoded():
    r = quiet_load(sample("run_0002.h5"))
    assert "🙂" in r.meta.operator_notes and "中文" in r.meta.operator_notes
    assert quiet_load(sample("run_0003.h5")).meta.operator_notes == ""
    assert r.meta.events[0].label == "release"


def test_string_attrs_as_bytes_and_arrays(copy_sample):
    def f(h):
        h.attrs["format"] = np.bytes_(b"ftb-daq")
        h.attrs["kind"] = np.array([b"step"])
        h.attrs["run_id"] = np.array(["run_0001"], dtype=__import__("h5py").string_dtype())
        h.attrs["operator_notes"] = "Δφ".encode("utf-8")
        h.attrs["format_version"] = np.float64(1.0)
        h["daq/balance"].attrs["channels"] = np.array([b"Fx", b"Fy", b"Fz", b"Mx", b"My", b"Mz"])
        h.create_group("extra").attrs["whatever"] = 3
        h["daq"].create_dataset("unused", data=np.zeros(3))
    r = quiet_load(copy_sample("run_0001.h5", f))
    assert r.kind == "step" and r.meta.operator_notes == "Δφ" and r.run_id == "run_0001"


def test_free_events_given_and_detected(copy_sample):
    r = quiet_load(sample("run_0002.h5"))
    given = {e.label: e.t for e in r.meta.events}
    assert set(given) == {"release", "stop"}
    assert all(e.source == "given" for e in r.meta.events)
    p = copy_sample("run_0002.h5", lambda h: h.__delitem__("events"))
    with pytest.warns(IngestWarning, match="/events"):
        d = load(p)
    det = {e.label: e for e in d.meta.events}
    assert set(det) == {"release", "stop"}
    for lab in ("release", "stop"):
        assert det[lab].source == "detected"
        print(f"{lab}: given {given[lab]:.4f} detected {det[lab].t:.4f}")
        assert abs(det[lab].t - given[lab]) < 0.020
    fs = r.free_segment()
    assert fs["t"].iloc[0] >= given["release"] and fs["t"].iloc[-1] < given["stop"]
    # It moves in the free segment and not before release.
    locked = r.segment("locked")
    assert np.ptp(locked["gamma"]) < math.radians(0.5)
    assert np.ptp(fs["gamma"]) > math.radians(5)


def test_step_event_detected(copy_sample):
    for name in ("run_0001.h5", "run_0004.h5"):
        given = quiet_load(sample(name)).meta.event("step")
        d = quiet_load(copy_sample(name, lambda h: h.__delitem__("events")))
        e = [e for e in d.meta.events if e.label == "step"][0]
        assert e.source == "detected" and abs(e.t - given) < 0.010


@pytest.mark.filterwarnings("ignore:.*trimmed:ftbsysid.ingest.IngestWarning")
def test_unknown_event_label_ignored(copy_sample):
    import h5py

    def f(h):
        del h["events"]
        g = h.create_group("events")
        g.create_dataset("t", data=np.array([3.2285, 3.5]))
        g.create_dataset("label", data=["step", "coffee"], dtype=h5py.string_dtype())
    with pytest.warns(IngestWarning, match="coffee"):
        r = load(copy_sample("run_0001.h5", f))
    assert [e.label for e in r.meta.events] == ["step"]


def test_static_holds_match_setpoints(campaign):
    r = campaign.static[0]
    assert len(r.meta.holds) == 13
    for h in r.meta.holds:
        assert abs(h.phi_mean - h.phi_set) < math.radians(1.0)
        assert abs(h.gamma_mean - h.gamma_set) < math.radians(1.0)
    hm = r.hold_means()
    assert len(hm) == 13 and np.all(hm["M_phi_se"] > 0)
    assert np.all(np.isfinite(hm["C_l"])) and np.all(np.isfinite(hm["C_n"]))
    # hold column: samples inside hold 3 are labelled 3.
    h3 = r.meta.holds[3]
    t = r.data["t"]
    assert set(r.data.loc[(t > h3.t_start) & (t < h3.t_end), "hold"]) == {3}
    assert (r.data["hold"] == -1).any()


def test_wind_off_tares_to_zero(campaign):
    r = campaign.wind_off[0]
    hm = r.hold_means()
    assert hm["C_l"].isna().all() and hm["C_n"].isna().all()
    assert np.all(np.abs(hm["M_phi"]) < 5e-4)
    assert np.all(np.abs(hm["M_gamma"]) < 5e-4)
    # The rig-constant tare (daq-format.md) must also bring it near zero: this checks the
    # load equations against the independent simulator.
    rr = quiet_load(sample("run_0005.h5"))
    assert rr.meta.tare.startswith("rig constants")
    hm2 = rr.hold_means()
    assert np.all(np.abs(hm2["M_phi"]) < 2e-3)
    assert np.all(np.abs(hm2["M_gamma"]) < 2e-3)


def test_wind_off_tare_vs_rig_tare_on_static(campaign):
    # Two independent tares must agree on the static run to well within its moments.
    a = campaign.static[0].hold_means()
    b = quiet_load(sample("run_0003.h5")).hold_means()
    scale = np.max(np.abs(a["M_gamma"]))
    assert np.max(np.abs(a["M_gamma"] - b["M_gamma"])) < 0.05 * scale
    assert np.max(np.abs(a["M_phi"] - b["M_phi"])) < 0.05 * np.max(np.abs(a["M_phi"]))


def test_step_signs(campaign):
    r1 = next(r for r in campaign.step if r.run_id == "run_0001")
    post = r1.segment("post_step").iloc[100:]
    pre = r1.segment("pre_step")
    assert np.all(post["cmu_command"] < 0)  # -0.02 = port (left) blowing
    assert post["cmu"].mean() < -0.01 and post["cmu_left"].mean() > 0.01
    assert abs(pre["cmu"].mean()) < 2e-3
    r4 = next(r for r in campaign.step if r.run_id == "run_0004")
    assert r4.meta.holds[0].cmu_right > 0
    assert r4.data["cmu"].iloc[:50].mean() > 0.005  # right blowing before the step


def test_derivatives_consistent(campaign):
    r = campaign.free[0]
    fs = r.free_segment()
    t = fs["t"].to_numpy()
    # gamma_d integrates to gamma; gamma_dd (accelerometers) integrates to gamma_d.
    g = fs["gamma"].to_numpy()
    gd = fs["gamma_d"].to_numpy()
    gi = g[0] + np.concatenate([[0], np.cumsum(0.5 * (gd[1:] + gd[:-1]) * np.diff(t))])
    assert np.max(np.abs(gi - g)) < math.radians(0.5)
    gdd = fs["gamma_dd"].to_numpy()
    gdi = gd[0] + np.concatenate([[0], np.cumsum(0.5 * (gdd[1:] + gdd[:-1]) * np.diff(t))])
    # (up to the integration constant: gamma_d at release carries the derivative's noise)
    err = gdi - gd
    assert np.max(np.abs(err - np.median(err))) < 0.05 * np.max(np.abs(gd))


def test_inspect_text(campaign):
    for r in campaign.runs:
        d = inspect_run(r)
        assert d["kind"] == r.kind and d["duration_s"] > 1
        txt = format_inspect(d)
        assert r.run_id in txt and "suspension" in txt and "drift" in txt


def test_campaign_with_bad_file(tmp_path):
    for n in ("run_0001.h5", "run_0002.h5", "run_0004.h5"):
        shutil.copyfile(sample(n), tmp_path / n)
    shutil.copyfile(sample("run_0004.h5"), tmp_path / "looks_static_but_is_step.hdf5")
    (tmp_path / "junk.h5").write_bytes(b"\x00" * 100)
    (tmp_path / "readme.txt").write_text("not a run")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IngestWarning)
        c = load_campaign(tmp_path)
    # the copy of run_0004 is the same run: the first in name order is kept, as a step run
    assert len(c.runs) == 3 and len(c.step) == 2 and len(c.free) == 1
    assert "looks_static_but_is_step.hdf5" in [os.path.basename(r.meta.path) for r in c.step]
    assert [p for p, _ in c.bad] == [str(tmp_path / "junk.h5"), str(tmp_path / "run_0004.h5")]
    assert "junk.h5" in c.bad[0][1] and "same content as" in c.bad[1][1]
    assert c.tare is None and all(r.meta.tare.startswith("rig") for r in c.runs)
