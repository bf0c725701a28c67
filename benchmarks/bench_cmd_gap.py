"""``ftbsysid gap CAMPAIGN`` (base model identified on the campaign, as the command does
without ``--fit``) on 32-run campaigns, one per effect of the gap bench and the null
case, this tree against the baseline (run by hand; long: tens of minutes per tree at the
baseline's speed):

    python benchmarks/bench_cmd_gap.py [--effects a,b|none] [--seed K] [--workers N] [--no-screen] [--base PATH] [--no-base]

The campaigns are the gap bench's cases (:func:`ftbsysid.gap.bench.bench_tasks`: the
drawn magnitudes, the plans that reach an effect's region, the null case on each) on the
32-run plan (:data:`speed_common.PLAN_32`), made once by this tree's generator. Prints
each case's time and verdict per tree, the median and the slowest over the cases with
their ratios, and whether the verdicts are the same. ``--workers`` and ``--no-screen`` go
to this tree's command only (the baseline has neither option).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
from pathlib import Path

from speed_common import PLAN_32, add_base_options, cli, fmt, summary, trees


def cases(effects: str | None, seed: int, root: Path) -> list:
    """The bench's tasks on the 32-run plan, each with its folder under ``root``."""
    from ftbsysid.gap.bench import bench_tasks

    names = None if effects is None else [e.strip() for e in effects.split(",") if e.strip()]
    tasks = bench_tasks(names, seeds=1, first_seed=seed, plan_preset="tunnel-day", out=root)
    return [dataclasses.replace(t, plan={**t.plan, **PLAN_32}) for t in tasks]


def verdict(path: Path) -> str:
    """The named effect of a ``gap --json`` document ("none" for none, "?" if unreadable)."""
    try:
        v = json.loads(path.read_text(encoding="utf-8")).get("verdict") or {}
    except (OSError, ValueError):
        return "?"
    return str(v.get("effect") or "none")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--effects", default=None, help="effects of the bench, comma separated (default: all; none: the null case)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=7200.0, help="per command [s]")
    p.add_argument("--workers", type=int, default=1, help="gap --workers of this tree (the baseline has none)")
    p.add_argument("--no-screen", action="store_true", help="gap --no-screen on this tree")
    add_base_options(p)
    args = p.parse_args(argv)
    from ftbsysid.datasets import make_campaign

    times: dict[str, list] = {}
    verdicts: dict[str, list[str]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_gap") as tmp:
        tasks = cases(args.effects, args.seed, Path(tmp))
        for t in tasks:
            make_campaign(t.folder, seed=t.seed, spec=t.spec(), overwrite=True, truth_series=False)
        for label, tree in trees(args):
            for t in tasks:
                out = Path(tmp) / f"{Path(t.folder).name}.{label}.json"
                extra = ([] if label == "base" else
                         (["--workers", str(args.workers)] if args.workers > 1 else [])
                         + (["--no-screen"] if args.no_screen else []))
                r = cli(tree, ["gap", t.folder, "--quiet", "--json", str(out)] + extra, args.timeout)
                times.setdefault(label, []).append(r)
                verdicts.setdefault(label, []).append(verdict(out))
                name = "+".join(t.injected) or "none"
                print(f"  {label:4s} {name:28s} {t.plan_tag or '':8s} {fmt(r)} -> {verdicts[label][-1]}"
                      + (f"\n{r.err}" if r.rc not in (0, 1) else ""), flush=True)
    print(summary(f"gap on {len(tasks)} 32-run campaigns", times["now"], times.get("base", [])))
    if "base" in verdicts:
        diff = [(("+".join(t.injected) or "none"), a, b) for t, a, b in zip(tasks, verdicts["now"], verdicts["base"]) if a != b]
        print("verdicts: the same on every case" if not diff else
              "verdicts DIFFER: " + "; ".join(f"{n}: now {a}, base {b}" for n, a, b in diff))
    right = sum(v == ("+".join(t.injected) or "none") for t, v in zip(tasks, verdicts["now"]))
    print(f"now: {right} of {len(tasks)} verdicts name the injected effect; "
          f"median {statistics.median(r.seconds for r in times['now']):.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
