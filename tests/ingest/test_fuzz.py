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

import math
import tempfile
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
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
from ftbsysid.ingest.reader import ADC_CHANNELS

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
