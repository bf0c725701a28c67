"""How honest are the free-motion fit's sigmas? (run by hand, not part of the tests)

For R synthetic campaigns (seeds 100 .. 100+R-1) the free-motion fit is made and, for
each of ``FREE_FIT_NAMES``, the z-score (estimate - truth) / stderr is recorded, with the
reported sigma (``stderr``: coloured-residual Cramer-Rao plus propagated table part) and
with the white-residual bound (``stderr_white``). Calibrated sigmas give
P(|z| <= 1) ~ 0.683, P(|z| <= 2) ~ 0.954, mean z ~ 0 and std z ~ 1.

Modes (``--mode``):

``true-tables``
    Free runs only (4 per campaign), the truth changed away from the paper's Table 1 as
    in ``tests/fits/test_free.py``; the fit is given the campaign's TRUE static tables,
    so only the output-error machinery is tested (the table part of sigma is zero).
``estimated-tables``
    The default test day with its static runs (``n_free`` 4, no step runs) and the same
    changed truth; the static tables come from ``build_static_database`` and the
    database is passed to the fit, which then propagates the tables' uncertainty modes.

Usage::

    python benchmarks/calibration_free.py --mode true-tables --realisations 30
    python benchmarks/calibration_free.py --mode estimated-tables --realisations 8 --workers 2
    python benchmarks/calibration_free.py --realisations 200 --scheduler tcp://host:8786

BLAS / numba threads are limited to one per worker, because the workers share the cores. The
realisations run through :class:`ftbsysid.parallel.Executor`: serially, on ``--workers``
local Dask processes, or on a Dask cluster (``--scheduler``); the results do not depend
on which (each realisation is seeded).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from ftbsysid.datasets.presets import FREE_ONLY_PLAN as FREE_ONLY  # noqa: E402
from ftbsysid.datasets.presets import OFF_PAPER_MODEL as CHANGED_MODEL  # noqa: E402

#: The default test day (static runs included) with 4 free runs and no step runs.
WITH_STATIC = {"n_free": 4, "step_repeats": 0, "step_cmu": []}

MODES = ("true-tables", "estimated-tables")
FIRST_SEED = 100


def make_spec(mode: str):
    from ftbsysid.datasets import CampaignSpec

    plan = FREE_ONLY if mode == "true-tables" else WITH_STATIC
    return CampaignSpec().updated({"model": CHANGED_MODEL, "plan": plan})


def one_realisation(seed: int, mode: str) -> dict:
    """Generate, load and fit one campaign; return z-scores and sigma parts per parameter."""
    import ftbsysid
    from ftbsysid.datasets import load_truth, make_campaign
    from ftbsysid.fits.free import FreeFit
    from ftbsysid.model.params import FREE_FIT_NAMES

    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix=f"calib_free_{seed}_"))
    try:
        outdir = tmp / "campaign"
        make_campaign(outdir, seed=seed, spec=make_spec(mode), truth_series=False)
        truth = load_truth(outdir)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            campaign = ftbsysid.load_campaign(outdir)
        t_gen = time.perf_counter() - t0
        if mode == "true-tables":
            tables = truth.tables()
        else:
            from ftbsysid.fits.static import build_static_database

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tables = build_static_database(campaign)
        m = truth.spec.model
        t1 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = FreeFit(divergence=False).fit(campaign, tables, blowing={"tau_l": m.tau_l, "tau_n": m.tau_n})
        t_fit = time.perf_counter() - t1
        r = res.result
        parts = r.extra["sigma_parts"]
        out: dict = {"seed": seed, "ok": True, "converged": bool(r.fit.converged),
                     "t_gen": t_gen, "t_fit": t_fit, "t_total": time.perf_counter() - t0,
                     "n_warnings": len(r.fit.warnings), "warnings": list(r.fit.warnings),
                     "status": r.fit.status, "iterations": r.fit.iterations,
                     "rms": dict(r.fit.rms), "noise": dict(r.extra.get("noise", {})), "params": {}}
        for n in FREE_FIT_NAMES:
            e = r.parameters[n]
            true = float(getattr(m, n))
            err = e.value - true
            out["params"][n] = {
                "value": e.value, "truth": true, "stderr": e.stderr, "stderr_white": e.stderr_white,
                "z": err / e.stderr if e.stderr else math.nan,
                "z_white": err / e.stderr_white if e.stderr_white else math.nan,
                "crb": parts[n]["crb"], "white": parts[n]["white"], "tables": parts[n]["tables"],
            }
        return out
    except Exception as exc:  # a failed realisation is counted and reported, not fatal
        return {"seed": seed, "ok": False, "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(), "t_total": time.perf_counter() - t0}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _median_ratio(num: np.ndarray, den: np.ndarray) -> float:
    ok = den > 0
    return float(np.median(num[ok] / den[ok])) if ok.any() else math.nan


def summarise(results: list[dict], mode: str) -> str:
    from ftbsysid.model.params import FREE_FIT_NAMES

    good = [r for r in results if r["ok"]]
    lines = []
    lines.append(f"mode {mode}: {len(good)} of {len(results)} realisations fitted"
                 f" ({sum(r['converged'] for r in good)} converged)")
    for r in results:
        if not r["ok"]:
            lines.append(f"  seed {r['seed']} FAILED: {r['error']}")
    if not good:
        return "\n".join(lines)
    lines.append("  (ideal: |z|<=1 0.683, |z|<=2 0.954, mean 0, std 1; 'w' = with stderr_white;"
                 " total = stderr = sqrt(crb^2 + tables^2))")
    hdr = (f"{'param':<10}{'|z|<=1':>8}{'|z|<=2':>8}{'mean z':>8}{'std z':>8}"
           f"{'|zw|<=1':>9}{'|zw|<=2':>9}{'mean zw':>9}{'std zw':>8}"
           f"{'crb/white':>11}{'tab/crb':>9}{'tot/white':>11}")
    lines.append(hdr)
    lines.append("-" * len(hdr))
    for n in FREE_FIT_NAMES:
        z = np.array([r["params"][n]["z"] for r in good], float)
        zw = np.array([r["params"][n]["z_white"] for r in good], float)
        crb = np.array([r["params"][n]["crb"] for r in good], float)
        white = np.array([r["params"][n]["white"] for r in good], float)
        tab = np.array([r["params"][n]["tables"] for r in good], float)
        tot = np.array([r["params"][n]["stderr"] for r in good], float)
        z, zw = z[np.isfinite(z)], zw[np.isfinite(zw)]
        sd = lambda a: float(np.std(a, ddof=1)) if a.size > 1 else math.nan  # noqa: E731
        lines.append(
            f"{n:<10}{np.mean(np.abs(z) <= 1):>8.2f}{np.mean(np.abs(z) <= 2):>8.2f}"
            f"{np.mean(z):>8.2f}{sd(z):>8.2f}"
            f"{np.mean(np.abs(zw) <= 1):>9.2f}{np.mean(np.abs(zw) <= 2):>9.2f}"
            f"{np.mean(zw):>9.2f}{sd(zw):>8.2f}"
            f"{_median_ratio(crb, white):>11.2f}{_median_ratio(tab, crb):>9.2f}"
            f"{_median_ratio(tot, white):>11.2f}"
        )
    # all parameters pooled
    z = np.array([r["params"][n]["z"] for r in good for n in FREE_FIT_NAMES], float)
    zw = np.array([r["params"][n]["z_white"] for r in good for n in FREE_FIT_NAMES], float)
    z, zw = z[np.isfinite(z)], zw[np.isfinite(zw)]
    lines.append("-" * len(hdr))
    lines.append(f"{'pooled':<10}{np.mean(np.abs(z) <= 1):>8.2f}{np.mean(np.abs(z) <= 2):>8.2f}"
                 f"{np.mean(z):>8.2f}{np.std(z, ddof=1):>8.2f}"
                 f"{np.mean(np.abs(zw) <= 1):>9.2f}{np.mean(np.abs(zw) <= 2):>9.2f}"
                 f"{np.mean(zw):>9.2f}{np.std(zw, ddof=1):>8.2f}")
    tf = np.array([r["t_fit"] for r in good])
    tt = np.array([r["t_total"] for r in good])
    lines.append(f"  per realisation: fit {np.median(tf):.1f} s median ({tf.min():.1f}-{tf.max():.1f}),"
                 f" total incl. generation {np.median(tt):.1f} s median;"
                 f" fits with warnings: {sum(r['n_warnings'] > 0 for r in good)}")
    lines.append("  per seed: converged, iterations, rms/noise of each output, number of fit warnings")
    for r in good:
        rr = "  ".join(f"{k} {v / r['noise'][k + '_noise']:.2f}" if r["noise"].get(k + "_noise") else f"{k} {v:.3g}"
                       for k, v in r["rms"].items())
        lines.append(f"    {r['seed']}: {'yes' if r['converged'] else 'NO '} {r['iterations']:>5}  {rr}"
                     f"  warnings {r['n_warnings']}")
    counts: dict[str, int] = {}
    for r in good:
        for w in r["warnings"]:
            key = re.sub(r"[-+]?\d[\d.eE+-]*", "#", w)[:110]
            counts[key] = counts.get(key, 0) + 1
    if counts:
        lines.append("  fit warnings (numbers masked as #), in how many realisations:")
        for k, c in sorted(counts.items(), key=lambda kv: -kv[1]):
            lines.append(f"    {c:>3} x {k}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--realisations", "-R", type=int, default=20)
    ap.add_argument("--mode", choices=MODES, default="true-tables")
    ap.add_argument("--workers", type=int, default=1, help="local worker processes (Dask LocalCluster)")
    ap.add_argument("--scheduler", default=None, help="address of a Dask scheduler, e.g. tcp://host:8786")
    args = ap.parse_args(argv)
    seeds = list(range(FIRST_SEED, FIRST_SEED + args.realisations))
    t0 = time.perf_counter()
    results: list[dict] = []

    def report(r: dict) -> None:
        results.append(r)
        msg = (f"fit {r['t_fit']:.1f} s, total {r['t_total']:.1f} s, converged {r['converged']}" if r["ok"]
               else f"FAILED {r['error']}")
        print(f"[{len(results)}/{len(seeds)}] seed {r['seed']}: {msg}"
              f"  (elapsed {time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    from ftbsysid.parallel import Executor

    with Executor(args.workers, args.scheduler, label="realisations") as ex:
        for r in ex.map(one_realisation, seeds, [args.mode] * len(seeds)):
            report(r)
    results.sort(key=lambda r: r["seed"])
    print(summarise(results, args.mode))
    print(f"wall time {time.perf_counter() - t0:.1f} s for {len(seeds)} realisations"
          f" (seeds {seeds[0]}..{seeds[-1]}, {args.scheduler or f'{args.workers} worker(s)'})")
    for r in results:
        if not r["ok"]:
            print(f"\n--- seed {r['seed']} traceback ---\n{r['traceback']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
