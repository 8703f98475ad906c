"""Config validation: errors name the file, the key, the allowed values and a fix."""
import pytest

from hil.runtime import config
from hil.runtime.config import ConfigError

FIXTURE = "tests/runtime/fixture.toml"


def test_fixture_config_resolves_with_defaults():
    cfg = config.load(FIXTURE)
    assert cfg["clock"] == "plant"
    assert cfg["run"]["delay_steps"] == 1 and cfg["bus"]["lease_ms"] == 1000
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
