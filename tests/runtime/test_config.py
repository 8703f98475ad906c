"""Config validation: errors name the file, the key, the allowed values and a fix."""
import pytest

from hil.runtime import config
from hil.runtime.config import ConfigError

FIXTURE = "tests/runtime/fixture.toml"


def test_fixture_config_resolves_with_defaults():
    cfg = config.load(FIXTURE)
    assert cfg["clock"] == "plant"
    assert cfg["run"]["delay_steps"] == 1 and cfg["bus"]["lease_ms"] == config.BUS_SPEC["lease_ms"].default
    assert cfg["nodes"]["pi"]["kp"] == 0.5


def test_unknown_key_names_file_key_and_suggestion(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(open(FIXTURE).read().replace('mode = "lockstep"', 'mdoe = "lockstep"'))
    with pytest.raises(ConfigError) as ei:
        config.load(p)
    msg = str(ei.value)
    assert str(p) in msg and "mdoe" in msg and "Did you mean 'mode'" in msg


def test_out_of_range_value_names_key_and_range():
    with pytest.raises(ConfigError) as ei:
        config.load(FIXTURE, ["run.exchange_period_s=-1"])
    assert "exchange_period_s" in str(ei.value) and "out of range" in str(ei.value)


def test_bad_choice_lists_allowed_values():
    with pytest.raises(ConfigError) as ei:
        config.load(FIXTURE, ["run.mode=fast"])
    assert "'realtime', 'lockstep'" in str(ei.value)


def test_node_parameter_errors_and_unknown_kind():
    with pytest.raises(ConfigError) as ei:
        config.load(FIXTURE, ["nodes.plant.noise_std=-0.1"])
    assert "[nodes.plant] noise_std" in str(ei.value)
    with pytest.raises(ConfigError) as ei:
        config.load(FIXTURE, ["nodes.pi.kind=warp_drive"])
    assert "not a known node kind" in str(ei.value)


def test_wrong_type_and_record_adds_recorder():
    with pytest.raises(ConfigError) as ei:
        config.load(FIXTURE, ['run.duration_s="long"'])
    assert "expected float" in str(ei.value)
    cfg = config.load(FIXTURE, ['run.record="x.mcap"'])
    assert cfg["nodes"]["recorder"]["path"] == "x.mcap"


def test_syntax_error_and_missing_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[run\nid=1")
    with pytest.raises(ConfigError, match="syntax error"):
        config.load(p)
    with pytest.raises(ConfigError, match="no such config file"):
        config.load(tmp_path / "none.toml")


# --- cross-checks (issue 14, item 8): every mistake fails in load()/validate(), before any process starts, naming the
# file, the key, the bad value and a fix
KUNDUR = "configs/kundur_two_area.toml"


def _fails(overrides, *parts, path=KUNDUR):
    with pytest.raises(ConfigError) as ei:
        config.load(path, overrides)
    msg = str(ei.value)
    for part in (str(path), "fix:", *parts):
        assert part in msg, msg
    return msg


@pytest.mark.parametrize("path", ["configs/kundur_two_area.toml", "configs/ieee39.toml",
                                  "configs/validation/kundur_fixed_injection.toml", "tests/runtime/fixture.toml",
                                  "tests/runtime/turbine_fixture.toml", "tests/runtime/data/emt_thevenin.toml"])
def test_shipped_configs_pass_the_cross_checks(path):
    assert config.load(path)["clock"]


def test_ports_must_name_the_equivalents_boundary_buses():
    _fails(["nodes.emt.ports={B10 = 99}"], "[nodes.emt] ports = {'B10': 99}", "bus 99", "boundary buses [10]",
           "configs/reduce/kundur.toml", "ports = {B10 = 10}")
    _fails(['nodes.emt.ports={B10 = "10"}'], "[nodes.emt] ports", "'10'", "integer")


def test_exchange_period_must_be_a_multiple_of_the_emt_step():
    _fails(["run.exchange_period_s=1e-5"], "[run] exchange_period_s = 1e-05", "dt_s = 5e-05",
           "run.exchange_period_s = 5e-05")
    _fails(["run.exchange_period_s=0.00103"], "exchange_period_s = 0.00103", "0.001 or 0.00105")


def test_reduce_config_with_a_missing_case(tmp_path):
    rc = tmp_path / "r.toml"
    rc.write_text('case = "nope"\n[study_area]\nbuses = [12]\n')
    msg = _fails([f"nodes.tsa.reduce_config={str(rc)!r}"], "[nodes.tsa] reduce_config", str(rc), "case = 'nope'",
                 "kundur, ieee39")
    assert "Traceback" not in msg


@pytest.mark.parametrize("event, parts", [
    ("{t_s = 1.0, type = 'fault', bus = 77}", ["events[0].bus = 77", "not a bus of case 'kundur'"]),
    ("{t_s = 1.0, type = 'fault', bus = 5}", ["events[0].bus = 5", "not retained", "[retained] buses"]),
    ("{t_s = 1.0, type = 'fault', bus = 10}", ["events[0].bus = 10", "boundary bus"]),
    ("{t_s = -1.0, type = 'fault', bus = 8}", ["events[0].t_s = -1.0", ">= 0"]),
    ("{t_s = nan, type = 'fault', bus = 8}", ["events[0].t_s = nan"]),
    ("{t_s = 1.0, type = 'fault', bus = 8, r_pu = -0.1}", ["events[0].r_pu = -0.1"]),
    ("{t_s = 1.0, type = 'fault', bus = 8, duration_s = 0.0}", ["events[0].duration_s = 0.0", "> 0"]),
    ("{t_s = 1.0, type = 'fault', bus = 8, durationn_s = 0.1}", ["events[0].durationn_s", "unknown key"]),
])
def test_tsa_events_name_a_retained_bus_and_valid_fields(event, parts):
    _fails([f"nodes.tsa.events=[{event}]"], "[nodes.tsa]", *parts)


def test_study_area_fault_bus_must_be_a_study_area_bus():
    _fails(["nodes.emt.study_area.faults=[{name = 'F', bus = 'NOPE'}]"],
           "[nodes.emt] study_area.faults[0].bus = 'NOPE'", "not a bus of the study area", "PCC")
    _fails(["nodes.emt.study_area.fautls=[]"], "study_area.fautls", "unknown key")
    _fails(["nodes.emt.events=[{fault = 'F_PCC', t_s = -1.0}]"], "[nodes.emt] events[0]", "t_s = -1.0")


def test_duration_must_be_at_least_one_exchange_period():
    _fails(["run.duration_s=0"], "[run] duration_s = 0.0", "exchange period")


def test_controller_turbines_must_be_the_study_areas():
    _fails(['nodes.controller.turbines=["wt9"]'], "[nodes.controller] turbines = ['wt9']", "'wt9'",
           "turbines = ['wt1']")


@pytest.mark.parametrize("override, parts", [
    ('nodes.emt.controller="ctl"', ["[nodes.emt] controller = 'ctl'", "no node"]),
    ('nodes.emt.fdne="fdnx"', ["[nodes.emt] fdne = 'fdnx'", "no node"]),
    ('nodes.emt.tsa="fdne"', ["[nodes.emt] tsa = 'fdne'", "kind 'fdne', expected 'tsa'"]),
    ('nodes.tsa.emt="fdne"', ["[nodes.tsa] emt = 'fdne'", "not the clock node", "nodes.tsa.emt = 'emt'"]),
    ('nodes.fdne.emt="em"', ["[nodes.fdne] emt = 'em'", "no node"]),
    ('nodes.controller.emt="tsa"', ["[nodes.controller] emt = 'tsa'", "not the clock node"]),
    ("nodes.emt.fdne_reply_every=20", ["[nodes.emt] fdne_reply_every = 20", "reply_every = 10"]),
    ("nodes.emt.controller_period_steps=20", ["[nodes.controller] params.ts_s = 0.01", "0.02 s"]),
    ("nodes.emt.study_area.dt_s=2e-05", ["[nodes.emt] study_area.dt_s = 2e-05", "identified at dt_s = 5e-05"]),
    ("nodes.emt.study_area.boundaries=[{name = 'B10', kv = 345.0, equivalent = 'fdne'}]",
     ["[nodes.emt] study_area.boundaries[0].kv = 345.0", "230 kV"]),
    ('nodes.emt.boundary_model="thevenin"', ["[nodes.emt] boundary_model = 'thevenin'", "['B10']"]),
    ("nodes.emt.wind.wt01={mean_mps = 12.0}", ["[nodes.emt] wind.wt01", "not a turbine"]),
])
def test_cross_node_references_and_consistency(override, parts):
    _fails([override], *parts)


def test_external_nodes_stand_in_for_any_kind():
    cfg = config.load(KUNDUR, ['nodes.controller={kind = "external"}', 'nodes.tsa={kind = "external"}'])
    assert cfg["nodes"]["controller"]["kind"] == "external"
