"""The free-motion fit against the obvious alternative (run by hand, not a test).

``python benchmarks/fit_free_vs_reference.py [--n-free 2] [--free-max-s 1.5] [--repeats 5] [--ref-repeats 2]``

Case: one synthetic campaign of ``--n-free`` free runs (``FREE_ONLY_PLAN``, truth
``OFF_PAPER_MODEL``, seed ``--seed``), fitted with the campaign's TRUE static tables and
blowing lags, so both fits see the same model; both fit the same data (the toolkit's
``prepare_free_runs``: free segments, phi and gamma, each weighted by its noise measured
before release) from the same starting values (the toolkit's equation-error start), with
the same bounds, and estimate the same unknowns: the eight free-fit parameters AND the
initial conditions (phi0, gamma0, phi_d0, gamma_d0) of every run.

* toolkit: ``FreeFit(starts=1, horizons=(1.0,), refine_static=False, divergence=False,
  clock_offsets=False)``
  (one start, the whole runs at once: the same single solve the reference does; the
  default configuration, two starts and two horizons, is timed too);
* reference, written the way a user would without the toolkit: the model.md equations
  in plain numpy (2x2 solve for the accelerations, four first-order lags, stops as a
  terminal event with the attitude frozen after it), static moments from the same
  ``StaticTables`` (``M_AS`` and ``F``), ``scipy.integrate.solve_ivp`` RK45 (rtol 1e-6,
  atol 1e-9: the states go down to 1e-4 rad) with outputs on the sample times, and
  ``lmfit.minimize`` (``leastsq``: MINPACK Levenberg-Marquardt, forward-difference
  Jacobian) on the weighted residuals.

Printed: the median wall time of each (toolkit: ``--repeats`` after a warm-up that loads
the numba cache; reference: ``--ref-repeats``, nothing to warm up), their ratio, the
number of model evaluations (whole-campaign simulations; the toolkit's run-by-run ones
counted by their share of the samples), the difference of the estimates in units of the
toolkit's sigma, and the final cost 0.5 * sum(r^2) of each estimate under each model
(the two integrators differ by their truncation error, so each estimate is also costed on
the other's model).
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np


def make_data(n_free: int, free_max_s: float, seed: int, folder: Path):
    import ftbsysid
    from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
    from ftbsysid.datasets.presets import FREE_ONLY_PLAN, OFF_PAPER_MODEL

    spec = CampaignSpec().updated({"model": OFF_PAPER_MODEL,
                                   "plan": {**FREE_ONLY_PLAN, "n_free": n_free, "free_max_s": free_max_s}})
    make_campaign(folder, seed=seed, spec=spec, truth_series=False)
    truth = load_truth(folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(folder)
    m = truth.spec.model
    return camp, truth, {"tau_l": m.tau_l, "tau_n": m.tau_n}


# ---------------------------------------------------------------------------------------
# the reference: model.md in plain numpy, solve_ivp, lmfit
# ---------------------------------------------------------------------------------------
class Reference:
    """Output-error fit with lmfit + solve_ivp, as a user would write it."""

    def __init__(self, data, tables, base, names, rtol=1e-6, atol=1e-9):
        self.data, self.tables, self.base, self.names = data, tables, base, names
        self.rtol, self.atol = rtol, atol
        self.n_residual = 0  # residual evaluations (each simulates every run)
        self.n_rhs = 0

    def rhs(self, t, x, p, t_grid, cmu):
        self.n_rhs += 1
        phi, gam, pd, gd, l1, l2, z1, z2 = x
        c = np.interp(t, t_grid, cmu)
        mas1, mas2 = self.tables.M_AS(phi, gam)
        f1, f2 = self.tables.F(phi, gam, c)
        s, co = math.sin(phi), math.cos(phi)
        b = self.base
        # model.md Eq. 2 with M^A moved over: the apparent-mass terms join the inertias
        a11 = b.I_Mx - p["C_pdd"]
        a12 = co * b.I_Mxz
        a22 = b.I_My * s * s + b.I_Mz * co * co - p["D_gdd"]
        r1 = l1 + z1 + (p["C_pd"] - b.C_F) * pd + p["C_gd"] * gd - s * co * (b.I_Mz - b.I_My) * gd * gd
        r2 = (l2 + z2 + p["D_pd"] * pd + (p["D_gd"] - b.D_F) * gd
              - 2.0 * s * co * (b.I_My - b.I_Mz) * pd * gd + pd * pd * s * b.I_Mxz)
        pdd, gdd = np.linalg.solve([[a11, a12], [a12, a22]], [r1, r2])
        return [pd, gd, pdd, gdd,
                (float(mas1) - l1) / p["tau_phi"], (float(mas2) - l2) / p["tau_gamma"],
                (float(f1) - z1) / b.tau_l, (float(f2) - z2) / b.tau_n]

    def simulate(self, p, d, ic):
        phi0, gam0 = ic[0], ic[1]
        m1, m2 = self.tables.M_AS(phi0, gam0)
        f1, f2 = self.tables.F(phi0, gam0, d.cmu[0])
        x0 = [phi0, gam0, ic[2], ic[3], float(m1), float(m2), float(f1), float(f2)]
        b = self.base

        def stop(t, x, *args):
            return min(b.phi_limit - abs(x[0]), b.gamma_limit - abs(x[1]))

        stop.terminal = True
        sol = solve_ivp(self.rhs, (d.t[0], d.t[-1]), x0, method="RK45", rtol=self.rtol, atol=self.atol,
                        t_eval=d.t, args=(p, d.t, d.cmu), events=stop)
        y = np.empty((d.t.size, 2))
        k = sol.y.shape[1]
        y[:k] = sol.y[:2].T
        if k < d.t.size:  # stopped: the attitude stays at the stop
            y[k:] = np.clip(sol.y_events[0][0][:2] if sol.t_events[0].size else sol.y[:2, -1],
                            [-b.phi_limit, -b.gamma_limit], [b.phi_limit, b.gamma_limit])
        return y

    def residual(self, P):
        self.n_residual += 1
        p = {n: P[n].value for n in self.names}
        out = []
        for r, d in enumerate(self.data):
            ic = [P[f"ic{r}_{k}"].value for k in range(4)]
            out.append(((d.y - self.simulate(p, d, ic)) / d.sigma).ravel())
        return np.concatenate(out)

    def parameters(self, start, lo, hi):
        import lmfit

        P = lmfit.Parameters()
        for n in self.names:
            P.add(n, value=start[n], min=lo[n], max=hi[n])
        for r, d in enumerate(self.data):
            for k in range(4):
                P.add(f"ic{r}_{k}", value=float(d.x0[k]))
        return P

    def fit(self, start, lo, hi, max_nfev):
        import lmfit

        return lmfit.minimize(self.residual, self.parameters(start, lo, hi), method="leastsq", max_nfev=max_nfev)


from scipy.integrate import solve_ivp  # (the reference's integrator)


# ---------------------------------------------------------------------------------------
def _arguments(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-free", type=int, default=2, help="free runs in the campaign")
    ap.add_argument("--free-max-s", type=float, default=1.5, help="longest free motion [s]")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--repeats", type=int, default=5, help="timed toolkit fits after the warm-up")
    ap.add_argument("--variants", type=int, default=3,
                    help="timed fits of each earlier numerical variant (0: skip them)")
    ap.add_argument("--ref-repeats", type=int, default=2, help="timed reference fits")
    ap.add_argument("--ref-max-nfev", type=int, default=3000, help="residual evaluations allowed to the reference")
    return ap.parse_args(argv)


#: clock_offsets=False: the reference has no per-run clock offset of gamma, so neither
#: may the toolkit (same unknowns, same model)
SINGLE = {"starts": 1, "horizons": (1.0,), "refine_static": False, "divergence": False, "clock_offsets": False}


def _counting(ff, count: dict) -> tuple:
    """Make OutputErrorProblem count simulated samples; returns the originals."""
    sim0, run0, pass0 = ff.OutputErrorProblem.simulate, ff.OutputErrorProblem.simulate_run, ff.OutputErrorProblem.sens_pass

    def sim(self, thetas, pk, x0s):
        count["samples"] += thetas.shape[0] * self.t_cat.size
        return sim0(self, thetas, pk, x0s)

    def simrun(self, r, theta, pk, x0):
        count["samples"] += int(self.offsets[r + 1] - self.offsets[r])
        return run0(self, r, theta, pk, x0)

    def senspass(self, th, pk, x0s, sens=True, kmax=None):
        count["samples"] += self.t_cat.size
        count["sens"] += bool(sens)
        return pass0(self, th, pk, x0s, sens, kmax)

    ff.OutputErrorProblem.simulate, ff.OutputErrorProblem.simulate_run, ff.OutputErrorProblem.sens_pass = sim, simrun, senspass
    return sim0, run0, pass0


def _time_variants(ff, toolkit, count: dict, n_total: int, repeats: int) -> dict:
    """The earlier numerics, timed in this run for the record: finite-difference Jacobian
    (no forward sensitivities) and/or RK4 on the sample grid (kmax 1)."""
    variants = {}
    analytic0, kmax0 = ff.OutputErrorProblem.analytic, ff.problem.KMAX
    for label, fd, kmax in (("FD Jacobian, RK4 on the sample grid (before)", True, 1),
                            ("sensitivities, RK4 on the sample grid", False, 1)):
        if not repeats:
            break
        ff.problem.KMAX = kmax
        if fd:
            ff.OutputErrorProblem.analytic = lambda self: False
        vt = []
        for _ in range(repeats):
            count["samples"] = count["sens"] = 0
            t1 = time.perf_counter()
            rv = toolkit(**SINGLE)
            vt.append(time.perf_counter() - t1)
        variants[label] = (statistics.median(vt), count["samples"] / n_total, count["sens"], rv)
        ff.OutputErrorProblem.analytic, ff.problem.KMAX = analytic0, kmax0
    return variants


def time_toolkit(ff, camp, tables, lags, n_total: int, args: argparse.Namespace) -> dict:
    """The toolkit's single-solve fit (median of ``--repeats``), its earlier numerical
    variants and its default configuration, counting simulated samples."""
    count = {"samples": 0, "sens": 0}
    originals = _counting(ff, count)

    def toolkit(**kw):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return ff.FreeFit(**kw).fit(camp, tables, blowing=lags)

    try:
        toolkit(**SINGLE)  # warm-up: loads the numba cache
        times = []
        for _ in range(args.repeats):
            count["samples"] = count["sens"] = 0
            t1 = time.perf_counter()
            res = toolkit(**SINGLE)
            times.append(time.perf_counter() - t1)
        out = {"res": res, "times": times, "evals": count["samples"] / n_total, "sens": count["sens"],
               "t": statistics.median(times)}
        out["variants"] = _time_variants(ff, toolkit, count, n_total, args.variants)
        t1 = time.perf_counter()
        out["res_default"] = toolkit(divergence=False, refine_static=False, clock_offsets=False)
        out["t_default"] = time.perf_counter() - t1
    finally:
        ff.OutputErrorProblem.simulate, ff.OutputErrorProblem.simulate_run, ff.OutputErrorProblem.sens_pass = originals
    return out


def time_reference(ff, camp, data, tables, lags, args: argparse.Namespace) -> dict:
    """The reference, from the toolkit's starting values and with its bounds."""
    from ftbsysid.model.params import FREE_FIT_NAMES

    base = ff.base_params_from_run(camp.free[0], **lags)
    P = ff.default_parameters(base)
    st = ff.equation_error_start(data, tables, base) or {}
    start = {n: float(np.clip(st.get(n, P[n].value), P[n].min, P[n].max)) for n in FREE_FIT_NAMES}
    lo = {n: P[n].min for n in FREE_FIT_NAMES}
    hi = {n: P[n].max for n in FREE_FIT_NAMES}
    ref_times, ref = [], None
    for _ in range(args.ref_repeats):
        refobj = Reference(data, tables, base, FREE_FIT_NAMES)
        t1 = time.perf_counter()
        out = refobj.fit(start, lo, hi, args.ref_max_nfev)
        ref_times.append(time.perf_counter() - t1)
        ref = (refobj, out)
    refobj, out = ref
    return {"obj": refobj, "out": out, "times": ref_times, "t": statistics.median(ref_times)}


