"""Outputs are atomic, inputs are never overwritten, file text reaches a terminal escaped,
and a campaign with a bad file is processed without it.

Ctrl-C is simulated by raising KeyboardInterrupt inside the writers.
"""

from __future__ import annotations

import json
import os
import shutil
import stat

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from ftbsysid.util import (
    OutputIsInput,
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    check_outputs,
    safe_json_text,
    safe_text,
)
from ftbsysid.cli import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, app

runner = CliRunner()


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


class _Interrupting:
    """A file object that writes part of the data, then gets Ctrl-C."""

    def __init__(self, f):
        self.f = f

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()

    def write(self, data):
        self.f.write(data[: len(data) // 2])
        self.f.flush()
        raise KeyboardInterrupt


def test_interrupted_write_keeps_the_old_file(tmp_path, monkeypatch):
    out = tmp_path / "result.json"
    out.write_text("old complete content\n")
    real = os.fdopen
    monkeypatch.setattr(os, "fdopen", lambda fd, mode: _Interrupting(real(fd, mode)))
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(out, "new content " * 1000)
    monkeypatch.undo()
    assert out.read_text() == "old complete content\n"
    assert _leftovers(tmp_path) == []


def test_interrupted_first_write_leaves_nothing(tmp_path, monkeypatch):
    out = tmp_path / "sub" / "new.bin"
    real = os.fdopen
    monkeypatch.setattr(os, "fdopen", lambda fd, mode: _Interrupting(real(fd, mode)))
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(out, b"x" * 10_000)
    monkeypatch.undo()
    assert not out.exists() and _leftovers(out.parent) == []


def test_interrupted_hdf5_writer(tmp_path):
    out = tmp_path / "static.h5"
    with h5py.File(out, "w") as f:
        f["v"] = np.arange(3)
    with pytest.raises(KeyboardInterrupt), atomic_path(out) as tmp, h5py.File(tmp, "w") as f:
        f["v"] = np.arange(1000)
        raise KeyboardInterrupt
    with h5py.File(out, "r") as f:
        assert f["v"].shape == (3,)
    assert _leftovers(tmp_path) == []


def test_complete_write_replaces_and_keeps_permissions(tmp_path):
    out = tmp_path / "report.html"
    out.write_text("old")
    os.chmod(out, 0o640)
    atomic_write_text(out, "new")
    assert out.read_text() == "new"
    assert stat.S_IMODE(out.stat().st_mode) == 0o640
    fresh = atomic_write_text(tmp_path / "fresh.txt", "x")
    mask = os.umask(0)
    os.umask(mask)
    # not mkstemp's private 0600: what open() would have made
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o666 & ~mask


def test_check_outputs(tmp_path):
    a = tmp_path / "run.h5"
    a.write_bytes(b"data")
    link = tmp_path / "alias.h5"
    os.link(a, link)
    check_outputs([tmp_path / "new.json", None], [a])
    for bad in (a, link, tmp_path / "." / "run.h5"):
        with pytest.raises(OutputIsInput, match="not overwritten"):
            check_outputs([bad], [a])
    with pytest.raises(OutputIsInput, match="folder"):
        check_outputs([tmp_path], [a])


def test_safe_text_and_json():
    s = "ok \x1b[2J\x1b]0;title\x07 \x9b31m \r over"
    out = safe_text(s)
    assert not any(c in out for c in "\x1b\x07\x9b\r")
    assert "\\x1b[2J" in out and "\\x9b" in out
    doc = json.dumps({"notes": s}, ensure_ascii=False)
    safe = safe_json_text(doc)
    assert not any(c in safe for c in "\x1b\x07\x9b\r")
    assert json.loads(safe)["notes"] == s  # still valid JSON with the same content


# --------------------------------------------------------------------------- CLI


@pytest.fixture
def camp(small_campaign, tmp_path):
    dst = tmp_path / "camp"
    shutil.copytree(small_campaign, dst)
    return dst


def _run_file(camp, kind):
    for p in sorted(camp.glob("*.h5")):
        with h5py.File(p, "r") as f:
            k = f.attrs["kind"]
        if (k.decode() if isinstance(k, bytes) else str(k)) == kind:
            return p
    raise AssertionError(kind)


@pytest.mark.parametrize("cmd", [["static", "{camp}", "-o", "{run}"],
                                 ["static", "{camp}", "--json", "{run}"],
                                 ["report", "{camp}", "-o", "{run}"],
                                 ["fit-step", "{camp}", "--json", "{step}"],
                                 ["static", "{camp}", "-o", "{camp}"]])
def test_output_onto_an_input_is_refused(camp, cmd):
    run, step = _run_file(camp, "static"), _run_file(camp, "step")
    before = {p: p.read_bytes() for p in (run, step)}
    args = [a.format(camp=camp, run=run, step=step) for a in cmd]
    r = runner.invoke(app, args)
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    assert "Traceback" not in r.output
    assert "not overwritten" in r.output or "is a folder" in r.output
    assert all(p.read_bytes() == b for p, b in before.items())
    assert _leftovers(camp) == []


def test_ctrl_c_while_writing_the_database(camp, tmp_path, monkeypatch):
    out = tmp_path / "static.h5"
    real = h5py.Group.create_dataset
    calls = []

    def interrupt(self, *a, **k):
        calls.append(a)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(h5py.Group, "create_dataset", interrupt)
    r = runner.invoke(app, ["static", str(camp), "-o", str(out), "-q"])
    assert r.exit_code == EXIT_INTERRUPTED, r.output
    assert "interrupted" in r.output
    assert len(calls) == 2  # it was interrupted inside the writer
    assert not out.exists() and _leftovers(tmp_path) == []


def test_campaign_with_one_bad_file_processes_the_rest(camp):
    bad = _run_file(camp, "free")
    bad.write_bytes(bad.read_bytes()[:5000])  # a crash while the rig wrote it
    r = runner.invoke(app, ["static", str(camp), "-q", "--json", str(camp.parent / "s.json")])
    # exit 1: this small campaign's holds do not span gamma (no derivatives), not the bad file
    assert r.exit_code == EXIT_FAILED and "error: static: no value for" in r.output, r.output
    skipped = [line for line in r.output.splitlines() if line.startswith("skipped:")]
    assert len(skipped) == 1 and bad.name in skipped[0] and ": file: " in skipped[0]
    doc = json.loads((camp.parent / "s.json").read_text())
    assert {"C_phi", "D_gamma"} <= set(doc["parameters"])  # the rest was processed


HOSTILE = "gust \x1b[31mRED\x1b[0m \x1b]0;pwned\x07 \x9b2J <b>&</b> done"


def test_escape_sequences_in_notes_never_reach_the_terminal(small_campaign, tmp_path):
    src = _run_file(small_campaign, "free")
    dst = tmp_path / "hostile.h5"
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        f.attrs["operator_notes"] = HOSTILE
        f.attrs["run_id"] = "run\x1b[1A\x1b[2K_7"
    for args in (["inspect", str(dst)], ["inspect", str(dst), "--json"], ["inspect", str(tmp_path)]):
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
        assert not any(c in r.output for c in "\x1b\x07\x9b"), args
    doc = json.loads(runner.invoke(app, ["inspect", str(dst), "--json"]).output)
    assert doc["runs"][0]["operator_notes"] == HOSTILE  # escaped for the terminal, not lost
    text = runner.invoke(app, ["inspect", str(dst)]).output
    assert "\\x1b[31mRED" in text and "\\x9b2J" in text


def test_unwritable_folder_is_named_not_the_temporary_file(tmp_path, monkeypatch):
    """A folder the writer cannot create a file in is reported by its own name (the
    temporary file's name means nothing to the user), and nothing is left behind."""
    import tempfile

    from ftbsysid.util import BadOutput

    def denied(*a, dir=None, **k):
        raise PermissionError(13, "Permission denied", os.path.join(dir, ".x.json.abc123.tmp"))

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    for write in (lambda p: atomic_write_text(p, "x"), lambda p: atomic_path(p).__enter__()):
        with pytest.raises(BadOutput) as ei:
            write(tmp_path / "ro" / "x.json")
        msg = str(ei.value)
        assert f"cannot write in folder {tmp_path / 'ro'} (Permission denied)" in msg and ".tmp" not in msg
    assert _leftovers(tmp_path) == []
