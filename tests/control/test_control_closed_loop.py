"""Closed-loop prediction on the nonlinear model.

Paper Section VI / Fig. 13 (model.md): released from phi about 38 deg, gamma about 14 deg,
C_mu0 = 0.01, the controlled model is regulated close to the equilibrium, the mean C_mu
stays below 0.005 and the peak C_mu is 0.062, applied over very short time intervals.
What this model can honestly reproduce: settling without a stop, a net (signed) mean
blowing below 0.005, a peak of a few times C_mu0 and brief. Truth-based: the synthetic
rig's closed_loop runs (flown by the LQR controller designed on its truth) are predicted
from their release with the truth's model.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import ftbsysid
from ftbsysid.control.closed_loop import ClosedLoopPredictor, ClosedLoopSettings, compare_runs
from ftbsysid.control.design import design_controller
from ftbsysid.control.lqr import LQR, PAPER_K
from ftbsysid.control.plant import plant_from_dict
from ftbsysid.datasets import CampaignSpec, load_truth
from ftbsysid.datasets.campaign import truth_tables
from ftbsysid.model import Effects, LinearBlowing, linearise

REL = (math.radians(38.0), math.radians(14.0))


def _predict(plant, tables, K, settings=None, effects=None):
    pred = ClosedLoopPredictor(settings or ClosedLoopSettings(duration=4.0))
    return pred.predict(plant.params, tables, plant.params, plant.blowing, K, REL[0], REL[1],
                        plant.phi_E, plant.gamma_E, effects=effects)


@pytest.mark.parametrize("gain", ["paper", "lqr"])
@pytest.mark.parametrize("tables_from", ["paper relay", "generator truth"])
def test_paper_release_qualitative_claims(paper_doc: dict, gain: str, tables_from: str) -> None:
    plant = plant_from_dict(paper_doc, "paper.json")
    if tables_from == "paper relay":
        tables, _ = plant.nonlinear_tables()
    else:
        spec = CampaignSpec()
        tables = truth_tables(spec)
        lm = linearise(plant.params, tables, C_mu0=0.01, amplitude=0.01)
        plant = plant_from_dict(paper_doc, tables=tables)
        assert plant.phi_E == pytest.approx(float(lm.x_E[2]))
    A, B = plant.matrices()
    K = PAPER_K if gain == "paper" else LQR().fit(A, B).K
    r = _predict(plant, tables, K)
    assert r.stable and math.isnan(r.stop_time)
    assert r.settling_time < 2.0
    assert abs(r.trajectory.phi[-1] - plant.phi_E) < math.radians(1.0)
    assert abs(r.trajectory.gamma[-1] - plant.gamma_E) < math.radians(0.5)
    c = r.cmu
    assert abs(r.mean_cmu) < 0.005                      # paper: mean below 0.005
    right, left = r.mean_slot
    assert right + left == pytest.approx(r.mean_abs_cmu) and right - left == pytest.approx(r.mean_cmu)
    assert np.all(np.abs(c) >= 0.01 - 1e-12)           # Eq. 13: always at least C_mu0
    assert np.all(np.abs(c) <= 0.08 + 1e-12)           # the blowing limit
    assert 3 * 0.01 < r.peak_cmu <= 0.08               # paper: 0.062 peak
    assert np.mean(np.abs(c) > 0.03) < 0.1             # ... over very short intervals
    # both slots are used (the relay switches sides)
    assert np.mean(c > 0) > 0.2 and np.mean(c < 0) > 0.2


def test_prediction_can_fail(paper_doc: dict) -> None:
    """Without control (K = 0: constant C_mu0 on one side) or with the wrong sign the
    model diverges to a stop; a delay beyond the delay margin destabilises the loop."""
    plant = plant_from_dict(paper_doc)
    tables, _ = plant.nonlinear_tables()
    A, B = plant.matrices()
    lq = LQR().fit(A, B)
    for K in (np.zeros(8), -lq.K):
        r = _predict(plant, tables, K)
        assert not r.stable and math.isfinite(r.stop_time)
    near = 0.25 * lq.margins.delay_margin
    far = 2.0 * lq.margins.delay_margin
    assert _predict(plant, tables, lq.K, effects=Effects(T_d=near)).stable
    assert not _predict(plant, tables, lq.K, effects=Effects(T_d=far)).stable


def test_prediction_matches_synthetic_closed_loop_runs(closed_loop_campaign) -> None:
    camp = ftbsysid.load_campaign(closed_loop_campaign)
    truth = load_truth(closed_loop_campaign)
    runs = camp.closed_loop
    assert len(runs) == 2 and not camp.bad
    tables = truth.tables()
    for run in runs:
        ctl = truth.runs[run.meta.run_id]["controller"]
        st = ClosedLoopSettings(rate_hz=ctl["rate_hz"], cmu_max=ctl["cmu_max"], C_mu0=ctl["C_mu0"],
                                tau_f=ctl["tau_f"], duration=3.0)
        pred = ClosedLoopPredictor(st)
        bl = LinearBlowing(**ctl["blowing"])
        args = (truth.spec.model, tables, bl)
        right = compare_runs(pred, *args, ctl["K"], ctl["phi_E"], ctl["gamma_E"], [run])[0]
        wrong = compare_runs(pred, *args, PAPER_K, ctl["phi_E"], ctl["gamma_E"], [run])[0]
        # the run swings through 38 and 14 deg; the prediction follows it to within noise
        # and the chattering of the relay (the controller read noisy potentiometers)
        assert right.max_phi_deg > 30 and right.max_gamma_deg > 10
        assert right.rms_phi_deg < 0.15 and right.rms_gamma_deg < 0.15
        assert right.settled == (True, True)
        assert right.peak_cmu[1] == pytest.approx(right.peak_cmu[0], rel=0.1)
        assert right.mean_abs_cmu[1] == pytest.approx(right.mean_abs_cmu[0], rel=0.1)
        # another gain gives a visibly different history: the comparison can fail
        assert max(wrong.rms_phi_deg, wrong.rms_gamma_deg) > 2 * max(right.rms_phi_deg, right.rms_gamma_deg)


def test_design_document(paper_doc: dict) -> None:
    plant = plant_from_dict(paper_doc, "paper.json")
    d = design_controller(plant, settings=ClosedLoopSettings(duration=2.0, figure_rate_hz=20.0))
    doc = d.to_dict()
    json.dumps(doc, allow_nan=False)
    assert np.asarray(doc["A"]).shape == (8, 8) and len(doc["B"]) == 8 and len(doc["K"]) == 8
    assert np.allclose(doc["K"], d.gains["lqr"].lqr.K)
    assert len(doc["eigenvalues_open"]) == 8 and len(doc["eigenvalues_closed"]) == 8
    assert max(e[0] for e in doc["eigenvalues_open"]) > 0 > max(e[0] for e in doc["eigenvalues_closed"])
    for g in ("lqr", "paper"):
        fig = doc["gains"][g]["prediction"]["figures"]
        assert len(fig["t"]) == len(fig["phi_deg"]) == len(fig["cmu"]) == 41   # 2 s at 20 Hz
        assert fig["phi_deg"][0] == pytest.approx(38.0)
    assert doc["gains"]["paper"]["K"] == pytest.approx(list(PAPER_K))
    assert "robustness" in doc["gains"]["lqr"]
    assert "lqr gain K" in d.report()
