"""The compiled simulations split over threads (``ftbsysid.model.threads``).

Truth: every run of a batch is simulated on its own, so the outputs, sensitivities and
stop indices of a batch split over threads are bit for bit those of one thread, whatever
the runs' lengths and the order the threads take them in; and the number of threads
follows the rule of the module doc (setting, environment, a pool's worker, the cores).
"""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.model import PACKED_NAMES, PAPER_TABLE1, StaticTables, concat_runs, initial_state, pack_params
from ftbsysid.model import threads
from ftbsysid.model.effects import NO_EFFECTS_ARRAY
from ftbsysid.model.sensitivity import simulate_sens_raw
from ftbsysid.model.simulate import simulate_many_raw

H = 1e-3
VARY = np.array([PACKED_NAMES.index(k) for k in ("C_pd", "D_gd", "tau_phi", "tau_gamma")], np.int64)
COLS = np.array([0, 1, 5], np.int64)


def _field(p, g, c):
    return -0.025 * p + 0.022 * g - 0.03 * p**2 * g + 0.28 * c, -0.143 * p + 0.143 * g + 0.05 * p**2 + 5.05 * c


@pytest.fixture(scope="module")
def case():
    """Five runs of different lengths (longest not first), one reaching the gamma stop,
    one blown: above ``MIN_SAMPLES`` samples in all, so the pool is used."""
    tables = StaticTables.from_function(_field, np.radians(np.arange(-110, 111, 10.0)),
                                        np.radians(np.arange(-35, 36, 5.0)), [0.0, 0.01, 0.02])
    p = PAPER_TABLE1.replace(I_Mxz=1.5e-4)
    runs = []
    for i, n in enumerate((3000, 9000, 4500, 7000, 1200)):
        t = np.arange(n) * H
        cmu = 0.01 if i == 2 else 0.0
        rate = 0.3 if i < 4 else 0.0  # the last, at rest at the origin, stays clear of the stops
        runs.append((t, cmu, initial_state(p, tables, 0.05 * (i - 2) * (i < 4), 0.02 * i * (i < 4), rate,
                                           0.1 * i * (i < 4), cmu0=cmu)))
    t_cat, c_cat, off, x0s = concat_runs(runs)
    assert t_cat.size >= threads.MIN_SAMPLES
    return tables, pack_params(p), t_cat, c_cat, off, x0s


@pytest.fixture
def n_threads():
    """Set the threads for one test, back to the rule afterwards."""
    yield threads.set_simulation_threads
    threads.set_simulation_threads(None)


def _many(case, m):
    tables, th, t_cat, c_cat, off, x0s = case
    thetas = np.repeat(th[None], m, axis=0)
    thetas[:, PACKED_NAMES.index("C_pd")] *= np.linspace(0.8, 1.2, m)
    out = np.empty((m, t_cat.size, 12))
    stops = np.empty((m, off.size - 1), np.int64)
    simulate_many_raw(thetas, tables.packed(), t_cat, c_cat, off, x0s, NO_EFFECTS_ARRAY, out, stops)
    return out, stops


def _sens(case, kmax):
    tables, th, t_cat, c_cat, off, x0s = case
    n = t_cat.size
    out = np.empty((n, 12))
    sout = np.empty((n, COLS.size, VARY.size + 4))
    stops = np.empty(off.size - 1, np.int64)
    simulate_sens_raw(th, tables.packed(), t_cat, c_cat, off, x0s, VARY, COLS, out, sout, stops, kmax=kmax)
    return out, sout, stops


@pytest.mark.parametrize("m", [1, 3])
def test_a_batch_on_threads_is_the_batch_on_one(case, n_threads, m: int) -> None:
    n_threads(1)
    ref = _many(case, m)
    n_threads(3)
    got = _many(case, m)
    for a, b in zip(ref, got):
        np.testing.assert_array_equal(a, b)
    assert np.any(ref[1] > 0) and np.any(ref[1] == -1)  # a stop reached and one not


@pytest.mark.parametrize("kmax", [1, 4])
def test_sensitivities_on_threads_are_those_on_one(case, n_threads, kmax: int) -> None:
    n_threads(1)
    ref = _sens(case, kmax)
    n_threads(2)
    got = _sens(case, kmax)
    for a, b in zip(ref, got):
        np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(ref[1])) and np.any(ref[1] != 0.0)


def test_the_longest_runs_go_first() -> None:
    assert threads.run_order(np.array([0, 10, 40, 45, 100])) == [3, 1, 0, 2]


def test_the_number_of_threads_follows_the_rule(monkeypatch, n_threads) -> None:
    for k in (threads.ENV, "NUMBA_NUM_THREADS", "OMP_NUM_THREADS"):
        monkeypatch.delenv(k, raising=False)
    n = threads.simulation_threads()
    assert 1 <= n <= threads.MAX_THREADS
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # BLAS on one thread (the command line's default) ...
    assert threads.simulation_threads() == n
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")  # ... and a pool's worker process
    assert threads.simulation_threads() == 1
    monkeypatch.setenv(threads.ENV, "3")  # the variable wins over the worker's mark
    assert threads.simulation_threads() == 3
    n_threads(2)  # and the setting over both
    assert threads.simulation_threads() == 2
    n_threads(None)
    for bad in ("0", "two"):
        monkeypatch.setenv(threads.ENV, bad)
        with pytest.raises(ValueError, match=threads.ENV):
            threads.simulation_threads()
    with pytest.raises(ValueError):
        threads.set_simulation_threads(0)
