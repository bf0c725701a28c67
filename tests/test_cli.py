"""The command line: exit codes, one-line errors, JSON output, terminal-safe text."""

from __future__ import annotations

import json
import math
import shutil

import h5py
import pytest
from typer.testing import CliRunner

from ftbsysid.cli import EXIT_BAD_INPUT, app

runner = CliRunner()


def test_help():
    r = runner.invoke(app, ["--help"])
    assert r.exit_code == 0
    for cmd in ("inspect", "datasets", "demo"):
        assert cmd in r.output


def test_inspect_sample_text_and_json(small_campaign):
    r = runner.invoke(app, ["inspect", str(small_campaign)])
    assert r.exit_code == 0, r.output
    assert "run_0001 (wind_off)" in r.output and "offset" in r.output and "0 refused" in r.output
    r = runner.invoke(app, ["inspect", str(small_campaign), "--json"])
    doc = json.loads(r.output)
    assert len(doc["runs"]) == 6 and doc["bad"] == []
    free = [x for x in doc["runs"] if x["kind"] == "free"][0]
    assert [e["label"] for e in free["events"]] == ["release", "stop"]
    assert set(free["clocks"]) == {"suspension", "blowing"}


def test_missing_path_is_one_line_exit_2(tmp_path):
    r = runner.invoke(app, ["inspect", str(tmp_path / "nope.h5")])
    assert r.exit_code == EXIT_BAD_INPUT
    assert "nope.h5" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_corrupt_file_exit_2(tmp_path):
    f = tmp_path / "broken.h5"
    f.write_bytes(b"not hdf5 at all")
    r = runner.invoke(app, ["inspect", str(f)])
    assert r.exit_code == EXIT_BAD_INPUT
    assert "broken.h5" in r.output and "Traceback" not in r.output


def test_campaign_with_a_bad_file_lists_it(small_campaign, tmp_path):
    camp = tmp_path / "camp"
    shutil.copytree(small_campaign, camp)
    (camp / "zz_broken.h5").write_bytes(b"")
    r = runner.invoke(app, ["inspect", str(camp)])
    assert r.exit_code == 0
    assert "zz_broken.h5" in r.output and "1 refused" in r.output


def test_terminal_escapes_in_notes_are_not_printed_raw(small_campaign, tmp_path):
    src = sorted(small_campaign.glob("*.h5"))[-1]
    dst = tmp_path / "hostile.h5"
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        f.attrs["operator_notes"] = "red \x1b[31mALERT\x1b[0m \x07 done"
    r = runner.invoke(app, ["inspect", str(dst)])
    assert r.exit_code == 0
    assert "\x1b" not in r.output and "\x07" not in r.output
    assert "\\x1b[31mALERT" in r.output


def test_datasets_make_bad_params(tmp_path):
    p = tmp_path / "p.json"
    p.write_text('{"model": {"tau_q": 1}}')
    r = runner.invoke(app, ["datasets", "make", str(tmp_path / "out"), "--params", str(p)])
    assert r.exit_code == EXIT_BAD_INPUT
    assert "model.tau_q" in r.output and "Traceback" not in r.output


def test_datasets_make_refuses_to_overwrite(small_campaign):
    r = runner.invoke(app, ["datasets", "make", str(small_campaign)])
    assert r.exit_code == EXIT_BAD_INPUT
    assert "already holds a campaign" in r.output


@pytest.mark.slow
def test_fit_commands_end_to_end(small_campaign, tmp_path):
    """static -> fit-step -> fit-free on a small campaign: static exits 1 (its holds do not
    span gamma, so no derivative, but the database is written), fit-step 0, fit-free 0 or
    1 as its document says it converged or not; JSON documents of the schema holding the
    fitted values."""
    st = tmp_path / "static.h5"
    r = runner.invoke(app, ["static", str(small_campaign), "-o", str(st), "--json", str(tmp_path / "s.json"), "-q"])
    assert r.exit_code == 1, r.output
    assert st.is_file() and r.output.startswith("error: static: no value for C_phi") and r.output.count("\n") == 1
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["kind"] == "static" and {"C_phi", "D_gamma", "C_B", "D_B"} <= set(s["parameters"])
    r = runner.invoke(app, ["fit-step", str(small_campaign), "--json", str(tmp_path / "step.json"), "-q"])
    assert r.exit_code == 0, r.output
    step = json.loads((tmp_path / "step.json").read_text())
    assert step["kind"] == "step" and step["fit"]["converged"] is True
    assert step["parameters"]["tau_l"]["unit"] == "s" and step["parameters"]["tau_l"]["value"] > 0
    r = runner.invoke(app, ["fit-free", str(small_campaign), "--static", str(st), "--blowing",
                            str(tmp_path / "step.json"), "--json", str(tmp_path / "free.json"), "-q"])
    # the small campaign's holds do not span gamma, so its table is poor along the free
    # paths and the free fit may end unconverged (exit 1, said in the document); the
    # exit code and the document must agree, and the document must be whole either way
    assert r.exit_code in (0, 1), r.output
    free = json.loads((tmp_path / "free.json").read_text())
    assert free["kind"] == "free" and free["fit"]["converged"] is (r.exit_code == 0)
    if r.exit_code == 1:
        assert any("without converging" in w for w in free["fit"]["warnings"])
    assert "predicted" in free["divergence"]
    assert free["parameters"]["tau_l"]["fixed"] is True
    assert free["parameters"]["tau_l"]["value"] == step["parameters"]["tau_l"]["value"]
    for name in ("C_pd", "C_gd", "C_pdd", "D_pd", "D_gd", "D_gdd", "tau_phi", "tau_gamma"):
        p = free["parameters"][name]
        assert not p.get("fixed") and math.isfinite(p["value"]) and p["stderr"] > 0, (name, p)


def test_fit_step_without_step_runs(tmp_path, small_campaign):
    camp = tmp_path / "nostep"
    camp.mkdir()
    doc = json.loads(runner.invoke(app, ["inspect", str(small_campaign), "--json"]).output)
    for run in doc["runs"]:
        if run["kind"] == "free":
            shutil.copy(run["path"], camp)
    r = runner.invoke(app, ["fit-step", str(camp)])
    assert r.exit_code == EXIT_BAD_INPUT and "no step runs" in r.output


def test_unreachable_scheduler_is_a_one_line_error(tmp_path):
    """Both commands that start Dask work say which option failed, exit 2, and write nothing
    (nothing listens on port 1)."""
    out = tmp_path / "bench.json"
    r = runner.invoke(app, ["gap-bench", "--effects", "none", "--seeds", "1", "--scheduler", "tcp://127.0.0.1:1",
                            "--json", str(out), "-q"])
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--scheduler tcp://127.0.0.1:1" in lines[0] and "Traceback" not in r.output
    assert not out.exists()


def test_scheduler_without_dask_is_a_one_line_error(tmp_path, no_dask):
    """Without the dask extra a --scheduler is refused with what to install, exit 2."""
    out = tmp_path / "bench.json"
    r = runner.invoke(app, ["gap-bench", "--effects", "none", "--seeds", "1", "--scheduler", "tcp://127.0.0.1:1",
                            "--json", str(out), "-q"])
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--scheduler tcp://127.0.0.1:1" in lines[0] and 'ftbsysid[dask]' in lines[0]
    assert not out.exists()
