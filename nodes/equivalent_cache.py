"""The external equivalent for the TSA and FDNE nodes: loaded from a file, or built from a reduction config on first
use and cached (keyed by the config's content and the code version, so an edit rebuilds it)."""
from __future__ import annotations

import fcntl
import hashlib
import os
from pathlib import Path

from hil.runtime.config import ConfigError, Spec

PARAMS = {
    "equivalent": Spec(str, "", "equivalent file written by `hil reduce` ('' = build from reduce_config, cached)"),
    "reduce_config": Spec(str, "configs/reduce/kundur.toml", "reduction config used when equivalent = ''"),
    "cache_dir": Spec(str, "recordings/cache", "where built equivalents are cached"),
}


def cache_path(params: dict) -> Path:
    """Cache file named by a hash of the reduction config, the code that builds it and the case data."""
    import hil

    h = hashlib.sha256(Path(params["reduce_config"]).read_bytes() + hil.__version__.encode())
    root = Path(hil.__file__).parent
    for f in sorted([*root.glob("reduce/*.py"), *root.glob("grid/*.py"), *root.glob("grid/cases/*")]):
        h.update(f.read_bytes())
    h = h.hexdigest()[:16]
    return Path(params["cache_dir"]) / f"{Path(params['reduce_config']).stem}-{h}.equivalent.json"


def check(params: dict, source: str, section: str) -> dict:
    """The file checks of a TSA/FDNE node; returns what its equivalent has at the boundary (hil.reduce.config.declared:
    the reduction config and the case's topology, nothing built)."""
    from hil.reduce.config import declared

    if params["equivalent"]:
        if not Path(params["equivalent"]).exists():
            raise ConfigError(f"{source}: [{section}] equivalent = {params['equivalent']!r}: no such file; fix: run "
                              f"`hil reduce CONFIG --out {params['equivalent']}` or set equivalent = '' to build it")
    elif not Path(params["reduce_config"]).exists():
        raise ConfigError(f"{source}: [{section}] reduce_config = {params['reduce_config']!r}: no such file; fix: "
                          "give a reduction config, e.g. configs/reduce/kundur.toml")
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
