"""`hil sweep`: the plan from a sweep file, and a tiny campaign with real processes (the light turbine fixture):
every run in the tables, a failing run reported with its exit code and error, --resume, --report."""
import json
import os
from pathlib import Path

import pytest

from hil import sweep
from tests.runtime.conftest import hil

FIXTURE = Path("tests/runtime/turbine_fixture.toml").resolve()
SHIPPED = ["configs/sweeps/kundur.toml", "configs/sweeps/ieee39.toml", "configs/sweeps/kundur_faults.toml",
           "configs/sweeps/ieee39_faults.toml", "configs/sweeps/kundur_faults_study_area.toml",
           "configs/sweeps/ieee39_faults_study_area.toml"]


def _write(tmp_path, text, name="s.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


TINY = '''
base = "FIXTURE"
duration_s = 1.0
controllers = ["str", "pi"]
seeds = [1]
[limits]
omega_r_max_pu = 1.25
pitch_rate_max_deg_s = 10.0
[[axes]]
name = "wind"
values = [13.0, 15.0, "fast"]   # "fast": a bad override, its runs fail at config validation
set = "nodes.emt.wind_mps={}"
'''.replace("FIXTURE", str(FIXTURE))


# ------------------------------------------------------------------------------------------------ plan (no processes)
@pytest.mark.parametrize("path", SHIPPED)
def test_shipped_sweeps_plan_and_their_overrides_load(path):
    """Every run of the shipped sweeps is a valid config (the overrides it gets load), with the controller and seed."""
    from hil.runtime import config

    p = sweep.plan(sweep.load(path), Path("/tmp/none"))
    assert len({r["variant"] for r in p["runs"]}) >= 6
    assert {r["controller"] for r in p["runs"]} == {"str", "pi", "none"}
    for r in p["runs"][:: max(1, len(p["runs"]) // 6)]:
        cmd = r["cmd"]
        assert cmd[1:4] == ["-m", "hil", "run"] and cmd[cmd.index("--mode") + 1] == "lockstep"
        sets = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--set"]
        cfg = config.load(cmd[4], sets + [f"run.seed={r['seed']}", f'nodes.controller.controller="{r["controller"]}"'])
        assert cfg["run"]["seed"] == r["seed"]
        for name, v in r["values"].items():
            if name == "fault_bus":
                assert cfg["nodes"]["tsa"]["events"][0]["bus"] == v
            if name == "fault_s":
                ev = cfg["nodes"]["tsa"]["events"] or cfg["nodes"]["emt"]["events"]
                assert ev[0]["duration_s"] == v
            if name == "fault":
                assert cfg["nodes"]["emt"]["events"][0]["fault"] == v and cfg["nodes"]["tsa"]["events"] == []
            if name == "wind":
                assert all(w["mean_mps"] == v for w in cfg["nodes"]["emt"]["wind"].values())


def test_the_fault_campaigns_cover_every_bus_the_equivalent_keeps():
    """Issue 27: every retained non-boundary bus of the shipped equivalents (the reduction configs' [retained]) and
    every fault of the study area (the boundary buses, the PCCs) x the four fault durations x the three controllers,
    with the ride-through limits."""
    import tomllib

    from hil.runtime import config

    limits = {"p_recovery_s": 1.0, "post_fault_osc_pct": 5.0, "v_pcc_recovery_s": 0.5}
    durations, ctrls = (0.05, 0.1, 0.15, 0.2), ("str", "pi", "none")
    for case, base in (("kundur", "kundur_two_area"), ("ieee39", "ieee39")):
        keeps = tomllib.loads(Path(f"configs/reduce/{case}.toml").read_text())["retained"]["buses"]
        p = sweep.plan(sweep.load(f"configs/sweeps/{case}_faults.toml"), Path("/tmp/none"))
        got = {(r["values"]["fault_bus"], r["values"]["fault_s"], r["controller"]) for r in p["runs"]}
        assert got == {(b, d, c) for b in keeps for d in durations for c in ctrls}
        assert p["limits"] == limits
        faults = [f["name"] for f in config.load(f"configs/{base}.toml")["nodes"]["emt"]["study_area"]["faults"]]
        p = sweep.plan(sweep.load(f"configs/sweeps/{case}_faults_study_area.toml"), Path("/tmp/none"))
        got = {(r["values"]["fault"], r["values"]["fault_s"], r["controller"]) for r in p["runs"]}
        assert got == {(f, d, c) for f in faults for d in durations for c in ctrls}
        assert p["limits"] == limits and any(f.startswith("F_B") for f in faults)


def test_an_axis_value_written_into_another_axis_override(tmp_path):
    """'{name}' in an axis' set is axis name's value (two axes fill one table); an axis with set = [] must be named
    so, and a name that is no axis is refused, naming the axes."""
    two = TINY.replace('set = "nodes.emt.wind_mps={}"', 'set = "nodes.emt.study_area.turbines=[{wind_mps={},pitch_deg={pitch}}]"'
                       ) + '[[axes]]\nname = "pitch"\nvalues = [0.0, 5.0]\nset = []\n'
    v = sweep.variants(sweep.load(_write(tmp_path, two)))
    assert v[1]["set"] == ["nodes.emt.study_area.turbines=[{wind_mps=13.0,pitch_deg=5.0}]"]
    with pytest.raises(sweep.SweepError, match=r"names an axis 'pitchh'.*fix: write"):
        sweep.load(_write(tmp_path, two.replace("{pitch}", "{pitchh}")))
    with pytest.raises(sweep.SweepError, match=r"axes\[1\]\.set = \[\] is empty and no other axis' set uses \{pitch\}"):
        sweep.load(_write(tmp_path, two.replace("{pitch}", "0.0")))


def test_product_and_zip(tmp_path):
    f = _write(tmp_path, TINY.replace("seeds = [1]", "seeds = [1, 2]"))
    v = sweep.variants(sweep.load(f))
    assert [x["name"] for x in v] == ["seed1_wind13", "seed1_wind15", "seed1_windfast", "seed2_wind13",
                                      "seed2_wind15", "seed2_windfast"]
    assert v[1]["set"] == ["nodes.emt.wind_mps=15.0"] and v[2]["set"] == ['nodes.emt.wind_mps="fast"']
    z = _write(tmp_path, TINY.replace("seeds = [1]", 'seeds = [4, 5, 6]\ncombine = "zip"'), "z.toml")
    assert [(x["seed"], x["values"]["wind"]) for x in sweep.variants(sweep.load(z))] == [(4, 13.0), (5, 15.0),
                                                                                         (6, "fast")]


@pytest.mark.parametrize("old, new, words", [
    ("seeds = [1]", 'seeds = [1, 2]\ncombine = "zip"', "zip"),
    ('controllers = ["str", "pi"]', 'controllers = ["lqr"]', "controllers"),
    ("omega_r_max_pu = 1.25", "omega_max = 1.25", "[limits] omega_max"),
    ('set = "nodes.emt.wind_mps={}"', 'set = "nodes.emt.wind_mps=3"', "axes[0].set = 'nodes.emt.wind_mps=3'"),
    (f'base = "{FIXTURE}"', 'base = "nowhere.toml"', "names no file"),
])
def test_sweep_file_errors_name_the_fix(tmp_path, old, new, words):
    assert old in TINY
    with pytest.raises(sweep.SweepError) as e:
        sweep.load(_write(tmp_path, TINY.replace(old, new)))
    assert words in str(e.value) and "fix" in str(e.value)


@pytest.mark.parametrize("old, new, key, problem, fix", [
    ("duration_s = 1.0", "duraton_s = 1.0", "duraton_s", "is an unknown key", "Did you mean 'duration_s'?"),
    ("duration_s = 1.0", "duration_s = -1.0", "duration_s", "is out of range", "to a number > 0.0"),
    ("duration_s = 1.0", 'duration_s = "1"', "duration_s", "has type str, expected float", "to a number"),
    ("duration_s = 1.0", "", "duration_s", "is missing", "add duration_s = 30.0"),
    ("omega_r_max_pu = 1.25", "omega_max = 1.25", "limits.omega_max", "is an unknown key",
     "Did you mean 'omega_r_max_pu'?"),
    ("omega_r_max_pu = 1.25", "omega_r_max_pu = true", "limits.omega_r_max_pu", "has type bool, expected float",
     "a number"),
    ('controllers = ["str", "pi"]', 'controllers = ["str", "lqr"]', "controllers[1]", "is not allowed", '"pi"'),
    ('controllers = ["str", "pi"]', "controllers = []", "controllers", "is empty", "give at least one"),
    ("seeds = [1]", "seeds = [1, -2]", "seeds[1]", "is out of range", "an integer >= 0"),
    ("seeds = [1]", "seeds = [1.5]", "seeds[0]", "has type float, expected int", "an integer >= 0"),
    ("seeds = [1]", 'seeds = [1]\ncombine = "all"', "combine", "is not allowed", '"product", "zip"'),
    ("seeds = [1]", 'seeds = [1]\nset = ["x"]', "set[0]", "is not a 'key=value' override", "set set[0] to"),
    ('name = "wind"', 'name = "1 wind"', "axes[0].name", "is not an identifier", "a short identifier"),
    ('name = "wind"', 'nam = "wind"', "axes[0].nam", "is an unknown key", "Did you mean 'name'?"),
    ('values = [13.0, 15.0, "fast"]', "values = []", "axes[0].values", "is empty", "axes[0].values = [7, 8]"),
    ('set = "nodes.emt.wind_mps={}"', "set = 3", "axes[0].set", "is not a 'key={}' override (or a list of them; "
     "'{name}' stands for axis name's value)", "e.g. axes[0].set ="),
    (f'base = "{FIXTURE}"', 'base = "nowhere.toml"', "base", "names no file", "relative to the sweep file"),
])
def test_a_bad_sweep_file_is_refused_in_the_common_shape(tmp_path, old, new, key, problem, fix):
    """Each mistake in a sweep file: the common shape of hil/validate.py (tests/test_validation.py), with the sweep
    file's name, the key, the bad value, what is allowed and the fix."""
    from tests.test_validation import assert_shape

    assert old in TINY
    f = _write(tmp_path, TINY.replace(old, new))
    with pytest.raises(sweep.SweepError) as ei:
        sweep.load(f)
    m = assert_shape(ei.value, str(f), key)
    assert m["problem"].startswith(problem) and fix in m["fix"], str(ei.value)
    assert (m["section"] == "limits") == key.startswith("limits."), str(ei.value)


def test_zip_lengths_and_repeated_variants_in_the_common_shape(tmp_path):
    from tests.test_validation import assert_shape

    with pytest.raises(sweep.SweepError) as ei:
        sweep.load(_write(tmp_path, TINY.replace("seeds = [1]", 'seeds = [1, 2]\ncombine = "zip"')))
    assert_shape(ei.value, str(tmp_path / "s.toml"), "combine", "must come with seeds and every axis' values of one "
                 "length (found [2, 3])")
    f = _write(tmp_path, TINY.replace('values = [13.0, 15.0, "fast"]', "values = [13.0, 13]"), "r.toml")
    with pytest.raises(sweep.SweepError) as ei:
        sweep.variants(sweep.load(f))
    assert_shape(ei.value, str(f), "axes", "has two variants of the same values (run name 'seed1_wind13')")


def test_the_shipped_sweeps_refuse_an_unknown_key_in_every_table(tmp_path):
    """Every table of the shipped sweep files (the top, [limits], each [[axes]]) refuses an unknown key."""
    import tomllib

    from tests.test_validation import _dotted, _tables, _with_unknown, assert_shape

    for path in SHIPPED:
        raw = tomllib.loads(Path(path).read_text())
        for table in _tables(raw):
            bad = _with_unknown(raw, table)
            bad["base"] = str((Path(path).parent / raw["base"]).resolve())
            f = tmp_path / Path(path).name
            f.write_text("".join(f"{k} = {sweep._toml(v)}\n" for k, v in bad.items() if not isinstance(v, dict)
                                 or k != "limits")
                         + "[limits]\n" + "".join(f"{k} = {sweep._toml(v)}\n" for k, v in bad["limits"].items()))
            with pytest.raises(sweep.SweepError) as ei:
                sweep.load(f)
            path_key = _dotted(table + ("zz_not_a_key",))
            assert_shape(ei.value, str(f), path_key, "is an unknown key")


def test_last_error_line():
    assert sweep.last_error("t = 1 s\nhil run: node 'tsa' failed: ValueError: x\n  logs: /tmp/a\n") == \
        "hil run: node 'tsa' failed: ValueError: x"
    assert sweep.last_error("") == "(no output)"


# ----------------------------------------------------------------------------------------- a campaign, real processes
@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    f = _write(d, TINY)
    out = d / "out"
    rid = f"sw{os.getpid()}"
    r = hil("sweep", str(f), "--out", str(out), "--set", "run.sched_fifo=false", "--set", f"run.id={rid}",
            timeout=600)
    return f, out, rid, r


@pytest.mark.integration
def test_every_run_is_tabulated_and_a_failed_run_is_reported(campaign):
    f, out, rid, r = campaign
    assert r.returncode == 1, r.stderr           # two runs failed: the sweep says so in its exit code
    assert "[6/6]" in r.stderr and "ETA" in r.stderr and "elapsed" in r.stderr
    res = json.loads((out / "sweep.json").read_text())
    rows = {(x["variant"], x["controller"]): x for x in res["runs"]}
    assert set(rows) == {(f"seed1_wind{w}", c) for w in ("13", "15", "fast") for c in ("str", "pi")}
    for c in ("str", "pi"):
        ok, bad = rows[("seed1_wind13", c)], rows[("seed1_windfast", c)]
        assert ok["status"] == "ok" and 1.0 < ok["figures"]["omega_r_max_pu"] < 2.0
        assert set(ok["turbines"]) == {"wt1", "wt2"}
        assert ok["passed"] == (not ok["broken"])
        assert bad["status"] == "failed" and bad["rc"] == 2
        assert "wind_mps" in bad["error"] and "fix" in bad["error"]
        s = res["summary"][c]
        assert (s["runs"], s["ok"], s["failed"], s["not_run"]) == (3, 2, 1, 0)
        assert s["worst"]["omega_r_max_pu"] == max(rows[(f"seed1_wind{w}", c)]["figures"]["omega_r_max_pu"]
                                                   for w in ("13", "15"))
    assert rows[("seed1_wind13", "str")]["adaptive_share"] is not None
    assert "adaptive_share" not in rows[("seed1_wind13", "pi")]
    md = (out / "sweep.md").read_text()
    for v, c in rows:
        assert f"| {v} | {c} |" in md
    assert md.count("failed, exit 2") == 2 and "| str | 3 | 1 | 0 | " in md


@pytest.mark.integration
def test_resume_skips_finished_runs_and_report_retabulates(campaign):
    f, out, rid, _ = campaign
    done = {p.name: p.stat().st_mtime_ns for p in out.glob("seed1_wind1[35]__*.mcap")}
    assert len(done) == 4
    r = hil("sweep", str(f), "--out", str(out), "--resume", "--set", "run.sched_fifo=false", "--set", f"run.id={rid}",
            timeout=600)
    assert r.returncode == 1, r.stderr
    assert "4 of 6 runs finished already" in r.stderr
    assert r.stderr.count(": started") == 2      # only the failed ones run again
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("seed1_wind1[35]__*.mcap")} == done
    # another duration is another command: nothing is reused
    p = sweep.plan(sweep.load(f), out.resolve(), ["run.sched_fifo=false", f"run.id={rid}"])
    assert all(sweep.finished(x, out) for x in p["runs"] if "fast" not in x["name"])
    p2 = sweep.plan(sweep.load(f), out.resolve(), ["run.sched_fifo=false", f"run.id={rid}"], duration=2.0)
    assert not any(sweep.finished(x, out) for x in p2["runs"])
    # --report: the same tables from the folder, nothing run
    before = json.loads((out / "sweep.json").read_text())
    (out / "sweep.md").unlink()
    r = hil("sweep", "--report", str(out))
    assert r.returncode == 1 and ": started" not in r.stderr
    after = json.loads((out / "sweep.json").read_text())
    strip = lambda res: [{k: v for k, v in x.items() if k != "wall_s"} for x in res["runs"]]   # noqa: E731
    assert strip(after) == strip(before)
    assert (out / "sweep.md").exists()
    # a recording that goes missing is a failed run in the report, not a dropped one
    next(iter(out.glob("seed1_wind13__pi.mcap"))).rename(out / "moved.mcap")
    hil("sweep", "--report", str(out))
    rows = {x["name"]: x for x in json.loads((out / "sweep.json").read_text())["runs"]}
    assert len(rows) == 6 and rows["seed1_wind13__pi"]["status"] == "failed"
    assert "missing" in rows["seed1_wind13__pi"]["error"]
    (out / "seed1_wind15__pi.json").unlink()     # a run that never ended (interrupted sweep): "not run"
    hil("sweep", "--report", str(out))
    res = json.loads((out / "sweep.json").read_text())
    assert {x["name"]: x["status"] for x in res["runs"]}["seed1_wind15__pi"] == "not run"
    assert (res["summary"]["pi"]["failed"], res["summary"]["pi"]["not_run"]) == (2, 1)


def test_report_of_a_folder_without_a_plan_names_the_fix(tmp_path):
    r = hil("sweep", "--report", str(tmp_path))
    assert r.returncode == 2 and "plan.json" in r.stderr and "fix" in r.stderr
