"""Property-based fuzzing of the reader over files derived from valid ones.

Each example copies a valid run (the independent samples in ../shared, or the small
synthetic campaign of tests/conftest.py), applies one to three mutations drawn by
hypothesis, and loads it. The oracle (:func:`outcome`) accepts exactly two endings:

* a :class:`BadRunFile` whose message is one line, starts with the file and names a
  field (``/group/dataset``, ``/group@attr``, ``@attr`` or ``file``);
* a :class:`Run` whose every NaN is explained: a column derived from a channel the
  reader reports as clipped (``meta.masked``), a reported gap in time, or C_l, C_n
  of a run without wind.

Any other exception fails the test, and so does an example slower than the deadline
(a hang). Explicit cases of the same rule, built programmatically, are in
test_fuzz_regressions.py.
"""

from __future__ import annotations

import io
import json
import math
import tempfile
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from ingest_helpers import SAMPLES, mutated, replace

from ftbsysid.ingest import (
    COLUMNS,
    BadRunFile,
    IngestWarning,
    format_inspect,
    inspect_run,
    load,
)
from ftbsysid.ingest.reader import ADC_CHANNELS, STREAM_SPECS, Checker, scan_stream, stream_header
from ftbsysid.ingest.reader.contract import CALIBRATION_COND_MAX, SATURATED_FRACTION
from ftbsysid.ingest.reader.header import daq_calibration, read_root
from ftbsysid.ingest.reader.runfile import check_balance
from ftbsysid.util import safe_json_text
from typer.testing import CliRunner

FUZZ = settings(max_examples=25, deadline=10_000, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow, HealthCheck.data_too_large])

STREAMS = {"daq": ("t", "balance", "pot_phi", "sync"),
           "suspension": ("t", "pot_gamma", "accel", "motor_torque_Nm", "sync"),
           "blowing": ("t", "cmu_right", "cmu_left", "command", "sync")}
GROUPS = ("daq", "suspension", "blowing", "rig", "conditions", "setpoints", "events")
FIELD_START = ("/", "@")


# --------------------------------------------------------------------------- bases


@pytest.fixture(scope="module")
def bases(small_campaign) -> dict[str, Path]:
    """Valid files of every kind, small enough to load in a fraction of a second."""
    out = {"sample_step": SAMPLES / "run_0001.h5", "sample_free": SAMPLES / "run_0002.h5",
           "sample_step2": SAMPLES / "run_0004.h5"}
    for f in sorted(small_campaign.glob("*.h5")):
        with h5py.File(f, "r") as h:
            kind = h.attrs["kind"]
            kind = kind.decode() if isinstance(kind, bytes) else str(kind)
        out.setdefault(f"gen_{kind}", f)
    for k, p in out.items():
        assert p.exists(), f"base file {k} missing: {p}"
    return out


# --------------------------------------------------------------------------- oracle


def _field_ok(e: BadRunFile) -> bool:
    return e.field == "file" or e.field.startswith(FIELD_START) or e.field == "(folder)"


