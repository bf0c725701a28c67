"""What the command benchmarks share (``bench_cmd_*.py``): the baseline checkout, a
command timed in a fresh process of either tree, the machine's load, the 32-run campaign.

A command is timed as a user runs it: ``python -m ftbsysid.cli ...`` in a new process
whose working folder is the tree's root, so that ``import ftbsysid`` is that tree's code
(this tree's or the baseline's, 09e3578, from ``--base PATH`` or ``$FTBSYSID_BASE``, read-only: numba
then caches its kernels in the user's cache folder). Both trees are run in the same
invocation, one after the other on the same inputs, so that their ratio sees the same
machine; the load average is printed with each time because absolute times on a shared
machine are worth only as much as the load beside them.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
# the benchmarks make their inputs with this tree's package, installed or not
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
#: The baseline the speed issue measures against (a read-only checkout of it).
BASE_COMMIT = "09e3578"
BASE_DEFAULT = os.environ.get("FTBSYSID_BASE")

#: The 32-run test day of the command benchmarks: the tunnel-day plan (12 static, 9 step
#: runs, wind-off) with 10 free runs instead of 6.
PLAN_32: dict[str, Any] = {"preset": "tunnel-day", "n_free": 10}


@dataclass(frozen=True)
class Timed:
    """One command run: wall time [s], exit code, the load average before it started
    (1, 5, 15 min), the CPU time of the process and its children [s] (user + system: less
    sensitive to other work on the machine than the wall time) and the tail of its stderr."""

    seconds: float
    rc: int
    load: tuple[float, float, float]
    cpu: float = 0.0
    err: str = ""


def load_average() -> tuple[float, float, float]:
    """The machine's load average over 1, 5 and 15 min (0s where the OS has none)."""
    try:
        return tuple(round(x, 2) for x in os.getloadavg())  # type: ignore[return-value]
    except OSError:
        return (0.0, 0.0, 0.0)


def run_in(tree: Path, argv: Sequence[str], timeout: float | None = None, env: dict | None = None) -> Timed:
    """Run ``python <argv>`` with ``tree`` as working folder and time it."""
    e = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    e.update(env or {})
    ld = load_average()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, *argv], cwd=tree, env=e, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True, timeout=timeout)
        rc, err = p.returncode, p.stderr[-2000:]
    except subprocess.TimeoutExpired:
        rc, err = -9, f"timed out after {timeout} s"
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return Timed(wall, rc, ld, cpu, err)


def cli(tree: Path, args: Sequence[str], timeout: float | None = None) -> Timed:
    """``ftbsysid ARGS`` of ``tree``, timed (:func:`run_in`)."""
    return run_in(tree, ["-m", "ftbsysid.cli", *args], timeout)


def trees(args: argparse.Namespace) -> list[tuple[str, Path]]:
    """(label, root) of this tree and, unless ``--no-base``, the baseline."""
    out = [("now", REPO)]
    if not args.no_base:
        if not args.base:
            sys.exit("no baseline: give --base PATH (a checkout of 09e3578), set $FTBSYSID_BASE, or --no-base")
        base = Path(args.base)
        if not (base / "ftbsysid").is_dir():
            sys.exit(f"--base {base}: no ftbsysid checkout there (give --base PATH or --no-base)")
        out.append(("base", base))
    return out


def add_base_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--base", default=BASE_DEFAULT,
                   help=f"checkout of the baseline (code {BASE_COMMIT}); default $FTBSYSID_BASE")
    p.add_argument("--no-base", action="store_true", help="time this tree only (no ratio)")


def fmt_load(ld: tuple[float, float, float]) -> str:
    return f"load {ld[0]:.1f}/{ld[1]:.1f}/{ld[2]:.1f}"


def fmt(t: Timed) -> str:
    """One run as a line's tail: wall and CPU time, exit code, load before it."""
    return f"{t.seconds:7.1f} s (CPU {t.cpu:.1f} s, exit {t.rc}, {fmt_load(t.load)})"


def summary(label: str, now: Sequence[Timed], base: Sequence[Timed]) -> str:
    """Median and slowest of each tree and their ratios (baseline / now: above 1 is faster)."""
    def ms(ts: Sequence[Timed]) -> tuple[float, float]:
        s = [t.seconds for t in ts]
        return statistics.median(s), max(s)

    m, w = ms(now)
    cpu_now = statistics.median(t.cpu for t in now)
    loads = [t.load[0] for t in (*now, *base)]
    line = f"{label}: now median {m:.1f} s, slowest {w:.1f} s"
    if base:
        bm, bw = ms(base)
        cpu_base = statistics.median(t.cpu for t in base)
        line += (f"; base median {bm:.1f} s, slowest {bw:.1f} s; ratio base/now {bm / m:.2f} (median), "
                 f"{bw / w:.2f} (slowest), {cpu_base / cpu_now:.2f} (median CPU time)")
    failed = sum(t.rc not in (0, 1) for t in (*now, *base))  # 1: ran, a fit did not converge
    return line + f"; load average (1 min) {min(loads):.1f} to {max(loads):.1f}" + (f"; {failed} FAILED" if failed else "")
