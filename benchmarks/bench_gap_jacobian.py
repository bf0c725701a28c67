"""The gap refits' Jacobian with an effect on: exact columns against differences (run by
hand: ``python benchmarks/bench_gap_jacobian.py [--repeats N] [--effects a,b]``).

Case: the bench's campaign plan (``ftbsysid.gap.bench.bench_plan``: 4 free runs, 6 step
runs), seed 0, no effect in its truth; for each effect, the candidate's problem at the
truth with the effect's typical values, as a refit sees it (globals, effect fields,
initial conditions and clock offsets). Its Jacobian is timed with the free runs'
columns from one forward-sensitivity pass (this code), and, alternating with it in the
same run, with those columns differenced (one simulation per global, per effect field
and per initial condition: the code before the effects' sensitivities, kept as the
path of the effects with a history). Prints, per effect, the median CPU time of each,
their ratio, and the largest difference of a free-run column relative to its norm (the
forward differences' own truncation error, about 1e-4 to 1e-3).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

import ftbsysid  # noqa: E402
from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign  # noqa: E402
from ftbsysid.gap import problem  # noqa: E402
from ftbsysid.gap import refit as rf  # noqa: E402
from ftbsysid.gap.bench import bench_plan  # noqa: E402
from ftbsysid.gap.data import gap_data  # noqa: E402
from ftbsysid.model.effects import EFFECTS  # noqa: E402
from ftbsysid.model.params import pack_params  # noqa: E402

#: The effects without a history and the sensors: their refits take the exact columns.
DEFAULT_EFFECTS = ("coulomb_friction_gamma", "cancellation_inertia", "cancellation_gravity", "aero_hysteresis",
                   "blowing_dependent_damping", "sensor_lag")


def _problem(data, tables, theta, effect):
    """The candidate's problem at the truth, its x and steps (1e-4 of each typical value
    for the effect fields)."""
    base = rf.RefitResult(None, theta, {}, {d.run_id: d.x0 for d in data.free}, 0.0, 0, 0, np.zeros((0, 0)), True, 0,
                          {d.run_id: 2e-4 for d in data.free})
    b, x0, steps0 = rf.linearisation(data, tables, base)
    values = dict(EFFECTS[effect].typical)
    prob = problem.GapProblem(data, tables, theta, effect, b.vary_names, effect_values=values)
    ev = [values[f] for f in prob.efields]
    x = np.concatenate([x0[:b.n_g], ev, x0[b.n_g:]])
    steps = np.concatenate([steps0[:b.n_g], [1e-4 * abs(v) for v in ev], steps0[b.n_g:]])
    return prob, x, steps


def _cpu(fn) -> tuple[float, np.ndarray]:
    t0 = time.process_time()
    out = fn()
    return time.process_time() - t0, out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--effects", default=",".join(DEFAULT_EFFECTS))
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "camp"
        make_campaign(folder, seed=0, spec=CampaignSpec.from_dict({"plan": bench_plan()}), truth_series=False)
        data = gap_data(ftbsysid.load_campaign(folder))
        truth = load_truth(folder)
    tables, theta = truth.tables(), pack_params(truth.spec.model)
    supported = problem.sensitivities_supported
    print(f"{len(data.free)} free, {len(data.step)} step runs; CPU seconds per Jacobian, median of {args.repeats}")
    ratios = []
    for effect in [e.strip() for e in args.effects.split(",") if e.strip()]:
        prob, x, steps = _problem(data, tables, theta, effect)
        r0 = prob.residual(x)
        prob.jac(x, steps, r0)  # compile and warm
        exact, diff = [], []
        for _ in range(args.repeats):
            t, J1 = _cpu(lambda: prob.jac(x, steps, r0))
            exact.append(t)
            problem.sensitivities_supported = lambda eff: False
            try:
                t, J2 = _cpu(lambda: prob.jac(x, steps, r0))
            finally:
                problem.sensitivities_supported = supported
            diff.append(t)
        nf = prob.prob.y.size
        rel = max(float(np.linalg.norm(J1[:nf, j] - J2[:nf, j]) / np.linalg.norm(J2[:nf, j]))
                  for j in range(prob.n_g + prob.n_e + 4 * prob.nf) if np.any(J2[:nf, j]))
        te, td = statistics.median(exact), statistics.median(diff)
        ratios.append(td / te)
        print(f"{effect:28s} exact {te:6.3f} s  differenced {td:6.3f} s  ratio {td / te:5.2f}  "
              f"largest column difference {rel:.1e}")
    print(f"median ratio {statistics.median(ratios):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
