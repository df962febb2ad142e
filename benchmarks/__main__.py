"""``python -m benchmarks [--quick] [--only NAME ...] [--budget S] [--out DIR] [--list]``.

``--budget S`` caps the wall time of the benchmarks that take a budget (``tune_sim``: each of its
two optimizers, compile included), through ``$CLOC_JAX_BENCH_BUDGET_S``, which the child processes
inherit.
"""

from __future__ import annotations

import argparse
import os
import sys

from . import discover, run_benchmarks


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="small sizes, about a minute in all")
    parser.add_argument("--only", nargs="+", metavar="NAME", help=f"run only these (of: {', '.join(discover())})")
    parser.add_argument("--out", metavar="DIR", help="output folder (default benchmarks/results[/quick])")
    parser.add_argument("--budget", type=float, metavar="S",
                        help="wall-time cap in s for the benchmarks that take one (tune_sim: per optimizer)")
    parser.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    parser.add_argument("--in-process", action="store_true",
                        help="run every benchmark in this process (default: one child process each)")
    parser.add_argument("--no-table", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.list:
        print("\n".join(discover()))
        return 0
    if args.budget is not None:
        if not args.budget > 0:
            parser.error(f"--budget must be > 0 s, got {args.budget}")
        os.environ["CLOC_JAX_BENCH_BUDGET_S"] = repr(float(args.budget))
    names = args.only
    if names:
        unknown = sorted(set(names) - set(discover()))
        if unknown:
            parser.error(f"unknown benchmark(s) {unknown}; available: {discover()}")
    command = "python -m benchmarks" + (" " + " ".join(sys.argv[1:]) if argv is None and sys.argv[1:] else "")
    results = run_benchmarks(names, quick=args.quick, out_dir=args.out, command=command,
                             isolate=not args.in_process, table=not args.no_table)
    failed = [r["name"] for r in results if r.get("error")]
    if failed:
        print(f"[benchmarks] failed: {failed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
