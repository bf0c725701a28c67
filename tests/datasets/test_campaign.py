"""The campaign generator: plan, parameter files, truth kept out of the run files."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from ftbsysid.datasets import BadSpec, CampaignExists, CampaignSpec, load_truth, make_campaign


def test_kinds_and_truth_outside_files(small_campaign):
    truth = load_truth(small_campaign)
    kinds = sorted(r["kind"] for r in truth.runs.values())
    # SMALL_PLAN: one wind_off run, phi sweeps at two C_mu, one step, two free runs
    assert kinds == ["free", "free", "static", "static", "step", "wind_off"]
    for r in truth.runs.values():
        with h5py.File(small_campaign / r["file"]) as f:
            names: list[str] = []
            f.visit(names.append)
            attrs = set(f.attrs) | {a for n in names for a in f[n].attrs}
            # nothing of the truth inside a run: no model parameter or truth-only name
            assert not attrs & {"tau_l", "tau_n", "C_pd", "D_gdd", "truth", "seed", "offset_s", "drift_ppm"}
            assert f.attrs["kind"] == r["kind"]
            assert r["kind"] not in r["file"]  # the kind is not in the file name


def test_free_runs_diverge_to_a_stop(small_campaign):
    """The default truth is unstable (model.md: eigenvalue about +2.35 1/s), so each free
    run ends at a mechanical stop, within a few seconds of release from a few degrees."""
    truth = load_truth(small_campaign)
    assert truth.derived["max_real_eigenvalue"] == pytest.approx(2.35, rel=0.15)
    for r in truth.runs.values():
        if r["kind"] == "free":
            ev = {e["label"]: e["t"] for e in r["events"]}
            assert "stop" in ev and 0.5 < ev["stop"] - ev["release"] < 4.0
            s = truth.series(r["run_id"])
            at_stop = s["t"] >= ev["stop"]
            lim = np.radians([105.0, 30.0])
            reached = np.max(np.abs(s["phi"][at_stop])) >= lim[0] - 1e-9 or np.max(np.abs(s["gamma"][at_stop])) >= lim[1] - 1e-9
            assert reached


def test_seed_reproducible(tmp_path, small_plan):
    spec = CampaignSpec.from_dict(small_plan)
    a = make_campaign(tmp_path / "a", seed=5, spec=spec, truth_series=False)
    b = make_campaign(tmp_path / "b", seed=5, spec=spec, truth_series=False)
    c = make_campaign(tmp_path / "c", seed=6, spec=spec, truth_series=False)
    with h5py.File(a.files[-1]) as fa, h5py.File(b.files[-1]) as fb, h5py.File(c.files[-1]) as fc:
        assert np.array_equal(fa["daq/balance"][:], fb["daq/balance"][:])
        assert fa["daq/balance"].shape != fc["daq/balance"].shape or not np.array_equal(
            fa["daq/balance"][:], fc["daq/balance"][:]
        )


def test_never_overwrites(tmp_path, small_plan):
    spec = CampaignSpec.from_dict(small_plan)
    make_campaign(tmp_path, seed=1, spec=spec, truth_series=False)
    before = (tmp_path / "run_0001.h5").read_bytes()
    with pytest.raises(CampaignExists):
        make_campaign(tmp_path, seed=2, spec=spec)
    assert (tmp_path / "run_0001.h5").read_bytes() == before


def test_param_file(tmp_path):
    p = tmp_path / "p.json"
    p.write_text(json.dumps({"model": {"tau_l": 0.07}, "plan": {"n_free": 1, "step_cmu": [[0, 0.01]]}}))
    spec = CampaignSpec.from_file(p)
    assert spec.model.tau_l == 0.07 and spec.plan.n_free == 1 and spec.plan.step_cmu == ((0.0, 0.01),)
    # the spec survives the round trip through truth.json
    assert CampaignSpec.from_dict(spec.to_dict()) == spec


@pytest.mark.parametrize(
    "content, needle",
    [
        ("{", "not a readable JSON"),
        ("[1, 2]", "must hold a JSON object"),
        ('{"modle": {}}', "unknown section 'modle'"),
        ('{"model": {"tau_x": 1}}', "model.tau_x: unknown field"),
        ('{"model": {"tau_l": "fast"}}', "model.tau_l"),
        ('{"plan": {"n_free": 1.5}}', "plan.n_free: not an integer"),
    ],
)
def test_bad_param_file(tmp_path, content, needle):
    p = tmp_path / "p.json"
    p.write_text(content)
    with pytest.raises(BadSpec, match=needle) as e:
        CampaignSpec.from_file(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)