def outcome(path: Path):
    """Load ``path``; return ("refused", error) or ("loaded", run). Anything else raises."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IngestWarning)
        warnings.simplefilter("error", RuntimeWarning)  # numpy noise would mean unguarded NaNs
        try:
            run = load(path)
        except BadRunFile as e:
            msg = str(e)
            assert "\n" not in msg and msg.startswith(f"{path}: "), msg
            assert _field_ok(e), msg
            assert e.reason, msg
            return "refused", e
    check_handled(run)
    return "loaded", run


def check_handled(run) -> None:
    """A loaded run is usable: columns, increasing time, every NaN explained, printable."""
    d = run.data
    assert list(d.columns) == list(COLUMNS)
    t = d["t"].to_numpy()
    assert t.size >= 3 and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)
    gaps = any("gap" in w for w in run.meta.warnings)
    masked = bool(run.meta.masked)
    no_wind = not run.meta.conditions["q_Pa"] > 0
    for c in COLUMNS:
        x = d[c].to_numpy(float)
        if np.all(np.isfinite(x)):
            continue
        if c in ("C_l", "C_n") and no_wind:
            continue
        assert masked or gaps, f"{run.meta.path}: unexplained NaN in {c}: {run.meta.warnings}"
    for lab, m in run.meta.masked.items():
        assert m["n"] > 0 and (m["limit_low"] is not None or m["limit_high"] is not None), m
    assert format_inspect(inspect_run(run))


# --------------------------------------------------------------------------- mutations


def _datasets(h: h5py.File) -> list[str]:
    out: list[str] = []
    h.visititems(lambda n, o: out.append(n) if isinstance(o, h5py.Dataset) else None)
    return sorted(out)


def _attr_owners(h: h5py.File) -> list[tuple[str, str]]:
    out = [("/", k) for k in h.attrs]
    h.visititems(lambda n, o: out.extend((n, k) for k in o.attrs) or None)
    return sorted(out)


def m_delete_group(h, data):
    g = data.draw(st.sampled_from([g for g in GROUPS if g in h]), "group")
    del h[g]


def m_delete_dataset(h, data):
    del h[data.draw(st.sampled_from(_datasets(h)), "dataset")]


def m_delete_attr(h, data):
    obj, k = data.draw(st.sampled_from(_attr_owners(h)), "attr")
    del h[obj].attrs[k]


def m_extra(h, data):
    """Extra groups, datasets and attributes: the contract says they are ignored."""
    where = data.draw(st.sampled_from(["/"] + [g for g in GROUPS if g in h]), "where")
    what = data.draw(st.sampled_from(["group", "dataset", "attr"]), "what")
    name = data.draw(st.sampled_from(["extra", "x_notes", "calib2", "t_backup"]), "name")
    if name in h[where] or name in h[where].attrs:
        return
    if what == "group":
        g = h[where].create_group(name)
        g.attrs["note"] = "added"
        g.create_dataset("v", data=np.arange(5.0))
    elif what == "dataset":
        h[where].create_dataset(name, data=np.full((7, 3), np.nan))
    else:
        h[where].attrs[name] = data.draw(st.sampled_from(["text", 3, np.nan, [1.0, 2.0]]), "value")


def m_wrong_shape(h, data):
    p = data.draw(st.sampled_from(_datasets(h)), "dataset")
    x = h[p][()]
    how = data.draw(st.sampled_from(["shorter", "2d", "transpose", "scalar", "empty"]), "how")
    if how == "shorter" and x.ndim >= 1 and len(x) > 1:
        x = x[: data.draw(st.integers(0, len(x) - 1), "n")]
    elif how == "2d" and x.ndim == 1:
        x = np.stack([x, x], axis=1)
    elif how == "transpose" and x.ndim == 2:
        x = x.T
    elif how == "scalar" and x.ndim >= 1 and len(x):
        x = x[0]
    elif how == "empty":
        x = x[:0]
    replace(h, p, x)


def m_wrong_dtype(h, data):
    p = data.draw(st.sampled_from(_datasets(h)), "dataset")
    x = h[p][()]
    dt = data.draw(st.sampled_from(["int8", "int64", "float16", "bool", "complex64", "S4", "str"]),
                   "dtype")
    try:
        if dt == "str":
            y = np.array([str(v) for v in np.ravel(x)], dtype=object).reshape(np.shape(x))
            attrs = dict(h[p].attrs)
            del h[p]
            d = h.create_dataset(p, data=y, dtype=h5py.string_dtype())
            for k, v in attrs.items():
                d.attrs[k] = v
            return
        with np.errstate(all="ignore"):
            replace(h, p, np.asarray(x).astype(dt))
    except (ValueError, TypeError):
        pass  # that cast does not exist (e.g. strings to numbers): nothing to mutate


def _numeric(h) -> list[str]:
    return [p for p in _datasets(h) if h[p].dtype.kind == "f" and h[p].shape and h[p].shape[0] > 0]


def m_nan_burst(h, data):
    p = data.draw(st.sampled_from(_numeric(h)), "dataset")
    x = h[p][()]
    n = len(x)
    i = data.draw(st.integers(0, n - 1), "at")
    k = data.draw(st.integers(1, max(1, min(50, n - i))), "len")
    x[i:i + k] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]), "value")
    replace(h, p, x)


def m_drop_samples(h, data):
    """A block of samples missing from one computer's record: a gap in time."""
    s = data.draw(st.sampled_from(list(STREAMS)), "stream")
    n = h[f"{s}/t"].shape[0]
    i = data.draw(st.integers(1, n - 2), "at")
    k = data.draw(st.integers(1, max(1, min(n // 4, n - i - 1))), "len")
    for d in STREAMS[s]:
        if f"{s}/{d}" in h:
            x = h[f"{s}/{d}"][()]
            replace(h, f"{s}/{d}", np.concatenate([x[:i], x[i + k:]]))


def m_time_disorder(h, data):
    s = data.draw(st.sampled_from(list(STREAMS)), "stream")
    t = h[f"{s}/t"][()]
    i = data.draw(st.integers(1, len(t) - 2), "at")
    how = data.draw(st.sampled_from(["swap", "repeat", "backwards"]), "how")
    if how == "swap":
        t[i], t[i + 1] = t[i + 1], t[i]
    elif how == "repeat":
        t[i] = t[i - 1]
    else:
        t[i:] -= data.draw(st.floats(1e-4, 5.0), "by")
    replace(h, f"{s}/t", t)


def m_clock_jump(h, data):
    """A computer's clock steps forward mid-run."""
    s = data.draw(st.sampled_from(list(STREAMS)), "stream")
    t = h[f"{s}/t"][()]
    i = data.draw(st.integers(1, len(t) - 1), "at")
    t[i:] += data.draw(st.floats(1e-3, 10.0), "by")
    replace(h, f"{s}/t", t)


def m_sync_stuck(h, data):
    s = data.draw(st.sampled_from(list(STREAMS)), "stream")
    x = h[f"{s}/sync"][()]
    level = data.draw(st.sampled_from([0, 1]), "level")
    frac = data.draw(st.sampled_from([1.0, 0.5, 0.1]), "fraction")
    i = data.draw(st.integers(0, int(len(x) * (1 - frac))), "from")
    x[i:i + int(math.ceil(frac * len(x)))] = level
    replace(h, f"{s}/sync", x)


def _adc(h, data) -> tuple[str, int | None, str]:
    s = data.draw(st.sampled_from(["daq", "suspension"]), "stream")
    return data.draw(st.sampled_from(ADC_CHANNELS[s]), "channel") + (s,)


def m_clip_quantile(h, data):
    """A channel clipped at a value inside its range (an ADC with a smaller span)."""
    ds, col, lab, s = _adc(h, data)
    x = h[f"{s}/{ds}"][()]
    c = x if col is None else x[:, col]
    q = data.draw(st.floats(0.01, 0.99), "quantile")
    v = np.quantile(c, q)
    c[...] = np.minimum(c, v) if data.draw(st.booleans(), "top") else np.maximum(c, v)
    replace(h, f"{s}/{ds}", x)


def m_saturate(h, data):
    """A stretch driven beyond the ADC's full scale: it reads the limit code."""
    ds, col, lab, s = _adc(h, data)
    x = h[f"{s}/{ds}"][()]
    c = x if col is None else x[:, col]
    n = len(c)
    i = data.draw(st.integers(0, n - 10), "at")
    k = data.draw(st.integers(5, max(5, min(n - i, n // 5))), "len")
    lim = np.float32(data.draw(st.sampled_from([10.0 - 20 / 65536, -10.0, 5.0, 2.5]), "limit"))
    if lim > 0:
        lim = max(lim, np.float32(c.max()))
    else:
        lim = min(lim, np.float32(c.min()))
    c[i:i + k] = lim
    replace(h, f"{s}/{ds}", x)


def _set_events(h, keep):
    if "events" not in h:
        return
    t = h["events/t"][()]
    lab = [v.decode() if isinstance(v, bytes) else str(v) for v in h["events/label"][()]]
    sel = [j for j, v in enumerate(lab) if keep(v)]
    del h["events"]
    g = h.create_group("events")
    g.create_dataset("t", data=t[sel] if sel else np.zeros(0))
    g.create_dataset("label", data=np.array([lab[j] for j in sel], dtype=object),
                     dtype=h5py.string_dtype())


def m_events(h, data):
    """No release, no stop, no step event, or no /events at all."""
    how = data.draw(st.sampled_from(["release", "stop", "step", "all", "unknown"]), "drop")
    if how == "all":
        if "events" in h:
            del h["events"]
    elif how == "unknown":
        if "events" in h:
            replace(h, "events/label", np.array([b"Release!"] * h["events/t"].shape[0]))
    else:
        _set_events(h, lambda v: v != how)


def m_step_never(h, data):
    """The command never steps (and the file may not say where the step was)."""
    x = h["blowing/command"][()]
    replace(h, "blowing/command", np.full_like(x, x[0]))
    if data.draw(st.booleans(), "drop event"):
        _set_events(h, lambda v: v != "step")


def m_no_motion(h, data):
    """A free run whose model never moves."""
    replace(h, "daq/pot_phi", np.full_like(h["daq/pot_phi"][()], h["daq/pot_phi"][0]))
    replace(h, "suspension/pot_gamma", np.full_like(h["suspension/pot_gamma"][()],
                                                     h["suspension/pot_gamma"][0]))
    if data.draw(st.booleans(), "drop events"):
        _set_events(h, lambda v: False)


RIG_NAMES = ("S_ref_m2", "b_m", "d_m", "I_Mx_kgm2", "I_My_kgm2", "I_Mz_kgm2", "I_Mxz_kgm2",
             "I_A_kgm2", "k_G_Nm", "k_T_Nm", "C_F_Nms", "D_F_Nms", "model_mass_kg",
             "cg_from_balance_m", "balance_from_pivot_m", "phi_limit_deg", "gamma_limit_deg")
ABSURD = (0.0, -1.0, -1e-9, np.nan, np.inf, -np.inf, 1e300, -1e300, 1e-300, 361.0)


def m_absurd_rig(h, data):
    k = data.draw(st.sampled_from(RIG_NAMES), "constant")
    v = data.draw(st.sampled_from(ABSURD), "value")
    h["rig"].attrs[k] = np.full(3, v) if k.endswith("_m") and k not in ("b_m", "d_m") else v


def m_attr_value(h, data):
    """Any attribute given a value of the wrong type or an absurd number."""
    obj, k = data.draw(st.sampled_from(_attr_owners(h)), "attr")
    h[obj].attrs[k] = data.draw(st.sampled_from(
        ["", "\x1b[31mred\x1b[0m", b"\xff\xfe", -1, 0, np.nan, 1e308, [1, 2, 3],
         np.zeros((2, 2)), np.array([b"a", b"b"])]), "value")


MUTATIONS = {f.__name__[2:]: f for f in (
    m_delete_group, m_delete_dataset, m_delete_attr, m_extra, m_wrong_shape, m_wrong_dtype,
    m_nan_burst, m_drop_samples, m_time_disorder, m_clock_jump, m_sync_stuck, m_clip_quantile,
    m_saturate, m_events, m_step_never, m_no_motion, m_absurd_rig, m_attr_value)}


def apply(base: Path, dst: Path, data, names) -> Path:
    def fn(h):
        for nm in names:
            MUTATIONS[nm](h, data)
    return mutated(base, dst, fn)


# --------------------------------------------------------------------------- properties


BASE_NAMES = ["sample_step", "sample_free", "sample_step2", "gen_static", "gen_step", "gen_free",
              "gen_wind_off"]


@FUZZ
@given(data=st.data())
def test_any_mutations_end_in_a_clear_error_or_a_handled_run(bases, data):
    base = bases[data.draw(st.sampled_from(BASE_NAMES), "base")]
    names = data.draw(st.lists(st.sampled_from(sorted(MUTATIONS)), min_size=1, max_size=3),
                      "mutations")
    with tempfile.TemporaryDirectory() as d:
        outcome(apply(base, Path(d) / "fuzz.h5", data, names))


@settings(FUZZ, max_examples=40)
@given(data=st.data(), name=st.sampled_from(sorted(MUTATIONS)))
def test_each_mutation_alone(bases, data, name):
    base = bases[data.draw(st.sampled_from(BASE_NAMES), "base")]
    with tempfile.TemporaryDirectory() as d:
        outcome(apply(base, Path(d) / "fuzz.h5", data, [name]))


@settings(FUZZ, max_examples=15)
@given(data=st.data())
def test_extras_are_ignored(bases, data):
    """Extra groups, datasets and attributes never change what is read (the contract)."""
    name = data.draw(st.sampled_from(["sample_free", "gen_static", "gen_step"]), "base")
    ref = load_quiet(bases[name])
    with tempfile.TemporaryDirectory() as d:
        p = apply(bases[name], Path(d) / "extra.h5", data, ["extra"] * data.draw(st.integers(1, 4)))
        kind, run = outcome(p)
        assert kind == "loaded", run
        assert run.data.equals(ref.data)


@settings(FUZZ, max_examples=20)
@given(data=st.data())
def test_saturated_stretch_is_masked_and_reported(bases, data):
    """A stretch at the ADC's limit is found exactly: that many samples, that channel."""
    name = data.draw(st.sampled_from(["sample_step", "sample_free", "gen_static", "gen_free"]), "base")
    ds, col, lab, s = _adc(None, data)
    with h5py.File(bases[name], "r") as h:
        c = h[f"{s}/{ds}"][()]
        c = c if col is None else c[:, col]
    n = len(c)
    # well inside the kept interval (the recordings are trimmed to their common part)
    i = data.draw(st.integers(n // 5, n // 2), "at")
    k = data.draw(st.integers(5, n // 5), "len")
    lim = np.float32(max(10.0 - 20 / 65536, float(c.max()))) if data.draw(st.booleans(), "top") \
        else np.float32(min(-10.0, float(c.min())))

    def fn(h):
        x = h[f"{s}/{ds}"][()]
        if col is None:
            x[i:i + k] = lim
        else:
            x[i:i + k, col] = lim
        replace(h, f"{s}/{ds}", x)

    with tempfile.TemporaryDirectory() as d:
        kind, run = outcome(mutated(bases[name], Path(d) / "sat.h5", fn))
    assert kind == "loaded", run
    assert set(run.meta.masked) == {lab}, run.meta.masked
    m = run.meta.masked[lab]
    assert m["n"] == k
    assert (m["limit_high"] if lim > 0 else m["limit_low"]) == float(lim)
    assert any(lab in w and "ADC limit" in w for w in run.meta.warnings)
    # the samples that depend on the channel are NaN in that stretch, and only around it
    col_out = {"pot_phi": "phi", "pot_gamma": "gamma", "accel": "gamma_dd", "balance": "Mx"}[ds]
    bad = ~np.isfinite(run.data[col_out].to_numpy())
    assert bad.any()
    tb = run.data["t"].to_numpy()[bad]
    assert m["t_first"] - 0.01 <= tb.min() and tb.max() <= m["t_last"] + 0.06
    assert np.isfinite(run.data["cmu_command"]).all()


def load_quiet(p):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IngestWarning)
        return load(p)


@pytest.mark.parametrize("name", BASE_NAMES)
def test_valid_files_report_no_clipping(bases, name):
    """No false alarm on valid files of two independent simulations."""
    run = load_quiet(bases[name])
    assert run.meta.masked == {}
    assert np.isfinite(run.data.drop(columns=["C_l", "C_n"]).to_numpy(float)).all()


@settings(FUZZ, max_examples=15)
@given(data=st.data())
def test_truncated_and_zero_byte_files(bases, data):
    base = bases[data.draw(st.sampled_from(BASE_NAMES), "base")]
    raw = base.read_bytes()
    cut = data.draw(st.one_of(st.just(0), st.integers(1, 2048), st.integers(1, len(raw) - 1)), "cut")
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "trunc.h5"
        p.write_bytes(raw[:cut])
        kind, e = outcome(p)
        if cut == 0:
            assert kind == "refused" and e.field == "file" and "0 bytes" in e.reason


@settings(FUZZ, max_examples=15)
@given(data=st.data())
def test_clock_jump_mid_run_is_refused(bases, data):
    """A clock that steps forward mid-run is refused, naming the computer's sync line:
    its data would otherwise sit at the wrong time from there on."""
    from ftbsysid.ingest import ClockSyncError

    name = data.draw(st.sampled_from(["sample_step", "sample_free", "gen_static", "gen_free"]), "base")
    s = data.draw(st.sampled_from(list(STREAMS)), "stream")
    frac = data.draw(st.floats(0.2, 0.7), "at")
    jump = data.draw(st.floats(0.02, 0.25), "by")

    def fn(h):
        t = h[f"{s}/t"][()]
        t[int(frac * len(t)):] += jump
        replace(h, f"{s}/t", t)

    with tempfile.TemporaryDirectory() as d:
        kind, e = outcome(mutated(bases[name], Path(d) / "jump.h5", fn))
    assert kind == "refused" and isinstance(e, ClockSyncError), e
    assert e.field in ("/suspension/sync", "/blowing/sync")


# --------------------------------------------------------------------------- broken balance and metadata text
#
# The oracle of these properties, as for the rest: a refusal naming the file, the group and
# the field on one line, or a read whose numbers are those of the unbroken file (exactly
# where the corruption does not touch them). Most examples call the reader's own checks on
# files held in memory (milliseconds each); fewer load whole corrupted copies, and a few go
# through the command line.

MANY = settings(FUZZ, max_examples=650, deadline=2_000)
CHANNELS6 = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
FAKE = "fuzz.h5"


def _sample_cal() -> np.ndarray:
    with h5py.File(SAMPLES / "run_0001.h5", "r") as h:
        return np.asarray(h["daq/balance"].attrs["calibration"], float)


BASE_CAL = _sample_cal()
BASE_COND = float(np.linalg.cond(BASE_CAL))


def corrupt_calibration(data) -> tuple[np.ndarray, bool | None]:
    """A corrupted copy of the sample's calibration and whether the reader must refuse it
    (None: the corruption's outcome rests on the condition number alone)."""
    c = BASE_CAL.copy()
    how = data.draw(st.sampled_from(["zero", "row", "column", "combination", "scale_sv", "scale_all",
                                     "permute", "perturb"]), "how")
    i, j = data.draw(st.integers(0, 5), "i"), data.draw(st.integers(0, 5), "j")
    if how == "zero":
        return np.zeros((6, 6)), True
    if how == "row":
        c[i] = 0.0 if data.draw(st.booleans(), "zero row") else c[(i + 1) % 6]
        return c, True
    if how == "column":
        c[:, j] = 0.0
        return c, True
    if how == "combination":
        a, b = data.draw(st.floats(-3, 3), "a"), data.draw(st.floats(-3, 3), "b")
        c[i] = a * c[(i + 1) % 6] + b * c[(i + 2) % 6]
        return c, True
    if how == "scale_sv":
        k = data.draw(st.floats(0.0, 14.0), "decades")
        u, s, vt = np.linalg.svd(c)
        s[-1] *= 10.0 ** -k
        return (u * s) @ vt, None
    if how == "scale_all":
        return c * 10.0 ** data.draw(st.floats(-4, 4), "decades"), False
    if how == "permute":
        return c[list(data.draw(st.permutations(range(6)), "order"))], False
    return c * (1 + data.draw(st.floats(-1e-3, 1e-3), "rel")), False


def _daq_group(h: h5py.File, cal: np.ndarray, volts: np.ndarray | None = None) -> h5py.Group:
    """A minimal ``/daq`` group: balance with its attributes, pot_phi, t and sync."""
    n = 2 if volts is None else len(volts)
    g = h.create_group("daq")
    g.attrs["rate_hz"] = 1000.0
    g.create_dataset("t", data=np.arange(n) / 1000.0)
    b = g.create_dataset("balance", data=np.zeros((n, 6), np.float32) if volts is None else volts)
    b.attrs["channels"] = np.array([c.encode() for c in CHANNELS6])
    b.attrs["calibration"] = cal
    b.attrs["zero_volts"] = np.zeros(6)
    p = g.create_dataset("pot_phi", data=np.linspace(-1, 1, n).astype(np.float32))
    p.attrs["deg_per_volt"] = 10.0
    p.attrs["zero_volts"] = 0.0
    g.create_dataset("sync", data=(np.arange(n) // 37 % 2).astype(np.uint8))
    return g


def _assert_named(e: BadRunFile, field: str) -> None:
    msg = str(e)
    assert "\n" not in msg and msg.startswith(f"{FAKE}: {field}: ") and e.reason, msg
    assert "np." not in msg, msg


@MANY
@given(data=st.data())
def test_calibration_corruption_is_refused_or_read_exactly(data):
    """Rank, conditioning, zeros: refused naming /daq/balance@calibration exactly when the
    matrix cannot give loads (rank < 6 or condition number above the bound), else read
    back bit for bit."""
    cal, must_refuse = corrupt_calibration(data)
    cond = float(np.linalg.cond(cal)) if np.any(cal) else np.inf
    if must_refuse is None:
        # a matrix near the bound is either side of it by rounding: no claim there
        assume(abs(np.log10(cond) - np.log10(CALIBRATION_COND_MAX)) > 1e-3)
        must_refuse = cond > CALIBRATION_COND_MAX
    assert must_refuse == (not np.any(cal) or np.linalg.matrix_rank(cal) < 6 or cond > CALIBRATION_COND_MAX)
    with h5py.File(io.BytesIO(), "w") as h:
        g = _daq_group(h, cal)
        try:
            got = daq_calibration(Checker(FAKE), g)
        except BadRunFile as e:
            assert must_refuse, (str(e), cond)
            _assert_named(e, "/daq/balance@calibration")
            return
    assert not must_refuse, cond
    assert np.array_equal(got["balance"]["calibration"], cal)


def _volts(data, n: int) -> tuple[np.ndarray, list[str]]:
    """Quantised noisy bridge outputs with each channel ok, dead, saturated (most of the
    run at the ADC limit) or clipped over a short stretch; and what each channel is."""
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), "seed"))
    q = 20.0 / 65536
    v = np.round(rng.normal(0.0, 0.01, (n, 6)) / q) * q
    states = data.draw(st.lists(st.sampled_from(["ok", "ok", "dead", "saturated", "stretch"]), min_size=6,
                                max_size=6), "states")
    if data.draw(st.integers(0, 9), "all dead") == 0:
        states = ["dead"] * 6
    for j, s in enumerate(states):
        lim = 10.0 - q if data.draw(st.booleans(), "top") else -10.0
        if s == "dead":
            v[:, j] = data.draw(st.sampled_from([0.0, 0.125, lim, -3.5]), "at")
        elif s in ("saturated", "stretch"):
            frac = data.draw(st.floats(SATURATED_FRACTION + 0.02, 0.98) if s == "saturated"
                             else st.floats(0.02, SATURATED_FRACTION - 0.05), "fraction")
            k = max(5, int(frac * n))
            i = data.draw(st.integers(0, n - k), "from")
            v[i:i + k, j] = lim
    return v.astype(np.float32), states


@MANY
@given(data=st.data())
def test_balance_corruption_is_refused_or_masked(data):
    """A dead balance (all six bridges constant), a dead bridge or a saturated one is
    refused naming /daq/balance or that bridge; a short clipped stretch is read, and the
    reader reports exactly its samples."""
    n = 400
    volts, states = _volts(data, n)
    with h5py.File(io.BytesIO(), "w") as h:
        _daq_group(h, BASE_CAL, volts)
        c = Checker(FAKE)
        g, rate, nn = stream_header(c, h, "daq", STREAM_SPECS["daq"])
        info = scan_stream(c, g, "daq", rate, nn, STREAM_SPECS["daq"])
        try:
            check_balance(c, info, BASE_CAL)
        except BadRunFile as e:
            if all(s == "dead" for s in states):
                _assert_named(e, "/daq/balance")
            else:
                j = next(j for j, s in enumerate(states) if s in ("dead", "saturated"))
                _assert_named(e, f"/daq/balance[{CHANNELS6[j]}]")
            return
    assert all(s in ("ok", "stretch") for s in states), states
    for j, s in enumerate(states):
        lab = f"/daq/balance[{CHANNELS6[j]}]"
        if s == "stretch":
            lim = volts[:, j].max() if info.clip[lab]["hi"] is not None else volts[:, j].min()
            assert info.clip[lab]["n"] == int(np.sum(volts[:, j] == lim)), info.clip[lab]
        else:
            assert lab not in info.clip


#: Any text but surrogates (which UTF-8, and so HDF5, cannot hold) and NUL (which an
#: HDF5 string cannot hold): every other Unicode category, controls and bidi overrides too.
TEXT = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=30)


def _root_attrs() -> dict:
    with h5py.File(SAMPLES / "run_0001.h5", "r") as h:
        return dict(h.attrs)


BASE_ROOT = _root_attrs()
BASE_DOC: dict = {}


def _base_doc() -> dict:
    if not BASE_DOC:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IngestWarning)
            BASE_DOC.update(inspect_run(load(SAMPLES / "run_0001.h5")))
    return BASE_DOC


@settings(MANY, max_examples=700)
@given(field=st.sampled_from(["run_id", "operator_notes", "started_utc"]), text=TEXT, as_bytes=st.booleans())
def test_metadata_text_is_kept_and_printed_on_its_line(field, text, as_bytes):
    """Any text in run_id, operator_notes or started_utc is read exactly (only an empty
    run_id is refused, naming @run_id); printed, it stays on its line with every
    unprintable character escaped, and the JSON keeps it."""
    with h5py.File(io.BytesIO(), "w") as h:
        for k, v in BASE_ROOT.items():
            h.attrs[k] = v
        h.attrs[field] = text.encode("utf-8") if as_bytes else text
        c = Checker(FAKE)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", IngestWarning)  # an unparsed start time
                root = read_root(c, h)
        except BadRunFile as e:
            assert field == "run_id" and not text.strip(), str(e)
            _assert_named(e, "@run_id")
            return
    assert root[field] == text
    assert all(root[k] == BASE_ROOT[k].decode() if isinstance(BASE_ROOT[k], bytes) else True
               for k in ("kind", "run_id") if k != field)
    base = _base_doc()
    doc = {**base, field: text, "warnings": list(base["warnings"]) + c.warnings}
    ref = format_inspect({**base, "operator_notes": "x", "warnings": doc["warnings"]})
    out = format_inspect(doc)
    n_ref = len(ref.split("\n")) - (0 if field != "operator_notes" or text else 1)
    assert len(out.split("\n")) == n_ref
    assert all(ch.isprintable() for ch in out.replace("\n", "")), repr(out)
    js = safe_json_text(json.dumps(doc, ensure_ascii=False))
    assert all(ch.isprintable() for ch in js.replace("\n", "")) and json.loads(js)[field] == text


REFS: dict = {}


def _ref(path: Path):
    if path not in REFS:
        REFS[path] = load_quiet(path)
    return REFS[path]


def _file_corruption(h, data) -> tuple[str, str | None]:
    """Corrupt a real file's calibration, balance or text; return (kind, the field a
    refusal must name, or None when the file must be read)."""
    kind = data.draw(st.sampled_from(["calibration", "dead_all", "dead_one", "saturate", "text"]), "kind")
    b = h["daq/balance"]
    if kind == "calibration":
        cal, refuse = corrupt_calibration(data)
        b.attrs["calibration"] = cal
        cond = float(np.linalg.cond(cal)) if np.any(cal) else np.inf
        assume(refuse is not None or abs(np.log10(cond) - 6) > 1e-3)
        return kind, "/daq/balance@calibration" if (refuse or (refuse is None and cond > 1e6)) else None
    if kind == "text":
        h.attrs[data.draw(st.sampled_from(["operator_notes", "started_utc"]), "field")] = data.draw(TEXT, "text")
        return kind, None
    x = b[()]
    j = data.draw(st.integers(0, 5), "bridge")
    if kind == "dead_all":
        x[:] = x[0]
    elif kind == "dead_one":
        x[:, j] = x[0, j]
    else:
        x[: int(0.8 * len(x)), j] = max(np.float32(10.0 - 20 / 65536), x[:, j].max())
    replace(h, "daq/balance", x)
    return kind, "/daq/balance" if kind == "dead_all" else f"/daq/balance[{CHANNELS6[j]}]"


@settings(FUZZ, max_examples=100)
@given(data=st.data())
def test_corrupted_real_files_refused_or_numbers_unchanged(bases, data):
    """The same corruptions in whole files: a refusal naming the field, or a run whose
    numbers are the unbroken file's (all of them after a text change; all but the loads
    after an accepted calibration)."""
    name = data.draw(st.sampled_from(["sample_step", "sample_free", "gen_static", "gen_step"]), "base")
    found: dict = {}

    def fn(h):
        found["kind"], found["field"] = _file_corruption(h, data)

    with tempfile.TemporaryDirectory() as d:
        kind, res = outcome(mutated(bases[name], Path(d) / "fuzz.h5", fn))
    if found["field"] is not None:
        assert kind == "refused" and res.field == found["field"], (found, res)
        return
    assert kind == "loaded", (found, res)
    ref = _ref(bases[name]).data
    same = list(ref.columns) if found["kind"] == "text" else \
        [c for c in ref.columns if c not in ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "M_phi", "M_gamma", "C_l", "C_n")]
    assert res.data[same].equals(ref[same])


@settings(FUZZ, max_examples=25, deadline=30_000)
@given(data=st.data())
def test_command_line_on_corrupted_files(bases, data):
    """Through the command line: exit 2 with one line naming the file and the field, or
    exit 0 with one run read, never anything else."""
    from ftbsysid.cli import app

    found: dict = {}

    def fn(h):
        found["kind"], found["field"] = _file_corruption(h, data)

    with tempfile.TemporaryDirectory() as d:
        p = mutated(bases["sample_step"], Path(d) / "fuzz.h5", fn)
        r = CliRunner().invoke(app, ["inspect", str(p)])
    if found["field"] is not None:
        lines = r.output.strip().splitlines()
        assert r.exit_code == 2 and len(lines) == 1, r.output
        assert lines[0].startswith(f"error: {p}: {found['field']}: "), lines
    else:
        assert r.exit_code == 0 and "1 run(s) read" in r.output, r.output
        assert all(ch.isprintable() for ch in r.output.replace("\n", "")), repr(r.output)
