"""The equivalent file: round trip, loader validation, config validation, CLI."""
import copy
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hil.reduce.config import ReduceConfig
from hil.reduce.equivalent import Equivalent, EquivalentError
from hil.reduce.partition import ReductionError
from hil.reduce.tsa_equivalent import TsaEquivalent
from tests.conftest import require_oracle

from .conftest import CONFIGS, ROOT


def test_round_trip(kundur_built, tmp_path):
    _, eq, _ = kundur_built
    p = tmp_path / "eq.json"
    eq.save(str(p))
    d = json.loads(p.read_text())
    assert d["format"] == "hil-equivalent" and d["version"] == 2
    for k in ("case", "study_area", "boundary_buses", "base_mva", "f_hz", "dt_s", "software", "coherency"):
        assert k in d["metadata"]
    fd = d["fdne"][0]
    n = len(fd["a"])
    assert np.shape(fd["b"]) == (n + 1, 1, 1) and fd["ports"] == [10] and fd["dt_s"] == 50e-6
    eq2 = Equivalent.load(str(p))
    assert np.allclose(eq2.y_red, eq.y_red) and np.allclose(eq2.fdnes[0].b, eq.fdnes[0].b)
    assert eq2.boundary == [10] and [m["name"] for m in eq2.machines] == ["G1+G2", "G3+G4"]
    # the loaded equivalent runs and returns the same Norton current as the in-memory one
    a, b = TsaEquivalent(eq), TsaEquivalent(eq2)
    assert np.allclose(a.norton_current(), b.norton_current(), atol=1e-12)


def _mutations():
    def setp(path, value):
        def f(d):
            o = d
            for k in path[:-1]:
                o = o[k]
            if value is KeyError:
                del o[path[-1]]
            else:
                o[path[-1]] = value
        return f
    return [
        (setp(["format"], "other"), "format"),
        (setp(["version"], 3), "version 3 not supported"),
        (setp(["tsa"], KeyError), "missing key 'tsa'"),
        (setp(["metadata", "base_mva"], -1), "base_mva"),
        (setp(["tsa", "y_red_pu", "re"], [[1.0]]), "shape"),
        (setp(["tsa", "v0_pu"], [1, 2]), "complex object"),
        (setp(["tsa", "bus_ids"], [7, 10, 8, 9, 101, 102]), "start with the boundary"),
        (setp(["fdne", 0, "a"], [0.1, "x"]), "numeric"),
        (setp(["fdne", 0, "b"], [[[1.0]]]), "expected \\(n\\+1, N, N\\)"),
        (setp(["fdne", 0, "ports"], [3]), "not boundary buses"),
        (setp(["fdne", 0, "dt_s"], float("nan")), "finite"),
        (setp(["tsa", "machines", 0, "bus"], 5), "not a retained"),
        (setp(["tsa", "machines"], []), "non-empty"),
        (setp(["tsa", "loads", 0], {"bus": 7}), "need bus, p_mw"),
    ]


@pytest.mark.parametrize("mutate,match", _mutations())
def test_loader_rejects_bad_files_with_clear_errors(kundur_built, mutate, match):
    _, eq, _ = kundur_built
    d = copy.deepcopy(eq.to_dict())
    d = json.loads(json.dumps(d))
    mutate(d)
    with pytest.raises(EquivalentError, match=match):
        Equivalent.from_dict(d, "eq.json")


def test_loader_file_errors(tmp_path):
    with pytest.raises(EquivalentError, match="cannot read"):
        Equivalent.load(str(tmp_path / "missing.json"))
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(EquivalentError, match="invalid JSON"):
        Equivalent.load(str(p))


@pytest.mark.parametrize("raw,match", [
    ({"case": "kundur", "study_area": {"buses": [12]}, "extra": 1}, "unknown key"),
    ({"case": "kundur", "study_area": {"buses": [12], "bus": 1}},
     r"study_area\.bus = 1 is an unknown key.*fix: remove study_area\.bus"),
    ({"study_area": {"buses": [12]}}, r"cfg\.toml: case is missing.*fix: add case"),
    ({"case": "kundur", "study_area": {"buses": []}}, "non-empty list"),
    ({"case": "kundur", "study_area": {"buses": [12]}, "coherency": {"n_groups": 0}}, "n_groups"),
    ({"case": "kundur", "study_area": {"buses": [12]}, "fdne": {"forgetting": 1.5}}, "forgetting"),
    ({"case": "kundur", "study_area": {"buses": [12]}, "fdne": {"order": [0]}}, "fdne.order"),
    ({"case": "kundur", "study_area": {"buses": [12]}, "tsa": {"pss": "maybe"}}, "tsa.pss"),
])
def test_config_validation(raw, match):
    with pytest.raises(ReductionError, match=match):
        ReduceConfig(raw, "cfg.toml")


