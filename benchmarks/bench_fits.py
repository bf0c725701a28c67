"""Timings of the fits, the bootstrap, the calibration study, the CLI start-up, and how the
free fit scales (run by hand: ``python benchmarks/bench_fits.py [--only scaling,...]``).

Sections (``--only``, comma separated; default all):

``startup``
    ``ftbsysid --help`` in a fresh process (median of 5), against ``python -c pass`` and
    ``python -c "import lmfit"`` measured the same way.
``step``
    ``StepFit().fit`` on the step runs of a small test day (median of 3).
``bootstrap``
    ``FreeFit(bootstrap=B)`` serial and through an ``Executor(workers=W)`` (a Dask
    LocalCluster, started before the timing; its start-up is printed apart); the
    bootstrap's share is the fit's time minus that of the same fit without bootstrap.
    Checks the two give the same bootstrap sigma.
``calibration``
    ``calibration_free.one_realisation`` (generate, load, fit one campaign) for R seeds,
    serially and on W local workers.
``scaling``
    Cost of the free fit against the number of runs (1, 4, 16 runs of 0.5 s) and the run
    length (one run of 0.5, 2, 8 s) on a stable truth (released runs do not reach a
    stop, so a run is as long as asked): one LM iteration's work (residual + central
    Jacobian) and a whole fit (``FreeFit(starts=1, horizons=(1.0,))``), as ratios to the
    1x case. Linear growth means the ratios are near 1, 4 and 16.

Every section also prints its times in units of one compiled 3 s, 1 kHz simulation
measured at the start of the run (``sim``), which takes out part of the machine's load.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
SECTIONS = ("startup", "step", "bootstrap", "calibration", "scaling")
STABLE_AERO = {"D_gamma": -0.10, "D_phi": -0.02, "D_kink": 0.0, "D_phi3": 0.0}  # as tests/fits/test_free.py


def median_time(fn, repeats: int) -> tuple[float, object]:
    ts, out = [], None
    for _ in range(repeats):
        t1 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t1)
    return statistics.median(ts), out


def _cpu_timed(fn, *args):
    """Run a task and return (its result, the CPU time it took in its process [s])."""
    c = time.process_time()
    out = fn(*args)
    return out, time.process_time() - c


class CpuCounting:
    """Wraps a map-like callable: records the CPU time of every task, in whatever process
    it ran. On a loaded machine wall times say little about parallel overhead; CPU per
    task does."""

    def __init__(self, inner=map):
        self.inner, self.cpu = inner, []

    def __call__(self, fn, *iterables):
        args = [list(it) for it in iterables]
        out = list(self.inner(_cpu_timed, [fn] * len(args[0]), *args))
        self.cpu += [c for _, c in out]
        return [r for r, _ in out]


def sim_unit() -> float:
    """Median time of one compiled 3 s free run at 1 kHz (bench_simulate.py's case)."""
    from ftbsysid.model import PAPER_TABLE1, PAPER_TABLE2, StaticTables, initial_state, pack_params, simulate_raw
    from ftbsysid.model.effects import NO_EFFECTS_ARRAY

    p, lin = PAPER_TABLE1, PAPER_TABLE2
    tables = StaticTables.linear(lin.C_phi, lin.C_gamma, lin.D_phi, lin.D_gamma, lin.C_B, lin.D_B)
    t = np.arange(3001) * 1e-3
    cmu = 3e-5 * np.sin(2 * np.pi * 2.0 * t)
    x10 = np.concatenate([initial_state(p, tables, 1e-4, 5e-5), [0.0, 0.0]])
    out = np.empty((t.size, 12))
    th, pk = pack_params(p), tables.packed()
    simulate_raw(th, pk, t, cmu, x10, NO_EFFECTS_ARRAY, out)
    return median_time(lambda: simulate_raw(th, pk, t, cmu, x10, NO_EFFECTS_ARRAY, out), 50)[0]


def campaign(folder: Path, seed: int, model=None, plan=None, aero=None):
    import ftbsysid
    from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign

    upd = {k: v for k, v in (("model", model), ("plan", plan), ("aero", aero)) if v}
    make_campaign(folder, seed=seed, spec=CampaignSpec().updated(upd), truth_series=False)
    truth = load_truth(folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(folder)
    m = truth.spec.model
    return camp, truth, {"tau_l": m.tau_l, "tau_n": m.tau_n}


def quiet_fit(est, *args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return est.fit(*args, **kw)


# ---------------------------------------------------------------------------------------
def bench_startup(unit: float, tmp: Path) -> None:
    exe = Path(sys.executable).with_name("ftbsysid")
    cases = {"python -c pass": [sys.executable, "-c", "pass"],
             "python -c 'import lmfit'": [sys.executable, "-c", "import lmfit"],
             "ftbsysid --help": [str(exe), "--help"] if exe.exists() else
             [sys.executable, "-m", "ftbsysid.cli", "--help"]}
    res = {}
    for name, cmd in cases.items():
        subprocess.run(cmd, capture_output=True, check=True)  # warm the file cache
        res[name] = median_time(lambda: subprocess.run(cmd, capture_output=True, check=True), 5)[0]
    print("startup (fresh process, median of 5):")
    for name, t in res.items():
        print(f"  {name:<28}{t:>7.3f} s  ({t / res['python -c pass']:.1f}x bare python)")


def bench_step(unit: float, tmp: Path) -> None:
    from ftbsysid.fits.step import StepFit

    plan = {"phi_sweep_deg": [], "gamma_sweep_deg": [], "grid_phi_deg": [], "grid_gamma_deg": [],
            "phi_sweep_cmu": [], "cmu_sweep": [], "cmu_sweep_phi_deg": [], "grid_cmu": [],
            "n_free": 0, "step_repeats": 2}
    camp, _, _ = campaign(tmp / "step", 3, plan=plan)
    runs = list(camp.step)
    quiet_fit(StepFit(), runs)
    t, res = median_time(lambda: quiet_fit(StepFit(), runs), 3)
    n = sum(len(r.data) for r in runs)
    print(f"step fit: {len(runs)} step runs ({n} samples), joint + per run: median {t:.3f} s "
          f"= {t / unit:.0f} sim; {t / len(runs) * 1e3:.0f} ms per run")


def bench_bootstrap(unit: float, tmp: Path, n_boot: int, workers: int) -> None:
    from ftbsysid.datasets.presets import FREE_ONLY_PLAN, OFF_PAPER_MODEL
    from ftbsysid.fits.free import FreeFit
    from ftbsysid.parallel import Executor

    camp, truth, lags = campaign(tmp / "boot", 5, OFF_PAPER_MODEL, {**FREE_ONLY_PLAN, "n_free": 4, "free_max_s": 1.5})
    tables = truth.tables()
    kw = dict(starts=1, divergence=False, refine_static=False, seed=1)
    quiet_fit(FreeFit(**kw), camp, tables, blowing=lags)
    t0, _ = median_time(lambda: quiet_fit(FreeFit(**kw), camp, tables, blowing=lags), 2)
    cpu_serial = CpuCounting()
    t1, serial = median_time(lambda: quiet_fit(FreeFit(**kw, bootstrap=n_boot, executor=cpu_serial), camp, tables,
                                               blowing=lags), 1)
    t_start = time.perf_counter()
    with Executor(workers=workers, progress=False) as ex:
        ex.client()
        t_start = time.perf_counter() - t_start
        # warm-up: every worker imports the toolkit and loads the numba cache
        quiet_fit(FreeFit(**kw, bootstrap=2 * workers, executor=ex), camp, tables, blowing=lags)
        cpu_par = CpuCounting(ex)
        t2, par = median_time(lambda: quiet_fit(FreeFit(**kw, bootstrap=n_boot, executor=cpu_par), camp, tables,
                                                blowing=lags), 1)
    same = all(serial.result.parameters[n].stderr_bootstrap == par.result.parameters[n].stderr_bootstrap
               for n in serial.names)
    b1, b2 = t1 - t0, t2 - t0
    print(f"bootstrap: {n_boot} refits over 4 runs; fit without bootstrap {t0:.1f} s")
    print(f"  serial:              bootstrap part {b1:.1f} s ({b1 / n_boot:.2f} s per refit = {b1 / n_boot / unit:.0f} sim)")
    print(f"  Dask {workers} processes:    bootstrap part {b2:.1f} s  speed-up {b1 / b2:.2f}x "
          f"(LocalCluster start {t_start:.1f} s, not included); identical sigma: {same}")
    c1, c2 = sum(cpu_serial.cpu), sum(cpu_par.cpu)
    print(f"  CPU time of the refits: in-process {c1:.1f} s, in the workers {c2:.1f} s ({c2 / c1:.2f}x); "
          f"wall/CPU: serial {b1 / c1:.1f}, Dask {b2 * workers / c2:.1f} per worker "
          "(above 1: the process waited for a core)")


def bench_calibration(unit: float, tmp: Path, n_real: int, workers: int) -> None:
    sys.path.insert(0, str(HERE))
    import calibration_free as cf
    from ftbsysid.parallel import Executor

    seeds = list(range(cf.FIRST_SEED, cf.FIRST_SEED + n_real))
    modes = ["true-tables"] * n_real
    cf.one_realisation(seeds[0], modes[0])  # warm-up (numba cache)
    t1, ser = median_time(lambda: [cf.one_realisation(s, m) for s, m in zip(seeds, modes)], 1)
    with Executor(workers=workers, progress=False) as ex:
        # warm-up: every worker imports the toolkit and loads the numba cache
        ex.map(cf.one_realisation, [seeds[-1] + 1 + k for k in range(workers)], ["true-tables"] * workers)
        t2, par = median_time(lambda: ex.map(cf.one_realisation, seeds, modes), 1)
    ok = all(a["ok"] and b["ok"] for a, b in zip(ser, par))
    diff = max((abs(a["params"][n][k] - b["params"][n][k]) / abs(a["params"][n][k])
                for a, b in zip(ser, par) if a["ok"] and b["ok"] for n in a["params"] for k in ("value", "stderr")
                if a["params"][n][k]), default=float("nan"))
    per = statistics.median(r["t_total"] for r in ser)
    print(f"calibration study (true-tables mode), {n_real} realisations: serial {t1:.1f} s "
          f"({per:.1f} s per realisation incl. generation = {per / unit:.0f} sim), "
          f"Dask {workers} processes {t2:.1f} s, speed-up {t1 / t2:.2f}x; all fitted: {ok}, largest relative "
          f"difference of an estimate or sigma serial vs Dask: {diff:.1e}")


def bench_scaling(unit: float, tmp: Path, full: bool) -> None:
    from ftbsysid.datasets.presets import FREE_ONLY_PLAN, OFF_PAPER_MODEL
    from ftbsysid.fits import free as ff
    from ftbsysid.fits.free import FreeFit
    from ftbsysid.model.effects import NO_EFFECTS_ARRAY
    from ftbsysid.model.params import FREE_FIT_NAMES, PACKED_NAMES

    plan = {**FREE_ONLY_PLAN, "free_init_deg": 5.0}
    many, truth, lags = campaign(tmp / "runs16", 31, OFF_PAPER_MODEL, {**plan, "n_free": 16, "free_max_s": 0.5},
                                 STABLE_AERO)
    tables = truth.tables()
    cases = {f"{k} run(s) x 0.5 s": list(many.free)[:k] for k in (1, 4, 16)}
    for L in (2.0, 8.0):
        c, _, _ = campaign(tmp / f"len{L:g}", 31, OFF_PAPER_MODEL, {**plan, "n_free": 1, "free_max_s": L}, STABLE_AERO)
        cases[f"1 run x {L:g} s"] = list(c.free)
    base = ff.base_params_from_run(many.free[0], **lags)
    P = ff.default_parameters(base)
    theta = np.array([P[n].value for n in PACKED_NAMES])
    vary = [PACKED_NAMES.index(n) for n in FREE_FIT_NAMES]
    rows = []
    for name, runs in cases.items():
        data = ff.prepare_free_runs(runs)
        prob = ff.OutputErrorProblem(data, tables, theta, vary, ("phi", "gamma"), (), 0, NO_EFFECTS_ARRAY)
        x = np.concatenate([theta[vary], np.concatenate([d.x0 for d in data])])
        scale = np.concatenate([[max(abs(theta[i]), ff.PARAM_SCALE[PACKED_NAMES[i]]) for i in vary],
                                np.tile(ff.NUISANCE_SCALE, len(data))])
        steps = np.concatenate([1e-4 * scale[: len(vary)], np.tile([1e-5, 1e-5, 1e-4, 1e-4], len(data))])

        def iteration():
            prob.residual(x)
            return prob.jac(x, steps)

        iteration()
        t_it, J = median_time(iteration, 3)
        n = sum(d.t.size for d in data)
        row = [name, n, J.shape[1], t_it]
        if full:
            quiet_fit(FreeFit(starts=1, horizons=(1.0,), refine_static=False, divergence=False), runs, tables,
                      blowing=lags)
            t_fit, res = median_time(lambda: quiet_fit(FreeFit(starts=1, horizons=(1.0,), refine_static=False,
                                                               divergence=False), runs, tables, blowing=lags), 1)
            row += [t_fit, res.result.fit.iterations]
        rows.append(row)
        print(f"  {name}: {n} samples, {J.shape[1]} unknowns, iteration {t_it * 1e3:.0f} ms"
              + (f", fit {row[4]:.2f} s ({row[5]} Jacobians)" if full else ""), flush=True)
    print("free fit scaling (ratios to the 1x case of the same group; linear = 1, 4, 16):")
    hdr = f"  {'case':<20}{'samples':>8}{'unknowns':>9}{'iter [ms]':>10}{'ratio':>7}{'per sample':>11}"
    if full:
        hdr += f"{'fit [s]':>9}{'ratio':>7}{'Jacobians':>10}"
    print(hdr)
    groups = {"runs": rows[:3], "length": [rows[0]] + rows[3:]}
    for g, rs in groups.items():
        b = rs[0]
        for r in rs:
            line = (f"  {r[0]:<20}{r[1]:>8}{r[2]:>9}{r[3] * 1e3:>10.1f}{r[3] / b[3]:>7.1f}"
                    f"{(r[3] / r[1]) / (b[3] / b[1]):>11.2f}")
            if full:
                line += f"{r[4]:>9.2f}{r[4] / b[4]:>7.1f}{r[5]:>10}"
            print(line)
        print(f"  ({g}: 'per sample' is the iteration's cost per sample relative to the 1x case)")
    if full:
        print("  (a whole fit's time also depends on how many iterations the data need, and includes the"
              " equation-error start and the covariance)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"sections, from {','.join(SECTIONS)}")
    ap.add_argument("--bootstrap", type=int, default=8, help="bootstrap refits")
    ap.add_argument("--realisations", type=int, default=4, help="calibration realisations")
    ap.add_argument("--workers", type=int, default=2, help="Dask local processes")
    ap.add_argument("--no-full-fits", action="store_true", help="scaling: per-iteration cost only")
    args = ap.parse_args(argv)
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = set(only) - set(SECTIONS)
    if bad:
        ap.error(f"unknown section(s) {sorted(bad)}")
    unit = sim_unit()
    print(f"machine: {os.cpu_count()} cores; unit 'sim' = one compiled 3 s, 1 kHz simulation = {unit * 1e3:.2f} ms "
          f"(load average {os.getloadavg()[0]:.1f})", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="bench_fits_"))
    for s in only:
        t1 = time.perf_counter()
        if s == "startup":
            bench_startup(unit, tmp)
        elif s == "step":
            bench_step(unit, tmp)
        elif s == "bootstrap":
            bench_bootstrap(unit, tmp, args.bootstrap, args.workers)
        elif s == "calibration":
            bench_calibration(unit, tmp, args.realisations, args.workers)
        elif s == "scaling":
            bench_scaling(unit, tmp, not args.no_full_fits)
        print(f"  [{s}: {time.perf_counter() - t1:.0f} s, load average {os.getloadavg()[0]:.1f}]\n", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
