"""The one registry of node kinds. A config's `kind` is a name from NODE_KINDS or 'package.module:Class'.

Every kind has an example config under configs/examples/<kind>.toml (checked by tests/runtime/test_registry.py).
The node adapters are the repository's nodes/ folder, imported as `nodes`; an installed package has them in
hil/nodes (no top-level `nodes` package in site-packages): _NodesFinder makes `import nodes` find them there.
"""
from __future__ import annotations

import importlib
import importlib.machinery
import os
import sys
from pathlib import Path


class _NodesFinder:
    """`import nodes` is the adapters of this hil: hil/nodes (installed) or nodes/ beside hil/ (a checkout)."""

    @staticmethod
    def find_spec(name, path=None, target=None):
        if name != "nodes":
            return None
        hil_dir = Path(__file__).resolve().parent.parent
        for folder in (hil_dir, hil_dir.parent):
            if (folder / "nodes" / "__init__.py").is_file() and (folder == hil_dir or (folder / "pyproject.toml").is_file()):
                return importlib.machinery.PathFinder.find_spec("nodes", [str(folder)])
        return None


if _NodesFinder not in sys.meta_path:
    sys.meta_path.insert(0, _NodesFinder)

# kind -> "module:Class" (imported lazily, so listing kinds imports no physics)
NODE_KINDS: dict[str, str] = {
    "emt": "nodes.emt:EmtNode",
    "tsa": "nodes.tsa:TsaNode",
    "fdne": "nodes.fdne:FdneNode",
    "recorder": "hil.runtime.recorder:RecorderNode",
    "controller": "nodes.controller:ControllerNode",
    "external": "nodes.external:ExternalNode",
    "replay": "hil.runtime.replay:ReplayClockNode",
    "viewer": "hil.runtime.viewer:ViewerNode",
}


class RegistryError(ValueError):
    pass


def kinds() -> list[str]:
    return sorted(NODE_KINDS)


def resolve(kind: str, source: str = "kind"):
    """Return the node class for a kind name or a 'module:Class' path, with a clear error otherwise."""
    from hil.runtime.config import ConfigError
    from hil.runtime.node import NodeBase

    target = NODE_KINDS.get(kind, kind)
    if ":" not in target:
        raise ConfigError(f"{source} = {kind!r} is not a known node kind (known: {', '.join(kinds())}); "
                          "for your own node give 'package.module:ClassName'")
    mod_name, cls_name = target.split(":", 1)
    if kind not in NODE_KINDS and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())  # your own node modules import from the working directory, as with python -m
    try:
        mod = importlib.import_module(mod_name)
    except ImportError as e:
        raise ConfigError(f"{source} = {kind!r}: cannot import module {mod_name!r} ({e}); fix: check the name or "
                          "PYTHONPATH") from None
    cls = getattr(mod, cls_name, None)
    if not (isinstance(cls, type) and issubclass(cls, NodeBase)):
        raise ConfigError(f"{source} = {kind!r}: {cls_name!r} in {mod_name} is not a hil.runtime.node.NodeBase subclass")
    return cls
