"""`ftbsysid gap-bench` on a CI subset: the null case, one seed.

The bench makes each campaign itself (the effect's magnitude drawn within its realistic
range), gives the diagnosis the base model without the effect and checks the verdict
against what it injected: the test fails if the diagnosis names an effect in a campaign
without one. A named effect (cancellation_gravity: named, localised, the gap closed) is
tests/gap/test_diagnose.py's, on the same diagnosis without the bench around it (the
bench's own run of it took 5 min in CI, twice that test). The full table (every effect,
seeds, pairs) is in the README.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from ftbsysid.gap.bench import (
    NOT_INJECTED,
    PLAN_REACH,
    BenchCase,
    BenchError,
    BenchResult,
    bench_tasks,
    code_digest,
    draw_magnitudes,
    read_bench,
    run_bench,
)
from ftbsysid.model.effects import EFFECTS


def _bench(tmp_path, *args):
    from ftbsysid.cli import app

    out = tmp_path / "bench.json"
    r = CliRunner().invoke(app, ["gap-bench", *args, "--seeds", "1", "--json", str(out), "--out",
                                 str(tmp_path / "campaigns"), "-q"])
    return r, (json.loads(out.read_text()) if out.exists() else None)


@pytest.mark.slow
def test_null_case_claims_no_effect(tmp_path):
    """Given the truth as the base, a campaign without an effect is diagnosed `none` (what
    the identified base leaves is the subject of the bench with --base identify)."""
    r, doc = _bench(tmp_path, "--effects", "none", "--base", "truth")
    assert doc is not None, r.output
    (case,) = doc["cases"]
    assert case["injected"] == [] and case["error"] is None
    assert case["diagnosed"] == "none", case
    assert case["top_channel"] is None  # no region above the noise
    assert case["findings"] == []  # nor any significant finding kept
    assert doc["summary"]["null_none"] == 1 and doc["summary"]["passed"]
    assert r.exit_code == 0


def test_draws_are_within_the_ranges_and_reproducible(tmp_path):
    rng = np.random.default_rng(0)
    for name, spec in EFFECTS.items():
        vals = draw_magnitudes([name], rng)
        for f, lo, hi in spec.ranges:
            assert lo <= vals[f] <= hi
    a = [t.values for t in bench_tasks(["aero_hysteresis", "sensor_lag"], 2, out=tmp_path / "a")]
    b = [t.values for t in bench_tasks(["aero_hysteresis", "sensor_lag"], 2, out=tmp_path / "b")]
    # tasks seed by seed: none, aero_hysteresis, sensor_lag, then again with seed 1
    assert a == b and a[1] != a[4] and set(a[1]) == set(a[4])  # same seeds, same draws; not across seeds
    assert set(NOT_INJECTED) <= set(EFFECTS)
    # the second round is on unless asked off, for every campaign
    assert all(t.second_round for t in bench_tasks(["sensor_lag"], 1, out=tmp_path / "c"))
    assert not any(t.second_round for t in bench_tasks(["sensor_lag"], 1, out=tmp_path / "d", second_round=False))


def test_a_saved_bench_reads_back_with_the_second_effect(tmp_path):
    """``--json`` of a bench is read back by ``BenchResult.from_dict`` (the README's table
    is printed that way); the second round's effect and the kept findings are kept, and an
    older document without them reads as None and none."""
    from ftbsysid.gap.bench import BenchCase, BenchResult

    c = BenchCase(("coulomb_friction_roll", "blowing_dead_time"), {"coulomb_roll": 2e-3, "T_d": 0.01}, 0,
                  "coulomb_friction_roll", also="blowing_dead_time",
                  ranks={"coulomb_friction_roll": 1, "blowing_dead_time": 2},
                  findings=({"channel": "phi", "key": "state:blowing:off", "ratio": 3.2, "share": 0.9, "n": 900},))
    res = BenchResult((c,), {"base": "truth", "seeds": 1, "effects": []})
    back = BenchResult.from_dict(json.loads(json.dumps(res.to_dict())))
    assert back.cases[0].also == "blowing_dead_time" and back.summary()["pairs_both_top"] == 1
    assert back.cases[0].findings == c.findings
    assert "also blowing_dead_time" in back.report()
    old = res.to_dict()
    del old["cases"][0]["also"], old["cases"][0]["findings"]
    assert BenchResult.from_dict(old).cases[0].also is None
    assert BenchResult.from_dict(old).cases[0].findings == ()


def test_bad_options_are_one_line_errors(tmp_path):
    from ftbsysid.cli import app

    r = CliRunner().invoke(app, ["gap-bench", "--effects", "bogus_effect", "--seeds", "1"])
    assert r.exit_code == 2 and "bogus_effect" in r.output and "Traceback" not in r.output
    foreign = tmp_path / "day1"
    foreign.mkdir()
    (foreign / "run_0001.h5").write_bytes(b"not mine")
    r = CliRunner().invoke(app, ["gap-bench", "--effects", "none", "--seeds", "1", "--out", str(foreign)])
    assert r.exit_code == 2 and "--out" in r.output and (foreign / "run_0001.h5").read_bytes() == b"not mine"
    r = CliRunner().invoke(app, ["gap-bench", "--base", "guess", "--seeds", "1"])
    assert r.exit_code == 2 and "--base" in r.output
    with pytest.raises(BenchError):
        run_bench(["none"], 0)
    r = CliRunner().invoke(app, ["gap-bench", "--effects", "none", "--seeds", "1", "--resume", str(tmp_path / "no.json")])
    assert r.exit_code == 2 and "no.json" in r.output and "Traceback" not in r.output
    (tmp_path / "other.json").write_text('{"schema": "ftbsysid.fit/1"}')
    r = CliRunner().invoke(app, ["gap-bench", "--effects", "none", "--seeds", "1", "--resume", str(tmp_path / "other.json"),
                                 "--json", str(tmp_path / "other.json")])
    assert r.exit_code == 2 and "other.json" in r.output and "not overwritten" in r.output


def test_a_bench_cut_short_resumes_without_rerunning_its_campaigns(tmp_path):
    """``resume``: the campaigns of an earlier bench that this one would make again (same
    effects, plan, seed and drawn magnitudes) are taken from it, in the bench's order; one
    that ended in an error, and those it never reached, are run. Other settings that
    change a diagnosis are refused; each case keeps the digest of the code that ran it."""
    ran: list[tuple] = []

    def fake_map(fn, tasks):  # stands in for run_case: records what would be diagnosed
        tasks = list(tasks)
        ran.extend(t.key for t in tasks)
        return [BenchCase(t.injected, dict(t.values), t.seed, "none", plan=t.plan_tag, code="fake") for t in tasks]

    full = run_bench(["sensor_lag", "tubing_stiffness_roll"], 2, out=tmp_path / "a", executor=SimpleNamespace(map=fake_map))
    assert len(ran) == len(full.cases) == 8 and full.settings["code"] == code_digest()
    cut = BenchResult(full.cases[:2] + (BenchCase(full.cases[2].injected, dict(full.cases[2].values),
                                                   full.cases[2].seed, "error", plan=full.cases[2].plan,
                                                   error="RuntimeError: x"),), full.settings)
    path = tmp_path / "cut.json"
    path.write_text(json.dumps(cut.to_dict()))
    ran.clear()
    again = run_bench(["sensor_lag", "tubing_stiffness_roll"], 2, out=tmp_path / "b", executor=SimpleNamespace(map=fake_map),
                      resume=read_bench(path), chunk=2)
    assert [c.key for c in again.cases] == [c.key for c in full.cases]
    assert ran == [c.key for c in full.cases[2:]]  # the error again, and the 5 never reached
    assert all(c.code == "fake" for c in again.cases)
    # the confusion matrix has a row for each case label, an effect on its extended plan too
    rows = {ln.split()[0]: ln.split()[1:] for ln in again.report().splitlines()[3:8] if ln.strip()}
    assert set(rows) >= {"none", "sensor_lag", "tubing_stiffness_roll@roll45", "none@roll45"}, rows
    assert rows["tubing_stiffness_roll@roll45"][0] == "2" and rows["none@roll45"][0] == "2"  # verdict none, 2 seeds
    with pytest.raises(BenchError, match="second_round"):
        run_bench(["sensor_lag"], 2, out=tmp_path / "c", executor=SimpleNamespace(map=fake_map), resume=cut, second_round=False)
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(BenchError, match="bad.json"):
        read_bench(tmp_path / "bad.json")


def test_a_bench_split_by_seed_makes_the_same_campaigns(tmp_path):
    """``first_seed``: a campaign depends only on its case and seed (its draws come from
    ``default_rng([seed, crc32(label)])``), so seeds 1..2 of a split bench are seeds 1..2
    of the whole one, with the same drawn magnitudes and folders; the two halves joined
    with ``resume`` are the whole bench, with nothing run again."""
    names = ["sensor_lag", "static_extrapolation"]
    whole = bench_tasks(names, 3, out=tmp_path / "a")
    tail = bench_tasks(names, 2, out=tmp_path / "b", first_seed=1)
    assert [t.key for t in tail] == [t.key for t in whole if t.seed >= 1]
    assert [t.values for t in tail] == [t.values for t in whole if t.seed >= 1]
    assert {t.seed for t in tail} == {1, 2} and len(tail) == 2 * len(whole) // 3
    assert [Path(t.folder).name for t in tail] == [Path(t.folder).name for t in whole if t.seed >= 1]

    ran: list[tuple] = []

    def fake_map(fn, tasks):
        tasks = list(tasks)
        ran.extend(t.key for t in tasks)
        return [BenchCase(t.injected, dict(t.values), t.seed, "none", plan=t.plan_tag, code="fake") for t in tasks]

    head = run_bench(names, 1, out=tmp_path / "c", executor=SimpleNamespace(map=fake_map))
    rest = run_bench(names, 2, out=tmp_path / "d", executor=SimpleNamespace(map=fake_map), first_seed=1)
    assert rest.settings["first_seed"] == 1 and "seeds = 2 (1..2)" in rest.report().splitlines()[0]
    ran.clear()
    joined = run_bench(names, 3, out=tmp_path / "e", executor=SimpleNamespace(map=fake_map), resume=[head, rest])
    assert ran == [] and [c.key for c in joined.cases] == [t.key for t in whole]
    with pytest.raises(BenchError, match="first-seed"):
        bench_tasks(names, 1, out=tmp_path / "f", first_seed=-1)


def test_generator_applies_the_sensor_effects(tmp_path):
    """The potentiometers lag and the accelerometers scale as the truth says; the physics
    (balance loads, motor torque) stays the same."""
    import ftbsysid
    from ftbsysid.datasets import CampaignSpec, make_campaign

    plan = {"phi_sweep_deg": [0], "gamma_sweep_deg": [], "grid_phi_deg": [], "grid_gamma_deg": [],
            "phi_sweep_cmu": [0.0], "gamma_sweep_cmu": [], "cmu_sweep": [], "cmu_sweep_phi_deg": [],
            "grid_cmu": [], "step_cmu": [], "n_free": 1, "hold_s": 0.3, "move_s": 0.3}
    runs = {}
    for name, eff in (("off", {}), ("on", {"sensor_lag": 0.005, "accel_scale": 0.05})):
        make_campaign(tmp_path / name, seed=3, spec=CampaignSpec.from_dict({"plan": plan, "effects": eff}),
                      truth_series=False)
        runs[name] = ftbsysid.load_campaign(tmp_path / name).free[0]
    a, b = (runs[k].free_segment() for k in ("off", "on"))
    n = min(len(a), len(b))
    phi_a, phi_b = a["phi"].to_numpy()[:n], b["phi"].to_numpy()[:n]
    t = a["t"].to_numpy()[:n]
    # a 5 ms lag: the reading trails the true attitude by about lag * rate
    rate = np.gradient(phi_a, t)
    fast = np.abs(rate) > 0.5
    assert fast.sum() > 20
    lag = np.median((phi_a[fast] - phi_b[fast]) / rate[fast])
    assert 0.003 < lag < 0.007, lag
    # the accelerometers read 5 % more
    ga, gb = a["gamma_dd"].to_numpy()[:n], b["gamma_dd"].to_numpy()[:n]
    big = np.abs(ga) > 5 * np.std(ga[:50]) + 1.0
    if big.sum() > 20:
        assert 1.02 < np.median(gb[big] / ga[big]) < 1.08
    np.testing.assert_allclose(a["motor_torque"].to_numpy()[:50], b["motor_torque"].to_numpy()[:50])


def test_an_effect_that_acts_only_at_large_roll_gets_a_run_that_goes_there(tmp_path):
    """The tubing moment acts beyond |phi| = 40 deg, which the bench's free runs (released
    within 3 deg of equilibrium) never reach: its campaigns get one more free run released
    at phi = 45 deg (``PLAN_REACH``), and the null case is run on that plan too, so that
    such a run is shown not to invent the effect. On a campaign with only that run, the
    diagnosis can test the tubing moment; with only a run of the plain plan it cannot."""
    import ftbsysid
    from ftbsysid.datasets import BadSpec, CampaignSpec, load_truth, make_campaign
    from ftbsysid.gap.candidates import testability
    from ftbsysid.gap.data import gap_data

    assert "tubing_stiffness_roll" in PLAN_REACH and "tubing_stiffness_roll" not in NOT_INJECTED
    tasks = bench_tasks(["tubing_stiffness_roll", "sensor_lag"], 1, out=tmp_path / "b")
    by = {(t.injected, t.plan_tag): t for t in tasks}
    assert set(by) == {((), ""), (("tubing_stiffness_roll",), "roll45"), (("sensor_lag",), ""), ((), "roll45")}
    assert by[((), "roll45")].plan["free_release_deg"] == [[45.0, 0.0]]
    assert by[(("tubing_stiffness_roll",), "roll45")].plan["free_release_deg"] == [[45.0, 0.0]]
    assert "free_release_deg" not in by[((), "")].plan and "free_release_deg" not in by[(("sensor_lag",), "")].plan
    assert len({t.folder for t in tasks}) == len(tasks)

    plan = {"phi_sweep_deg": [], "gamma_sweep_deg": [], "grid_phi_deg": [], "grid_gamma_deg": [],
            "phi_sweep_cmu": [], "gamma_sweep_cmu": [], "cmu_sweep": [], "cmu_sweep_phi_deg": [],
            "grid_cmu": [], "step_cmu": [], "n_free": 0, "free_release_deg": [[45.0, 0.0]]}
    make_campaign(tmp_path / "far", seed=2, spec=CampaignSpec.from_dict({"plan": plan}), truth_series=False)
    (run,) = ftbsysid.load_campaign(tmp_path / "far").free
    phi = np.degrees(run.free_segment()["phi"].to_numpy())
    assert 44.0 - 1.5 < phi[0] < 46.0 + 1.5 and np.mean(np.abs(phi) > 41.0) > 0.05  # testability needs 0.02
    tables = load_truth(tmp_path / "far").tables()
    assert testability("tubing_stiffness_roll", gap_data(ftbsysid.load_campaign(tmp_path / "far")), tables) is None
    make_campaign(tmp_path / "near", seed=2, spec=CampaignSpec.from_dict({"plan": {**plan, "n_free": 1,
                                                                                  "free_release_deg": []}}),
                  truth_series=False)
    near = gap_data(ftbsysid.load_campaign(tmp_path / "near"))
    assert "40 deg" in testability("tubing_stiffness_roll", near, tables)
    with pytest.raises(BadSpec, match="free_release_deg"):
        CampaignSpec.from_dict({"plan": {"free_release_deg": [[45.0, 0.0, 1.0]]}})


def test_gap_bench_passes_its_spec_and_visibility_options_to_the_bench(tmp_path, monkeypatch):
    """``--family``, ``--plan-preset`` and ``--visibility LO:HI`` reach ``run_bench`` parsed;
    ``--base`` is identify unless asked; bad values are one-line errors (exit 2)."""
    import ftbsysid.gap.bench as gb
    from ftbsysid.cli import app

    seen: list[dict] = []

    def fake_run_bench(effects, seeds, **kw):
        seen.append({"effects": effects, "seeds": seeds, **kw})
        return BenchResult((), {"base": kw["base"], "seeds": seeds})

    real = gb.run_bench
    monkeypatch.setattr(gb, "run_bench", fake_run_bench)
    r = CliRunner().invoke(app, ["gap-bench", "--effects", "coulomb_friction_roll", "--seeds", "1", "--visibility",
                                 "2:3.5", "--family", "stress", "--plan-preset", "tunnel-day", "--no-null", "-q"])
    assert r.exit_code == 0, r.output
    (kw,) = seen
    assert kw["effects"] == ["coulomb_friction_roll"] and kw["seeds"] == 1 and kw["null"] is False
    assert kw["base"] == "identify" and kw["family"] == "stress" and kw["plan_preset"] == "tunnel-day"
    assert kw["visibility"] == (2.0, 3.5)
    r = CliRunner().invoke(app, ["gap-bench", "--effects", "none", "--seeds", "1", "--visibility", "2", "--base",
                                 "truth", "-q"])
    assert r.exit_code == 0 and seen[-1]["visibility"] == (2.0, 2.0) and seen[-1]["base"] == "truth"
    assert seen[-1]["family"] is None and seen[-1]["plan_preset"] is None
    n = len(seen)
    for bad in ("3:2", "0:1", "a:b", "1:2:3", "nan"):
        r = CliRunner().invoke(app, ["gap-bench", "--effects", "none", "--seeds", "1", "--visibility", bad])
        assert r.exit_code == 2 and "--visibility" in r.output and "Traceback" not in r.output, (bad, r.output)
    assert len(seen) == n  # refused before any bench
    monkeypatch.setattr(gb, "run_bench", real)
    for opt, bad in (("--family", "gaussian"), ("--plan-preset", "night-shift")):
        r = CliRunner().invoke(app, ["gap-bench", "--effects", "none", "--seeds", "1", opt, bad])
        assert r.exit_code == 2 and opt in r.output and bad in r.output and "Traceback" not in r.output, r.output


def test_visibility_is_drawn_per_campaign_and_sizes_its_effect(tmp_path, monkeypatch):
    """With ``visibility=(lo, hi)`` each single-effect task carries a visibility drawn
    log-uniform in the range from its seed (no magnitude yet); the campaign's spec has the
    family and the preset, with the effect's plan additions on top; ``run_case`` sizes the
    effect with ``magnitude_for_visibility`` on that spec and seed, and the case records
    the magnitude, the visibility and its channel under the task's key."""
    import ftbsysid.datasets.visibility as dv
    import ftbsysid.gap.bench as gb
    from ftbsysid.datasets.stress import StressAeroTruth
    from ftbsysid.datasets.visibility import Visibility
    from ftbsysid.model.effects import Effects

    names = ["coulomb_friction_roll", "tubing_stiffness_roll"]
    kw = dict(visibility=(1.0, 8.0), family="stress", plan_preset="tunnel-day", pairs=[tuple(names)])
    tasks = bench_tasks(names, 2, out=tmp_path / "a", **kw)
    again = bench_tasks(names, 2, out=tmp_path / "b", **kw)
    singles = [t for t in tasks if len(t.injected) == 1]
    assert [t.visibility for t in tasks] == [t.visibility for t in again] and len(singles) == 4
    assert all(1.0 <= t.visibility <= 8.0 and t.values == {} for t in singles)
    assert len({t.visibility for t in singles}) == 4  # by case and by seed
    assert all(t.visibility is None and (t.values or not t.injected) for t in tasks if len(t.injected) != 1)
    assert all(t.aero.get("family") == "stress" and t.plan["preset"] == "tunnel-day" for t in tasks)
    by = {(t.injected, t.plan_tag, t.seed): t for t in tasks}
    far = by[(("tubing_stiffness_roll",), "roll45", 0)]
    assert far.plan["free_release_deg"] == [[45.0, 0.0]] and "free_release_deg" not in by[((), "", 0)].plan
    spec = far.spec()
    assert isinstance(spec.aero, StressAeroTruth) and spec.aero_keep == ()
    assert spec.plan.n_free == 6 and [45.0, 0.0] in [list(x) for x in spec.plan.free_release_deg]
    assert bench_tasks(["sensor_lag"], 1, out=tmp_path / "c")[1].plan == gb.bench_plan()  # no preset: as before

    asked: list[tuple] = []

    def fake_magnitude(spec, seed, name, target):
        asked.append((spec, seed, name, target))
        return Effects(coulomb_roll=1.25e-3), Visibility({"phi": target}, "phi", target, ("free_01",))

    made: list[dict] = []

    def fake_diagnosed(task, values):
        made.append(dict(values))
        raise RuntimeError("not diagnosed in this test")

    monkeypatch.setattr(dv, "magnitude_for_visibility", fake_magnitude)
    monkeypatch.setattr(gb, "_diagnosed", fake_diagnosed)
    task = by[(("coulomb_friction_roll",), "", 1)]
    case = gb.run_case(task)
    ((spec, seed, name, target),) = asked
    assert (seed, name, target) == (1, "coulomb_friction_roll", task.visibility)
    assert isinstance(spec.aero, StressAeroTruth) and spec.effects == Effects()  # the campaign without the effect
    assert made == [{"coulomb_roll": 1.25e-3}] and case.values == {"coulomb_roll": 1.25e-3}
    assert case.visibility == task.visibility and case.visibility_channel == "phi" and case.key == task.key
    back = BenchResult.from_dict(json.loads(json.dumps(BenchResult((case,), {}).to_dict()))).cases[0]
    assert back.visibility == task.visibility and back.visibility_channel == "phi" and back.key == task.key
    assert "visibility" in "\n".join(BenchResult((case,), {}).case_lines(case))


