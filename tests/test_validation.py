"""One validation mechanism (hil/validate.py, docs/architecture.md "Validation"): every table of every shipped config
refuses an unknown key, and every refusal has the one error shape

    <file>: [<section>] <key> = <value> <problem> (allowed: <allowed>); fix: <fix>

The tables are found by walking the files (not listed here), so a table added to a shipped config is covered; the
few that another module checks with its own message would be listed in NOT_YET (none is), and still refused."""
import copy
import json
import re
import tomllib
from pathlib import Path

import pytest

from hil.grid.case import CaseError, load_case
from hil.reduce.config import ReduceConfig
from hil.reduce.partition import ReductionError
from hil.runtime import config
from hil.runtime.config import ConfigError
from hil.validate import MISSING, ValidationError, show

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
UNKNOWN = "zz_not_a_key"
SHAPE = re.compile(r"^(?P<source>.+?): (?:\[(?P<section>[^\]]+)\] )?(?P<key>[^\s=]+)(?: = (?P<value>.+?))? "
                   r"(?P<problem>(?:is|has|must|names|defaults) .+?) \(allowed: (?P<allowed>.+)\); fix: (?P<fix>.+)$")
# tables whose keys are names of other things (nodes, turbines, algorithms): an unknown one is refused, as a table
# that is not one (a node, a wind table) or as an unknown name (an algorithm)
NAME_TABLES = {(): "is an unknown section", ("nodes",): "is not a table", ("nodes", "*", "wind"): "is not a table",
               ("nodes", "*", "params_by_controller"): "is an unknown controller"}
# tables checked with messages of their own (not on the mechanism): still refused. None left: the node adapters'
# events, updates and ports are declared (nodes/), the sweep files too (tests/test_sweep.py); [meta] is free-form by
# design.
NOT_YET: list[tuple] = []


def _match(path: tuple, pattern: tuple) -> bool:
    return len(path) == len(pattern) and all(p == "*" or p == x for x, p in zip(path, pattern))


