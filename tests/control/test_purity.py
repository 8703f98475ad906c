"""House rule: physics/control packages are pure (no wire imports)."""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("pkg", ["hil/control", "hil/wind"])
def test_no_wire_imports(pkg):
    bad = []
    for f in (ROOT / pkg).rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            bad += [f"{f.name}: {n}" for n in names if n.split(".")[0] in ("zenoh", "msgpack", "mcap", "rerun")]
    assert not bad, bad
