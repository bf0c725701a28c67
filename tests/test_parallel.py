"""The ordered map of ftbsysid.parallel: serial semantics, and two worker processes (a Dask
LocalCluster, or a process pool when Dask is not installed) giving results identical to the
serial path (the free fit's bootstrap).

Identity, not closeness: the bootstrap's resamples are drawn in the parent process and
each refit is deterministic, so a scheduler that loses or duplicates tasks, or a refit
that depends on the process it runs in, changes the bootstrap sigma; order is checked
separately (a standard deviation does not see it).
"""

from __future__ import annotations

import itertools
import os
import warnings

import numpy as np
import psutil
import pytest

import ftbsysid
from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
from ftbsysid.datasets.presets import FREE_ONLY_PLAN, OFF_PAPER_MODEL
from ftbsysid.fits.free import FreeFit
from ftbsysid.parallel import DaskMissing, Executor, parallel_map


def _square_after(x: float, delay: float) -> tuple[float, int]:
    """x^2 and the process that computed it; later inputs finish first on two workers."""
    import time

    time.sleep(delay)
    return x * x, os.getpid()


def _scaled_sum(shared: np.ndarray, k: float) -> float:
    return float(k * shared.sum())


class _Offset:
    """A callable object with state, as the gap diagnosis passes to its map."""

    def __init__(self, shift: np.ndarray):
        self.shift = shift

    def __call__(self, k: float) -> float:
        return float(self.shift.sum() + k)


def _threads(_: int) -> tuple[str | None, int]:
    """The BLAS thread setting and the process a task ran in."""
    return os.environ.get("OPENBLAS_NUM_THREADS"), os.getpid()


def _fails(x: int) -> int:
    if x == 2:
        raise ZeroDivisionError("task 2 failed")
    return x


def test_serial_is_builtin_map():
    ex = Executor()
    assert ex.serial and ex.client() is None
    a, b = [3, -1, 4, -1, 5], [1, 2, 3]
    assert ex(pow, a, b) == list(map(pow, a, b))  # zipped, shortest wins
    assert parallel_map(abs, a) == [3, 1, 4, 1, 5]
    assert ex.map(abs, []) == []
    with pytest.raises(ZeroDivisionError, match="task 2"):
        ex.map(_fails, range(4))
    with pytest.raises(ValueError):
        Executor(workers=-1)
    assert ex.backend == "serial" and Executor(workers=1).backend == "serial"


def test_local_workers_use_dask_when_installed():
    pytest.importorskip("dask.distributed")
    assert Executor(workers=2).backend == "dask"


@pytest.mark.slow
def test_without_dask_local_workers_are_a_process_pool(no_dask):
    xs = [1.0, 2.0, 3.0, 4.0, 5.0]
    delays = [0.3, 0.2, 0.0, 0.1, 0.0]
    with Executor(workers=2, progress=False) as ex:
        assert ex.backend == "processes" and ex.client() is None
        out = ex.map(_square_after, xs, delays)
        with pytest.raises(ZeroDivisionError, match="task 2"):
            ex.map(_fails, range(4))
        shared = np.arange(1000.0)
        assert ex.map(_scaled_sum, itertools.repeat(shared), [1.0, 2.0, 3.0]) == \
            list(map(_scaled_sum, itertools.repeat(shared), [1.0, 2.0, 3.0]))
        assert ex(_Offset(shared), [0.5, 1.5]) == list(map(_Offset(shared), [0.5, 1.5]))
        assert ex.map(abs, []) == []
        threads = ex.map(_threads, range(4))
    assert [v for v, _ in out] == [x * x for x in xs]
    pids = {p for _, p in out} | {p for _, p in threads}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert {t for t, _ in threads} == {"1"}  # one BLAS thread per worker, as Dask's


def test_without_dask_a_scheduler_is_a_clear_error(no_dask):
    with Executor(scheduler="tcp://127.0.0.1:1", progress=False) as ex:
        assert ex.backend == "dask"
        with pytest.raises(DaskMissing, match="ftbsysid\\[dask\\]"):
            ex.start()


