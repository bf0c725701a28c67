"""Testability of the candidates on a campaign, the folds by run, the likelihood-ratio
p-values, and the CLI's refusal of an unknown candidate."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.gap import candidates as cand
from ftbsysid.gap.candidates import folds, p_value
from ftbsysid.gap.data import gap_data
from ftbsysid.model import StaticTables


@pytest.fixture(scope="module")
def null_data(null_campaign):
    return gap_data(ftbsysid.load_campaign(null_campaign)), load_truth(null_campaign)


def test_untestable_effects_are_named_with_the_reason(null_data):
    data, truth = null_data
    tables = truth.tables()  # covers phi +-110, gamma +-35 deg: wider than any free run
    assert max(abs(d.eq["phi"]).max() for d in data.free) < math.radians(40)
    assert "40 deg" in cand.testability("tubing_stiffness_roll", data, tables)
    assert "range" in cand.testability("static_extrapolation", data, tables)
    assert cand.testability("accel_scale", data, tables) is None  # the free runs' gamma_dd shows it
    assert cand.testability("blowing_dependent_damping", data, tables) is not None  # free runs unblown
    assert cand.testability("blowing_dead_time", data, tables) is None  # the step runs show it
    assert cand.testability("coulomb_friction_gamma", data, tables) is None
    # a table narrower than the free motion (gamma +-10 deg) makes the extrapolation testable
    narrow = StaticTables.from_function(truth.spec.aero.gamma_moment, np.radians(np.arange(-30, 31, 5.0)),
                                        np.radians(np.arange(-10, 11, 5.0)), np.array([0.0, 0.02]))
    assert cand.testability("static_extrapolation", data, narrow) is None


def test_boundary_p_value_is_half_the_chi2():
    from scipy import stats

    assert p_value("blowing_dead_time", 4.0, 1)[0] == pytest.approx(0.5 * stats.chi2.sf(4.0, 1))
    assert p_value("cancellation_gravity", 4.0, 1)[0] == pytest.approx(stats.chi2.sf(4.0, 1))
    assert p_value("blowing_dead_time", -1.0, 1)[0] == 1.0


def test_cli_bad_candidate_and_effects_are_usage_errors(null_campaign, tmp_path):
    from typer.testing import CliRunner

    from ftbsysid.cli import app

    r = CliRunner().invoke(app, ["gap", str(null_campaign), "--candidates", "warp_drive", "--fit",
                                 str(_fit_doc(tmp_path, null_campaign))])
    assert r.exit_code == 2 and "warp_drive" in r.output
    r = CliRunner().invoke(app, ["datasets", "make", str(tmp_path / "x"), "--effects", "nonsense"])
    assert r.exit_code == 2 and "nonsense" in r.output


def _fit_doc(tmp_path, folder):
    import json

    m = load_truth(folder).spec.model.to_dict()
    p = tmp_path / "fit.json"
    p.write_text(json.dumps({"parameters": {k: {"value": v} for k, v in m.items()}}))
    return p


def test_folds_are_stratified_by_blowing(null_campaign):
    """Free runs blowing off, on, off, on (the bench's plan): each fold must hold one of
    each; dealing the runs round robin in file order puts both blown runs in one fold."""
    data = gap_data(ftbsysid.load_campaign(null_campaign))
    assert len(data.free) == 4
    blown = tuple(dataclasses.replace(d, cmu=np.full_like(d.cmu, 0.02)) if i % 2 else d
                  for i, d in enumerate(data.free))
    data = dataclasses.replace(data, free=blown)
    level = {d.run_id: float(np.mean(d.cmu)) for d in data.free}
    splits = folds(data, 2)
    assert len(splits) == 2
    for train, test in splits:
        for ids in (train, test):
            levels = sorted(level[r] for r in ids if r in level)
            assert levels == pytest.approx([0.0, 0.02]), (ids, levels)
    # every run is withheld exactly once
    held = [r for _tr, te in splits for r in te]
    assert sorted(held) == sorted(data.run_ids)


def test_the_winning_start_is_recorded(null_campaign, monkeypatch):
    """Each start of a full fit is refitted and the lowest cost wins, named by its start
    (the refits faked: cost by start value); a fit worse than the floor is the base."""
    from ftbsysid.gap.refit import RefitResult

    data = gap_data(ftbsysid.load_campaign(null_campaign))
    cost = {2e-4: 5.0, -2e-4: 3.0, 1e-4: 4.0, 1e-3: 6.0}  # gauss_newton, its mirror, small, typical

    def fake_refit(train, tables, th0, effect, start=None, **kw):
        v = start["dk_G"]
        return RefitResult(effect, np.asarray(th0), {"dk_G": v}, {}, cost.get(v, 9.0), 10, 1, np.zeros((1, 1)),
                           True, 1)

    monkeypatch.setattr(cand, "refit", fake_refit)
    floor = RefitResult(None, np.zeros(3), {}, {}, 3.5, 10, 0, np.zeros((0, 0)), True, 1)
    task = cand.Task("cancellation_gravity", -1, data.run_ids, (), np.zeros(3), {}, {}, 5, floor=floor,
                     starts=({"dk_G": 1e-4}, {"dk_G": 1e-3}),
                     projected=(("gauss_newton", {"dk_G": 2e-4}), ("gauss_newton_mirror", {"dk_G": -2e-4})))
    fit = cand.run_task(task, data, None).fit
    assert (fit.start, fit.values["dk_G"], fit.floored) == ("gauss_newton_mirror", -2e-4, False)
    cost[-2e-4] = 7.0  # now the small start is best, but above the floor: the base
    fit = cand.run_task(task, data, None).fit
    assert (fit.start, fit.floored) == ("base", True)
    cost[1e-4] = 1.0
    assert cand.run_task(task, data, None).fit.start == "small"
class _Backwards:
    """An executor that runs the tasks last first and returns the results in order."""

    def map(self, fn, items):
        items = list(items)
        return [fn(t) for t in items[::-1]][::-1]


def test_full_fit_split_by_start_is_the_whole_task(null_data):
    """run_tasks runs a full fit's starts (projected, warm, typical, scan) as separate
    tasks, side by side on workers, and keeps the lowest in their order: the fit of the
    whole task in turn, to the last digit and the same start, whatever order the parts
    ran in."""
    from ftbsysid.gap.starts import effect_start, effect_starts
    from ftbsysid.model.params import pack_params

    data, truth = null_data
    tables = truth.tables()
    theta = pack_params(truth.spec.model)
    base = cand.run_tasks([cand.Task(None, -1, data.run_ids, (), theta, {}, {}, 3)], data, tables)[0].fit
    name = "coulomb_friction_gamma"
    task = cand.Task(name, -1, data.run_ids, (), base.theta, effect_start(name), base.ics, 2, floor=base,
                     starts=effect_starts(name), horizons=(0.4, 1.0), warm_shifts=base.shifts, scan=True,
                     given_theta=theta, projected=(("gauss_newton", {k: 0.5 * v for k, v in effect_start(name).items()}),))
    parts = cand.split_starts(task)
    assert [p.only for p in parts] == [0, 1, 2, 3]
    assert cand.split_starts(dataclasses.replace(task, test=data.run_ids[:1])) == [dataclasses.replace(
        task, test=data.run_ids[:1])]
    whole = cand.run_task(task, data, tables).fit
    done = [cand.run_task(p, data, tables).fit for p in parts]
    chis = [f.chi2 for f in done if f is not None]
    assert len(set(chis)) > 1  # the starts end apart: which one is kept matters
    split = cand.run_tasks([task], data, tables, _Backwards())[0].fit
    assert split.chi2 == whole.chi2 == min(chis + [base.chi2])  # the lowest, floored at the base
    assert np.array_equal(split.theta, whole.theta) and split.values == whole.values and split.start == whole.start
    assert split.ics.keys() == whole.ics.keys() and all(np.array_equal(split.ics[k], whole.ics[k]) for k in whole.ics)
