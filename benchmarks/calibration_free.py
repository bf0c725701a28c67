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
``identified``
    The chain a user has: the static database built from the campaign's own holds, the
    blowing lags from its own step runs (``StepFit``, passed as ``blowing=``), and all
    free runs fitted, the blown ones included. The plan is the default test day's (or
    ``--plan-preset``'s); the design needs static holds and step runs.

``--family`` chooses the family of static truths (``stress``: drawn from the seed) and
``--plan-preset`` a named plan (:data:`ftbsysid.datasets.presets.PLAN_PRESETS`); without
them each mode keeps its own plan and the default family. The dynamic truth stays
``OFF_PAPER_MODEL``.

Usage::

    python benchmarks/calibration_free.py --mode true-tables --realisations 30
    python benchmarks/calibration_free.py --mode estimated-tables --realisations 8 --workers 2
    python benchmarks/calibration_free.py --realisations 200 --scheduler tcp://host:8786
    python benchmarks/calibration_free.py --mode identified --family stress --plan-preset tunnel-day \
        --realisations 20 --workers 2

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

MODES = ("true-tables", "estimated-tables", "identified")
FAMILIES = ("default", "stress")
PLAN_PRESETS = ("default", "tunnel-day", "tunnel-day-dense", "free-only")
FIRST_SEED = 100


def make_spec(mode: str, family: str | None = None, plan_preset: str | None = None):
    """The design of one mode; ``family`` and ``plan_preset`` (None: the mode's own) on top."""
    from ftbsysid.datasets import CampaignSpec

    if mode == "identified":
        spec = CampaignSpec().updated({"model": CHANGED_MODEL})
    else:
        plan = FREE_ONLY if mode == "true-tables" else WITH_STATIC
        spec = CampaignSpec().updated({"model": CHANGED_MODEL, "plan": plan})
    return spec.chosen(family=family, plan_preset=plan_preset)


def one_realisation(seed: int, mode: str, family: str | None = None, plan_preset: str | None = None,
                    records: str | None = None) -> dict:
    """Generate, load and fit one campaign; return z-scores and sigma parts per parameter
    (also written to ``records/seed_<seed>.json`` when ``records`` is given)."""
    out = _realisation(seed, mode, family, plan_preset)
    if records:
        import json

        from ftbsysid.util import jsonable

        Path(records, f"seed_{seed}.json").write_text(json.dumps(jsonable(out)))
    return out


