"""The one registry of node kinds: every kind resolves, has an example config that validates, and documented types."""
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from hil.runtime import config, protocol_doc, registry
from hil.runtime.node import NodeBase

EXAMPLES = Path("configs/examples")


@pytest.mark.parametrize("kind", registry.kinds())
def test_every_kind_has_a_valid_example_config(kind):
    path = EXAMPLES / f"{kind}.toml"
    assert path.exists(), f"add {path}: an example [nodes.<name>] table of kind {kind!r}"
    tables = tomllib.loads(path.read_text())["nodes"]
    assert [t["kind"] for t in tables.values()] == [kind]
    cls = registry.resolve(kind)
    assert issubclass(cls, NodeBase)
    for name, table in tables.items():
        params = config.check_table(str(path), f"nodes.{name}", table, {**config.NODE_COMMON, **cls.PARAMS})
        cls.check_params(params, str(path), f"nodes.{name}")


def test_example_with_a_bad_value_fails_naming_the_key():
    table = tomllib.loads((EXAMPLES / "controller.toml").read_text())["nodes"]["controller"]
    table["controller"] = "fuzzy"
    cls = registry.resolve("controller")
    with pytest.raises(config.ConfigError, match=r"\[nodes.controller\] controller = 'fuzzy'"):
        config.check_table("x.toml", "nodes.controller", table, {**config.NODE_COMMON, **cls.PARAMS})


def test_protocol_doc_tables_match_the_registered_types():
    # a fresh process: the types the product registers, not the ones tests add
    out = subprocess.run([sys.executable, "-m", "hil", "protocol"], capture_output=True, text=True, check=True).stdout
    assert protocol_doc.current("docs/protocol.md") == out, \
        "docs/protocol.md is out of date: run `hil protocol --write docs/protocol.md`"
