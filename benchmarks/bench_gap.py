"""Gap-diagnosis bench (issue 4): inject one effect at a random realistic magnitude, diagnose blind.

    python benchmarks/bench_gap.py [--effects a,b] [--seeds N] [--base truth|identify] [--out DIR]

For every effect (and the null case) and seed: a small campaign (4 free runs, 3 step
runs) whose truth holds the effect with its magnitude drawn uniformly within the
registry's realistic range (at least 30 % of the range's largest magnitude, so that it is
there to find), the base model without it (``truth``: the true parameters and tables, which
isolates the diagnosis; ``identify``: the pipeline's own fit), the diagnosis over all
candidates, not told what was injected. Prints the confusion matrix (injected x
diagnosed), the localisation (channel of the leading finding) and the shrink.
Slow: a few minutes per campaign on one idle core.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

#: Channels where each effect must show (the localisation check).
CHANNELS = {
    "coulomb_friction_roll": {"phi", "gamma"}, "coulomb_friction_gamma": {"phi", "gamma"},
    "tubing_stiffness_roll": {"phi", "gamma"}, "cancellation_inertia": {"phi", "gamma"},
    "cancellation_gravity": {"phi", "gamma"}, "cancellation_delay": {"phi", "gamma"},
    "blowing_dead_time": {"M_phi", "M_gamma"}, "blowing_second_order": {"M_phi", "M_gamma"},
    "blowing_dependent_damping": {"phi", "gamma"}, "aero_hysteresis": {"phi", "gamma"},
    "static_extrapolation": {"phi", "gamma"}, "sensor_lag": {"phi", "gamma"}, "accel_scale": set(),
}


def _spec(effects: dict):
    from ftbsysid.datasets import CampaignSpec

    plan = {"phi_sweep_deg": [-20, -10, 0, 10, 20], "gamma_sweep_deg": [-10, 0, 10], "grid_phi_deg": [],
            "grid_gamma_deg": [], "phi_sweep_cmu": [0.0, 0.02], "gamma_sweep_cmu": [], "cmu_sweep": [],
            "cmu_sweep_phi_deg": [], "grid_cmu": [], "step_cmu": [[0.0, 0.02], [0.0, -0.02], [-0.01, 0.01]],
            "step_repeats": 1, "n_free": 4, "hold_s": 0.6, "move_s": 0.4}
    return CampaignSpec.from_dict({"plan": plan, "effects": effects})


def draw(name: str, rng: np.random.Generator) -> dict:
    from ftbsysid.model.effects import EFFECTS

    out = {}
    for f, lo, hi in EFFECTS[name].ranges:
        big = max(abs(lo), abs(hi))
        while True:
            v = float(rng.uniform(lo, hi))
            if abs(v) >= 0.3 * big:
                break
        out[f] = v
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--effects", default=None)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--base", choices=("truth", "identify"), default="truth")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    import ftbsysid
    from ftbsysid.datasets import load_truth, make_campaign
    from ftbsysid.gap import GapDiagnosis
    from ftbsysid.model.effects import EFFECTS

    names = a.effects.split(",") if a.effects else list(EFFECTS)
    cases = ["none"] + names
    root = Path(a.out or tempfile.mkdtemp(prefix="gapbench"))
    conf: Counter = Counter()
    rows = []
    for case in cases:
        for seed in range(a.seeds):
            rng = np.random.default_rng(1000 + seed)
            eff = {} if case == "none" else draw(case, rng)
            folder = root / f"{case}_{seed}"
            make_campaign(folder, seed=seed, spec=_spec(eff), overwrite=True, truth_series=False)
            camp = ftbsysid.load_campaign(folder)
            tr = load_truth(folder)
            t0 = time.perf_counter()
            if a.base == "truth":
                res = GapDiagnosis().fit(camp, base=tr.spec.model, tables=tr.tables())
            else:
                res = GapDiagnosis().fit(camp)
            got = res.verdict["effect"]
            conf[(case, got)] += 1
            top = next((f for f in res.findings if f.significant), None)
            win = res.candidates[0] if res.candidates and res.candidates[0].qualifies else None
            rows.append({"injected": case, "values": eff, "seed": seed, "diagnosed": got,
                         "ties": res.verdict.get("ties", []),
                         "top_channel": top.channel if top else None, "top_region": top.region if top else None,
                         "localised": bool(top and top.channel in CHANNELS.get(case, set())) if case != "none" else top is None,
                         "gap_closed": win.gap_closed if win else None, "seconds": time.perf_counter() - t0})
            print(json.dumps(rows[-1]), flush=True)
    labels = sorted({g for _, g in conf} | set(cases))
    print("\nconfusion (rows injected, columns diagnosed):")
    print(" " * 28 + " ".join(f"{lab[:8]:>8s}" for lab in labels))
    for c in cases:
        print(f"{c:28s}" + " ".join(f"{conf[(c, g)]:8d}" for g in labels))
    single = [r for r in rows if r["injected"] != "none"]
    if single:
        print(f"ranked first: {sum(r['diagnosed'] == r['injected'] for r in single)}/{len(single)}; "
              f"localised: {sum(r['localised'] for r in single)}/{len(single)}; "
              f"gap closed (median of wins): {np.median([r['gap_closed'] for r in single if r['gap_closed'] is not None] or [np.nan]):.2f}")


if __name__ == "__main__":
    main()
