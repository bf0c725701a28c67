"""The test commands, this tree against the baseline (run by hand; the full suite takes
minutes per tree, the baseline's a quarter of an hour on 2 cores):

    python benchmarks/bench_cmd_tests.py [--only fast,full] [--base PATH] [--no-base]

``fast`` is the developer's loop, ``python -m pytest -q -m "not slow"``; ``full`` the
README's test command, ``python -m pytest -q`` (both with the project's own ``addopts``:
all cores). The baseline has no ``slow`` marker, so its ``fast`` is its whole suite: the
loop a developer had. Pytest's cache is off (``-p no:cacheprovider``) so that a read-only
baseline checkout is not written to and no run reorders by the one before.
"""

from __future__ import annotations

import argparse
import sys

from speed_common import add_base_options, fmt, run_in, summary, trees

COMMANDS = {
    "fast": ["-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "not slow"],
    "full": ["-m", "pytest", "-q", "-p", "no:cacheprovider"],
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default="fast,full", help="commands, comma separated: fast, full")
    p.add_argument("--timeout", type=float, default=5400.0, help="per command [s]")
    add_base_options(p)
    args = p.parse_args(argv)
    which = [w.strip() for w in args.only.split(",") if w.strip()]
    bad = [w for w in which if w not in COMMANDS]
    if bad:
        p.error(f"--only: unknown {', '.join(bad)} (expected fast, full)")
    for w in which:
        times: dict[str, list] = {}
        for label, tree in trees(args):
            t = run_in(tree, COMMANDS[w], args.timeout)
            times.setdefault(label, []).append(t)
            print(f"  {label:4s} {w}: {fmt(t)}" + (f"\n{t.err}" if t.rc != 0 else ""), flush=True)
        print(summary(f"test command {w} ({' '.join(COMMANDS[w][1:])})", times["now"], times.get("base", [])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
