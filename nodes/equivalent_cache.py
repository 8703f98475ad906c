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


def _no_file(path: str) -> str | None:
    return None if not path or Path(path).is_file() else "names no file"


# The file keys as check() checks them (PARAMS: their types): the one in use names a file; '' is "not given".
FILES = {
    "equivalent": Spec(str, "", PARAMS["equivalent"].doc, test=_no_file,
                       allowed_text="'' or an equivalent file written by `hil reduce`"),
    "reduce_config": Spec(str, "", PARAMS["reduce_config"].doc, test=_no_file, eg="reduce/kundur.toml",
                          allowed_text="a reduction config (TOML, docs/reduction.md)"),
}


def check(params: dict, source: str, section: str) -> dict:
    """The file checks of a TSA/FDNE node; returns what its equivalent has at the boundary (hil.reduce.equivalent.declared:
    the reduction config and the case's topology, nothing built). Errors in the common shape in [section]; one in
    the reduction config's keys is placed in that file, its fix naming the config and node that read it."""
    from hil.reduce.equivalent import declared
    from hil.validate import check_table

    key = "equivalent" if params["equivalent"] else "reduce_config"
    hint = {"equivalent": f"`hil reduce CONFIG --out {params['equivalent']}` writes it, or set equivalent = '' to "
                          "build it from reduce_config",
            "reduce_config": "or set equivalent to a file from `hil reduce`; `hil configs DIR` copies the shipped "
                             "configs with their reduce/ folder"}
    try:
        if not params[key]:     # neither file given
            f = FILES[key]
            raise ConfigError(key=key, value=params[key], problem="is empty and so is equivalent: the node has no "
                              "external equivalent", allowed=f.allowed(), doc=f.doc, fix=f.fix(hint[key]))
        check_table({key: params[key]}, {key: FILES[key]}, fill=False, hints=hint)
    except ConfigError as e:
        raise e.within(source, section) from None
    try:
        return declared(params["reduce_config"], params["equivalent"])
    except (OSError, ValueError) as e:    # ReductionError, EquivalentError, CaseError
        if isinstance(e, ConfigError) and e.structured:     # a key of the reduction config (check_raw): in that file
            e.fix = f"{e.fix} (the {key} of [{section}] in {source})"
            raise e.within(cls=ConfigError) from None
        what = "equivalent file" if key == "equivalent" else "reduction config"
        raise ConfigError(key=key, value=params[key], problem=f"is not a usable {what} ({e})",
                          allowed=FILES[key].allowed(), doc=FILES[key].doc,
                          fix="correct that file, or set {key} to another one").within(source, section) from None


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