def _tables(d, path=()):
    """Every table (dict) in a TOML/JSON document, as a path of keys and list indices."""
    if isinstance(d, dict):
        yield path
        for k, v in d.items():
            yield from _tables(v, path + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _tables(v, path + (i,))


def _with_unknown(raw: dict, path: tuple) -> dict:
    raw = copy.deepcopy(raw)
    t = raw
    for p in path:
        t = t[p]
    t[UNKNOWN] = 1
    return raw


def _dotted(path: tuple) -> str:
    return "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path).lstrip(".")


def assert_shape(e: ValidationError, source: str, path: str, problem: str | None = None) -> re.Match:
    """`e` has the common shape: from `source`, at the dotted key `path`, its fields and its text agree."""
    msg = str(e)
    m = SHAPE.match(msg)
    assert m, f"not the common shape: {msg}"
    assert isinstance(e, ValidationError) and isinstance(e, ValueError) and e.structured, msg
    assert m["source"] == e.source == source, msg
    assert e.path == path and (m["section"] or "") == e.section and m["key"] == e.key, (e.path, path, msg)
    assert (m["value"] is None) == (e.value is MISSING) and (m["value"] is None or m["value"] == show(e.value)), msg
    assert m["problem"] == e.problem and m["allowed"] and m["fix"], msg
    if problem is not None:
        assert e.problem == problem, msg
    return m


def _resolved(path: Path) -> dict:
    return config.resolve_paths(config.read_file(path), path.resolve().parent, str(path))


def _scenario_cases():
    out = []
    for p in sorted(CONFIGS.glob("*.toml")) + sorted((CONFIGS / "validation").glob("*.toml")):
        raw = tomllib.loads(p.read_text())
        out += [(p, t) for t in _tables(raw)]
    return out


SCENARIOS = _scenario_cases()


def test_the_walk_finds_the_tables_of_the_shipped_configs():
    """The walk is not empty and reaches the nested tables (guards the tests below against testing nothing)."""
    paths = {t for _, t in SCENARIOS}
    for t in [(), ("run",), ("nodes", "emt"), ("nodes", "emt", "study_area"), ("nodes", "emt", "study_area",
              "turbines", 0, "transformers", 1), ("nodes", "emt", "study_area", "turbines", 0, "connection"),
              ("nodes", "emt", "study_area", "faults", 0), ("nodes", "emt", "study_area", "sources", 0),
              ("nodes", "emt", "wind", "wt1", "turbulence"), ("nodes", "emt", "wind", "wt1", "events", 1),
              ("nodes", "controller", "params_by_controller", "str"), ("nodes", "tsa", "events", 0)]:
        assert t in paths, t


@pytest.mark.parametrize("path, table", SCENARIOS, ids=[f"{p.relative_to(CONFIGS)}:{_dotted(t) or '<top>'}"
                                                       for p, t in SCENARIOS])
def test_every_table_of_a_scenario_config_refuses_an_unknown_key(path, table):
    raw = _with_unknown(_resolved(path), table)
    if any(_match(table, n) for n in NOT_YET):
        with pytest.raises(ValueError, match=re.escape(str(path))):
            config.validate(raw, str(path))
        return
    with pytest.raises(ConfigError) as ei:
        config.validate(raw, str(path))
    problem = next((p for n, p in NAME_TABLES.items() if _match(table, n)), "is an unknown key")
    assert_shape(ei.value, str(path), _dotted(table + (UNKNOWN,)), problem)


EXAMPLES = sorted((CONFIGS / "examples").glob("*.toml"))
EXAMPLE_CASES = [(p, t) for p in EXAMPLES for t in _tables(tomllib.loads(p.read_text())) if t not in ((), ("nodes",))]


@pytest.mark.parametrize("path, table", EXAMPLE_CASES, ids=[f"{p.name}:{_dotted(t)}" for p, t in EXAMPLE_CASES])
def test_every_table_of_an_example_refuses_an_unknown_key(path, table):
    """configs/examples: one [nodes.<name>] (or [bus]) table each, checked as a config checks it."""
    raw = _with_unknown(tomllib.loads(path.read_text()), table)

    def check():
        if table[0] == "bus":
            config.check_table(str(path), "bus", raw["bus"], config.BUS_SPEC)
        for name, t in raw.get("nodes", {}).items():
            config.check_node(str(path), name, t)

    if any(_match(table, n) for n in NOT_YET):
        with pytest.raises(ValueError, match=re.escape(str(path))):
            check()
        return
    with pytest.raises(ConfigError) as ei:
        check()
    problem = next((p for n, p in NAME_TABLES.items() if _match(table, n)), "is an unknown key")
    assert_shape(ei.value, str(path), _dotted(table + (UNKNOWN,)), problem)


def test_the_examples_pass_unchanged():
    for path in EXAMPLES:
        raw = tomllib.loads(path.read_text())
        if "bus" in raw:
            config.check_table(str(path), "bus", raw["bus"], config.BUS_SPEC)
        for name, t in raw.get("nodes", {}).items():
            config.check_node(str(path), name, t)


REDUCE = [(p, t) for p in sorted((CONFIGS / "reduce").glob("*.toml")) for t in _tables(tomllib.loads(p.read_text()))]


@pytest.mark.parametrize("path, table", REDUCE, ids=[f"{p.name}:{_dotted(t) or '<top>'}" for p, t in REDUCE])
def test_every_table_of_a_reduction_config_refuses_an_unknown_key(path, table):
    raw = _with_unknown(tomllib.loads(path.read_text()), table)
    ReduceConfig(tomllib.loads(path.read_text()), str(path))          # as shipped: fine
    with pytest.raises(ReductionError) as ei:
        ReduceConfig(raw, str(path))
    assert_shape(ei.value, str(path), _dotted(table + (UNKNOWN,)), "is an unknown key")


def _case_tables(raw: dict) -> list[tuple]:
    """The tables of a case file that are declared (hil.grid.case.ALLOWED): the top, the first item of each list,
    a generator's machine/exciter/pss/governor tables, the named *_types entries."""
    out = [()]
    for lst in ("buses", "extra_buses", "branches", "extra_branches", "loads", "wind_farms", "generators"):
        for i, d in enumerate(raw.get(lst, [])):
            out += [(lst, i)] + [(lst, i, s) for s in ("machine", "exciter", "pss", "governor")
                                 if isinstance(d.get(s), dict)]
    for table in ("machine_types", "exciter_types", "pss_types", "governor_types"):
        out += [(table, name) for name in raw.get(table, {})]
    return out


CASES = [(n, t) for n in ("kundur", "ieee39")
         for t in _case_tables(json.loads((ROOT / "hil" / "grid" / "cases" / f"{n}.json").read_text()))]


@pytest.mark.parametrize("name, table", CASES, ids=[f"{n}:{_dotted(t) or '<top>'}" for n, t in CASES])
def test_every_declared_table_of_a_case_file_refuses_an_unknown_key(tmp_path, name, table):
    raw = json.loads((ROOT / "hil" / "grid" / "cases" / f"{name}.json").read_text())
    p = tmp_path / f"{name}.json"
    p.write_text(json.dumps(_with_unknown(raw, table)))
    with pytest.raises(CaseError) as ei:
        load_case(str(p))
    assert_shape(ei.value, str(p), _dotted(table + (UNKNOWN,)), "is an unknown key")


def test_the_shape_is_the_same_across_tables_and_kinds_of_mistake(tmp_path):
    """Bad values, wrong types, missing keys and cross-checks of each package: one shape, the file and the full key."""
    k = str(CONFIGS / "kundur_two_area.toml")
    kundur = _resolved(Path(k))

    def scenario(change, path, problem):
        raw = copy.deepcopy(kundur)
        change(raw)
        with pytest.raises(ConfigError) as ei:
            config.validate(raw, k)
        return assert_shape(ei.value, k, path, problem)

    emt = lambda raw: raw["nodes"]["emt"]                                         # noqa: E731
    sa = lambda raw: emt(raw)["study_area"]                                       # noqa: E731
    m = scenario(lambda r: r["run"].update(mode="fast"), "run.mode", "is not allowed")
    assert m["section"] == "run" and m["value"] == "'fast'" and "'realtime', 'lockstep'" in m["allowed"]
    scenario(lambda r: r["run"].update(duration_s="long"), "run.duration_s", "has type str, expected float")
    scenario(lambda r: r["run"].update(duration_s=0.0), "run.duration_s", None)           # the cross-check
    scenario(lambda r: emt(r).update(controller_period_steps=0), "nodes.emt.controller_period_steps", "is out of range")
    scenario(lambda r: emt(r).pop("kind"), "nodes.emt.kind", "is missing")
    m = scenario(lambda r: emt(r)["wind"]["wt1"].update(mean_mps=-3), "nodes.emt.wind.wt1.mean_mps", "is out of range")
    assert m["section"] == "nodes.emt" and m["key"] == "wind.wt1.mean_mps" and m["value"] == "-3.0"
    assert m["allowed"].startswith("float in [0.0, 100.0]") and "[m/s]" in m["allowed"]
    assert m["fix"].startswith("set nodes.emt.wind.wt1.mean_mps to a number in [0.0, 100.0], e.g.")
    scenario(lambda r: emt(r)["wind"]["wt1"]["events"][0].pop("amplitude_mps"),
             "nodes.emt.wind.wt1.events[0].amplitude_mps", "is missing")
    scenario(lambda r: sa(r)["faults"][0].update(kind="2ph"), "nodes.emt.study_area.faults[0].kind", "is not allowed")
    scenario(lambda r: sa(r)["faults"][0].update(bus="NOPE"), "nodes.emt.study_area.faults[0].bus",
             "is not a bus of the study area")
    scenario(lambda r: sa(r)["turbines"][0]["connection"].update(x_pu=0.0),
             "nodes.emt.study_area.turbines[0].connection.x_pu", "is out of range")
    scenario(lambda r: sa(r)["turbines"][0]["transformers"][0].pop("s_mva"),
             "nodes.emt.study_area.turbines[0].transformers[0].s_mva", "is missing")
    scenario(lambda r: sa(r).update(initialise="flat"), "nodes.emt.study_area.initialise", None)
    ctl = lambda r: r["nodes"]["controller"]                                      # noqa: E731
    scenario(lambda r: ctl(r).update(params={"alpha": 1.5}), "nodes.controller.params.alpha", "is out of range")
    scenario(lambda r: ctl(r).update(params={"pitch_min_deg": 30.0}), "nodes.controller.params.pitch_min_deg", None)
    scenario(lambda r: ctl(r)["params_by_controller"]["str"].update(min_updates=2.0),
             "nodes.controller.params_by_controller.str.min_updates", "has type float, expected int")
    scenario(lambda r: emt(r).update(tsa="fdne"), "nodes.emt.tsa", "names a node of kind 'fdne', expected 'tsa'")

    rc = CONFIGS / "reduce" / "kundur.toml"
    raw = tomllib.loads(rc.read_text())
    raw["fdne"]["order"] = 0
    with pytest.raises(ReductionError) as ei:
        ReduceConfig(raw, str(rc))
    m = assert_shape(ei.value, str(rc), "fdne.order", "is not allowed")
    assert m["section"] is None and m["value"] == "0"

    case = json.loads((ROOT / "hil" / "grid" / "cases" / "kundur.json").read_text())
    case["buses"][0]["vm"] = 1.0
    p = tmp_path / "c.json"
    p.write_text(json.dumps(case))
    with pytest.raises(CaseError) as ei:
        load_case(str(p))
    assert_shape(ei.value, str(p), "buses[0].vm", "is an unknown key")


def test_packages_used_from_python_name_what_they_check():
    """Without a file, the error names what was checked where the file would be: same shape."""
    from hil.control import build_controller
    from hil.emt import EXAMPLE_CONFIG, StudyArea
    from hil.wind import WindSource

    with pytest.raises(ValueError) as ei:
        build_controller("str", {"alpha": 1.5})
    assert_shape(ei.value, "controller 'str'", "alpha", "is out of range")
    c = copy.deepcopy(EXAMPLE_CONFIG)
    c["turbines"][0]["windspeed"] = 3
    with pytest.raises(ValueError) as ei:
        StudyArea(c)
    assert_shape(ei.value, "study area", "turbines[0].windspeed", "is an unknown key")
    with pytest.raises(ValueError) as ei:
        WindSource.from_config({"mean_mps": 10.0, "turbulence": {"category": "D"}}, where="wind.wt1")
    m = SHAPE.match("x: " + str(ei.value))          # no file: the section leads
    assert m and m["section"] == "wind.wt1" and m["key"] == "turbulence.category", str(ei.value)


def test_an_error_placed_in_its_file_keeps_its_fields():
    e = ValidationError(key="faults[0].bus", value="X", problem="is not a bus of the study area", allowed="buses B1",
                        fix="set {key} to one of them")
    assert str(e) == "faults[0].bus = 'X' is not a bus of the study area (allowed: buses B1); fix: set faults[0].bus " \
                     "to one of them"
    f = e.within("c.toml", "nodes.emt", "study_area.")
    assert str(f) == ("c.toml: [nodes.emt] study_area.faults[0].bus = 'X' is not a bus of the study area (allowed: "
                      "buses B1); fix: set nodes.emt.study_area.faults[0].bus to one of them")
    assert f.path == "nodes.emt.study_area.faults[0].bus" and type(f) is ValidationError


# --- the node adapters' own checks (nodes/), each table validated once, by its kind: the common shape too
def _emt(r):
    return r["nodes"]["emt"]


MOVED = [   # (id, change of the resolved kundur config, dotted key, problem)
    ("emt-event-fault", lambda r: _emt(r).update(events=[{"fault": "F_X", "t_s": 1.0}]), "nodes.emt.events[0].fault",
     "names no fault of the study area"),
    ("emt-event-t_s-missing", lambda r: _emt(r).update(events=[{"fault": "F_PCC"}]), "nodes.emt.events[0].t_s",
     "is missing"),
    ("emt-event-t_s-negative", lambda r: _emt(r).update(events=[{"fault": "F_PCC", "t_s": -1.0}]),
     "nodes.emt.events[0].t_s", "is out of range"),
    ("emt-event-duration", lambda r: _emt(r).update(events=[{"fault": "F_PCC", "t_s": 1.0, "duration_s": 0.0}]),
     "nodes.emt.events[0].duration_s", "is out of range"),
    ("emt-event-unknown", lambda r: _emt(r).update(events=[{"fault": "F_PCC", "t_s": 1.0, "durationn_s": 0.1}]),
     "nodes.emt.events[0].durationn_s", "is an unknown key"),
    ("emt-event-not-a-table", lambda r: _emt(r).update(events=[3]), "nodes.emt.events[0]", "is not a table"),
    ("tsa-event-not-a-table", lambda r: r["nodes"]["tsa"].update(events=["fault"]), "nodes.tsa.events[0]",
     "is not a table"),
    ("fdne-update-not-a-table", lambda r: r["nodes"]["fdne"].update(updates=[20.0]), "nodes.fdne.updates[0]",
     "is not a table"),
    ("emt-ports-unknown", lambda r: _emt(r).update(ports={"B10": 10, "B11": 11}), "nodes.emt.ports.B11",
     "is an unknown key"),
    ("emt-ports-missing", lambda r: _emt(r).update(ports={}), "nodes.emt.ports.B10", "is missing"),
    ("emt-ports-type", lambda r: _emt(r).update(ports={"B10": "10"}), "nodes.emt.ports.B10",
     "has type str, expected int"),
    ("emt-delay", lambda r: _emt(r).update(controller_delay_steps=11), "nodes.emt.controller_delay_steps",
     "must not exceed controller_period_steps (10)"),
    ("emt-thevenin-open", lambda r: _emt(r).update(boundary_model="thevenin"), "nodes.emt.boundary_model", None),
    ("emt-wind-turbine", lambda r: _emt(r)["wind"].update(wt01={"mean_mps": 12.0}), "nodes.emt.wind.wt01",
     "is not a turbine of the study area (the table would apply to nothing)"),
    ("emt-no-turbine", lambda r: _emt(r)["study_area"].update(turbines=[], faults=[], sources=[]),
     "nodes.emt.study_area", "has no turbines and no sources"),
    ("emt-wind-csv", lambda r: _emt(r)["wind"].update(wt1={"csv": "/nonexistent/wind.csv"}), "nodes.emt.wind.wt1.csv",
     None),
    ("emt-study-area-file", lambda r: _emt(r).update(study_area_file="/nonexistent/sa.toml"),
     "nodes.emt.study_area_file", None),
    ("tsa-type-missing", lambda r: r["nodes"]["tsa"].update(events=[{"t_s": 1.0, "bus": 8}]),
     "nodes.tsa.events[0].type", "is missing"),
    ("tsa-type", lambda r: r["nodes"]["tsa"].update(events=[{"t_s": 1.0, "type": "trip", "bus": 8}]),
     "nodes.tsa.events[0].type", "is not allowed"),
    ("tsa-bus-missing", lambda r: r["nodes"]["tsa"].update(events=[{"t_s": 1.0, "type": "fault"}]),
     "nodes.tsa.events[0].bus", "is missing"),
    ("tsa-bus-case", lambda r: r["nodes"]["tsa"].update(events=[{"t_s": 1.0, "type": "fault", "bus": 77}]),
     "nodes.tsa.events[0].bus", None),
    ("tsa-bus-boundary", lambda r: r["nodes"]["tsa"].update(events=[{"t_s": 1.0, "type": "fault", "bus": 10}]),
     "nodes.tsa.events[0].bus", "is a boundary bus, whose voltage the EMT node computes"),
    ("tsa-bus-retained", lambda r: r["nodes"]["tsa"].update(events=[{"t_s": 1.0, "type": "fault", "bus": 5}]),
     "nodes.tsa.events[0].bus", None),
    ("tsa-model", lambda r: r["nodes"]["tsa"].update(events=[{"t_s": 1.0, "type": "load_step", "bus": 8,
                                                              "model": "p"}]), "nodes.tsa.events[0].model",
     "is not allowed"),
    ("tsa-key-of-another-type", lambda r: r["nodes"]["tsa"].update(events=[{"t_s": 1.0, "type": "clear_fault",
                                                                            "r_pu": 0.0}]),
     "nodes.tsa.events[0].r_pu", "is an unknown key"),
    ("tsa-x_pu", lambda r: r["nodes"]["tsa"].update(events=[{"t_s": 1.0, "type": "fault", "bus": 8, "x_pu": -0.1}]),
     "nodes.tsa.events[0].x_pu", "is out of range"),
    ("fdne-update-missing", lambda r: r["nodes"]["fdne"].update(updates=[{"t_s": 20.0}]),
     "nodes.fdne.updates[0].equivalent", "is missing"),
    ("fdne-update-t_s", lambda r: r["nodes"]["fdne"].update(updates=[{"t_s": -1.0, "equivalent": "x.json"}]),
     "nodes.fdne.updates[0].t_s", "is out of range"),
    ("fdne-update-unknown", lambda r: r["nodes"]["fdne"].update(updates=[{"t_s": 1.0, "equivalent": "x.json",
                                                                           "at": 1}]),
     "nodes.fdne.updates[0].at", "is an unknown key"),
    ("fdne-update-file", lambda r: r["nodes"]["fdne"].update(updates=[{"t_s": 1.0, "equivalent": "/nonexistent.json"}]),
     "nodes.fdne.updates[0].equivalent", None),
    ("controller-turbines", lambda r: r["nodes"]["controller"].update(turbines=[]), "nodes.controller.turbines",
     "is empty"),
    ("controller-by-unknown", lambda r: r["nodes"]["controller"]["params_by_controller"].update(lqr={}),
     "nodes.controller.params_by_controller.lqr", "is an unknown controller"),
    ("controller-by-placed", lambda r: r["nodes"]["controller"]["params_by_controller"]["str"].update(alpha=1.5),
     "nodes.controller.params_by_controller.str.alpha", "is out of range"),
    ("controller-by-not-a-table", lambda r: r["nodes"]["controller"]["params_by_controller"].update(str=3),
     "nodes.controller.params_by_controller.str", "is not a table"),
]


@pytest.mark.parametrize("change, path, problem", [m[1:] for m in MOVED], ids=[m[0] for m in MOVED])
def test_the_node_kinds_own_checks_refuse_in_the_common_shape(change, path, problem):
    k = str(CONFIGS / "kundur_two_area.toml")
    raw = _resolved(Path(k))
    change(raw)
    with pytest.raises(ConfigError) as ei:
        config.validate(raw, k)
    m = assert_shape(ei.value, k, path, problem)
    assert m["section"] == ".".join(path.split(".")[:2]), str(ei.value)


def test_a_study_area_files_mistake_is_refused_in_that_file(tmp_path):
    """A study_area_file's content is checked once, by the EMT node: the error names that file and its key (the file
    has no sections), and its fix says which config and node read it."""
    k = str(CONFIGS / "kundur_two_area.toml")
    raw = _resolved(Path(k))
    sa = copy.deepcopy(raw["nodes"]["emt"].pop("study_area"))
    sa["faults"][0]["bus"] = "NOPE"
    f = tmp_path / "sa.json"
    f.write_text(json.dumps(sa))
    raw["nodes"]["emt"]["study_area_file"] = str(f)
    with pytest.raises(ConfigError) as ei:
        config.validate(raw, k)
    m = assert_shape(ei.value, str(f), "faults[0].bus", "is not a bus of the study area")
    assert m["section"] is None and "[nodes.emt]" in m["fix"] and k in m["fix"], str(ei.value)
    f.write_text("[1, 2]")
    with pytest.raises(ConfigError) as ei:
        config.validate(raw, k)
    assert_shape(ei.value, str(f), "study_area", "is not a table")


def test_the_controller_kinds_hint_is_its_own():
    """The fix of a bad algorithm name points to the external kind (ControllerNode.HINTS, not hil.runtime.config)."""
    k = str(CONFIGS / "kundur_two_area.toml")
    raw = _resolved(Path(k))
    raw["nodes"]["controller"]["controller"] = "fuzzy"
    with pytest.raises(ConfigError) as ei:
        config.validate(raw, k)
    m = assert_shape(ei.value, k, "nodes.controller.controller", "is not allowed")
    assert "kind = 'external'" in m["fix"]


def test_the_runtime_config_knows_no_kind():
    """Each table is validated once, by its kind: hil/runtime/config.py has no kind-specific branch."""
    text = (ROOT / "hil" / "runtime" / "config.py").read_text()
    assert not hasattr(config, "check_nested") and not hasattr(config, "_check_controller_params")
    for kind in ('"emt"', '"controller"', "'emt'", "'controller'"):
        assert f"== {kind}" not in text and f"kind={kind}" not in text, kind


CROSS = [   # the node kinds' cross-node checks (check_run): the same shape; (id, --set override, dotted key, problem)
    ("exchange-period", "run.exchange_period_s=1e-5", "run.exchange_period_s", None),
    ("ports-bus", "nodes.emt.ports={B10 = 99}", "nodes.emt.ports", None),
    ("boundary-kv", "nodes.emt.study_area.boundaries=[{name = 'B10', kv = 345.0, equivalent = 'fdne'}]",
     "nodes.emt.study_area.boundaries[0].kv", None),
    ("fdne-dt", "nodes.emt.study_area.dt_s=2e-05", "nodes.emt.study_area.dt_s", None),
    ("fdne-reply-every", "nodes.emt.fdne_reply_every=20", "nodes.emt.fdne_reply_every", None),
    ("controller-turbines", 'nodes.controller.turbines=["wt9"]', "nodes.controller.turbines", None),
    ("controller-ts", "nodes.emt.controller_period_steps=20", "nodes.controller.params.ts_s", None),
    ("controller-ts-by", "nodes.controller.params_by_controller.str.ts_s=0.02",
     "nodes.controller.params_by_controller.str.ts_s", None),
]


@pytest.mark.parametrize("override, path, problem", [c[1:] for c in CROSS], ids=[c[0] for c in CROSS])
def test_the_node_kinds_cross_checks_refuse_in_the_common_shape(override, path, problem):
    k = str(CONFIGS / "kundur_two_area.toml")
    with pytest.raises(ConfigError) as ei:
        config.load(k, [override])
    assert_shape(ei.value, k, path, problem)


# --- issue 18, the leftovers: the equivalent's files, the replay's recording, plurals, a list item's fix
KUNDUR = CONFIGS / "kundur_two_area.toml"


def _refused(path: Path, overrides: list[str]) -> ValidationError:
    with pytest.raises(ConfigError) as ei:
        config.load(path, overrides)
    return ei.value


def test_the_equivalents_file_errors_have_the_common_shape(tmp_path):
    """nodes/equivalent_cache.check (the TSA and FDNE nodes): no file given, a file that is not there, a reduction
    config that cannot be used: each in [nodes.<name>] at its key, in the common shape."""
    k = str(KUNDUR)
    e = _refused(KUNDUR, ['nodes.tsa.reduce_config=""'])
    m = assert_shape(e, k, "nodes.tsa.reduce_config", "is empty and so is equivalent: the node has no external "
                                                      "equivalent")
    assert e.value == "" and "reduce/kundur.toml" in m["fix"] and "equivalent" in m["fix"], str(e)
    e = _refused(KUNDUR, [f'nodes.fdne.reduce_config="{tmp_path / "none.toml"}"'])
    assert_shape(e, k, "nodes.fdne.reduce_config", "names no file")
    e = _refused(KUNDUR, [f'nodes.tsa.equivalent="{tmp_path / "none.json"}"'])
    m = assert_shape(e, k, "nodes.tsa.equivalent", "names no file")
    assert f"hil reduce CONFIG --out {tmp_path / 'none.json'}" in m["fix"], str(e)
    (tmp_path / "case.toml").write_text('case = "nope"\n[study_area]\nbuses = [12]\n')
    e = _refused(KUNDUR, [f'nodes.tsa.reduce_config="{tmp_path / "case.toml"}"'])
    assert_shape(e, k, "nodes.tsa.reduce_config")
    assert e.problem.startswith("is not a usable reduction config (") and "nope" in e.problem, str(e)
    (tmp_path / "eq.json").write_text('{"x": 1}')
    e = _refused(KUNDUR, [f'nodes.fdne.equivalent="{tmp_path / "eq.json"}"'])
    assert_shape(e, k, "nodes.fdne.equivalent")
    assert e.problem.startswith("is not a usable equivalent file ("), str(e)


def test_a_reduction_configs_mistake_is_refused_in_that_file(tmp_path):
    """A reduce_config's own key is refused in that file (it has no sections), its fix naming the config and node that
    read it (as a study_area_file's)."""
    rc = tmp_path / "r.toml"
    rc.write_text('case = "kundur"\n[study_area]\nbuses = [12]\n[fdne]\norder = 0\n')
    e = _refused(KUNDUR, [f'nodes.tsa.reduce_config="{rc}"'])
    m = assert_shape(e, str(rc), "fdne.order", "is not allowed")
    assert m["section"] is None and f"the reduce_config of [nodes.tsa] in {KUNDUR}" in m["fix"], str(e)


def test_the_replays_recording_errors_have_the_common_shape(tmp_path):
    """hil/runtime/replay.py check_params: a recording that is not there, not an MCAP file or cut short is refused at
    [nodes.<name>] path, in the common shape (a file that is no MCAP at all included: no reader exception escapes)."""
    ex = CONFIGS / "examples" / "replay.toml"
    rec = ROOT / "tests" / "runtime" / "data" / "turbine_str.mcap"
    assert config.load(ex, [f'nodes.emt.path="{rec}"'])["nodes"]["emt"]["path"] == str(rec)
    e = _refused(ex, [f'nodes.emt.path="{tmp_path / "none.mcap"}"'])
    m = assert_shape(e, str(ex), "nodes.emt.path", "names no file")
    assert "hil recover FILE" in m["fix"], str(e)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    (tmp_path / "cut.mcap").write_bytes(rec.read_bytes()[: rec.stat().st_size // 2])
    for name in ("junk.mcap", "cut.mcap"):
        e = _refused(ex, [f'nodes.emt.path="{tmp_path / name}"'])
        assert_shape(e, str(ex), "nodes.emt.path")
        assert e.problem.startswith("is not a readable recording ("), str(e)


def test_an_unknown_section_is_placed_with_within():
    """hil.runtime.config: an unknown top-level section, the same message as before, the error placed with
    ValidationError.within (no fields copied by hand)."""
    e = _refused(KUNDUR, ["runn.id=1"])
    assert str(e) == (f"{KUNDUR}: runn = {{'id': 1}} is an unknown section (allowed: sections bus, meta, nodes, run); "
                      "fix: remove runn or correct its spelling. Did you mean [run]?")
    assert_shape(e, str(KUNDUR), "runn", "is an unknown section")
    text = (ROOT / "hil" / "runtime" / "config.py").read_text()
    assert "problem=e.problem" not in text and "allowed=e.allowed" not in text


def test_the_governors_dead_key_set_is_gone():
    """hil.grid.governors.KEYS was used nowhere: a case's governor keys are each model's (Device.keys)."""
    from hil.grid import governors

    assert not hasattr(governors, "KEYS")
    assert all(cls.keys() for cls in governors.MODELS.values())


def test_the_plural_of_an_unknown_names_kind():
    """unknown_key's allowed text: 'boundaries', not 'boundarys'; the other words as before."""
    from hil.validate import unknown_key

    assert unknown_key("B1", 1, ["B10"], what="boundary").allowed == "boundaries B10"
    assert unknown_key("B1", 1, [], what="boundary").allowed == "no boundaries"
    assert unknown_key("kk", 1, ["k"]).allowed == "keys k"
    assert unknown_key("x", 1, ["bus"], what="bus").allowed == "buses bus"
    from hil.validate import plural

    assert [plural(w) for w in ("key", "section", "controller", "boundary", "day", "bus", "switch")] == \
        ["keys", "sections", "controllers", "boundaries", "days", "buses", "switches"]


@pytest.mark.parametrize("override, path, fix", [
    ("nodes.emt.study_area.boundaries=[3]", "nodes.emt.study_area.boundaries[0]",
     "set nodes.emt.study_area.boundaries[0] to a table"),
    ("nodes.emt.study_area.meters=[3]", "nodes.emt.study_area.meters[0]",
     "set nodes.emt.study_area.meters[0] to a string"),
    ("bus.connect=[3]", "bus.connect[0]", "set bus.connect[0] to a string"),
    ("nodes.controller.turbines=[1]", "nodes.controller.turbines[0]", "set nodes.controller.turbines[0] to a string"),
])
def test_a_list_items_wrong_type_is_fixed_by_the_items_type(override, path, fix):
    """A list item of the wrong type: the fix says what the item should be (the list's own text was 'to a list')."""
    e = _refused(KUNDUR, [override])
    m = assert_shape(e, str(KUNDUR), path)
    assert m["fix"] == fix and e.problem.startswith("has type int, expected "), str(e)


def test_a_list_items_fix_with_a_described_list():
    """The item's type, not the list's allowed text, in the fix of a bad item; the allowed text stays the list's."""
    from hil.validate import Field, check_value

    f = Field(list, [], "bus ids", item=int, allowed_text="a list of integer bus ids")
    with pytest.raises(ValidationError) as ei:
        check_value(f, [1, "x"], "buses")
    assert str(ei.value) == ("buses[1] = 'x' has type str, expected int (allowed: a list of integer bus ids; bus ids); "
                             "fix: set buses[1] to an integer")
    with pytest.raises(ValidationError) as ei:
        check_value(Field(list, [], item=float), [1.0, True], "x", hint="see docs")
    assert ei.value.fix == "set {key} to a number; see docs"
