"""A ``map`` that runs serially, on local processes, or on a Dask cluster.

The embarrassingly parallel loops of the toolkit (the free fit's bootstrap over runs,
the calibration study's realisations, the gap diagnosis's candidates times folds) take a
plain ``map``-like callable ``f(fn, *iterables) -> iterable of results``. An
:class:`Executor` is such a callable:

>>> from ftbsysid.parallel import Executor
>>> with Executor() as ex:                       # serial: builtin map, in this process
...     ex(abs, [-1, 2, -3])
[1, 2, 3]

``Executor(workers=4)`` runs the tasks on four local processes of one thread each, started
when first used and stopped on ``close()`` (or at the end of the ``with`` block): a
``dask.distributed.LocalCluster`` when Dask is installed (``pip install "ftbsysid[dask]"``),
else a ``concurrent.futures.ProcessPoolExecutor``. ``Executor(scheduler="tcp://host:8786")``
submits to a running Dask cluster (a ``Client`` or ``LocalCluster`` object is accepted too,
and left running). Results come back in the order of the inputs, whatever order the workers
finish in, so with deterministic tasks the result is identical to the serial path. An
argument that is the same object in every task (``ex(fn, itertools.repeat(tables), items)``)
is sent to each worker once (Dask) or once per batch of tasks (processes) instead of with
every task, and so is a callable object given as ``fn`` (one holding the data of every task,
as the gap diagnosis's runner does). The task function and its arguments must be picklable
(module-level functions, arrays, dataclasses). A progress bar
(:class:`ftbsysid.progress.Progress`) is shown while tasks run when stderr is a terminal.

No home-made job system: scheduling, retries and data transfer are Dask's, or the standard
library's.
"""

from __future__ import annotations

import logging
import os
import sys
import types
from typing import Any, Callable, Iterable

from ftbsysid.progress import Progress

__all__ = ["DaskMissing", "Executor", "dask_available", "parallel_map"]

#: Thread pools limited to one thread in each local worker process, as Dask's nanny does:
#: the workers already use every core.
_ONE_THREAD = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS",
               "FTBSYSID_THREADS")


class DaskMissing(ImportError):
    """A Dask scheduler was asked for but Dask is not installed."""


def dask_available() -> bool:
    """True when ``dask.distributed`` can be imported (the ``dask`` extra)."""
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        return False
    return True


class Executor:
    """Ordered ``map`` over a serial loop, local worker processes, or a Dask cluster.

    Parameters
    ----------
    workers : int, optional
        Local worker processes. ``None``, 0 or 1 (and no ``scheduler``): serial, in
        this process. ``N > 1``: ``N`` processes of one thread each (BLAS and numba
        threads limited to one per worker): a ``dask.distributed.LocalCluster`` when Dask
        is installed, else a ``concurrent.futures.ProcessPoolExecutor``.
    scheduler : str or dask.distributed.Client or LocalCluster, optional
        Address of a running Dask scheduler (``"tcp://host:8786"``), or a client or
        cluster object; takes precedence over ``workers``. Clusters and clients given
        here are not closed by this object. Needs Dask.
    progress : bool, optional
        Show a progress bar; default: when stderr is a terminal.
    label : str
        Description shown on the progress bar.
    timeout : str or float
        How long to try reaching a scheduler given by address (Dask time string or [s]);
        past it :meth:`start` raises ``OSError``.

    Notes
    -----
    Use as a context manager (or call :meth:`close`) so that workers this object
    started are shut down and leave no processes behind.
    """

    def __init__(self, workers: int | None = None, scheduler: Any = None, *, progress: bool | None = None,
                 label: str = "tasks", timeout: str | float = "10s") -> None:
        if workers is not None and int(workers) < 0:
            raise ValueError(f"workers must be >= 0, got {workers}")
        self.workers = int(workers or 0)
        self.scheduler = scheduler
        self.progress = progress
        self.label = label
        self.timeout = timeout
        self._client: Any = None
        self._cluster: Any = None
        self._pool: Any = None
        self._own_client = False

    # -- what kind -----------------------------------------------------------------
    @property
    def serial(self) -> bool:
        """True when tasks run in this process, one after the other."""
        return self.scheduler is None and self.workers <= 1

    @property
    def backend(self) -> str:
        """``"serial"``, ``"dask"`` (a scheduler, or local workers with Dask installed) or
        ``"processes"`` (local workers without Dask)."""
        if self.serial:
            return "serial"
        if self.scheduler is not None or dask_available():
            return "dask"
        return "processes"

    def __repr__(self) -> str:
        if self.scheduler is not None:
            where = f"scheduler={self.scheduler if isinstance(self.scheduler, str) else type(self.scheduler).__name__}"
        elif self.workers > 1:
            where = f"workers={self.workers}"
        else:
            where = "serial"
        return f"Executor({where})"

    # -- lifecycle -----------------------------------------------------------------
    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def start(self) -> "Executor":
        """Start the workers (or reach the scheduler) now rather than at the first map.

        Raises
        ------
        OSError, ValueError
            When a Dask scheduler cannot be reached or local workers cannot start.
        DaskMissing
            A scheduler was given and Dask is not installed.
        """
        backend = self.backend
        if backend == "dask":
            self.client()
        elif backend == "processes":
            self._processes()
        return self

    def client(self) -> Any:
        """The ``dask.distributed.Client`` (started on first use); None when the tasks do
        not run on Dask (serial, or local processes without Dask)."""
        if self.backend != "dask":
            return None
        if self._client is None:
            try:
                from dask.distributed import Client, LocalCluster
            except ImportError as e:
                raise DaskMissing(f"a Dask scheduler needs Dask: pip install \"ftbsysid[dask]\" ({e})") from None

            sched = self.scheduler
            if sched is None:
                # silence_logs: task errors are raised by map() and connection errors by
                # client(); the workers' shutdown chatter on a loaded machine is noise
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             dashboard_address=None, silence_logs=logging.CRITICAL,
                                             env={k: "1" for k in _ONE_THREAD})
                self._client = Client(self._cluster)
                self._own_client = True
            elif isinstance(sched, Client):
                self._client = sched
            elif isinstance(sched, str):
                self._client = Client(sched, timeout=self.timeout)
                self._own_client = True
            elif hasattr(sched, "scheduler_address"):  # a LocalCluster or other cluster object
                self._client = Client(sched)
                self._own_client = True
            else:
                raise TypeError(f"scheduler must be an address, a Client or a cluster, not {type(sched).__name__}")
        return self._client

    def _processes(self) -> Any:
        """The local process pool (started on first use); spawned, not forked, so that a
        worker never inherits a lock held by another thread of this process."""
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(max_workers=self.workers,
                                             mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_one_thread)
        return self._pool

    def close(self) -> None:
        """Shut down what this object started (client, local cluster, process pool)."""
        if self._client is not None and self._own_client:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._client = self._cluster = self._pool = None
        self._own_client = False

    # -- the map ---------------------------------------------------------------------
    def map(self, fn: Callable[..., Any], *iterables: Iterable[Any]) -> list[Any]:
        """``list(map(fn, *iterables))``, computed serially or on the workers.

        Parameters
        ----------
        fn : callable
            Task function (picklable unless serial).
        *iterables : iterable
            Arguments, zipped as by the builtin ``map`` (shortest wins).

        Returns
        -------
        list
            Results in input order. An exception in a task is raised here.
        """
        args = list(zip(*iterables))
        with Progress(self.label, total=len(args), show=self._show()) as bar:
            backend = self.backend
            if backend == "serial":
                out = []
                for a in args:
                    out.append(fn(*a))
                    bar.advance()
                return out
            if backend == "processes":
                return _map_processes(self._processes(), self.workers, fn, args, bar)
            return _map_dask(self.client(), fn, args, bar)

    __call__ = map

    def _show(self) -> bool:
        return sys.stderr.isatty() if self.progress is None else bool(self.progress)


