"""The `hil` command line: one entry point, subcommands contributed by each package's `commands` module."""
from __future__ import annotations

import argparse
import importlib
import os
import shutil
import sys
from pathlib import Path

# Each module provides register(subparsers) and register_bench(subparsers).
COMMAND_MODULES = ("hil.runtime.commands", "hil.grid.commands", "hil.reduce.commands", "hil.emt.commands",
                   "hil.control.commands", "hil.sweep")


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
    p = sub.add_parser("configs", help="copy the shipped configs (scenarios, reduction configs, examples) to a folder")
    p.add_argument("dir", help="destination folder (created); then e.g. `hil run DIR/kundur_two_area.toml`")
    p.add_argument("--force", action="store_true", help="overwrite files that exist there")
    p.set_defaults(func=cmd_configs)
    p = sub.add_parser("export", help="convert a recording for other tools: --foxglove writes JSON-encoded channels")
    p.add_argument("file", help="recording (MCAP)")
    p.add_argument("--foxglove", required=True, metavar="OUT.mcap", help="write a copy whose channels are JSON with "
                   "a JSON schema per message type (Foxglove decodes them; msgpack it does not)")
    p.set_defaults(func=cmd_export)
    return parser


def cmd_configs(args) -> int:
    """Copy the shipped configs (hil/configs when installed, configs/ in a checkout) into args.dir."""
    from hil.runtime.config import shipped_configs

    root, dst = shipped_configs(), Path(args.dir)
    files = sorted(f for f in root.rglob("*") if f.is_file() and "__pycache__" not in f.parts)
    clash = [str(dst / f.relative_to(root)) for f in files if (dst / f.relative_to(root)).exists()]
    if clash and not args.force:
        print(f"hil configs: {len(clash)} file(s) exist already, e.g. {clash[0]}; fix: another folder, or --force "
              "to overwrite them", file=sys.stderr)
        return 2
    for f in files:
        (dst / f.relative_to(root)).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, dst / f.relative_to(root))
    print(f"copied {len(files)} files from {root} to {dst}; paths inside a config are relative to its folder, so "
          f"they run from anywhere: hil run {dst / 'kundur_two_area.toml'}")
    return 0


def cmd_export(args) -> int:
    from hil.runtime import foxglove
    from hil.runtime.mcapio import RecordingError

    try:
        n = foxglove.export(args.file, args.foxglove)
    except (RecordingError, ValueError) as e:
        print(f"hil export: {e}", file=sys.stderr)
        return 2
    print(f"{args.foxglove}: {n['messages']} messages on {n['channels']} JSON channels"
          + (f" ({n['invalid']} invalid ones as base64 on <topic>/_invalid)" if n["invalid"] else ""))
    return 0


def environment_notes(args) -> None:
    """Say on stderr what HIL_* environment variables change in the config of `hil run` / `hil node`."""
    from hil.runtime import config

    path = getattr(args, "config", None)
    if args.command not in ("run", "node") or not path:
        return
    try:
        raw = config.read_file(config.find_config(path, quiet=True))
    except config.ConfigError:
        return   # the command says what is wrong with the file
    for line in config.environment_overrides(raw, os.environ, controller_flag=getattr(args, "controller", None)):
        print(f"hil {args.command}: {line}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    environment_notes(args)
    rc = func(args)
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
