"""Hostile use of the command line: outputs that must not be written, broken balances,
duplicate runs, bad side inputs and options, file text that would break the terminal.

Every refusal is exit 2 and one line (``error: ...``) naming the file and why, and comes
before any computation (the fits are replaced by a function that fails the test).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from ftbsysid.cli import EXIT_BAD_INPUT, EXIT_FAILED, app

runner = CliRunner()
#: ``shared/reference/samples`` beside the repository or beside a folder holding it (worktrees).
SAMPLES = next((d / "shared" / "reference" / "samples" for d in Path(__file__).resolve().parents
                if (d / "shared" / "reference" / "samples").is_dir()), Path("shared/reference/samples"))


def _one_error(r, *words: str) -> str:
    """The one line of a refusal: exit 2, no traceback, naming every word."""
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    assert "Traceback" not in r.output and len(lines) == 1, r.output
    assert lines[0].startswith("error: "), lines
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert "np." not in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def samples(tmp_path) -> Path:
    """The sample run logs, copied (writable) into tmp_path/samples."""
    d = tmp_path / "samples"
    d.mkdir()
    for p in sorted(SAMPLES.glob("*.h5")):
        shutil.copyfile(p, d / p.name)
    return d


@pytest.fixture
def no_fits(monkeypatch):
    """Any fit or database build fails the test: a refusal must come before the work."""
    from ftbsysid.fits.free import FreeFit
    from ftbsysid.fits.step import StepFit

    def boom(*a, **k):
        raise AssertionError("computed before the inputs and outputs were checked")

    monkeypatch.setattr(StepFit, "fit", boom)
    monkeypatch.setattr(FreeFit, "fit", boom)
    monkeypatch.setattr("ftbsysid.fits.static.build_static_database", boom)
    monkeypatch.setattr("ftbsysid.ingest.load_campaign", boom)


def _sha(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.h5"))}


# --------------------------------------------------------------------------- outputs


def test_output_onto_a_run_log_not_named_as_input(samples, no_fits):
    before = _sha(samples)
    r = runner.invoke(app, ["fit-step", str(samples / "run_0001.h5"), "--json", str(samples / "run_0004.h5")])
    _one_error(r, "run_0004.h5", "run log", "not overwritten")
    assert _sha(samples) == before


@pytest.mark.parametrize("content,ok", [(b"my notes, not a result\n", False), (b'{"a": 1}\n', False),
                                        (b"<html><title>mine</title></html>", False),
                                        (b'{"schema": "ftbsysid.fit/1"}\n', True), (b"", True)])
def test_only_files_the_toolkit_wrote_are_replaced(tmp_path, content, ok):
    from ftbsysid.util import BadOutput, check_outputs

    out = tmp_path / "out.json"
    out.write_bytes(content)
    if ok:
        check_outputs([out], [])
    else:
        with pytest.raises(BadOutput, match="not written by ftbsysid"):
            check_outputs([out], [])


def test_toolkit_html_and_database_are_recognised(tmp_path):
    from ftbsysid.util import BadOutput, check_outputs

    html = tmp_path / "r.html"
    html.write_text("<!DOCTYPE html>\n<html>\n<head>\n<meta charset='utf-8'>\n<title>ftbsysid report: x</title>")
    db = tmp_path / "static.h5"
    with h5py.File(db, "w") as f:
        f.attrs["format"] = "ftbsysid.static/1"
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "someone-else"
    check_outputs([html, db], [])
    with pytest.raises(BadOutput, match="HDF5 file this toolkit did not write"):
        check_outputs([other], [])
    with pytest.raises(BadOutput, match="given twice"):
        check_outputs([html, tmp_path / "." / "r.html"], [])


@pytest.mark.parametrize("opt,under", [("--json", "run_0001.h5"), ("--report", "out.json")])
def test_output_under_a_regular_file(samples, no_fits, opt, under):
    (samples / "out.json").write_text('{"schema": "ftbsysid.fit/1"}')
    r = runner.invoke(app, ["fit-step", str(samples / "run_0001.h5"), opt, str(samples / under / "x.out")])
    _one_error(r, under, "is a file, not a folder")


def test_read_only_folder_is_named(samples, no_fits, monkeypatch, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m, *a, **k: False if Path(p) == ro else real(p, m))
    r = runner.invoke(app, ["fit-step", str(samples / "run_0001.h5"), "--json", str(ro / "step.json")])
    line = _one_error(r, f"folder {ro} is not writable")
    assert ".tmp" not in line


# --------------------------------------------------------------------------- side inputs and options


def _bad_blowing(tmp_path: Path, what: str) -> Path:
    if what == "hdf5":
        return SAMPLES / "run_0001.h5"
    if what == "folder":
        return tmp_path
    p = tmp_path / f"{what}.json"
    p.write_text({"list": "[1, 2]", "string": '{"tau_l": "fast"}', "nested": '{"parameters": {"tau_n": {"value": "x"}}}',
                  "empty": "{}", "negative": '{"tau_l": -0.01}'}[what])
    return p


@pytest.mark.parametrize("what,words", [("hdf5", ["HDF5"]), ("folder", ["folder"]), ("list", ["JSON object", "list"]),
                                        ("string", ["tau_l", "expected a number"]),
                                        ("nested", ["parameters.tau_n.value", "string"]),
                                        ("empty", ["no tau_l or tau_n"]), ("negative", ["tau_l", "> 0"])])
def test_fit_free_blowing_side_input(small_campaign, tmp_path, no_fits, what, words):
    p = _bad_blowing(tmp_path, what)
    r = runner.invoke(app, ["fit-free", str(small_campaign), "--blowing", str(p), "-q"])
    _one_error(r, str(p), *words)


def test_fit_free_static_side_input(small_campaign, tmp_path, no_fits):
    js = tmp_path / "static.json"
    js.write_text('{"schema": "ftbsysid.fit/1"}')
    _one_error(runner.invoke(app, ["fit-free", str(small_campaign), "--static", str(js), "-q"]), "static.json", "not an HDF5")
    run = SAMPLES / "run_0001.h5"
    _one_error(runner.invoke(app, ["fit-free", str(small_campaign), "--static", str(run), "-q"]), "@format", "run log")


@pytest.mark.parametrize("args,words", [(["--outputs", "bogus"], ["--outputs", "bogus"]), (["--outputs", ","], ["--outputs"]),
                                        (["--starts", "0"], ["--starts must be >= 1, got 0"]),
                                        (["--bootstrap", "-1"], ["--bootstrap must be >= 0, got -1"]),
                                        (["--seed", "-3"], ["--seed"]), (["--workers", "0"], ["--workers"])])
def test_fit_free_bad_options(small_campaign, no_fits, args, words):
    _one_error(runner.invoke(app, ["fit-free", str(small_campaign), *args, "-q"]), *words)


def test_gap_fit_and_params_side_inputs(small_campaign, tmp_path, no_fits):
    bad = tmp_path / "fit.json"
    bad.write_text('{"parameters": {"C_pd": "big"}}')
    _one_error(runner.invoke(app, ["gap", str(small_campaign), "--fit", str(bad), "-q"]), "parameters.C_pd", "number")
    _one_error(runner.invoke(app, ["gap", str(small_campaign), "--fit", str(tmp_path), "-q"]), "folder")
    _one_error(runner.invoke(app, ["gap", str(small_campaign), "--folds", "0", "-q"]), "--folds")
    r = runner.invoke(app, ["datasets", "make", str(tmp_path / "out"), "--params", str(SAMPLES / "run_0001.h5")])
    _one_error(r, "run_0001.h5", "HDF5")
    _one_error(runner.invoke(app, ["datasets", "make", str(tmp_path / "o2"), "--seed", "-1"]), "--seed")


# --------------------------------------------------------------------------- broken balance, duplicates


def _rank5(h):
    c = h["daq/balance"].attrs["calibration"]
    c[5] = c[4] + c[3]
    h["daq/balance"].attrs["calibration"] = c


def _dead(h):
    b = h["daq/balance"][()]
    b[:] = b[0]
    attrs = dict(h["daq/balance"].attrs)
    del h["daq/balance"]
    d = h.create_dataset("daq/balance", data=b)
    for k, v in attrs.items():
        d.attrs[k] = v


@pytest.mark.parametrize("how,field", [("rank5", "/daq/balance@calibration: singular (rank 5"),
                                       ("zero", "/daq/balance@calibration: all zero"),
                                       ("dead", "/daq/balance: dead balance")])
def test_broken_balance_is_an_error_for_every_command(samples, how, field):
    fn = {"rank5": _rank5, "dead": _dead,
          "zero": lambda h: h["daq/balance"].attrs.__setitem__("calibration", np.zeros((6, 6)))}[how]
    for p in samples.glob("*.h5"):
        with h5py.File(p, "r+") as h:
            fn(h)
    r = runner.invoke(app, ["fit-step", str(samples / "run_0001.h5"), "-q"])
    _one_error(r, "run_0001.h5", field)
    # a campaign goes on without the refused files: here none is left, and nothing is computed
    r = runner.invoke(app, ["static", str(samples), "-o", str(samples.parent / "db.h5"), "-q"])
    lines = r.output.strip().splitlines()
    assert r.exit_code == EXIT_BAD_INPUT and "Traceback" not in r.output, r.output
    assert sum(ln.startswith("skipped: ") and field in ln for ln in lines) == 5, lines
    assert lines[-1].startswith("error: ") and not (samples.parent / "db.h5").exists()


@pytest.mark.slow
def test_duplicate_run_is_skipped_and_the_sigma_unchanged(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    for d in (one, two):
        d.mkdir()
        for n in ("run_0001.h5", "run_0004.h5"):
            shutil.copyfile(SAMPLES / n, d / n)
    shutil.copyfile(SAMPLES / "run_0004.h5", two / "run_0009.h5")        # same content
    shutil.copyfile(SAMPLES / "run_0001.h5", two / "run_0010.h5")        # same run_id, other bytes
    with h5py.File(two / "run_0010.h5", "r+") as h:
        h.attrs["operator_notes"] = "copied again"
    sig = {}
    for d in (one, two):
        r = runner.invoke(app, ["fit-step", str(d), "--json", str(d / "step.json"), "-q"])
        assert r.exit_code == 0, r.output
        sig[d.name] = json.loads((d / "step.json").read_text())["parameters"]["tau_l"]
        skipped = [ln for ln in r.output.splitlines() if ln.startswith("skipped: ")]
        assert len(skipped) == (0 if d is one else 2), r.output
    assert sig["one"] == sig["two"]
    assert any("same content as" in ln for ln in skipped) and any("@run_id" in ln for ln in skipped)


# --------------------------------------------------------------------------- text from the files


HOSTILE_ID = "step\nINJECTED\u202eevil\ttab"


@pytest.mark.filterwarnings("ignore:Glyph .* missing from font")  # the figures draw the id as it is
def test_newline_and_bidi_in_run_id_are_escaped(samples, tmp_path):
    p = samples / "run_0001.h5"
    with h5py.File(p, "r+") as h:
        h.attrs["run_id"] = HOSTILE_ID
        h.attrs["operator_notes"] = "line one\nline two \u2066x\u2069 \u200f"
    r = runner.invoke(app, ["inspect", str(p)])
    assert r.exit_code == 0, r.output
    assert not any(ln.startswith(("INJECTED", "line two")) for ln in r.output.splitlines()), r.output
    assert "\u202e" not in r.output and "\u2066" not in r.output and "\u200f" not in r.output
    assert "step\\x0aINJECTED\\u202eevil\\x09tab" in r.output
    out = runner.invoke(app, ["inspect", str(p), "--json"]).output
    assert "\u202e" not in out and "\u2066" not in out
    doc = json.loads(out)
    assert doc["runs"][0]["run_id"] == HOSTILE_ID          # escaped for the terminal, not lost
    html = tmp_path / "step.html"
    r = runner.invoke(app, ["fit-step", str(p), "--report", str(html)])
    assert r.exit_code in (0, EXIT_FAILED), r.output
    assert not any(ln.startswith("INJECTED") for ln in r.output.splitlines()), r.output
    assert "\u202e" not in r.output and "step\\x0aINJECTED" in r.output
    text = html.read_text(encoding="utf-8")
    assert "\u202e" not in text and "\\u202e" in text


def test_static_without_derivatives_exits_1_and_writes(samples, tmp_path):
    """The samples' one static run sweeps phi only: the holds do not span gamma."""
    out, js = tmp_path / "db.h5", tmp_path / "s.json"
    r = runner.invoke(app, ["static", str(samples), "-o", str(out), "--json", str(js), "-q"])
    assert r.exit_code == EXIT_FAILED, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: static: no value for C_phi, C_gamma, D_phi, D_gamma")
    assert "do not span gamma" in lines[0]
    assert out.exists() and json.loads(js.read_text())["schema"].startswith("ftbsysid")


