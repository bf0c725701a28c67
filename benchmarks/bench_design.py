"""Does a design deliver what it predicts? (run by hand, not part of the tests)

For stress-family tunnel-day campaigns (``CampaignSpec().chosen(family="stress",
plan_preset="tunnel-day")``, seeds ``--first-seed`` ..): identify the campaign (static,
fit-step, fit-free), design ``--budget-min`` of runs (``ftbsysid design``), make the
campaign again with ``--plan-add`` and refit it; also a random plan of the same tunnel
time (candidates drawn uniformly from the same set) made and refitted. Per parameter:
predicted sigma after / obtained sigma, coverage of the truth (|z| <= 2) with the plan,
and the random plan's sigma over the design's.

Every step goes through the command line, as a user would run it, in
``WORKDIR/s<seed>/``; a step whose output exists is not run again (resume).

Usage::

    nice -n 10 python benchmarks/bench_design.py --seeds 10 --workdir /tmp/bench_design --json out.json
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

NAMES = ("C_pd", "C_gd", "C_pdd", "D_pd", "D_gd", "D_gdd", "tau_phi", "tau_gamma")


def cli(*args: str) -> None:
    """One ``ftbsysid`` command (exit 1, a fit that did not converge, still wrote its document)."""
    r = subprocess.run([sys.executable, "-m", "ftbsysid.cli", *args, "--quiet"], capture_output=True, text=True)
    if r.returncode not in (0, 1):
        raise RuntimeError(f"ftbsysid {' '.join(args)}: exit {r.returncode}: {r.stderr.strip()}")


def identify(camp: Path, out: Path, tag: str) -> dict[str, Any]:
    """static, fit-step, fit-free of a campaign; the free-fit document."""
    static, step, free = out / f"static{tag}.h5", out / f"step{tag}.json", out / f"free{tag}.json"
    if not static.exists():
        cli("static", str(camp), "-o", str(static))
    if not step.exists():
        cli("fit-step", str(camp), "--json", str(step))
    if not free.exists():
        cli("fit-free", str(camp), "--static", str(static), "--blowing", str(step), "--json", str(free))
    return json.loads(free.read_text())


def make(out: Path, seed: int, plan: Path | None = None) -> None:
    """The campaign (with a plan added)."""
    if (out / "truth.json").exists():
        return
    extra = ["--plan-add", str(plan)] if plan else []
    cli("datasets", "make", str(out), "--seed", str(seed), "--family", "stress", "--plan-preset", "tunnel-day",
        "--overwrite", *extra)


def random_plan(base: Path, design_doc: dict[str, Any], seed: int, path: Path) -> None:
    """A plan of the same tunnel time, candidates drawn uniformly from the design's set."""
    if path.exists():
        return
    import ftbsysid
    from ftbsysid.design import candidate_set
    from ftbsysid.design.result import SCHEMA
    from ftbsysid.fits.static import load_static_database

    camp = ftbsysid.load_campaign(base / "camp")
    db = load_static_database(base / "static.h5")
    cands = candidate_set(camp, db, json.loads((base / "free.json").read_text())).all
    rng = np.random.default_rng(seed)
    left = float(design_doc["cost_min"])
    doc: dict[str, Any] = {"schema": SCHEMA, "holds": [], "free_releases": [], "step_runs": [],
                           "predicted_stderr": {}, "cost_min": 0.0, "why": []}
    key = {"hold": "holds", "free": "free_releases", "step": "step_runs"}
    for _ in range(10_000):
        fit = [c for c in cands if c.cost_min <= left + 1e-9]
        if not fit:
            break
        c = fit[int(rng.integers(0, len(fit)))]
        doc[key[c.kind]].append(c.to_dict())
        doc["cost_min"] += c.cost_min
        left -= c.cost_min
    path.write_text(json.dumps(doc, indent=1))


def one_seed(seed: int, work: Path, budget: float) -> dict[str, Any]:
    base = work / f"s{seed}"
    base.mkdir(parents=True, exist_ok=True)
    make(base / "camp", seed)
    free0 = identify(base / "camp", base, "")
    plan = base / "plan.json"
    if not plan.exists():
        cli("design", str(base / "camp"), "--fit", str(base / "free.json"), "--static", str(base / "static.h5"),
            "--blowing", str(base / "step.json"), "--budget-min", str(budget), "--json", str(plan))
    design = json.loads(plan.read_text())
    make(base / "camp_plan", seed, plan)
    free1 = identify(base / "camp_plan", base, "_plan")
    random_plan(base, design, 1000 + seed, base / "plan_random.json")
    make(base / "camp_random", seed, base / "plan_random.json")
    free2 = identify(base / "camp_random", base, "_random")
    truth = json.loads((base / "camp" / "truth.json").read_text())["spec"]["model"]
    out: dict[str, Any] = {"seed": seed, "cost_min": design["cost_min"], "n_runs": len(design["why"]),
                           "converged": [f["fit"]["converged"] for f in (free0, free1, free2)], "parameters": {}}
    for n in NAMES:
        p0, p1, p2 = (f["parameters"][n] for f in (free0, free1, free2))
        pred = design["predicted_stderr"].get(n, {})
        out["parameters"][n] = {
            "now": p0["stderr"], "predicted": pred.get("after"), "obtained": p1["stderr"], "random": p2["stderr"],
            "z_plan": (p1["value"] - truth[n]) / p1["stderr"] if p1["stderr"] else None,
        }
    return out


def summary(cases: list[dict[str, Any]]) -> dict[str, Any]:
    """Median predicted/obtained, coverage within 2 sigma and random/design per parameter."""
    s: dict[str, Any] = {}
    for n in NAMES:
        rows = [c["parameters"][n] for c in cases]
        ratio = [r["predicted"] / r["obtained"] for r in rows if r["predicted"] and r["obtained"]]
        cover = [abs(r["z_plan"]) <= 2 for r in rows if r["z_plan"] is not None and math.isfinite(r["z_plan"])]
        rand = [r["random"] / r["obtained"] for r in rows if r["random"] and r["obtained"]]
        s[n] = {"pred_over_obtained_median": float(np.median(ratio)) if ratio else None,
                "covered_2sigma": float(np.mean(cover)) if cover else None,
                "random_over_design_median": float(np.median(rand)) if rand else None}
    med = [v["random_over_design_median"] for v in s.values() if v["random_over_design_median"]]
    s["median_over_parameters_random_over_design"] = float(np.median(med)) if med else None
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--budget-min", type=float, default=60.0)
    ap.add_argument("--workdir", type=Path, default=Path("bench_design"))
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    cases = []
    for seed in range(a.first_seed, a.first_seed + a.seeds):
        try:
            cases.append(one_seed(seed, a.workdir, a.budget_min))
        except RuntimeError as e:
            print(f"seed {seed}: {e}", file=sys.stderr)
            continue
        print(json.dumps(cases[-1]), flush=True)
    doc = {"cases": cases, "summary": summary(cases) if cases else {}}
    print(json.dumps(doc["summary"], indent=1))
    if a.json:
        a.json.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
