"""Generate a campaign, read it back, and compare with the truth beside it.

Noise floors the recovered channels are held to (derived from the sensor chain of
``SensorSpec`` defaults, not from the code's output):

* phi: potentiometer noise 0.02 deg = 3.49e-4 rad per sample (ADC step of 0.3 mV x 16
  deg/V = 0.005 deg adds < 1 %).
* gamma: the same noise, averaged over the two 2 kHz samples of each 1 kHz sample:
  3.49e-4 / sqrt(2) = 2.47e-4 rad.
* gamma_dd: two accelerometers of 0.02 m/s^2 each, (a0 - a1) / (r0 - r1) with
  r0 - r1 >= 0.15 m, averaged over two samples: <= 0.02 sqrt(2) / 0.15 / sqrt(2) =
  0.133 rad/s^2.
* M_phi: balance roll-moment noise 1.1e-3 N m (the paper's C_l accuracy of 0.0025 at
  q S b = 0.44 N m); the transfer of the force noise to P' adds r x F ~ 0.002 m x
  0.04 N, negligible.
* M_gamma: yaw-moment noise 7e-3 N m (C_n 0.016); the transfer adds 0.035 m x 0.02 N =
  7e-4 N m in quadrature (+1 %).

A run passes when each channel's RMS error is within 25 % of its floor and its mean
error (a bias: tare, calibration, clock or sign errors all make one) within 15 % of it.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign

FLOOR = {
    "phi": 3.49e-4,
    "gamma": 2.47e-4,
    "gamma_dd": 0.133,
    "M_phi": 1.1e-3,
    "M_gamma": 7.0e-3,
}

# parameters away from the paper's Table 1 so that nothing passes by echoing it
CHANGED = {
    "model": {"tau_l": 0.055, "tau_n": 0.03, "D_gd": -3.4e-3, "C_pd": -0.9e-3, "I_Mx": 3.1e-4},
    "aero": {"D_gamma": 0.11, "C_phi": -0.04, "phi_E": 0.02, "relay_n": 0.03},
    "sensors": {"clock_offset_max": 3.0, "clock_drift_max": 100.0},
}


@pytest.fixture(scope="module",
                params=[3, pytest.param(4, marks=pytest.mark.slow), pytest.param(5, marks=pytest.mark.slow)])
def roundtrip(request, tmp_path_factory, small_plan):
    out = tmp_path_factory.mktemp(f"rt{request.param}")
    make_campaign(out, seed=request.param, spec=CampaignSpec.from_dict(small_plan).updated(CHANGED))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(out)
    return camp, load_truth(out)


def _errors(run, truth, cols):
    d = run.free_segment() if run.kind == "free" else run.data
    s = truth.series(run.run_id)
    t = d["t"].to_numpy()
    return {k: d[k].to_numpy() - np.interp(t, s["t"], s[k]) for k in cols}


def test_every_run_read(roundtrip):
    camp, truth = roundtrip
    assert camp.bad == ()
    assert {r.run_id: r.kind for r in camp.runs} == {k: v["kind"] for k, v in truth.runs.items()}


def test_channels_within_noise(roundtrip):
    camp, truth = roundtrip
    for run in camp.runs:
        cols = ["phi", "gamma", "gamma_dd"] + (["M_phi", "M_gamma"] if run.kind != "wind_off" else [])
        for k, e in _errors(run, truth, cols).items():
            rms = float(np.sqrt(np.mean(e**2)))
            bias = float(abs(np.mean(e)))
            assert rms < 1.25 * FLOOR[k], f"{run.run_id} ({run.kind}) {k}: rms {rms:.3g} vs floor {FLOOR[k]:.3g}"
            assert bias < 0.15 * FLOOR[k], f"{run.run_id} ({run.kind}) {k}: bias {bias:.3g} vs floor {FLOOR[k]:.3g}"


def test_clock_alignment_matches_truth(roundtrip):
    """The estimated map t_acq(t) of each computer agrees with the true one within 1 ms
    over the whole run (half a sample of the 500 Hz blowing computer), although the
    offsets reach seconds and the drifts 100 ppm."""
    camp, truth = roundtrip
    offsets = []
    for run in camp.runs:
        t = run.data["t"].to_numpy()
        for name, est in run.meta.clocks.items():
            true = truth.runs[run.run_id]["clocks"][name]
            # own-clock times spanning the run, mapped by both
            own = (t[[0, -1]] - true["offset_s"]) / (1 + 1e-6 * true["drift_ppm"])
            t_true = true["offset_s"] + (1 + 1e-6 * true["drift_ppm"]) * own
            t_est = est.offset_s + (1 + 1e-6 * est.drift_ppm) * own
            assert np.max(np.abs(t_est - t_true)) < 1e-3, (run.run_id, name)
            offsets.append(abs(true["offset_s"]))
    assert max(offsets) > 1.0  # the campaign really had offsets of seconds


def test_events_match_truth(roundtrip):
    camp, truth = roundtrip
    for run in camp.runs:
        given = {e["label"]: e["t"] for e in truth.runs[run.run_id]["events"]}
        got = {e.label: e.t for e in run.meta.events}
        assert set(given) <= set(got)
        for k, v in given.items():
            assert math.isclose(got[k], v, abs_tol=1e-9)


def test_step_sign_and_size(roundtrip):
    """The step run commands 0 -> +0.02 (starboard): cmu rises to +0.02 and C_n moves by
    the truth's increment (sign checked against the truth series)."""
    camp, truth = roundtrip
    (run,) = camp.step
    d = run.data
    t_step = run.meta.event("step")
    after = d[d.t > t_step + 0.3]
    assert after.cmu.mean() == pytest.approx(0.02, abs=5e-4)
    assert after.cmu_right.mean() > 0.019 and after.cmu_left.mean() < 5e-4
    s = truth.series(run.run_id)
    dCn_true = np.mean(s["C_n"][s["t"] > t_step + 0.3]) - np.mean(s["C_n"][s["t"] < t_step - 0.05])
    before = d[d.t < t_step - 0.05]
    dCn = after.C_n.mean() - before.C_n.mean()
    assert abs(dCn_true) > 0.02
    assert dCn == pytest.approx(dCn_true, abs=0.1 * abs(dCn_true))