# --------------------------------------------------------------------------- the probe


PROBE = [
    ["inspect", "{d}"], ["inspect", "{d}/run_0002.h5", "--json"],
    ["static", "{d}", "-o", "{d}/run_0003.h5"], ["static", "{d}", "--json", "{d}/run_0005.h5"],
    ["static", "{d}", "-o", "{d}/static.h5", "-q"],
    ["fit-step", "{d}/run_0001.h5", "--json", "{d}/run_0004.h5"],
    ["fit-step", "{d}", "--report", "{d}/run_0001.h5/x.html"],
    ["fit-step", "{d}/run_0001.h5", "{d}/run_0001.h5", "--json", "{d}/step.json", "-q"],
    ["fit-free", "{d}", "--blowing", "{d}/run_0004.h5", "--json", "{d}/run_0002.h5"],
    ["fit-free", "{d}", "--static", "{d}/step.json"], ["fit-free", "{d}", "--outputs", ","],
    ["report", "{d}", "-o", "{d}/run_0002.h5"], ["gap", "{d}", "--fit", "{d}/run_0001.h5"],
    ["gap", "{d}", "--json", "{d}/run_0005.h5"], ["control", "{d}/run_0001.h5"],
    ["control", "{d}/step.json", "--json", "{d}/run_0003.h5"],
    ["datasets", "make", "{d}"], ["datasets", "make", "{d}", "--overwrite"],
    ["datasets", "make", "{d}/x", "--params", "{d}/run_0001.h5"],
]


