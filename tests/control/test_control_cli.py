"""``ftbsysid control`` and the generator's closed_loop runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ftbsysid.cli import app
from ftbsysid.control.lqr import LQR, LQRWeights
from ftbsysid.control.plant import plant_from_dict
from ftbsysid.datasets import BadSpec, CampaignSpec, load_truth

runner = CliRunner()
FAST = ["--draws", "40", "--nonlinear-draws", "2", "--duration", "2"]


@pytest.mark.slow
def test_control_command_json_and_report(paper_doc: dict, tmp_path) -> None:
    fit = tmp_path / "paper.json"
    fit.write_text(json.dumps(paper_doc))
    out, html = tmp_path / "control.json", tmp_path / "control.html"
    r = runner.invoke(app, ["control", str(fit), "--json", str(out), "--report", str(html), *FAST])
    assert r.exit_code == 0, r.output
    assert "lqr gain K" in r.output and "paper gain K" in r.output
    doc = json.loads(out.read_text())
    assert doc["schema"] == "ftbsysid.control/1"
    A = np.asarray(doc["A"])
    assert A.shape == (8, 8) and A[0, 1] == pytest.approx(-4.64, abs=0.01)
    assert doc["B"][7] == pytest.approx(219.6, abs=0.1)
    assert len(doc["K"]) == 8
    assert max(e[0] for e in doc["eigenvalues_open"]) == pytest.approx(2.35, abs=0.01)
    assert max(e[0] for e in doc["eigenvalues_closed"]) < 0
    pred = doc["gains"]["lqr"]["prediction"]
    assert pred["stable"] and len(pred["figures"]["t"]) == 101   # 2 s at 50 Hz
    assert doc["gains"]["lqr"]["robustness"]["n_draws"] == 40
    text = html.read_text()
    assert 'data-figure="closed-loop"' in text and "<script" not in text
    # an existing output is replaced (atomically, like every command's); an input never
    r = runner.invoke(app, ["control", str(fit), "--json", str(out), *FAST])
    assert r.exit_code == 0 and json.loads(out.read_text())["schema"] == "ftbsysid.control/1"
    before = fit.read_text()
    r = runner.invoke(app, ["control", str(fit), "--json", str(fit), *FAST])
    assert r.exit_code == 2 and fit.read_text() == before


def test_control_command_weights_change_the_gain(paper_doc: dict, tmp_path) -> None:
    fit = tmp_path / "paper.json"
    fit.write_text(json.dumps(paper_doc))
    A, B = plant_from_dict(paper_doc).matrices()
    docs = []
    for w in ("dC_mu=2500", "dC_mu=250000"):
        out = tmp_path / f"{w}.json"
        r = runner.invoke(app, ["control", str(fit), "--weights", w, "--json", str(out), "-q", "--draws", "0",
                                "--duration", "1"])
        assert r.exit_code == 0, r.output             # both designs stabilise the sampled loop
        doc = json.loads(out.read_text())
        lqr = doc["gains"]["lqr"]
        assert lqr["weights"]["dC_mu"] == float(w.split("=")[1]) and lqr["sampled_stable"]
        # the gain is the one these weights define on the document's linear model
        np.testing.assert_allclose(doc["K"], LQR(LQRWeights.parse(w)).fit(A, B).K, rtol=1e-12, atol=0)
        docs.append(doc)
    ks = [np.asarray(d["K"]) for d in docs]
    pred = [d["gains"]["lqr"]["prediction"] for d in docs]
    # a costlier blowing gives a smaller gain and less blowing, and the loop still settles
    assert np.linalg.norm(ks[1]) < 0.85 * np.linalg.norm(ks[0])
    assert pred[1]["peak_cmu"] < 0.5 * pred[0]["peak_cmu"] and pred[1]["mean_abs_cmu"] < pred[0]["mean_abs_cmu"]
    assert pred[0]["stable"] and pred[1]["stable"]


@pytest.mark.parametrize("args, word", [
    (["--weights", "phi=-2"], "weights: phi"),
    (["--weights", "roll=2"], "weights: roll"),
    (["--release", "38"], "--release"),
    (["--rate", "0"], "rate_hz"),
])
def test_control_command_bad_options(paper_doc: dict, tmp_path, args, word) -> None:
    fit = tmp_path / "paper.json"
    fit.write_text(json.dumps(paper_doc))
    r = runner.invoke(app, ["control", str(fit), *args])
    assert r.exit_code == 2
    assert word in r.output and "Traceback" not in r.output


def test_control_command_bad_file(tmp_path) -> None:
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"parameters": {"tau_phi": {"value": "fast"}}}))
    r = runner.invoke(app, ["control", str(fit)])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert lines == ["error: fit.json: parameters.tau_phi.value: expected a number, got str"]
    r = runner.invoke(app, ["control", str(tmp_path / "absent.json")])
    assert r.exit_code == 2 and "Traceback" not in r.output


def test_control_command_compares_with_runs(paper_doc: dict, tmp_path, closed_loop_campaign) -> None:
    fit = tmp_path / "paper.json"
    fit.write_text(json.dumps(paper_doc))
    out = tmp_path / "c.json"
    r = runner.invoke(app, ["control", str(fit), "--runs", str(closed_loop_campaign), "--json", str(out), "-q",
                            "--draws", "0", "--duration", "3"])
    assert r.exit_code == 0, r.output
    runs = json.loads(out.read_text())["gains"]["lqr"]["runs"]
    assert len(runs) == 2
    # the paper's tables and the generator's truth differ a little (C_B, D_B, the relay
    # shape, and an equilibrium of (0, 0) against the truth's (0.5, -0.3) deg): close, not
    # exact (the truth-based precision test is in test_control_closed_loop.py)
    for c in runs:
        assert c["rms_phi_deg"] < 2.0 and c["rms_gamma_deg"] < 2.0
        assert c["settled"] == [True, True]


def test_generator_closed_loop_runs(closed_loop_campaign, small_campaign) -> None:
    truth = load_truth(closed_loop_campaign)
    cl = [r for r in truth.runs.values() if r["kind"] == "closed_loop"]
    assert len(cl) == 2
    for r in cl:
        ctl = r["controller"]
        assert ctl["gain"] == "lqr" and len(ctl["K"]) == 8 and ctl["C_mu0"] == 0.01
        rel = r["release_attitude"]
        assert abs(np.degrees(rel["phi"]) - 38) <= 1 and abs(np.degrees(rel["gamma"]) - 14) <= 1
        assert [e["label"] for e in r["events"]] == ["release"]       # controlled: no stop
        s = truth.series(r["run_id"])
        c = s["cmu_command"][s["t"] > r["events"][0]["t"] + 0.01]
        # at least C_mu0 on one side, never beyond the limit; the truth is interpolated
        # onto the acquisition samples, so a sample may fall inside a side switch
        assert np.max(np.abs(c)) <= 0.08 + 1e-9
        low = np.flatnonzero(np.abs(c[1:-1]) < 0.01 - 1e-9) + 1
        assert np.all(c[low - 1] * c[low + 1] < 0)
        assert low.size < 0.2 * c.size
    # the default plan has none (existing campaigns unchanged)
    kinds = {r["kind"] for r in load_truth(small_campaign).runs.values()}
    assert "closed_loop" not in kinds
    assert CampaignSpec().plan.n_closed_loop == 0


def test_generator_refuses_a_bad_controller(tmp_path) -> None:
    from ftbsysid.datasets import make_campaign

    spec = CampaignSpec.from_dict({"plan": {"n_closed_loop": 1, "closed_loop_gain": "pid"}})
    with pytest.raises(BadSpec, match="closed_loop_gain"):
        make_campaign(tmp_path / "x", spec=spec)