def _realisation(seed: int, mode: str, family: str | None, plan_preset: str | None) -> dict:
    import ftbsysid
    from ftbsysid.datasets import load_truth, make_campaign
    from ftbsysid.fits.free import FreeFit
    from ftbsysid.model.params import FREE_FIT_NAMES

    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix=f"calib_free_{seed}_"))
    try:
        outdir = tmp / "campaign"
        make_campaign(outdir, seed=seed, spec=make_spec(mode, family, plan_preset), truth_series=False)
        truth = load_truth(outdir)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            campaign = ftbsysid.load_campaign(outdir)
        t_gen = time.perf_counter() - t0
        m = truth.spec.model
        blowing: object = {"tau_l": m.tau_l, "tau_n": m.tau_n}
        lags: dict = {}
        t_tables = time.perf_counter()
        if mode == "true-tables":
            tables = truth.tables()
        else:
            from ftbsysid.fits.static import build_static_database

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tables = build_static_database(campaign)
        if mode == "identified":
            from ftbsysid.fits.step import StepFit

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                blowing = StepFit().fit(campaign.step)
            sp = blowing.result.parameters
            lags = {k: {"value": sp[k].value, "stderr": sp[k].stderr, "truth": float(getattr(m, k))}
                    for k in ("tau_l", "tau_n") if k in sp}
        t_tables = time.perf_counter() - t_tables
        t1 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = FreeFit(divergence=False).fit(campaign, tables, blowing=blowing)
        t_fit = time.perf_counter() - t1
        r = res.result
        parts = r.extra["sigma_parts"]
        out: dict = {"seed": seed, "ok": True, "converged": bool(r.fit.converged),
                     "n_free": len(campaign.free), "lags": lags,
                     "t_gen": t_gen, "t_tables": t_tables, "t_fit": t_fit, "t_total": time.perf_counter() - t0,
                     "n_warnings": len(r.fit.warnings), "warnings": list(r.fit.warnings),
                     "status": r.fit.status, "iterations": r.fit.iterations,
                     "rms": dict(r.fit.rms), "noise": dict(r.extra.get("noise", {})), "params": {}}
        for n in FREE_FIT_NAMES:
            e = r.parameters[n]
            true = float(getattr(m, n))
            err = e.value - true
            out["params"][n] = {
                "value": e.value, "truth": true, "stderr": e.stderr, "stderr_white": e.stderr_white,
                "rel_sigma": e.stderr / abs(true) if e.stderr and true else math.nan,
                "z": err / e.stderr if e.stderr else math.nan,
                "z_white": err / e.stderr_white if e.stderr_white else math.nan,
                "crb": parts[n]["crb"], "white": parts[n]["white"], "tables": parts[n]["tables"],
                "stderr_table": e.stderr_table,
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


def coverage_table(good: list[dict]) -> list[str]:
    """Per parameter: within 1 and 2 sigma, median and worst |z| (with its seed), median sigma/|truth|."""
    from ftbsysid.model.params import FREE_FIT_NAMES

    hdr = (f"{'param':<10}{'|z|<=1 %':>10}{'|z|<=2 %':>10}{'med |z|':>9}{'worst |z|':>11}{'(seed)':>8}"
           f"{'med sigma/|truth|':>19}")
    lines = ["  coverage with the reported sigma (stderr), all fitted realisations:", hdr, "-" * len(hdr)]
    for n in FREE_FIT_NAMES:
        z = np.array([r["params"][n]["z"] for r in good], float)
        rel = np.array([r["params"][n].get("rel_sigma", math.nan) for r in good], float)
        seeds = np.array([r["seed"] for r in good])
        fin = np.isfinite(z)
        if not fin.any():
            lines.append(f"{n:<10}  no finite z")
            continue
        az = np.abs(z[fin])
        k = int(np.argmax(az))
        lines.append(f"{n:<10}{100 * np.mean(az <= 1):>10.0f}{100 * np.mean(az <= 2):>10.0f}"
                     f"{np.median(az):>9.2f}{az[k]:>11.2f}{int(seeds[fin][k]):>8d}"
                     f"{np.nanmedian(rel) if np.isfinite(rel).any() else math.nan:>19.3f}")
    lags = [r["lags"] for r in good if r.get("lags")]
    for k in ("tau_l", "tau_n"):
        v = [d[k] for d in lags if k in d]
        if v:
            zs = np.array([(d["value"] - d["truth"]) / d["stderr"] if d["stderr"] else math.nan for d in v])
            lines.append(f"  step fit {k}: truth {v[0]['truth']:.4g} s, estimate median "
                         f"{np.median([d['value'] for d in v]):.4g} s, |z|<=1 {np.nanmean(np.abs(zs) <= 1):.2f},"
                         f" worst |z| {np.nanmax(np.abs(zs)):.2f}")
    return lines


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
    lines += coverage_table(good)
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
    ap.add_argument("--family", choices=FAMILIES, default=None, help="family of static truths (default: the default)")
    ap.add_argument("--plan-preset", choices=PLAN_PRESETS, default=None, help="named plan (default: the mode's own)")
    ap.add_argument("--first-seed", type=int, default=FIRST_SEED)
    ap.add_argument("--records", default=None, metavar="DIR",
                    help="each realisation writes its record to DIR/seed_<seed>.json as soon as it is done")
    ap.add_argument("--summarise", default=None, metavar="DIR",
                    help="only print the summary of the records in DIR (e.g. of a run cut short)")
    ap.add_argument("--workers", type=int, default=1, help="local worker processes (Dask LocalCluster)")
    ap.add_argument("--scheduler", default=None, help="address of a Dask scheduler, e.g. tcp://host:8786")
    args = ap.parse_args(argv)
    if args.summarise:
        import json

        records = [json.loads(f.read_text()) for f in Path(args.summarise).glob("seed_*.json")]
        print(summarise(sorted(records, key=lambda r: r["seed"]), args.mode))
        return 0
    seeds = list(range(args.first_seed, args.first_seed + args.realisations))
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
        n = len(seeds)
        if args.records:
            Path(args.records).mkdir(parents=True, exist_ok=True)
        for r in ex.map(one_realisation, seeds, [args.mode] * n, [args.family] * n, [args.plan_preset] * n,
                        [args.records] * n):
            report(r)
    results.sort(key=lambda r: r["seed"])
    print(f"family {args.family or 'default'}, plan preset {args.plan_preset or 'mode default'}")
    print(summarise(results, args.mode))

    print(f"wall time {time.perf_counter() - t0:.1f} s for {len(seeds)} realisations"
          f" (seeds {seeds[0]}..{seeds[-1]}, {args.scheduler or f'{args.workers} worker(s)'})")
    for r in results:
        if not r["ok"]:
            print(f"\n--- seed {r['seed']} traceback ---\n{r['traceback']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
