"""The one registry of node kinds. A config's `kind` is a name from NODE_KINDS or 'package.module:Class'.

Every kind has an example config under configs/examples/<kind>.toml (checked by tests/runtime/test_registry.py).
The node adapters are the package hil.nodes (the repository's nodes/ folder, installed there by pyproject.toml).
A kind of yours is imported like any module, or else from the working directory (as `python -m` would find it),
without changing sys.path.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from pathlib import Path

from hil.runtime.node import NodeBase
from hil.validate import ValidationError as ConfigError

# kind -> "module:Class" (imported lazily, so listing kinds imports no physics)
NODE_KINDS: dict[str, str] = {
    "emt": "hil.nodes.emt:EmtNode",
    "tsa": "hil.nodes.tsa:TsaNode",
    "fdne": "hil.nodes.fdne:FdneNode",
    "recorder": "hil.runtime.recorder:RecorderNode",
    "controller": "hil.nodes.controller:ControllerNode",
    "external": "hil.nodes.external:ExternalNode",
    "replay": "hil.runtime.replay:ReplayClockNode",
    "viewer": "hil.runtime.viewer:ViewerNode",
}


class RegistryError(ValueError):
    pass


def kinds() -> list[str]:
    return sorted(NODE_KINDS)


def resolve(kind: str, source: str = "kind"):
    """Return the node class for a kind name or a 'module:Class' path, with a clear error otherwise."""
    target = NODE_KINDS.get(kind, kind)
    if ":" not in target:
        raise ConfigError(f"{source} = {kind!r} is not a known node kind (known: {', '.join(kinds())}); "
                          "for your own node give 'package.module:ClassName'")
    mod_name, cls_name = target.split(":", 1)
    try:
        mod = _import(mod_name, own=kind not in NODE_KINDS)
    except ImportError as e:
        raise ConfigError(f"{source} = {kind!r}: cannot import module {mod_name!r} ({e}); fix: check the name or "
                          "PYTHONPATH") from None
    cls = getattr(mod, cls_name, None)
    if not (isinstance(cls, type) and issubclass(cls, NodeBase)):
        raise ConfigError(f"{source} = {kind!r}: {cls_name!r} in {mod_name} is not a hil.runtime.node.NodeBase subclass")
    return cls


def _import(mod_name: str, own: bool):
    """import mod_name; a kind of yours that is not importable is looked for in the working directory as well (its
    top-level package or module there, loaded by its path: sys.path stays as it is)."""
    try:
        return importlib.import_module(mod_name)
    except ModuleNotFoundError as e:
        top = mod_name.split(".")[0]
        if not own or e.name != top:
            raise
        here = Path(os.getcwd())
        path = here / top / "__init__.py" if (here / top / "__init__.py").is_file() else here / f"{top}.py"
        if not path.is_file():
            raise
        spec = importlib.util.spec_from_file_location(
            top, path, submodule_search_locations=[str(path.parent)] if path.name == "__init__.py" else None)
        module = importlib.util.module_from_spec(spec)
        sys.modules[top] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[top]
            raise
        return importlib.import_module(mod_name)
