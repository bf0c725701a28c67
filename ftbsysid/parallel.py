"""A ``map`` that runs serially, on local processes, or on a Dask cluster.

The embarrassingly parallel loops of the toolkit (the free fit's bootstrap over runs,
the calibration study's realisations, the gap diagnosis's candidates times folds) take a
plain ``map``-like callable ``f(fn, *iterables) -> iterable of results``. An
:class:`Executor` is such a callable:

>>> from ftbsysid.parallel import Executor
>>> with Executor() as ex:                       # serial: builtin map, in this process
...     ex(abs, [-1, 2, -3])
[1, 2, 3]

``Executor(workers=4)`` starts a ``dask.distributed.LocalCluster`` of four processes (one
thread each) when first used and stops it on ``close()`` (or at the end of the ``with``
block); ``Executor(scheduler="tcp://host:8786")`` submits to a running Dask cluster (a
``Client`` or ``LocalCluster`` object is accepted too, and left running). Results come
back in the order of the inputs, whatever order the workers finish in, so with
deterministic tasks the result is identical to the serial path. An argument that is the
same object in every task (``ex(fn, itertools.repeat(tables), items)``) is sent to each
worker once instead of with every task, and so is a callable object given as ``fn``
(one holding the data of every task, as the gap diagnosis's runner does). The task function and its
arguments must be picklable (module-level functions, arrays, dataclasses). A rich
progress bar is shown while tasks run when stderr is a terminal.

No home-made job system: scheduling, retries and data transfer are Dask's.
"""

from __future__ import annotations

import logging
import sys
import types
from typing import Any, Callable, Iterable

__all__ = ["Executor", "parallel_map"]


class Executor:
    """Ordered ``map`` over a serial loop, local worker processes, or a Dask cluster.

    Parameters
    ----------
    workers : int, optional
        Local worker processes. ``None``, 0 or 1 (and no ``scheduler``): serial, in
        this process. ``N > 1``: a ``dask.distributed.LocalCluster`` with ``N``
        processes of one thread each (BLAS and numba threads limited to one per worker).
    scheduler : str or dask.distributed.Client or LocalCluster, optional
        Address of a running Dask scheduler (``"tcp://host:8786"``), or a client or
        cluster object; takes precedence over ``workers``. Clusters and clients given
        here are not closed by this object.
    progress : bool, optional
        Show a rich progress bar; default: when stderr is a terminal.
    label : str
        Description shown on the progress bar.
    timeout : str or float
        How long to try reaching a scheduler given by address (Dask time string or [s]);
        past it :meth:`client` raises ``OSError``.

    Notes
    -----
    Use as a context manager (or call :meth:`close`) so that a cluster this object
    started is shut down and leaves no processes behind.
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
        self._own_client = False

    # -- what kind -----------------------------------------------------------------
    @property
    def serial(self) -> bool:
        """True when tasks run in this process, one after the other."""
        return self.scheduler is None and self.workers <= 1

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

    def client(self) -> Any:
        """The ``dask.distributed.Client`` (started on first use); None when serial."""
        if self.serial:
            return None
        if self._client is None:
            from dask.distributed import Client, LocalCluster

            sched = self.scheduler
            if sched is None:
                # silence_logs: task errors are raised by map() and connection errors by
                # client(); the workers' shutdown chatter on a loaded machine is noise
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             dashboard_address=None, silence_logs=logging.CRITICAL)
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

    def close(self) -> None:
        """Shut down what this object started (client, local cluster)."""
        if self._client is not None and self._own_client:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None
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
        with _Bar(self._show(), self.label, len(args)) as tick:
            if self.serial:
                out = []
                for a in args:
                    out.append(fn(*a))
                    tick()
                return out
            from dask.distributed import as_completed

            client = self.client()
            columns = [list(c) for c in zip(*args)]
            shared = []
            for k, col in enumerate(columns):
                # an argument that is the same object in every task (itertools.repeat(x))
                # goes to each worker once, not once per task (tables can be 100 MB)
                if len(col) > 1 and not isinstance(col[0], _CHEAP) and all(c is col[0] for c in col):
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
                    tick()
            finally:
                for f in [*futures, *shared]:
                    f.release()
            return results

    __call__ = map

    def _show(self) -> bool:
        return sys.stderr.isatty() if self.progress is None else bool(self.progress)


def parallel_map(fn: Callable[..., Any], *iterables: Iterable[Any], workers: int | None = None,
                 scheduler: Any = None, progress: bool | None = None, label: str = "tasks") -> list[Any]:
    """One ordered map on a fresh :class:`Executor`, closed afterwards (see there)."""
    with Executor(workers, scheduler, progress=progress, label=label) as ex:
        return ex.map(fn, *iterables)


def _apply(fn: Callable[..., Any], *args: Any) -> Any:
    return fn(*args)


#: Arguments not worth scattering ahead of the tasks.
_CHEAP = (type(None), bool, int, float, complex, str, bytes)


class _Bar:
    """A rich progress bar with a known total, or nothing."""

    def __init__(self, enabled: bool, label: str, total: int) -> None:
        self.enabled = enabled and total > 0
        self.label = label
        self.total = total
        self._bar: Any = None

    def __enter__(self) -> Callable[[], None]:
        if not self.enabled:
            return lambda: None
        from rich.console import Console
        from rich.progress import Progress

        self._bar = Progress(console=Console(stderr=True), transient=True)
        self._bar.__enter__()
        task = self._bar.add_task(self.label, total=self.total)
        return lambda: self._bar.advance(task)

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)
