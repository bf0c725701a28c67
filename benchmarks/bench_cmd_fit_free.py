"""``ftbsysid fit-free CAMPAIGN`` (static database and step fit included, as a user runs
it on a campaign folder) on 32-run campaigns, this tree against the baseline (run by
hand: ``python benchmarks/bench_cmd_fit_free.py [--seeds 0,1,2] [--base PATH]``).

Each seed's campaign (:data:`speed_common.PLAN_32`, made once by this tree's generator)
is fitted by both trees' command in fresh processes; the measure is the slowest over the
seeds (a user waits for the slow campaign too), the median beside it. One untimed run of
each tree first fills numba's cache, so that compilation, done once per install, is not
counted.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from speed_common import PLAN_32, add_base_options, cli, fmt, summary, trees


def make(folder: Path, seed: int) -> Path:
    from ftbsysid.datasets import CampaignSpec, make_campaign

    make_campaign(folder, seed=seed, spec=CampaignSpec.from_dict({"plan": PLAN_32}), truth_series=False)
    return folder


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="0,1,2", help="campaign seeds, comma separated")
    p.add_argument("--no-warm-up", action="store_true", help="time the first run too (numba compiles in it)")
    p.add_argument("--timeout", type=float, default=1800.0, help="per command [s]")
    add_base_options(p)
    args = p.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    times: dict[str, list] = {}
    with tempfile.TemporaryDirectory(prefix="bench_fit_free") as tmp:
        camps = [make(Path(tmp) / f"camp_{s}", s) for s in seeds]
        for label, tree in trees(args):
            if not args.no_warm_up:
                cli(tree, ["fit-free", str(camps[0]), "--quiet", "--json", str(Path(tmp) / f"warm_{label}.json")],
                    args.timeout)
            for s, camp in zip(seeds, camps):
                t = cli(tree, ["fit-free", str(camp), "--quiet", "--json", str(Path(tmp) / f"{label}_{s}.json")],
                        args.timeout)
                times.setdefault(label, []).append(t)
                print(f"  {label:4s} seed {s}: {fmt(t)}"
                      + (f"\n{t.err}" if t.rc not in (0, 1) else ""), flush=True)
    print(summary(f"fit-free on {len(seeds)} 32-run campaigns", times["now"], times.get("base", [])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
