"""Benchmark of one gap-diagnosis refit (run by hand: ``python benchmarks/bench_refit.py``).

Case: the bench's campaign plan (``ftbsysid.gap.bench.bench_plan``: 4 free runs, 6 step
runs), seed 0, with a residual suspension inertia (``cancellation_inertia``, dI_A =
2e-3 kg m^2) in its truth; the candidate's refit from the generator's own parameters
(globals, the effect and the initial conditions fitted, 10 iterations). It is timed with
the refits' fast Jacobian (``problem.FAST_JAC``: the optimiser's residual reused, a step
column that is exactly 0 not simulated again) and, in the same run, without it, the
baseline. Prints the median wall time of each, their ratio, and whether the two fits
agree to the last bit (they must: the same numbers are computed, fewer times).
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import ftbsysid
from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
from ftbsysid.gap import problem
from ftbsysid.gap import refit as rf
from ftbsysid.gap.bench import bench_plan
from ftbsysid.gap.data import gap_data
from ftbsysid.model.params import pack_params


def _time(fn, repeats: int) -> tuple[float, object]:
    out, ts = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def main(repeats: int = 3) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "camp"
        spec = CampaignSpec.from_dict({"plan": bench_plan(), "effects": {"dI_A": 2e-3}})
        make_campaign(folder, seed=0, spec=spec, truth_series=False)
        data = gap_data(ftbsysid.load_campaign(folder))
        truth = load_truth(folder)
        tables, theta = truth.tables(), pack_params(truth.spec.model)

        def fit():
            return rf.refit(data, tables, theta, "cancellation_inertia", max_nfev=10)

        fit()  # compile and warm the caches
        problem.FAST_JAC = False
        t_base, base = _time(fit, repeats)
        problem.FAST_JAC = True
        t_fast, fast = _time(fit, repeats)
    same = (base.chi2 == fast.chi2 and base.values == fast.values and np.array_equal(base.theta, fast.theta)
            and base.nfev == fast.nfev)
    print(f"refit of cancellation_inertia ({len(data.free)} free, {len(data.step)} step runs, "
          f"{base.nfev} evaluations): baseline {t_base:.2f} s, fast Jacobian {t_fast:.2f} s, "
          f"ratio {t_base / t_fast:.2f}; identical fits: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