def test_shipped_configs_are_valid():
    for name in ("kundur.toml", "ieee39.toml"):
        cfg = ReduceConfig.load(os.path.join(CONFIGS, name))
        assert cfg.study_buses


def test_cli_reduce_json_and_report(tmp_path):
    """`hil reduce CONFIG --out FILE --json` writes the equivalent and the report and prints one JSON object."""
    cfg = tmp_path / "k.toml"
    src = open(os.path.join(CONFIGS, "kundur.toml")).read().replace("order = [14, 16, 18, 20]", "order = 16")
    cfg.write_text(src)
    out = tmp_path / "k.json"
    r = subprocess.run([sys.executable, "-m", "hil", "reduce", str(cfg), "--out", str(out), "--json"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["groups"] == [["G1", "G2"], ["G3", "G4"]]
    f = d["fdne"][0]
    assert f["order_per_port"] == {"10": f["order"]} and f["stable"] and f["passive"]
    assert f["err_60hz"] < 0.01 and f["err_band_rms"] < 0.05
    assert "FDNE" in r.stderr and "[" in r.stderr          # progress lines
    assert Equivalent.load(str(out)).boundary == [10]
    rep = os.path.join(d["report_dir"])
    files = set(os.listdir(rep))
    assert {"report.json", "report.md"} <= files
    require_oracle("matplotlib")
    assert {"fdne_10_y.png", "fdne_10_error.png"} <= files


def test_cli_reduce_bad_config_exit_code(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('case = "kundur"\n[study_area]\nbuses = [99]\n')
    r = subprocess.run([sys.executable, "-m", "hil", "reduce", str(cfg)], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2 and "not in case" in r.stderr


def test_emt_port_layout_reproduces_the_recursion(kundur_built):
    """The hil.emt layout (b0 separate, taps 1..n) is the same recursion as the file's b (n+1, N, N)."""
    from hil.emt.solver import fdne_admittance
    _, eq, _ = kundur_built
    fd = eq.fdnes[0]
    c = fd.emt_port_coeffs(10)
    for f in (5.0, 60.0, 700.0):
        y = fdne_admittance(c["a"], c["b"], c["b0"], 2 * np.pi * f, fd.dt_s)
        # rel 1e-8: the two evaluations differ in rounding order only (direct form is sensitive near z = 1)
        assert y == pytest.approx(complex(fd.response([f])[0, 0, 0]), rel=1e-8)


@pytest.mark.parametrize("dt_s, problem", [(-0.001, "is out of range"), (0, "is out of range"),
                                           (0.05, "is out of range"), ("0.001", "has type str, expected float"),
                                           (True, "has type bool, expected float")])
def test_tsa_dt_s_is_a_positive_step_of_at_most_20_ms(dt_s, problem):
    """[tsa] dt_s, the TSA step [s]: a float in (0, 0.02] (the TSA node's own bound), refused in the common shape."""
    from hil.validate import ValidationError

    with pytest.raises(ReductionError) as ei:
        ReduceConfig({"case": "kundur", "study_area": {"buses": [12]}, "tsa": {"dt_s": dt_s}}, "cfg.toml")
    e = ei.value
    assert isinstance(e, ValidationError) and e.key == "tsa.dt_s" and e.problem == problem, str(e)
    assert str(e).startswith("cfg.toml: tsa.dt_s = ") and "(allowed: float in (0.0, 0.02]" in str(e), str(e)


def test_tsa_dt_s_takes_the_shipped_values_and_its_range_ends_only():
    """The shipped reduction configs' [tsa] dt_s and the range up to 0.02 s are taken, as float; beyond, refused."""
    for name in ("kundur.toml", "ieee39.toml"):
        assert 0 < ReduceConfig.load(os.path.join(CONFIGS, name)).tsa_options["dt_s"] <= 0.02
    for dt_s in (1e-5, 1e-4, 0.001, 0.005, 0.02):
        cfg = ReduceConfig({"case": "kundur", "study_area": {"buses": [12]}, "tsa": {"dt_s": dt_s}}, "cfg.toml")
        assert cfg.tsa_options["dt_s"] == dt_s
    with pytest.raises(ReductionError, match=r"tsa\.dt_s = 0\.020001 is out of range"):
        ReduceConfig({"case": "kundur", "study_area": {"buses": [12]}, "tsa": {"dt_s": 0.020001}}, "cfg.toml")
