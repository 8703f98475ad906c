"""Issue 17 items 4-6: config paths relative to the config file, shipped configs from an installed package, no
top-level `nodes` package, nested validation at load time, environment overrides said, the equivalent cache key."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil.runtime import config
from hil.runtime.config import ConfigError

REPO = Path(__file__).resolve().parents[2]
KUNDUR = REPO / "configs" / "kundur_two_area.toml"


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("HIL_")}
    return env | extra


def test_paths_resolve_against_the_config_folder_from_any_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = config.load(KUNDUR)
    assert cfg["nodes"]["tsa"]["reduce_config"] == str(REPO / "configs" / "reduce" / "kundur.toml")
    cfg = config.load(REPO / "configs" / "validation" / "kundur_fixed_injection.toml")
    assert cfg["nodes"]["fdne"]["reduce_config"] == str(REPO / "configs" / "reduce" / "kundur.toml")
    # a copy elsewhere (hil configs DIR) with its own reduction config beside it
    (tmp_path / "mine" / "reduce").mkdir(parents=True)
    shutil.copy(KUNDUR, tmp_path / "mine" / "k.toml")
    shutil.copy(REPO / "configs" / "reduce" / "kundur.toml", tmp_path / "mine" / "reduce" / "kundur.toml")
    cfg = config.load(tmp_path / "mine" / "k.toml")
    assert cfg["nodes"]["tsa"]["reduce_config"] == str(tmp_path / "mine" / "reduce" / "kundur.toml")
    # outputs stay relative to the working directory
    cfg = config.load(KUNDUR, ['run.record="out/x.mcap"'])
    assert cfg["nodes"]["recorder"]["path"] == "out/x.mcap" and cfg["nodes"]["tsa"]["cache_dir"] == "recordings/cache"


def test_set_values_resolve_against_the_working_directory(tmp_path, monkeypatch):
    shutil.copy(REPO / "configs" / "reduce" / "kundur.toml", tmp_path / "r.toml")
    monkeypatch.chdir(tmp_path)
    cfg = config.load(KUNDUR, ['nodes.tsa.reduce_config="r.toml"'])
    assert cfg["nodes"]["tsa"]["reduce_config"] == str(tmp_path / "r.toml")
    assert cfg["nodes"]["fdne"]["reduce_config"] == str(REPO / "configs" / "reduce" / "kundur.toml")


def test_old_repo_root_paths_still_work_with_a_warning(tmp_path, monkeypatch, capsys):
    p = tmp_path / "old.toml"
    p.write_text(KUNDUR.read_text().replace('"reduce/kundur.toml"', '"configs/reduce/kundur.toml"'))
    monkeypatch.chdir(REPO)
    cfg = config.load(p)
    assert cfg["nodes"]["tsa"]["reduce_config"] == str(REPO / "configs" / "reduce" / "kundur.toml")
    err = capsys.readouterr().err
    assert "reduce_config = 'configs/reduce/kundur.toml' is not in the config's folder" in err and "fix:" in err


def test_shipped_configs_by_short_name_and_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert config.load("kundur")["run"]["id"] == "kundur"
    assert config.load("ieee39")["source"] == "ieee39"
    assert config.load("configs/kundur_two_area.toml")["run"]["id"] == "kundur"   # the README's command, anywhere
    with pytest.raises(ConfigError, match=r"no such config file; fix: .*kundur, ieee39.*hil configs DIR"):
        config.load("kundurr")


def test_tsa_without_reduce_config_is_an_error_not_kundur():
    with pytest.raises(ConfigError, match=r"\[nodes.tsa\] reduce_config = '' is empty and so is equivalent.*"
                                          r"fix: set nodes.tsa.reduce_config to .*reduce/kundur\.toml"):
        config.load(KUNDUR, ['nodes.tsa.reduce_config=""'])


@pytest.mark.parametrize("override, parts", [
    ("nodes.emt.study_area.dt_s=-1", ["[nodes.emt] study_area.dt_s = -1.0", "out of range",
                                      "fix: set nodes.emt.study_area.dt_s to a number in", "e.g."]),
    ("nodes.emt.study_area.f0_hz=0", ["[nodes.emt] study_area.f0_hz = 0.0", "fix: set nodes.emt.study_area.f0_hz"]),
    ("nodes.emt.wind.wt1.mean_mps=-3", ["[nodes.emt] wind.wt1.mean_mps = -3.0", "fix: set nodes.emt.wind.wt1.mean_mps"]),
    ("nodes.emt.wind.wt1.turbulence.category='Z'", ["wind.wt1.turbulence.category = 'Z'", "'A+', 'A', 'B', 'C'"]),
    ("nodes.controller.params.ts_s=-1", ["[nodes.controller] params.ts_s = -1.0", "[0.0001, 1.0]",
                                         "e.g. nodes.controller.params.ts_s = 0.01"]),
    ("nodes.controller.params_by_controller.str.rls_offset=3",
     ["params_by_controller.str.rls_offset = 3", "expected bool", "true or false"]),
    ("run.duration_s='abc'", ["[run] duration_s = 'abc'", "expected float",
                              "fix: set run.duration_s to a number in [0.0, 1000000.0], e.g. run.duration_s = 10.0"]),
    ("nodes.controller.controller='lqr'", ["controller = 'lqr'", "'none', 'pi', 'str'", "kind = 'external'"]),
])
def test_nested_and_top_level_errors_name_key_value_and_a_fix(override, parts):
    with pytest.raises(ConfigError) as ei:
        config.load(KUNDUR, [override])
    msg = str(ei.value)
    assert msg.startswith(f"{KUNDUR}: [")
    for part in parts:
        assert part in msg, msg


def test_bad_nested_value_fails_hil_run_before_any_node_starts(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hil", "run", str(KUNDUR), "--set", "nodes.emt.study_area.f0_hz=-5",
                        "--set", "run.sched_fifo=false"], capture_output=True, text=True, cwd=tmp_path,
                       env=_env(PYTHONPATH=str(REPO)), timeout=120)
    assert r.returncode == 2 and "study_area.f0_hz = -5.0" in r.stderr and "fix:" in r.stderr, r.stderr[-2000:]
    assert "logs:" not in r.stderr   # no run was started


def test_environment_overrides_are_said():
    raw = config.read_file(KUNDUR)
    notes = config.environment_overrides(raw, {"HIL_CONTROLLER": "pi"})
    assert len(notes) == 1 and "HIL_CONTROLLER=pi" in notes[0] and "(the config has 'str')" in notes[0]
    assert config.environment_overrides(raw, {"HIL_CONTROLLER": "str"}) == []
    assert config.environment_overrides(raw, {"HIL_CONTROLLER": "pi"}, controller_flag="none") == []
    notes = config.environment_overrides(raw, {"HIL_ZENOH_CONNECT": "tcp/127.0.0.1:7447", "HIL_ZENOH_LOWLATENCY": "1"})
    assert any("HIL_ZENOH_CONNECT=tcp/127.0.0.1:7447" in n and "embedded router" in n for n in notes)
    assert any("HIL_ZENOH_LOWLATENCY=1" in n for n in notes)


def test_hil_node_says_what_hil_controller_changes(tmp_path):
    # `hil node` with a bad node name fails after the note, before any bus is opened
    r = subprocess.run([sys.executable, "-m", "hil", "node", "nosuch", "--config", str(KUNDUR)], capture_output=True,
                       text=True, cwd=tmp_path, env=_env(PYTHONPATH=str(REPO), HIL_CONTROLLER="pi"), timeout=120)
    assert "HIL_CONTROLLER=pi in the environment sets the controller to 'pi' (the config has 'str')" in r.stderr


def test_equivalent_cache_key_covers_the_case_file(tmp_path):
    from hil.nodes import equivalent_cache

    case = json.loads((REPO / "hil" / "grid" / "cases" / "kundur.json").read_text())
    (tmp_path / "case.json").write_text(json.dumps(case))
    rc = tmp_path / "r.toml"
    rc.write_text((REPO / "configs" / "reduce" / "kundur.toml").read_text().replace('case = "kundur"', 'case = "case.json"'))
    params = {"reduce_config": str(rc), "cache_dir": str(tmp_path / "cache"), "equivalent": ""}
    assert equivalent_cache.input_files(str(rc)) == [rc, tmp_path / "case.json"]
    before = equivalent_cache.cache_path(params)
    case["buses"][0]["vm_pu"] += 0.001
    (tmp_path / "case.json").write_text(json.dumps(case))
    assert equivalent_cache.cache_path(params) != before


def test_query_failure_cause_reaches_the_summary(tmp_path):
    """The EMT node's "no answer from the TSA node's queryable" comes with the reason the TSA logged (real
    processes writing the lines the nodes write; the launcher reads their logs)."""
    from hil.runtime import launcher

    la = launcher.Launcher(config.load(KUNDUR, ["run.duration_s=1.0"]), progress=False)
    lines = {"tsa": "2026-12-18 10:00:00 tsa WARNING tsa: dropped message on hil/kundur/tsa/initial (handler: serving "
                    "initial: ValueError: 0 boundary buses); 1 so far for this reason",
             "emt": "2026-12-18 10:00:30 emt ERROR no answer from the TSA node's queryable within 30 s; is it running "
                    "with the same run id?"}
    for name, line in lines.items():
        la.procs[name] = launcher.NodeProcess(name, [sys.executable, "-c", f"import sys; print({line!r}, file=sys.stderr)"],
                                              la.log_dir, dict(os.environ), echo=False)
        la.procs[name].proc.wait(30)
        la.procs[name]._th.join(10)
    assert la.query_causes("emt") == ["node 'tsa' could not answer: serving initial: ValueError: 0 boundary buses"]
    assert la.query_causes("tsa") == []


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The package installed non-editable into a folder (pip install . --target), without dependencies."""
    target = tmp_path_factory.mktemp("site")
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(REPO)],
                       capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        pytest.skip(f"pip install --target failed (no build backend offline?): {r.stderr[-500:]}")
    return target