def test_an_older_bench_json_reads_back_and_resumes(tmp_path):
    """A bench saved before the visibility and the spec options (no such case fields nor
    settings) reads back with none of them, keys its cases by their magnitudes as before,
    and resumes a bench of the same settings; a bench asking a visibility is refused it."""
    (task,) = bench_tasks(["sensor_lag"], 1, null=False, out=tmp_path / "t")
    drawn = task.values["sensor_lag"]
    old = {"schema": "ftbsysid.gap-bench/1",
           "settings": {"effects": ["sensor_lag"], "seeds": 1, "first_seed": 0, "base": "truth",
                        "min_fraction": 0.3, "second_round": True, "pairs": [], "code": "0123456789ab"},
           "not_injected": {},
           "cases": [{"injected": ["sensor_lag"], "values": {"sensor_lag": drawn}, "seed": 0,
                      "diagnosed": "sensor_lag", "ties": [], "ranks": {"sensor_lag": 1}, "localised": True,
                      "gap_closed": {"sensor_lag": 0.9}, "seconds": 12.0, "error": None, "plan": "",
                      "code": "0123456789ab"}]}
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    res = read_bench(path)
    (c,) = res.cases
    assert c.visibility is None and c.visibility_channel is None
    assert c.key == (("sensor_lag",), "", 0, (("sensor_lag", drawn),)) == task.key
    assert "visibility" not in res.report()

    ran: list[tuple] = []

    def fake_map(fn, tasks):
        tasks = list(tasks)
        ran.extend(t.key for t in tasks)
        return [BenchCase(t.injected, dict(t.values), t.seed, "none", plan=t.plan_tag) for t in tasks]

    ex = SimpleNamespace(map=fake_map)
    again = run_bench(["sensor_lag"], 1, base="truth", null=False, out=tmp_path / "a", executor=ex, resume=res)
    assert ran == [] and again.cases == res.cases
    with pytest.raises(BenchError, match="visibility"):
        run_bench(["sensor_lag"], 1, base="truth", null=False, out=tmp_path / "b", executor=ex, resume=res,
                  visibility=(2.0, 2.0))
    with pytest.raises(BenchError, match="base"):
        run_bench(["sensor_lag"], 1, null=False, out=tmp_path / "c", executor=ex, resume=res)  # identify now
