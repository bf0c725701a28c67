"""Every malformed input is refused with a one-line message naming the file and field."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest

from ftbsysid.ingest import BadRunFile, ClockSyncError, IngestWarning, load
from ftbsysid.ingest.errors import BadRunFile as _B

from ingest_helpers import replace


def refused(path, field, cls=BadRunFile, contains: str | None = None) -> BadRunFile:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IngestWarning)
        with pytest.raises(cls) as ei:
            load(path)
    e = ei.value
    msg = str(e)
    assert "\n" not in msg
    assert str(path) in msg
    assert e.path == str(path)
    assert e.field == field, msg
    assert msg.startswith(f"{path}: {field}: ")
    if contains:
        assert contains in msg, msg
    return e


def test_error_str_and_pickle():
    e = ClockSyncError("f.h5", "/x/sync", "bad\nthing")
    assert str(e) == "f.h5: /x/sync: bad thing"
    assert isinstance(e, BadRunFile) and isinstance(e, ValueError)
    e2 = pickle.loads(pickle.dumps(e))
    assert str(e2) == str(e) and type(e2) is ClockSyncError
    assert issubclass(IngestWarning, UserWarning) and _B is BadRunFile


@pytest.mark.parametrize("group", ["suspension", "daq", "blowing", "rig", "conditions"])
def test_missing_group(copy_sample, group):
    p = copy_sample("run_0001.h5", lambda h: h.__delitem__(group))
    refused(p, f"/{group}", contains="missing group")


@pytest.mark.parametrize("ds", ["/daq/pot_phi", "/daq/t", "/suspension/accel",
                                "/blowing/command", "/suspension/motor_torque_Nm"])
def test_missing_dataset(copy_sample, ds):
    p = copy_sample("run_0004.h5", lambda h: h.__delitem__(ds))
    refused(p, ds, contains="missing dataset")


@pytest.mark.parametrize("obj,attr", [("/daq/balance", "calibration"),
                                      ("/daq/balance", "zero_volts"),
                                      ("/daq/pot_phi", "deg_per_volt"),
                                      ("/suspension/accel", "radius_m"),
                                      ("/daq", "rate_hz"),
                                      ("/conditions", "q_Pa"),
                                      ("/rig", "model_mass_kg"),
                                      ("", "run_id"),
                                      ("", "alpha_deg")])
def test_missing_attribute(copy_sample, obj, attr):
    p = copy_sample("run_0001.h5", lambda h: h[obj or "/"].attrs.__delitem__(attr))
    refused(p, f"{obj}@{attr}", contains="missing attribute")


def test_wrong_format(copy_sample):
    def f(h):
        h.attrs["format"] = "ftb-daq-x"
    refused(copy_sample("run_0001.h5", f), "@format")


def test_wrong_version(copy_sample):
    def f(h):
        h.attrs["format_version"] = 2
    refused(copy_sample("run_0001.h5", f), "@format_version", contains="not supported")


def test_non_integer_version(copy_sample):
    def f(h):
        h.attrs["format_version"] = 1.5
    refused(copy_sample("run_0001.h5", f), "@format_version")


def test_unknown_kind(copy_sample):
    def f(h):
        h.attrs["kind"] = "dynamic"
    refused(copy_sample("run_0001.h5", f), "@kind", contains="dynamic")


def test_calibration_shape(copy_sample):
    def f(h):
        h["daq/balance"].attrs["calibration"] = np.eye(6)[:5]
    refused(copy_sample("run_0001.h5", f), "/daq/balance@calibration", contains="shape")


def test_balance_channels(copy_sample):
    def f(h):
        h["daq/balance"].attrs["channels"] = np.array([b"Fx", b"Fy", b"Fz", b"Mx", b"Mz", b"My"],
                                                      dtype=object)
    refused(copy_sample("run_0001.h5", f), "/daq/balance@channels")


def test_non_monotonic_time(copy_sample):
    def f(h):
        t = h["daq/t"][()]
        t[100], t[101] = t[101], t[100]
        replace(h, "daq/t", t)
    refused(copy_sample("run_0001.h5", f), "/daq/t", contains="strictly increasing")


def test_nan_in_channel(copy_sample):
    def f(h):
        b = h["daq/balance"][()]
        b[50, 3] = np.nan
        replace(h, "daq/balance", b)
    refused(copy_sample("run_0001.h5", f), "/daq/balance", contains="NaN")


def test_inf_in_channel(copy_sample):
    def f(h):
        g = h["suspension/pot_gamma"][()]
        g[7] = np.inf
        replace(h, "suspension/pot_gamma", g)
    refused(copy_sample("run_0002.h5", f), "/suspension/pot_gamma", contains="Inf")


def test_balance_wrong_ncols(copy_sample):
    def f(h):
        replace(h, "daq/balance", h["daq/balance"][:, :5])
    refused(copy_sample("run_0001.h5", f), "/daq/balance", contains="shape")


def test_string_channel_dtype(copy_sample):
    def f(h):
        replace(h, "blowing/command", np.array([b"x"] * h["blowing/t"].shape[0]))
    refused(copy_sample("run_0001.h5", f), "/blowing/command", contains="dtype")


def test_zero_byte_file(tmp_path):
    p = tmp_path / "empty.h5"
    p.write_bytes(b"")
    refused(p, "file", contains="0 bytes")


def test_not_hdf5(tmp_path):
    p = tmp_path / "notes.h5"
    p.write_text("this is not a run log\n")
    refused(p, "file", contains="not an HDF5")


def test_truncated(tmp_path, raw_copy):
    src = raw_copy("run_0001.h5")
    p = tmp_path / "trunc.h5"
    p.write_bytes(src.read_bytes()[:3000])
    refused(p, "file")


def test_missing_file(tmp_path):
    refused(tmp_path / "nope.h5", "file", contains="no such file")


def test_stuck_sync(copy_sample):
    def f(h):
        replace(h, "blowing/sync", np.zeros(h["blowing/t"].shape[0], np.uint8))
    e = refused(copy_sample("run_0001.h5", f), "/blowing/sync", ClockSyncError, "stuck")
    assert "transitions" in e.reason


def test_sync_shuffled(copy_sample):
    def f(h):
        s = h["suspension/sync"][()]
        np.random.default_rng(3).shuffle(s)
        replace(h, "suspension/sync", s)
    refused(copy_sample("run_0004.h5", f), "/suspension/sync", ClockSyncError)


def test_sync_other_pattern(copy_sample):
    # A sync line recorded from another run cannot be matched.
    from ingest_helpers import sample
    import h5py

    with h5py.File(sample("run_0002.h5")) as o:
        ts, ss = o["blowing/t"][()], o["blowing/sync"][()]

    def f(h):
        n = min(ts.size, h["blowing/t"].shape[0])
        for k in ("t", "sync", "cmu_right", "cmu_left", "command"):
            replace(h, f"blowing/{k}", h[f"blowing/{k}"][:n])
        replace(h, "blowing/t", ts[:n])
        replace(h, "blowing/sync", ss[:n])
    refused(copy_sample("run_0001.h5", f), "/blowing/sync", ClockSyncError)


def test_sync_values(copy_sample):
    def f(h):
        s = h["daq/sync"][()]
        s[10] = 2
        replace(h, "daq/sync", s)
    refused(copy_sample("run_0001.h5", f), "/daq/sync", contains="0 or 1")


def test_sync_float_dtype(copy_sample):
    def f(h):
        replace(h, "daq/sync", h["daq/sync"][()].astype(float))
    refused(copy_sample("run_0001.h5", f), "/daq/sync", contains="dtype")


def test_mismatched_lengths(copy_sample):
    def f(h):
        replace(h, "daq/pot_phi", h["daq/pot_phi"][:-3])
    refused(copy_sample("run_0001.h5", f), "/daq/pot_phi", contains="length")


def test_mismatched_lengths_suspension(copy_sample):
    def f(h):
        replace(h, "suspension/accel", h["suspension/accel"][:-1])
    refused(copy_sample("run_0002.h5", f), "/suspension/accel", contains="length")


def test_setpoints_missing_for_static(copy_sample):
    def f(h):
        h.attrs["kind"] = "static"
        del h["setpoints"]
    refused(copy_sample("run_0004.h5", f), "/setpoints", contains="static")


def test_setpoints_missing_for_step(copy_sample):
    refused(copy_sample("run_0001.h5", lambda h: h.__delitem__("setpoints")), "/setpoints")


def test_setpoints_lengths(copy_sample):
    def f(h):
        replace(h, "setpoints/phi_deg", np.array([1.0, 2.0]))
    refused(copy_sample("run_0001.h5", f), "/setpoints/phi_deg", contains="length")


def test_setpoints_t_end_before_start(copy_sample):
    def f(h):
        replace(h, "setpoints/t_end", h["setpoints/t_start"][()] - 1)
    refused(copy_sample("run_0001.h5", f), "/setpoints/t_end")


@pytest.mark.parametrize("name,value", [("model_mass_kg", 0.0), ("model_mass_kg", -1.0),
                                        ("I_Mx_kgm2", -2e-4), ("I_My_kgm2", 0.0),
                                        ("I_A_kgm2", -0.1), ("phi_limit_deg", 0.0),
                                        ("gamma_limit_deg", -30.0), ("S_ref_m2", 0.0),
                                        ("b_m", np.nan)])
def test_absurd_rig(copy_sample, name, value):
    def f(h):
        h["rig"].attrs[name] = value
    refused(copy_sample("run_0001.h5", f), f"/rig@{name}")


def test_rig_vector_shape(copy_sample):
    def f(h):
        h["rig"].attrs["cg_from_balance_m"] = np.zeros(2)
    refused(copy_sample("run_0001.h5", f), "/rig@cg_from_balance_m", contains="shape")


def test_equal_radii(copy_sample):
    def f(h):
        h["suspension/accel"].attrs["radius_m"] = np.array([0.1, 0.1])
    refused(copy_sample("run_0001.h5", f), "/suspension/accel@radius_m")


def test_rate_not_positive(copy_sample):
    def f(h):
        h["blowing"].attrs["rate_hz"] = 0.0
    refused(copy_sample("run_0001.h5", f), "/blowing@rate_hz")


def test_negative_q(copy_sample):
    def f(h):
        h["conditions"].attrs["q_Pa"] = -3.0
    refused(copy_sample("run_0001.h5", f), "/conditions@q_Pa")


def test_events_label_length(copy_sample):
    def f(h):
        del h["events/label"]
        h["events"].create_dataset("label", data=np.array([b"release", b"stop", b"stop"],
                                                          dtype=object),
                                   dtype=__import__("h5py").string_dtype())
    refused(copy_sample("run_0002.h5", f), "/events/label", contains="length")


def test_events_label_not_string(copy_sample):
    def f(h):
        replace(h, "events/label", np.array([1.0, 2.0]))
    refused(copy_sample("run_0002.h5", f), "/events/label")


def test_free_run_without_release_or_motion(copy_sample):
    def f(h):
        del h["events"]
        n = h["daq/t"].shape[0]
        replace(h, "daq/pot_phi", np.full(n, h["daq/pot_phi"][0], np.float32))
        m = h["suspension/t"].shape[0]
        replace(h, "suspension/pot_gamma", np.full(m, h["suspension/pot_gamma"][0], np.float32))
        replace(h, "suspension/accel", np.tile(h["suspension/accel"].attrs["zero_volts"],
                                               (m, 1)).astype(np.float32))
    refused(copy_sample("run_0002.h5", f), "/events", contains="no motion")


# --------------------------------------------------------------------------- broken balance


def _set_cal(fn):
    def mutate(h):
        c = h["daq/balance"].attrs["calibration"].astype(float)
        h["daq/balance"].attrs["calibration"] = fn(c)
    return mutate


def _rank5(c):
    c[5] = 0.5 * c[1] - 2.0 * c[3]
    return c


def _ill(c, factor):
    u, s, vt = np.linalg.svd(c)
    s[-1] /= factor
    return (u * s) @ vt


@pytest.mark.parametrize("fn,contains", [(_rank5, "singular (rank 5 < 6)"),
                                         (lambda c: np.zeros_like(c), "all zero"),
                                         (lambda c: _ill(c, 1e5), "ill-conditioned (condition number 4.27e+06 > 1e+06)")])
def test_broken_calibration_is_refused(copy_sample, fn, contains):
    """A calibration that cannot give loads is an error naming it, never numbers."""
    refused(copy_sample("run_0001.h5", _set_cal(fn)), "/daq/balance@calibration", contains=contains)


def test_conditioned_calibration_within_the_bound_is_read_as_is(copy_sample):
    p = copy_sample("run_0001.h5", _set_cal(lambda c: _ill(c, 1e4)))      # condition number 4.3e5
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IngestWarning)
        run, ref = load(p), load(copy_sample("run_0001.h5", out="ref.h5"))
    assert run.data["phi"].equals(ref.data["phi"]) and np.isfinite(run.data["Mx"]).all()
    assert not run.data["Mx"].equals(ref.data["Mx"])


def _balance(fn):
    def mutate(h):
        b = h["daq/balance"][()]
        fn(b)
        replace(h, "daq/balance", b)
    return mutate


def test_dead_balance_is_refused(copy_sample):
    def dead(b):
        b[:] = b[0]
    refused(copy_sample("run_0002.h5", _balance(dead)), "/daq/balance", contains="dead balance")


def test_dead_bridge_is_refused(copy_sample):
    def dead(b):
        b[:, 5] = 0.125
    refused(copy_sample("run_0002.h5", _balance(dead)), "/daq/balance[Mz]", contains="dead bridge: constant at +0.125 V")


def test_saturated_bridge_is_refused_a_short_stretch_masked(copy_sample):
    def sat(frac):
        def f(b):
            b[: int(frac * len(b)), 0] = max(9.9997, float(b[:, 0].max()))
        return f
    refused(copy_sample("run_0002.h5", _balance(sat(0.6))), "/daq/balance[Fx]", contains="saturated")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IngestWarning)
        run = load(copy_sample("run_0002.h5", _balance(sat(0.1)), out="short.h5"))
    assert "/daq/balance[Fx]" in run.meta.masked


def test_messages_never_show_numpy_reprs(copy_sample):
    def sync(h):
        s = h["daq/sync"][()]
        s[3] = 255
        replace(h, "daq/sync", s)

    def time(h):
        t = h["daq/t"][()]
        t[7] = t[6]
        replace(h, "daq/t", t)

    for fn, field in ((sync, "/daq/sync"), (time, "/daq/t")):
        e = refused(copy_sample("run_0001.h5", fn), field)
        assert "np." not in str(e) and "array(" not in str(e), str(e)
    assert "found 255" in str(refused(copy_sample("run_0001.h5", sync, out="s.h5"), "/daq/sync"))


def test_duplicate_runs_are_refused_after_the_first(tmp_path, raw_copy):
    import shutil

    from ftbsysid.ingest import load_campaign

    a = raw_copy("run_0001.h5")
    shutil.copyfile(a, tmp_path / "run_0007.h5")                      # the same bytes
    b = tmp_path / "run_0008.h5"
    shutil.copyfile(a, b)
    import h5py

    with h5py.File(b, "r+") as h:                                     # other bytes, same run_id
        h.attrs["operator_notes"] = "second copy"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IngestWarning)
        c = load_campaign(tmp_path)
    assert [r.meta.path for r in c.runs] == [str(a)]
    why = dict(c.bad)
    assert why[str(tmp_path / "run_0007.h5")].endswith(f"file: same content as {a} (a duplicate run)")
    assert ": @run_id: " in why[str(b)] and str(a) in why[str(b)]