def test_installed_package_has_nodes_and_configs_under_hil_and_no_top_level_nodes(installed, tmp_path):
    assert not (installed / "nodes").exists()
    assert (installed / "hil" / "nodes" / "tsa.py").is_file() and (installed / "hil" / "configs" / "ieee39.toml").is_file()
    assert (installed / "hil" / "configs" / "reduce" / "kundur.toml").is_file()
    top = next(installed.glob("hil_cosim-*.dist-info")) / "top_level.txt"
    assert not top.exists() or top.read_text().split() == ["hil"]
    code = ("from hil.runtime import config, registry; import hil.nodes; c = config.load('kundur'); "
            "print(hil.nodes.__file__); print(registry.resolve('emt').__module__); "
            "print(c['nodes']['tsa']['reduce_config'])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                       env=_env(PYTHONPATH=str(installed)), timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    nodes_file, module, reduce_config = r.stdout.split()
    assert nodes_file == str(installed / "hil" / "nodes" / "__init__.py") and module == "hil.nodes.emt"
    assert reduce_config == str(installed / "hil" / "configs" / "reduce" / "kundur.toml")


def test_installed_hil_configs_and_export(installed, tmp_path):
    env = _env(PYTHONPATH=str(installed))
    r = subprocess.run([sys.executable, "-m", "hil", "configs", "mine"], capture_output=True, text=True, cwd=tmp_path,
                       env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "mine" / "kundur_two_area.toml").is_file() and (tmp_path / "mine" / "reduce" / "ieee39.toml").is_file()
    r = subprocess.run([sys.executable, "-m", "hil", "configs", "mine"], capture_output=True, text=True, cwd=tmp_path,
                       env=env, timeout=120)
    assert r.returncode == 2 and "exist already" in r.stderr and "--force" in r.stderr
    code = "from hil.runtime import config; print(config.load('mine/ieee39.toml')['nodes']['tsa']['reduce_config'])"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    assert r.stdout.strip() == str(tmp_path / "mine" / "reduce" / "ieee39.toml"), r.stderr


def test_package_list_covers_every_hil_package():
    import tomllib

    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "hil").rglob("__init__.py")}
    assert found <= listed, f"add {sorted(found - listed)} to [tool.setuptools] packages in pyproject.toml"
