"""The one surface of the control results: to_dict, to_json, report and _repr_html_ from one table."""

from __future__ import annotations

import html
import json
import math

import numpy as np
import pytest

from ftbsysid.util import jsonable
from ftbsysid.control.closed_loop import ClosedLoopPredictor, ClosedLoopSettings, RunComparison
from ftbsysid.control.design import design_controller
from ftbsysid.control.lqr import LQR, gain_result
from ftbsysid.control.plant import plant_from_dict
from ftbsysid.control.result import ControlResult, fmt
from ftbsysid.control.robustness import Robustness
from ftbsysid.reports.control import write_control_report

REL = (math.radians(38.0), math.radians(14.0))


def _same_table(r: ControlResult) -> None:
    """report() and _repr_html_() show exactly the rows, and to_json() is to_dict() as JSON."""
    rows = r.rows()
    assert rows and all(isinstance(k, str) and isinstance(v, str) for k, v in rows)
    text, page = r.report(), r._repr_html_()
    assert text.splitlines()[0] == r.title and len(text.splitlines()) == len(rows) + 1
    for (k, v), line in zip(rows, text.splitlines()[1:]):
        assert line.split() == [*k.split(), *v.split()]
        assert f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" in page
    assert json.loads(r.to_json()) == json.loads(json.dumps(jsonable(r.to_dict())))


def test_fmt() -> None:
    assert fmt(None) == fmt(float("nan")) == "-"
    assert fmt(math.inf) == "inf" and fmt(0.123456) == "0.1235" and fmt(2.0, 3) == "2"
    assert fmt(complex(-2.2, -8.1)) == "-2.2 - 8.1j"


def test_lqr_and_prediction_results_share_one_table(paper_doc: dict) -> None:
    plant = plant_from_dict(paper_doc)
    A, B = plant.matrices()
    design = LQR()
    lq = design.fit(A, B)
    assert design.result_ is lq
    _same_table(lq)
    assert ("K gamma", fmt(lq.K[3], 5)) in lq.rows()
    assert json.loads(lq.to_json())["K"] == pytest.approx(list(lq.K), rel=1e-15)
    # an unstable gain has NaN margins: null in the JSON, "-" in the table, and the label escaped
    bad = gain_result(A, B, np.zeros(8), label="<b>zero</b>")
    _same_table(bad)
    assert json.loads(bad.to_json())["margins"]["phase_margin_deg"] is None
    assert "<b>zero" not in bad._repr_html_() and "&lt;b&gt;zero" in bad._repr_html_()
    assert ("closed loop stable", "no") in bad.rows()
    pr = ClosedLoopPredictor(ClosedLoopSettings(duration=1.0)).predict(
        plant.params, plant.nonlinear_tables()[0], plant.params, plant.blowing, lq.K, *REL, plant.phi_E, plant.gamma_E)
    _same_table(pr)
    assert ("peak |C_mu| [-]", fmt(pr.peak_cmu)) in pr.rows()
    rc = RunComparison("run_0001", (38.0, 14.0), 0.5, 0.25, 30.0, 12.0, (0.01, 0.011), (0.05, 0.06), (True, False))
    _same_table(rc)
    assert ("settled measured, predicted", "True, False") in rc.rows()


def test_robustness_and_design_results_share_one_table(paper_doc: dict, tmp_path) -> None:
    plant = plant_from_dict(paper_doc, "paper.json")
    d = design_controller(plant, settings=ClosedLoopSettings(duration=1.0), robustness=Robustness(20, seed=1))
    rob = d.gains["lqr"].robustness
    _same_table(rob)
    mc = Robustness(20, seed=1)
    assert mc.fit(plant, d.gains["lqr"].lqr.K) is mc.result_ and mc.result_.to_dict() == rob.to_dict()
    assert ("draws (valid)", f"20 ({rob.n_valid})") in rob.rows()
    for g in d.gains.values():
        _same_table(g)
    assert json.loads(d.to_json())["schema"] == "ftbsysid.control/1"
    page = d._repr_html_()
    assert "lqr: K phi_d" in page and "paper: K phi_d" in page and "lqr: robustness: stable [%]" in page
    assert d.report().startswith("control design from paper.json")   # the command's own summary
    text = write_control_report(tmp_path / "c.html", d).read_text()
    assert 'data-figure="closed-loop"' in text and "Robustness over the fit" in text and "<script" not in text
