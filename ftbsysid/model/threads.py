"""Threads for the compiled simulations: the runs (or parameter vectors) of one batch
call split over a small pool of threads.

The batch kernels release the GIL (``nogil``) and simulate every run on its own, so a
batch cut into pieces and run on several threads gives bit-identical results with any
number of threads. The number of threads is, in order:

- :func:`set_simulation_threads` (a program or a test);
- the environment variable ``FTBSYSID_THREADS`` (an integer >= 1);
- 1 when ``NUMBA_NUM_THREADS`` is ``1``: a process asked to keep its compiled code on
  one thread (this package's local workers set both variables: the workers use the
  cores already, and more threads would only compete);
- else the cores this process may use, at most :data:`MAX_THREADS`.

A batch smaller than :data:`MIN_SAMPLES` samples runs on the calling thread: the pool's
overhead is then not worth it.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["ENV", "MAX_THREADS", "MIN_SAMPLES", "run_pieces", "run_order", "set_simulation_threads",
           "simulation_threads"]

#: Environment variable that sets the number of simulation threads.
ENV = "FTBSYSID_THREADS"
#: Most threads used by default (the kernels' memory traffic gains little beyond).
MAX_THREADS = 4
#: Smallest batch [samples x parameter vectors] split over threads.
MIN_SAMPLES = 4_000

_lock = threading.Lock()
_set: int | None = None
_pool: ThreadPoolExecutor | None = None
_pool_size = 0


def set_simulation_threads(n: int | None) -> None:
    """Use ``n`` threads for the compiled simulations (None: back to the rule of the
    module doc).

    Raises
    ------
    ValueError
        ``n`` below 1.
    """
    global _set
    if n is not None and int(n) < 1:
        raise ValueError(f"simulation threads must be >= 1, got {n}")
    _set = None if n is None else int(n)


def simulation_threads() -> int:
    """The number of threads the compiled simulations use now (module doc)."""
    if _set is not None:
        return _set
    text = os.environ.get(ENV, "").strip()
    if text:
        try:
            n = int(text)
        except ValueError:
            raise ValueError(f"{ENV}={text!r}: expected an integer >= 1") from None
        if n < 1:
            raise ValueError(f"{ENV}={text!r}: expected an integer >= 1")
        return n
    if os.environ.get("NUMBA_NUM_THREADS", "").strip() == "1":
        return 1
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(MAX_THREADS, cores))


def run_order(offsets: np.ndarray) -> list[int]:
    """The runs of a batch (rows ``offsets[r]:offsets[r + 1]``), longest first, so that
    the pool's threads, taking them in this order, finish together."""
    lengths = np.diff(np.asarray(offsets))
    return [int(r) for r in np.argsort(-lengths, kind="stable")]


def run_pieces(pieces: Sequence[Callable[[], Any]], size: int) -> list[Any]:
    """Call each of ``pieces`` (independent, each filling its own part of the outputs)
    on the pool, or all on this thread when one thread is set, there is one piece or the
    batch is below :data:`MIN_SAMPLES` (``size``, its samples x parameter vectors).

    Returns
    -------
    list
        The pieces' return values, in their order.
    """
    n = simulation_threads()
    if n <= 1 or len(pieces) < 2 or size < MIN_SAMPLES:
        return [p() for p in pieces]
    futures = [_executor(n).submit(p) for p in pieces]
    return [f.result() for f in futures]


def _executor(n: int) -> ThreadPoolExecutor:
    """The module's pool of ``n`` threads (made again when ``n`` changes)."""
    global _pool, _pool_size
    with _lock:
        if _pool is None or _pool_size != n:
            if _pool is not None:
                _pool.shutdown(wait=True)
            _pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="ftbsysid-sim")
            _pool_size = n
        return _pool
