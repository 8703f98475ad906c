"""CLI commands of hil.runtime (filled in by the runtime)."""


def register(sub):
    pass


def register_bench(sub):
    pass
