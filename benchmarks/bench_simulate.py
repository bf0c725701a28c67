"""Benchmark of the compiled simulator (run by hand: ``python benchmarks/bench_simulate.py``).

Case: paper Table 1 parameters, a linear table with Table 2's derivatives and gains, a
3 s free run at 1 kHz from phi = 1e-4 rad, gamma = 5e-5 rad under a 2 Hz sinusoidal
blowing of amplitude 3e-5 (stays clear of the stops). Prints the median wall time per
run after warm-up, and the same run with scipy ``solve_ivp`` RK45 (rtol 1e-6) on the
same right-hand side (the compiled one, called through Python), measured here too, plus
the largest difference between the two in phi.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from scipy.integrate import solve_ivp

from ftbsysid.model import (
    PAPER_TABLE1,
    PAPER_TABLE2,
    StaticTables,
    initial_state,
    pack_params,
    simulate,
    simulate_raw,
)
from ftbsysid.model import kernel
from ftbsysid.model.effects import NO_EFFECTS_ARRAY


def main(repeats: int = 50) -> None:
    p, lin = PAPER_TABLE1, PAPER_TABLE2
    tables = StaticTables.linear(lin.C_phi, lin.C_gamma, lin.D_phi, lin.D_gamma, lin.C_B, lin.D_B)
    t = np.arange(3001) * 1e-3
    cmu = 3e-5 * np.sin(2 * np.pi * 2.0 * t)
    x0 = initial_state(p, tables, 1e-4, 5e-5)
    x10 = np.concatenate([x0, [0.0, 0.0]])
    theta = pack_params(p)
    pk = tables.packed()
    out = np.empty((t.size, 12))

    simulate(p, tables, t, cmu, x0)  # warm-up (loads the numba cache or compiles)
    wrapped, raw = [], []
    for _ in range(repeats):
        t1 = time.perf_counter()
        tr = simulate(p, tables, t, cmu, x0)
        wrapped.append(time.perf_counter() - t1)
        t1 = time.perf_counter()
        simulate_raw(theta, pk, t, cmu, x10, NO_EFFECTS_ARRAY, out)
        raw.append(time.perf_counter() - t1)

    dx = np.empty(10)

    def f(tt: float, x: np.ndarray) -> np.ndarray:
        c = float(np.interp(tt, t, cmu))
        kernel.rhs_free(theta, pk.phi, pk.gamma, pk.cmu, pk.coef, pk.k0, NO_EFFECTS_ARRAY,
                         np.concatenate([x, [0.0, 0.0]]), c, dx)
        return dx[:8].copy()

    ref_times = []
    for _ in range(3):
        t1 = time.perf_counter()
        sol = solve_ivp(f, (t[0], t[-1]), x0, method="RK45", rtol=1e-6, atol=1e-9, t_eval=t)
        ref_times.append(time.perf_counter() - t1)
    med, med_raw, med_ref = (statistics.median(v) for v in (wrapped, raw, ref_times))
    print(f"simulate (3 s at 1 kHz, RK4):   median {med * 1e3:.3f} ms  ({repeats} runs)")
    print(f"simulate_raw (no validation):  median {med_raw * 1e3:.3f} ms")
    print(f"solve_ivp RK45 rtol 1e-6:      median {med_ref * 1e3:.1f} ms  ({sol.nfev} rhs calls)")
    print(f"ratio solve_ivp / simulate:    {med_ref / med:.0f}x")
    print(f"stop index (RK4): {tr.stop_index}")
    print(f"max |phi_RK4 - phi_RK45|:      {np.max(np.abs(sol.y[0] - tr.phi)):.2e} rad "
          f"(max |phi| {np.max(np.abs(tr.phi)):.2e} rad)")


if __name__ == "__main__":
    main()
