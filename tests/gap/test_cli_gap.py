"""`ftbsysid gap` end to end: the JSON document's shape, from a fit document given by hand."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from ftbsysid.datasets import load_truth
from ftbsysid.model.effects import EFFECTS


@pytest.mark.slow
def test_gap_cli_writes_findings_candidates_verdict(gravity_campaign, tmp_path):
    from ftbsysid.cli import app

    m = load_truth(gravity_campaign).spec.model.to_dict()
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"parameters": {k: {"value": v} for k, v in m.items()}}))
    out, html = tmp_path / "gap.json", tmp_path / "gap.html"
    r = CliRunner().invoke(app, ["gap", str(gravity_campaign), "--fit", str(fit), "--candidates",
                                 "cancellation_gravity,tubing_stiffness_roll", "--json", str(out),
                                 "--report", str(html), "-q"])
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    # the report is the reports layer's page: its gap section, the figure, the ranking
    page = html.read_text(encoding="utf-8")
    assert 'id="gap"' in page, page[:2000]
    assert "cancellation_gravity" in page and doc["verdict"]["effect"] in page
    assert ('data-figure="gap-' in page) == bool(doc["figures"])
    assert {"findings", "candidates", "verdict", "untestable", "shrink"} <= set(doc)
    assert doc["verdict"]["effect"] in set(EFFECTS) | {"none", "unexplained"}
    assert [c["name"] for c in doc["candidates"]] == ["cancellation_gravity"]
    assert "tubing_stiffness_roll" in doc["untestable"]
    # the static tables come from the campaign here, the residual gravity is large: a gap
    assert doc["findings"] and doc["findings"][0]["significant"]
    # nothing the user gave is overwritten
    r2 = CliRunner().invoke(app, ["gap", str(gravity_campaign), "--fit", str(fit), "--json", str(fit), "-q"])
    assert r2.exit_code == 2


@pytest.mark.slow
def test_gap_cli_unknown_holdout_is_a_usage_error(gravity_campaign, tmp_path):
    """A --holdout run id the campaign does not have: one line, exit 2, no traceback."""
    from ftbsysid.cli import app

    m = load_truth(gravity_campaign).spec.model.to_dict()
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"parameters": {k: {"value": v} for k, v in m.items()}}))
    r = CliRunner().invoke(app, ["gap", str(gravity_campaign), "--fit", str(fit), "--holdout", "run_9999",
                                 "--candidates", "cancellation_gravity", "-q"])
    assert r.exit_code == 2
    assert "run_9999" in r.output and "Traceback" not in r.output