@pytest.fixture(scope="module")
def cluster():
    """Two worker processes of one thread each; afterwards no process may be left."""
    from dask.distributed import LocalCluster

    me = psutil.Process()

    def ours() -> list[psutil.Process]:
        # multiprocessing's resource tracker is one per interpreter and ends with it
        return [p for p in me.children(recursive=True) if "resource_tracker" not in " ".join(p.cmdline())]

    before = {p.pid for p in ours()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lc = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    yield lc
    lc.close()
    left = [p for p in ours() if p.pid not in before]
    gone, alive = psutil.wait_procs(left, timeout=10)
    assert not alive, f"worker processes left behind: {[p.pid for p in alive]}"


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """Three short free runs (off-paper truth) and the true tables."""
    out = tmp_path_factory.mktemp("parallel_campaign")
    spec = CampaignSpec().updated({"model": OFF_PAPER_MODEL,
                                   "plan": {**FREE_ONLY_PLAN, "n_free": 3, "free_max_s": 1.5}})
    make_campaign(out, seed=5, spec=spec, truth_series=False)
    truth = load_truth(out)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = ftbsysid.load_campaign(out)
    m = truth.spec.model
    return camp, truth.tables(), {"tau_l": m.tau_l, "tau_n": m.tau_n}


@pytest.mark.slow
def test_order_kept_and_tasks_run_in_workers(cluster):
    xs = [1.0, 2.0, 3.0, 4.0]
    delays = [0.4, 0.3, 0.0, 0.0]
    with Executor(scheduler=cluster.scheduler_address, progress=False) as ex:
        out = ex.map(_square_after, xs, delays)
        with pytest.raises(ZeroDivisionError, match="task 2"):
            ex.map(_fails, range(4))
        # an argument shared by all tasks is scattered once, results as the serial map
        shared = np.arange(1000.0)
        assert ex.map(_scaled_sum, itertools.repeat(shared), [1.0, 2.0, 3.0]) == \
            list(map(_scaled_sum, itertools.repeat(shared), [1.0, 2.0, 3.0]))
        assert ex(_Offset(shared), [0.5, 1.5]) == list(map(_Offset(shared), [0.5, 1.5]))
    assert [v for v, _ in out] == [1.0, 4.0, 9.0, 16.0]
    pids = {p for _, p in out}
    assert os.getpid() not in pids and len(pids) == 2


#: A short bootstrap of the free fit: three refits.
BOOTSTRAP = dict(bootstrap=3, seed=3, starts=1, divergence=False, refine_static=False)


@pytest.fixture(scope="module")
def serial_bootstrap(campaign):
    """The serial bootstrap every parallel one must reproduce."""
    camp, tables, lags = campaign
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return FreeFit(**BOOTSTRAP).fit(camp, tables, blowing=lags)


@pytest.mark.slow
def test_bootstrap_identical_to_serial(cluster, campaign, serial_bootstrap):
    camp, tables, lags = campaign
    serial = serial_bootstrap
    sent = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with Executor(scheduler=cluster, progress=False) as ex:

            def counting(fn, *iterables):
                args = [list(it) for it in iterables]
                sent.append(len(args[-1]))
                return ex(fn, *args)

            dask = FreeFit(**BOOTSTRAP, executor=counting).fit(camp, tables, blowing=lags)
    assert sent == [3]  # every refit went through the cluster, once
    names = serial.names
    sd_serial = np.array([serial.result.parameters[n].stderr_bootstrap for n in names])
    sd_dask = np.array([dask.result.parameters[n].stderr_bootstrap for n in names])
    assert np.all(np.isfinite(sd_serial)) and np.all(sd_serial > 0)
    np.testing.assert_array_equal(sd_dask, sd_serial)
    # the same refits failed to converge (or none did)
    assert serial.result.fit.warnings == dask.result.fit.warnings


@pytest.mark.slow
def test_bootstrap_on_a_process_pool_identical_to_serial(campaign, serial_bootstrap, no_dask):
    camp, tables, lags = campaign
    serial = serial_bootstrap
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with Executor(workers=2, progress=False) as ex:
            assert ex.backend == "processes"
            pool = FreeFit(**BOOTSTRAP, executor=ex).fit(camp, tables, blowing=lags)
    names = serial.names
    sd_serial = np.array([serial.result.parameters[n].stderr_bootstrap for n in names])
    sd_pool = np.array([pool.result.parameters[n].stderr_bootstrap for n in names])
    assert np.all(np.isfinite(sd_serial)) and np.all(sd_serial > 0)
    np.testing.assert_array_equal(sd_pool, sd_serial)
    assert serial.result.fit.warnings == pool.result.fit.warnings
