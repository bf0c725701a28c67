"""``datasets make --plan-add``: a design's runs flown after the campaign's own, which stay
byte for byte as without them."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ftbsysid.cli import app
from ftbsysid.datasets import BadSpec, CampaignSpec, load_truth, make_campaign
from ftbsysid.datasets.plan_add import plan_runs, with_plan_add
from ftbsysid.ingest import load_campaign

#: A very short day: one sweep, one step, one free run.
TINY = {"plan": {"phi_sweep_deg": [-10, 0, 10], "gamma_sweep_deg": [0], "grid_phi_deg": [], "grid_gamma_deg": [],
                 "phi_sweep_cmu": [0.0], "gamma_sweep_cmu": [], "cmu_sweep": [], "cmu_sweep_phi_deg": [],
                 "grid_cmu": [], "step_cmu": [[0.0, 0.02]], "step_repeats": 1, "n_free": 1, "hold_s": 0.3,
                 "move_s": 0.2, "free_max_s": 1.0}}

PLAN = {"schema": "ftbsysid.design/1",
        "holds": [{"phi_deg": 20.0, "gamma_deg": 10.0, "cmu": 0.0, "seconds": 0.5},
                  {"phi_deg": -15.0, "gamma_deg": -5.0, "cmu": 0.01, "seconds": 0.8}],
        "free_releases": [{"phi_deg": 5.0, "gamma_deg": -3.0, "cmu": 0.01}],
        "step_runs": [{"phi_deg": 10.0, "gamma_deg": 0.0, "cmu_from": 0.0, "cmu_to": 0.02}],
        "predicted_stderr": {"C_pd": {"now": 1e-5, "after": 8e-6}}, "cost_min": 9.5, "why": ["..."]}


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("plan_add")
    plan = root / "plan.json"
    plan.write_text(json.dumps(PLAN))
    spec = CampaignSpec.from_dict(TINY)
    make_campaign(root / "a", seed=3, spec=spec)
    make_campaign(root / "b", seed=3, spec=with_plan_add(spec, plan))
    return root / "a", root / "b", plan


def test_original_runs_byte_identical(pair: tuple[Path, Path, Path]) -> None:
    a, b, _ = pair
    orig = sorted(a.glob("*.h5"))
    assert len(orig) == 4
    for f in orig:
        assert _sha(f) == _sha(b / f.name), f.name
    assert len(list(b.glob("*.h5"))) == len(orig) + 4  # wind_off + static of the holds, free, step


def test_added_runs_fly_the_plan(pair: tuple[Path, Path, Path]) -> None:
    _, b, _ = pair
    camp = load_campaign(b)
    added = [r for r in camp.runs if r.run_id > "run_0004"]
    kinds = [r.kind for r in added]
    assert kinds == ["wind_off", "static", "free", "step"]
    static = added[1]
    sets = [(math.degrees(h.phi_set), math.degrees(h.gamma_set), h.cmu_right - h.cmu_left) for h in static.meta.holds]
    assert np.allclose(sets, [(20.0, 10.0, 0.0), (-15.0, -5.0, 0.01)], atol=1e-9)
    durations = [h.t_end - h.t_start for h in static.meta.holds]
    assert durations == pytest.approx([0.5, 0.8], abs=2e-3)
    free = added[2]
    seg = free.segment("locked")
    assert np.degrees(seg["phi"].mean()) == pytest.approx(5.0, abs=0.3)
    assert np.degrees(seg["gamma"].mean()) == pytest.approx(-3.0, abs=0.3)
    assert np.median(free.data["cmu_command"]) == pytest.approx(0.01, abs=1e-4)
    step = added[3]
    assert math.degrees(step.meta.holds[0].phi_set) == pytest.approx(10.0)
    c = step.data["cmu_command"].to_numpy(float)
    assert c[0] == pytest.approx(0.0, abs=1e-4) and c[-1] == pytest.approx(0.02, abs=1e-4)
    truth = load_truth(b)
    assert truth.spec.plan.added_free == ((5.0, -3.0, 0.01),)


def test_plan_runs_rejects_other_documents() -> None:
    with pytest.raises(BadSpec, match="schema"):
        plan_runs({"schema": "ftbsysid.fit/1"}, "x.json")
    with pytest.raises(BadSpec, match=r"holds\[0\]\.seconds"):
        plan_runs({"schema": "ftbsysid.design/1", "holds": [{"phi_deg": 1, "gamma_deg": 0, "cmu": 0, "seconds": 0}]},
                  "x.json")
    with pytest.raises(BadSpec, match=r"free_releases\[0\]\.cmu"):
        plan_runs({"schema": "ftbsysid.design/1", "free_releases": [{"phi_deg": 1, "gamma_deg": 0, "cmu": "a"}]},
                  "x.json")


def test_cli_plan_add_bad_file_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "plan.json"
    bad.write_text(json.dumps({"schema": "nope"}))
    r = CliRunner().invoke(app, ["datasets", "make", str(tmp_path / "out"), "--plan-add", str(bad)])
    assert r.exit_code == 2
    assert "schema" in r.output and len(r.output.strip().splitlines()) == 1
