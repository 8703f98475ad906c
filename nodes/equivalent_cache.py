"""The external equivalent for the TSA and FDNE nodes: loaded from a file, or built from a reduction config on first
use and cached (keyed by the content of every input file, the reduction config and the case it names, and of the
code that builds it, so an edit of any of them rebuilds it)."""
from __future__ import annotations

import fcntl
import hashlib
import os
from pathlib import Path

from hil.runtime.config import ConfigError, Spec

PARAMS = {
    "equivalent": Spec(str, "", "equivalent file written by `hil reduce` ('' = build from reduce_config, cached)"),
    "reduce_config": Spec(str, "", "reduction config used when equivalent = '' (relative to the config file), e.g. "
                          "'reduce/kundur.toml' beside configs/kundur_two_area.toml"),
    "cache_dir": Spec(str, "recordings/cache", "where built equivalents are cached"),
}


def input_files(reduce_config: str) -> list[Path]:
    """The files an equivalent is built from: the reduction config and, unless it names a built-in case, its case
    file (JSON)."""
    from hil.grid.case import BUILTIN, resolve_case_path
    from hil.reduce.config import ReduceConfig

    case = ReduceConfig.load(reduce_config).case
    return [Path(reduce_config)] + ([] if case in BUILTIN else [Path(resolve_case_path(case))])


def cache_path(params: dict) -> Path:
    """Cache file named by a hash of the content of every input file (input_files), the code that builds it and the
    built-in case data."""
    import hil

    h = hashlib.sha256(hil.__version__.encode())
    for f in input_files(params["reduce_config"]):
        h.update(str(f.name).encode() + b"\0" + f.read_bytes())
    root = Path(hil.__file__).parent
    for f in sorted([*root.glob("reduce/*.py"), *root.glob("grid/*.py"), *root.glob("grid/cases/*")]):
        h.update(f.read_bytes())
    h = h.hexdigest()[:16]
    return Path(params["cache_dir"]) / f"{Path(params['reduce_config']).stem}-{h}.equivalent.json"


def check(params: dict, source: str, section: str) -> dict:
    """The file checks of a TSA/FDNE node; returns what its equivalent has at the boundary (hil.reduce.equivalent.declared:
    the reduction config and the case's topology, nothing built)."""
    from hil.reduce.equivalent import declared

    if params["equivalent"]:
        if not Path(params["equivalent"]).exists():
            raise ConfigError(f"{source}: [{section}] equivalent = {params['equivalent']!r}: no such file; fix: run "
                              f"`hil reduce CONFIG --out {params['equivalent']}` or set equivalent = '' to build it")
    elif not params["reduce_config"]:
        raise ConfigError(f"{source}: [{section}] needs reduce_config (the reduction config its external equivalent "
                          "is built from) or equivalent (a file from `hil reduce`); fix: e.g. reduce_config = "
                          "'reduce/kundur.toml' in a config beside the shipped ones (`hil configs DIR` copies them)")
    elif not Path(params["reduce_config"]).exists():
        raise ConfigError(f"{source}: [{section}] reduce_config = {params['reduce_config']!r}: no such file; fix: "
                          "give a reduction config, relative to the config file, e.g. 'reduce/kundur.toml' beside "
                          "configs/kundur_two_area.toml")
    try:
        return declared(params["reduce_config"], params["equivalent"])
    except (OSError, ValueError) as e:    # ReductionError, EquivalentError, CaseError
        key = "equivalent" if params["equivalent"] else "reduce_config"
        raise ConfigError(f"{source}: [{section}] {key} = {params[key]!r}: {e}") from None


def load(params: dict, log=print):
    """The Equivalent object (hil.reduce.equivalent), building and caching it if needed (one builder at a time)."""
    from hil.reduce.config import ReduceConfig
    from hil.reduce.equivalent import Equivalent, build_equivalent

    if params["equivalent"]:
        return Equivalent.load(params["equivalent"])
    path = cache_path(params)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(str(path) + ".lock", "w") as lock:   # TSA and FDNE start together: build once
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.exists():
            log(f"building the equivalent from {params['reduce_config']} (cached as {path})")
            eq, _ = build_equivalent(ReduceConfig.load(params["reduce_config"]), progress=log)
            tmp = str(path) + ".tmp"
            eq.save(tmp)
            os.replace(tmp, path)
    return Equivalent.load(str(path))