def _map_dask(client: Any, fn: Callable[..., Any], args: list[tuple[Any, ...]], bar: Progress) -> list[Any]:
    """The ordered map on a Dask client; shared arguments and callable objects scattered once."""
    from dask.distributed import as_completed

    columns = [list(c) for c in zip(*args)]
    shared = []
    for k, col in enumerate(columns):
        # an argument that is the same object in every task (itertools.repeat(x))
        # goes to each worker once, not once per task (tables can be 100 MB)
        if _same_object(col):
            # wrapped in a list: scatter would split a tuple into its items
            fut = client.scatter([col[0]], broadcast=True, hash=False)[0]
            shared.append(fut)
            columns[k] = [fut] * len(col)
    run = fn
    if args and not isinstance(fn, (types.FunctionType, types.BuiltinFunctionType)):
        # a callable object carries its state (data, tables): send it once too
        fut = client.scatter([fn], broadcast=True, hash=False)[0]
        shared.append(fut)
        columns.insert(0, [fut] * len(args))
        run = _apply
    # pure=False: equal arguments are still separate tasks (a bootstrap may
    # draw the same resample twice, and each must be its own result)
    futures = client.map(run, *columns, pure=False) if args else []
    index = {f.key: i for i, f in enumerate(futures)}
    results: list[Any] = [None] * len(futures)
    try:
        for fut in as_completed(futures):
            results[index[fut.key]] = fut.result()
            bar.advance()
    finally:
        for f in [*futures, *shared]:
            f.release()
    return results


def _map_processes(pool: Any, workers: int, fn: Callable[..., Any], args: list[tuple[Any, ...]],
                   bar: Progress) -> list[Any]:
    """The ordered map on a process pool, in batches of consecutive tasks.

    Each batch is pickled as one object, and pickle writes an object met twice only once:
    an argument shared by every task, and the task function, travel once per batch. About
    four batches per worker keep the workers busy when tasks differ in length.
    """
    if not args:
        return []
    size = -(-len(args) // (4 * max(1, workers)))
    futures = [pool.submit(_run_batch, fn, args[i:i + size]) for i in range(0, len(args), size)]
    results: list[Any] = []
    try:
        for fut in futures:
            part = fut.result()
            results += part
            bar.advance(len(part))
    finally:
        for fut in futures:
            fut.cancel()
    return results


def _same_object(col: list[Any]) -> bool:
    """True for a column of tasks' arguments that is one object worth sending once."""
    return len(col) > 1 and not isinstance(col[0], _CHEAP) and all(c is col[0] for c in col)


def _run_batch(fn: Callable[..., Any], batch: list[tuple[Any, ...]]) -> list[Any]:
    return [fn(*a) for a in batch]


def _one_thread() -> None:
    """Initialiser of a local worker process: one thread per BLAS / OpenMP / numba pool."""
    for k in _ONE_THREAD:
        os.environ[k] = "1"


def parallel_map(fn: Callable[..., Any], *iterables: Iterable[Any], workers: int | None = None,
                 scheduler: Any = None, progress: bool | None = None, label: str = "tasks") -> list[Any]:
    """One ordered map on a fresh :class:`Executor`, closed afterwards (see there)."""
    with Executor(workers, scheduler, progress=progress, label=label) as ex:
        return ex.map(fn, *iterables)


def _apply(fn: Callable[..., Any], *args: Any) -> Any:
    return fn(*args)


#: Arguments not worth scattering ahead of the tasks.
_CHEAP = (type(None), bool, int, float, complex, str, bytes)
