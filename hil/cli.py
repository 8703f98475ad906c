"""The `hil` command line: one entry point, subcommands contributed by each package's `commands` module."""
from __future__ import annotations

import argparse
import importlib
import sys

# Each module provides register(subparsers) and register_bench(subparsers).
COMMAND_MODULES = ("hil.runtime.commands", "hil.grid.commands", "hil.reduce.commands", "hil.emt.commands",
                   "hil.control.commands")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil", description=__doc__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    bench = sub.add_parser("bench", help="benchmarks that print figures (add --json for one JSON object)")
    bench_sub = bench.add_subparsers(dest="bench_target", metavar="TARGET")
    bench_sub.required = True
    for name in COMMAND_MODULES:
        mod = importlib.import_module(name)
        mod.register(sub)
        mod.register_bench(bench_sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    rc = func(args)
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
