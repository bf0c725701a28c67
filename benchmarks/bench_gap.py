"""Gap-diagnosis bench: a thin caller of :func:`ftbsysid.gap.bench.run_bench`.

    python benchmarks/bench_gap.py [gap-bench options]

is ``ftbsysid gap-bench [options]`` (see ``ftbsysid gap-bench --help`` and the README's
gap section for the table it prints).
"""

from __future__ import annotations

import sys

if __name__ == "__main__":
    from ftbsysid.cli import main

    main(["gap-bench", *sys.argv[1:]])