def test_probe_leaves_the_run_logs_unchanged(samples):
    """Every command of the probe (misuses of outputs and side inputs) leaves each sample
    run log's sha256 as it was; none ends in a traceback."""
    before = _sha(samples)
    assert len(before) == 5
    for cmd in PROBE:
        r = runner.invoke(app, [a.format(d=samples) for a in cmd])
        assert r.exit_code in (0, 1, 2), (cmd, r.output)
        assert r.exception is None or isinstance(r.exception, SystemExit), (cmd, r.output, r.exception)
        after = _sha(samples)
        assert {k: after.get(k) for k in before} == before, cmd


# --------------------------------------------------------------------------- the README's examples


def _readme_lines() -> set[str]:
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    part = text[text.index("## Exit codes"):text.index("## Python API")]
    return {ln.strip().strip("`") for ln in part.splitlines() if ln.strip()} | \
        {m for ln in part.splitlines() for m in ln.split("`") if m.startswith(("error: ", "skipped: "))}


def test_readme_error_examples_are_what_the_code_prints(tmp_path, monkeypatch):
    """Each error line quoted in the README's exit-code section, produced by the code."""
    monkeypatch.chdir(tmp_path)
    readme = _readme_lines()

    def cal(h, c):
        h["daq/balance"].attrs["calibration"] = c

    def mz(h):
        b = h["daq/balance"][()]
        b[:, 5] = 0.125
        del h["daq/balance"]
        d = h.create_dataset("daq/balance", data=b)
        with h5py.File(SAMPLES / "run_0001.h5", "r") as src:
            for k, v in src["daq/balance"].attrs.items():
                d.attrs[k] = v

    c5 = np.eye(6)
    c5[5] = c5[4] + c5[3]
    got = []
    for fn in (lambda h: cal(h, np.eye(6)[:, :5]), lambda h: cal(h, c5), mz):
        shutil.copyfile(SAMPLES / "run_0001.h5", "run_0007.h5")
        with h5py.File("run_0007.h5", "r+") as h:
            fn(h)
        got.append(runner.invoke(app, ["inspect", "run_0007.h5"]))
    for n in ("run_0001.h5", "run_0004.h5"):
        shutil.copyfile(SAMPLES / n, n)
    got.append(runner.invoke(app, ["fit-step", "run_0001.h5", "--json", "run_0004.h5"]))
    Path("step.json").write_text('{"parameters": {"tau_l": "forty ms"}}')
    Path("day1").mkdir()
    got.append(runner.invoke(app, ["fit-free", "day1", "--blowing", "step.json"]))
    got.append(runner.invoke(app, ["fit-free", "day1", "--starts", "0"]))
    for r in got:
        line = _one_error(r)
        assert line in readme, line
    shutil.copyfile(SAMPLES / "run_0004.h5", "day1/run_0004.h5")
    shutil.copyfile(SAMPLES / "run_0004.h5", "day1/run_0009.h5")
    r = runner.invoke(app, ["fit-step", "day1", "-q"])
    assert r.exit_code == 0 and r.output.strip() in readme, r.output
