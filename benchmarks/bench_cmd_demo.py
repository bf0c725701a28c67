"""``ftbsysid demo`` (make the demo campaign, identify it, write the report), this tree
against the baseline (run by hand: ``python benchmarks/bench_cmd_demo.py [--repeats N]
[--base PATH]``).

Each tree runs its own whole command into a new folder, as a user's first ``demo`` after
installing: campaign generation, static database, step fit, free fit, report. One untimed
run of each tree first fills numba's cache (compilation is once per install).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from speed_common import add_base_options, cli, fmt, summary, trees


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--no-warm-up", action="store_true", help="time the first run too (numba compiles in it)")
    p.add_argument("--timeout", type=float, default=1800.0, help="per command [s]")
    add_base_options(p)
    args = p.parse_args(argv)
    times: dict[str, list] = {}
    with tempfile.TemporaryDirectory(prefix="bench_demo") as tmp:
        for label, tree in trees(args):
            if not args.no_warm_up:
                cli(tree, ["demo", "--outdir", str(Path(tmp) / f"warm_{label}"), "--quiet"], args.timeout)
            for i in range(args.repeats):
                t = cli(tree, ["demo", "--outdir", str(Path(tmp) / f"{label}_{i}"), "--quiet"], args.timeout)
                times.setdefault(label, []).append(t)
                print(f"  {label:4s} run {i}: {fmt(t)}"
                      + (f"\n{t.err}" if t.rc not in (0, 1) else ""), flush=True)
    print(summary("demo", times["now"], times.get("base", [])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
