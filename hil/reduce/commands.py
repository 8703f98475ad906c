"""CLI commands of hil.reduce: `register(sub)` adds top-level commands, `register_bench(sub)` adds `hil bench ...` targets."""


def register(sub):
    """Add this package's top-level commands to the argparse subparsers `sub`."""


def register_bench(sub):
    """Add this package's benchmark targets to the `hil bench` subparsers `sub`."""