def _costs(ff, data, tables, res, refobj, names):
    """Cost functions 0.5 sum(r^2) of an x = [globals, initial conditions] on each model."""
    from ftbsysid.model.effects import NO_EFFECTS_ARRAY
    from ftbsysid.model.params import PACKED_NAMES, pack_params

    theta = pack_params(res.params)
    vary = [PACKED_NAMES.index(n) for n in names]
    prob = ff.OutputErrorProblem(data, tables, theta, vary, ("phi", "gamma"), (), 0, NO_EFFECTS_ARRAY)

    def cost_rk4(x):
        return 0.5 * float(np.sum(prob.residual(x) ** 2))

    def cost_rk45(x):
        P2 = refobj.parameters({n: x[j] for j, n in enumerate(names)}, {n: -np.inf for n in names},
                               {n: np.inf for n in names})
        for r in range(len(data)):
            for k in range(4):
                P2[f"ic{r}_{k}"].set(value=x[len(names) + 4 * r + k])
        return 0.5 * float(np.sum(refobj.residual(P2) ** 2))

    return cost_rk4, cost_rk45


def print_comparison(ff, data, tables, tk: dict, ref: dict, n_total: int, args: argparse.Namespace) -> None:
    """Times, model evaluations, estimates in sigma, costs of each estimate on each model."""
    res, refobj, out = tk["res"], ref["obj"], ref["out"]
    names = res.names
    sig = res.stderr
    x_tk = np.concatenate([[getattr(res.params, n) for n in names],
                           np.concatenate([res.initial_conditions[d.run_id] for d in data])])
    x_ref = np.concatenate([[out.params[n].value for n in names],
                            [out.params[f"ic{r}_{k}"].value for r in range(len(data)) for k in range(4)]])
    cost_rk4, cost_rk45 = _costs(ff, data, tables, res, refobj, names)
    t_tk, t_ref, times = tk["t"], ref["t"], tk["times"]
    print(f"\ntoolkit FreeFit (1 start, whole runs): median {t_tk:.2f} s of {args.repeats} "
          f"({min(times):.2f}-{max(times):.2f}), {tk['evals']:.0f} model evaluations ({tk['sens']} with sensitivities), "
          f"cost {res.result.fit.cost:.2f}, converged {res.result.fit.converged}")
    print(f"toolkit FreeFit default (2 starts x 2 horizons): {tk['t_default']:.2f} s, "
          f"cost {tk['res_default'].result.fit.cost:.2f}")
    print(f"reference lmfit+solve_ivp RK45:      median {t_ref:.1f} s of {args.ref_repeats} "
          f"({', '.join(f'{v:.1f}' for v in ref['times'])}), {refobj.n_residual} model evaluations "
          f"({refobj.n_rhs / max(refobj.n_residual, 1):.0f} rhs calls each), "
          f"cost {0.5 * float(np.sum(out.residual ** 2)):.2f}, success {out.success} ({out.message})")
    for label, (tv, ev, ns, rv) in tk["variants"].items():
        dmax = max(abs(getattr(rv.params, n) - getattr(res.params, n)) / sig[n] for n in names)
        print(f"  variant {label}: median {tv:.2f} s, {ev:.0f} model evaluations ({ns} with sensitivities), "
              f"cost {rv.result.fit.cost:.4f}, max |diff| from the toolkit's estimate {dmax:.4f} sigma; "
              f"reference / variant {t_ref / tv:.1f}x")
    print(f"wall-time ratio reference / toolkit: {t_ref / t_tk:.0f}x "
          f"(per model evaluation: {t_ref / refobj.n_residual / (t_tk / tk['evals']):.0f}x)")
    print(f"\n{'param':<10}{'toolkit':>12}{'reference':>12}{'sigma':>11}{'diff/sigma':>12}")
    for j, n in enumerate(names):
        print(f"{n:<10}{x_tk[j]:>12.4g}{x_ref[j]:>12.4g}{sig[n]:>11.3g}{(x_ref[j] - x_tk[j]) / sig[n]:>+12.3f}")
    print(f"max |diff|/sigma: {max(abs(x_ref[j] - x_tk[j]) / sig[n] for j, n in enumerate(names)):.3f}")
    print("\ncost 0.5*sum(r^2)      toolkit estimate   reference estimate")
    print(f"  on the toolkit's     {cost_rk4(x_tk):>16.3f}   {cost_rk4(x_ref):>18.3f}")
    print(f"  on RK45 (reference)  {cost_rk45(x_tk):>16.3f}   {cost_rk45(x_ref):>18.3f}")
    print(f"  ({2 * n_total} data points)")


def main(argv: list[str] | None = None) -> int:
    args = _arguments(argv)
    from ftbsysid.fits import free as ff

    tmp = Path(tempfile.mkdtemp(prefix="bench_ref_"))
    camp, truth, lags = make_data(args.n_free, args.free_max_s, args.seed, tmp / "campaign")
    tables = truth.tables()
    data = ff.prepare_free_runs(camp.free)
    n_total = sum(d.t.size for d in data)
    print(f"campaign: {len(data)} free runs, {n_total} samples fitted "
          f"({', '.join(str(d.t.size) for d in data)}), seed {args.seed}, true tables and lags")
    tk = time_toolkit(ff, camp, tables, lags, n_total, args)
    ref = time_reference(ff, camp, data, tables, lags, args)
    print_comparison(ff, data, tables, tk, ref, n_total, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
