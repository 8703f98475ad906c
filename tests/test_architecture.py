"""docs/architecture.md's package map, kept true: the import graph of hil/ and nodes/ (every import statement, at module
level or inside a function) has no circles, and the packages import only in the directions the map allows.

Reference: the map in docs/architecture.md ("Packages and the direction of their imports"); a new import against it
fails here, naming the importing module and the module it imports."""
import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# package -> the hil packages it may import (besides itself and the leaf modules). nodes may import every one.
LEAVES = {"hil.validate"}
ALLOWED = {
    "hil.wind": set(),
    "hil.emt": {"hil.wind"},
    "hil.control": {"hil.emt", "hil.wind"},   # the study plant: the shared Cp (hil.emt.aero), the wind sources
    "hil.grid": set(),
    "hil.reduce": {"hil.grid"},
    # the framework's core: no physics, no adapters
    "hil.runtime": set(),
}
# modules of hil.runtime that are tools on top of the framework (they drive runs, read recordings, build equivalents)
# and may import physics packages or the adapters; the core modules above them never import these
RUNTIME_TOOLS = {"hil.runtime.config", "hil.runtime.launcher", "hil.runtime.period_study", "hil.runtime.commands",
                 "hil.runtime.bench", "hil.runtime.regress", "hil.runtime.process", "hil.runtime.foxglove"}
PHYSICS = {"hil.wind", "hil.emt", "hil.control", "hil.grid", "hil.reduce"}
# physics packages never touch the bus, the wire format or the adapters; hil.grid.commands records a TSA run to MCAP
# (a command-line tool, not the engine)
PHYSICS_FORBIDDEN = ("zenoh", "msgpack", "nodes", "hil.runtime")
PHYSICS_TOOLS = {"hil.grid.commands", "hil.reduce.commands", "hil.emt.commands"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for top in ("hil", "nodes"):
        for p in (ROOT / top).rglob("*.py"):
            if "__pycache__" not in p.parts:
                out[_module_name(p)] = p
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The known modules that `name` imports anywhere in its source (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")
                up = up[:len(up) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            # `from pkg import sub` needs the module pkg.sub (and pkg's __init__ only for names that are not modules)
            subs = [f"{base}.{a.name}" for a in node.names]
            targets = [t for t in subs if t.replace("hil.nodes", "nodes", 1) in known]
            if len(targets) < len(subs):
                targets.append(base)
        for t in targets:
            if t.startswith("hil.nodes"):
                t = t[4:]
            # the longest known module that t is or lies in
            while t and t not in known:
                t = t.rsplit(".", 1)[0] if "." in t else ""
            if t and t != name:
                found.add(t)
    return found


def _graph():
    mods = _modules()
    known = set(mods)
    return {m: _imports(m, p, known) for m, p in mods.items()}


def _package(m: str) -> str:
    parts = m.split(".")
    return ".".join(parts[:2]) if parts[0] == "hil" and len(parts) > 2 else m


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, n = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circles():
    circles = _cycles(_graph())
    assert not circles, "import circles (each line: modules that import each other, directly or not): " + "; ".join(
        " <-> ".join(c) for c in circles)


def test_packages_import_only_in_the_directions_of_the_map():
    bad = []
    for m, deps in _graph().items():
        pkg = _package(m)
        if pkg not in ALLOWED or m in RUNTIME_TOOLS or m in PHYSICS_TOOLS:
            continue
        for d in deps:
            dp = _package(d)
            if pkg == "hil.runtime" and d in RUNTIME_TOOLS:
                bad.append(f"{m} imports the tool module {d}")
            elif dp != pkg and d not in LEAVES and dp not in ALLOWED[pkg]:
                bad.append(f"{m} imports {d}")
    assert not bad, "imports against docs/architecture.md's map: " + "; ".join(sorted(bad))


def test_physics_never_imports_the_bus_the_wire_or_the_adapters():
    bad = []
    for m, p in _modules().items():
        if _package(m) not in PHYSICS or m in PHYSICS_TOOLS:
            continue
        for line in p.read_text().splitlines():
            s = line.strip()
            if re.match(r"(from|import)\s", s) and any(re.match(rf"(from|import)\s+{re.escape(f)}\b", s)
                                                        for f in PHYSICS_FORBIDDEN):
                bad.append(f"{m}: {s}")
    assert not bad, bad


def test_no_module_edits_sys_path_or_the_environment():
    """Importing or running hil changes neither where Python finds modules nor the process's environment (children
    get theirs explicitly)."""
    pat = re.compile(r"sys\.path\.(insert|append)|sys\.meta_path|os\.environ\[[^]]+\]\s*=|os\.environ\.(pop|update|"
                     r"setdefault)\(|os\.putenv")
    bad = [f"{m}:{i}: {line.strip()}" for m, p in _modules().items()
           for i, line in enumerate(p.read_text().splitlines(), 1) if pat.search(line)]
    assert not bad, bad


def test_the_map_names_every_package():
    text = (ROOT / "docs" / "architecture.md").read_text()
    pkgs = {_package(m) for m in _modules() if m.startswith("hil.") and m.count(".") >= 1} | {"nodes"}
    pkgs = {p for p in pkgs if (ROOT / p.replace(".", "/")).is_dir()}
    missing = sorted(p for p in pkgs if f"`{p}`" not in text)
    assert not missing, f"docs/architecture.md's map does not name {missing}"
