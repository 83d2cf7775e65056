"""The benchmark suite: ``python -m benchmarks [--quick] [--threads 1,2] [--out PATH]``.

Runs :func:`lunanet.bench.run_benchmarks` (every stage of the navigation loop, the budgets,
LunaNet on a 1024x1024 image), writes ``benchmarks/results/bench.json`` (or ``--out``) and
prints the table. The same as ``lunanet bench --json benchmarks/results/bench.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lunanet.bench import format_table, run_benchmarks
from lunanet.files import atomic_write_text

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench.json"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few repeats (rough, under a minute)")
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights", default=None, help="LunaNet weights (default: the shipped ones)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    a = ap.parse_args(argv)
    try:
        threads = tuple(int(t) for t in a.threads.split(",") if t.strip())
    except ValueError:
        ap.error(f"--threads takes comma-separated whole numbers; got {a.threads!r}")
    res = run_benchmarks(threads=threads, quick=a.quick, seed=a.seed, weights=a.weights,
                         progress=not a.quiet)
    atomic_write_text(a.out, json.dumps(res, indent=2, allow_nan=False) + "\n")
    if not a.quiet:
        print(format_table(res))
        print(f"written {a.out}")
    return res


if __name__ == "__main__":
    main()
