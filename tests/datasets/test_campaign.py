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


@pytest.mark.slow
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


def test_truth_tables_that_stop_at_the_sweeps_let_a_bend_act_beyond_them(tmp_path):
    """``aero.table_phi_max`` / ``table_gamma_max`` narrow the truth's tables (1 deg
    nodes; the default still spans phi -110..110, gamma -35..35 deg, node for node).
    Beyond them the simulator extrapolates the tables linearly, and a truth that holds
    the ``static_extrapolation`` bend departs from one that does not: with the same seed
    the two records agree within their noise (the two potentiometer noises' difference:
    below 6 sqrt(2) of one) up to the first sample beyond |gamma| = 10 deg, and are many
    noise levels apart after it (M_gamma gains bend * e|e|: 0.03 N m at 10 deg
    beyond the edge with bend 1, against a slope of some 0.14 N m/rad)."""
    import ftbsysid
    from ftbsysid.datasets import truth_tables

    default = truth_tables(CampaignSpec())
    np.testing.assert_array_equal(default.phi, np.radians(np.arange(-110.0, 110.01, 1.0)))
    np.testing.assert_array_equal(default.gamma, np.radians(np.arange(-35.0, 35.01, 1.0)))
    edge = {"table_phi_max": float(np.radians(20.0)), "table_gamma_max": float(np.radians(10.0))}
    narrow = truth_tables(CampaignSpec.from_dict({"aero": edge}))
    assert np.degrees(narrow.phi[[0, -1]]) == pytest.approx([-20.0, 20.0])
    assert np.degrees(narrow.gamma[[0, -1]]) == pytest.approx([-10.0, 10.0]) and narrow.gamma.size == 21

    plan = {"phi_sweep_deg": [], "gamma_sweep_deg": [], "grid_phi_deg": [], "grid_gamma_deg": [],
            "phi_sweep_cmu": [], "gamma_sweep_cmu": [], "cmu_sweep": [], "cmu_sweep_phi_deg": [],
            "grid_cmu": [], "step_cmu": [], "n_free": 1}
    runs = {}
    for name, eff in (("plain", {}), ("bent", {"bend_gamma": 1.0})):
        make_campaign(tmp_path / name, seed=3, spec=CampaignSpec.from_dict({"plan": plan, "aero": edge,
                                                                             "effects": eff}),
                      truth_series=False)
        (run,) = ftbsysid.load_campaign(tmp_path / name).free
        runs[name] = run.free_segment()
    g = runs["plain"]["gamma"].to_numpy()
    out = int(np.argmax(np.abs(g) > np.radians(10.0)))
    assert out > 50 and np.mean(np.abs(g) > np.radians(10.0)) > 0.1  # the divergence leaves the table
    n = min(len(g), len(runs["bent"]))
    gb = runs["bent"]["gamma"].to_numpy()[:n]
    noise = np.radians(CampaignSpec().sensors.noise_pot_deg)
    assert np.max(np.abs(gb[:out] - g[:out])) < 6 * np.sqrt(2) * noise
    assert np.max(np.abs(gb[out:n] - g[out:n])) > 20 * noise
    with pytest.raises(BadSpec, match="table_gamma_max"):
        CampaignSpec.from_dict({"aero": {"table_gamma_max": 0.01}})


@pytest.mark.slow
def test_a_stop_after_the_logs_ended_is_not_logged(tmp_path):
    """A free run whose motion reaches the stop after the daq's last sample (the physics
    is simulated a margin beyond the logs; the bench's cancellation_delay campaign of seed
    0 has one): the run file must not hold that event, since the reader would warn of an
    event outside the data, while truth.json keeps it."""
    import warnings

    import ftbsysid
    from ftbsysid.gap.bench import bench_tasks
    from ftbsysid.ingest import IngestWarning

    (task,) = bench_tasks(["cancellation_delay"], 1, out=tmp_path / "b", null=False)
    spec = CampaignSpec.from_dict({"plan": dict(task.plan), "aero": dict(task.aero), "effects": dict(task.values)})
    make_campaign(tmp_path / "c", seed=0, spec=spec, truth_series=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", IngestWarning)
        camp = ftbsysid.load_campaign(tmp_path / "c")
    assert not [w for w in caught if "outside the data" in str(w.message)], [str(w.message) for w in caught]
    truth = {r["run_id"]: r for r in json.loads((tmp_path / "c" / "truth.json").read_text())["runs"]}
    late = []
    for run in camp.free:
        t_end = float(run.data["t"].iloc[-1])
        stops = [e["t"] for e in truth[run.run_id]["events"] if e["label"] == "stop"]
        late += [s for s in stops if s > t_end]
    assert late, "the case this test is about: a stop after the last sample"
