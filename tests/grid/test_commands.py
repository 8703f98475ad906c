"""`hil powerflow`, `hil modes`, `hil simulate`, `hil bench tsa` through the real CLI entry point."""
import json

import pytest

from hil.cli import main


def _json(capsys, argv):
    rc = main(argv)
    out = capsys.readouterr().out
    return rc, json.loads(out)


def test_powerflow_json(capsys):
    rc, d = _json(capsys, ["powerflow", "kundur", "--wind", "off", "--json"])
    assert rc == 0 and d["converged"]
    g = {x["name"]: x for x in d["generators"]}
    assert g["G3"]["p_mw"] == pytest.approx(719.1, abs=1.0)
    assert len(d["buses"]) == 11 and "va_deg" in d["buses"][0]


def test_powerflow_text_and_bad_case(capsys):
    assert main(["powerflow", "ieee39"]) == 0
    assert "G39" in capsys.readouterr().out
    assert main(["powerflow", "nope.json"]) == 2
    assert "not a built-in name" in capsys.readouterr().err


def test_modes_json(capsys):
    rc, d = _json(capsys, ["modes", "kundur", "--wind", "off", "--excitation", "manual", "--json"])
    assert rc == 0
    f = [m["freq_hz"] for m in d["electromechanical_modes"]]
    assert len(f) == 3 and f[0] == pytest.approx(0.545, rel=0.03)
    assert d["electromechanical_modes"][0]["dominant_machines"]


def test_simulate_csv(capsys, tmp_path):
    ev = tmp_path / "ev.json"
    ev.write_text(json.dumps({"events": [{"t_s": 0.2, "type": "fault", "bus": 8, "clear_after_s": 0.1,
                                          "trip_on_clear": [{"from": 7, "to": 8, "circuit": 1}]}]}))
    out = tmp_path / "run.csv"
    rc, d = _json(capsys, ["simulate", "kundur", "--events", str(ev), "--duration", "1.0", "--dt", "0.005",
                           "--out", str(out), "--json"])
    assert rc == 0 and d["events"] == 3 and d["failed_steps"] == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 1 + 201 + 2   # header, 200 steps + t=0, plus one sample at each of the two event times


def test_bench_tsa_json(capsys):
    rc, d = _json(capsys, ["bench", "tsa", "--case", "kundur", "--duration", "1.0", "--dt", "0.01", "--json"])
    assert rc == 0 and d["kundur"]["speedup_x_realtime"] > 0 and d["kundur"]["failed_steps"] == 0
